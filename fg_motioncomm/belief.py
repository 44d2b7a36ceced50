"""Gaussian-mixture belief over (trajectory class, joint state), eq. 23.

The mixture's *components* are not the classes: each component carries a class, and a class may
hold several components (the poses the stationary execution leaves plausible, or the pieces of a
split). One leading axis indexes the components: means ``(N, 9)``, covariances ``(N, 9, 9)``,
log-weights ``(N,)`` (normalised over all components) and ``classes`` ``(N,)``. The class
probabilities are the log-sum-exp of each class's component log-weights; the paper's belief is
the case of one component per class (``classes = 0 .. M - 1``, the default), where component
and class quantities are the same numbers bit for bit.

Beliefs are immutable (read-only arrays) so a planner can branch them thousands of times
without defensive copies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array

#: Entropy floor (nats) for quantities that take its logarithm (the planner's reward, eq. 27).
ENTROPY_FLOOR = 1e-12


def normalize_log_weights(log_w: ArrayLike) -> Array:
    """Shift log-weights so that ``logsumexp == 0`` (the "normalize" of Algorithm 1, line 12).

    Parameters
    ----------
    log_w : array-like, shape (M,)
        Unnormalised log-weights; ``-inf`` entries are allowed, not all of them.

    Returns
    -------
    ndarray, shape (M,)
        At most 0: a log-probability that rounding put a few ulp above 0 is 0, so that no
        probability read from it exceeds 1.
    """
    log_w = np.asarray(log_w, dtype=float)
    top = np.max(log_w)
    if not np.isfinite(top):
        raise ValueError(f"log-weights: no finite entry to normalise: {log_w.tolist()}")
    return np.minimum(log_w - (top + np.log(np.sum(np.exp(log_w - top)))), 0.0)


def class_log_weights(log_w: ArrayLike, classes: ArrayLike, n_classes: int) -> Array:
    """Log class probabilities: the log-sum-exp of each class's component log-weights.

    Parameters
    ----------
    log_w : array-like, shape (N,)
        Normalised component log-weights.
    classes : array-like of int, shape (N,)
        Class of each component, in ``0 .. n_classes - 1``.
    n_classes : int
        ``M``; a class without a component gets ``-inf``.

    Returns
    -------
    ndarray, shape (M,)
        A class with one component gets that component's log-weight exactly; a sum that rounding
        put a few ulp above 0 is 0 (a class probability never exceeds 1).
    """
    log_w = np.asarray(log_w, dtype=float)
    classes = np.asarray(classes, dtype=np.int64)
    out = np.full(int(n_classes), -np.inf)
    for c in range(int(n_classes)):
        sel = log_w[classes == c]
        if sel.size == 1:
            out[c] = sel[0]
        elif sel.size > 1:
            top = np.max(sel)
            out[c] = top if not np.isfinite(top) else min(top + np.log(np.sum(np.exp(sel - top))), 0.0)
    return out


def entropy_from_log_weights(log_w: ArrayLike) -> float:
    """Entropy (nats) of a normalised categorical distribution given as log-weights (eq. 26)."""
    log_w = np.asarray(log_w, dtype=float)
    p = np.exp(log_w)
    terms = np.where(p > 0.0, -p * np.where(p > 0.0, log_w, 0.0), 0.0)
    return float(max(np.sum(terms), 0.0))


@dataclass(frozen=True, eq=False)
class GaussianMixtureBelief:
    """Belief ``b = {(phi_i, mu_i, Sigma_i, c_i)}`` of eq. 23 after ``k`` steps, components carrying classes.

    Parameters
    ----------
    mean : ndarray, shape (N, 9)
        Per-component mean of ``s = (omega, t, x)`` (rad, m, m).
    cov : ndarray, shape (N, 9, 9)
        Per-component covariance, symmetric positive definite.
    log_weights : ndarray, shape (N,)
        Normalised component log-weights (``logsumexp == 0``).
    k : int
        Number of steps already applied (selects the sender's next waypoint displacement).
    classes : ndarray of int, shape (N,), optional
        Class of each component (``0 .. M - 1``); default ``0 .. N - 1``, one component per class.
    n_classes : int, optional
        ``M``; default ``max(classes) + 1``.
    """

    mean: Array
    cov: Array
    log_weights: Array
    k: int = 0
    classes: Array | None = None
    n_classes: int | None = None

    def __post_init__(self) -> None:
        mean = np.array(self.mean, dtype=float)
        cov = np.array(self.cov, dtype=float)
        lw = np.array(self.log_weights, dtype=float)
        M = mean.shape[0] if mean.ndim == 2 else -1
        if mean.ndim != 2 or mean.shape[1] != 9:
            raise ValueError(f"belief.mean: expected shape (N, 9), got {mean.shape}")
        if cov.shape != (M, 9, 9):
            raise ValueError(f"belief.cov: expected shape ({M}, 9, 9), got {cov.shape}")
        if lw.shape != (M,):
            raise ValueError(f"belief.log_weights: expected shape ({M},), got {lw.shape}")
        classes, n_classes = _component_classes(self.classes, self.n_classes, M)
        for a in (mean, cov, lw):
            a.setflags(write=False)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)
        object.__setattr__(self, "log_weights", lw)
        object.__setattr__(self, "k", int(self.k))
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "n_classes", n_classes)
        object.__setattr__(self, "_one", _is_one_per_class(classes, n_classes))

    @classmethod
    def trusted(
        cls,
        mean: Array,
        cov: Array,
        log_weights: Array,
        k: int,
        classes: Array | None = None,
        n_classes: int | None = None,
        like: GaussianMixtureBelief | None = None,
    ) -> GaussianMixtureBelief:
        """Wrap freshly computed arrays without validating or copying them (estimators' hot path).

        The arrays are made read-only; the caller must not keep writable references to them.
        ``classes`` and ``n_classes`` are those of the belief the arrays came from (``None``: one
        component per class); ``like``, that belief itself, passes them on unexamined.
        """
        self = object.__new__(cls)
        for name, a in (("mean", mean), ("cov", cov), ("log_weights", log_weights)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "k", int(k))
        if like is not None:
            object.__setattr__(self, "classes", like.classes)
            object.__setattr__(self, "n_classes", like.n_classes)
            object.__setattr__(self, "_one", like._one)
            return self
        if classes is None:
            classes, n_classes = _component_classes(None, None, mean.shape[0])
        n_classes = int(n_classes) if n_classes is not None else int(classes.max()) + 1
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "n_classes", n_classes)
        object.__setattr__(self, "_one", _is_one_per_class(classes, n_classes))
        return self

    @classmethod
    def from_weights(
        cls,
        mean: ArrayLike,
        cov: ArrayLike,
        weights: ArrayLike,
        k: int = 0,
        classes: ArrayLike | None = None,
        n_classes: int | None = None,
    ) -> GaussianMixtureBelief:
        """Build from linear (not necessarily normalised) component weights."""
        w = np.asarray(weights, dtype=float)
        if np.any(~np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
            raise ValueError(f"weights: expected non-negative finite numbers, not all zero, got {w.tolist()}")
        with np.errstate(divide="ignore"):
            return cls(mean, cov, normalize_log_weights(np.log(w)), k, classes, n_classes)

    @property
    def n_hypotheses(self) -> int:
        """Number of mixture components ``N`` (equal to the classes ``M`` in the paper's belief)."""
        return int(self.mean.shape[0])

    @property
    def one_per_class(self) -> bool:
        """Whether component ``i`` is class ``i`` for every class (the paper's belief)."""
        return self._one

    @property
    def class_log_weights(self) -> Array:
        """Log class probabilities, shape (M,): :func:`class_log_weights` of the components."""
        if self.one_per_class:
            return self.log_weights
        return class_log_weights(self.log_weights, self.classes, self.n_classes)

    @property
    def weights(self) -> Array:
        """Class probabilities ``P(m)``, shape (M,)."""
        return np.exp(self.class_log_weights)

    @property
    def entropy(self) -> float:
        """Entropy of the class distribution (nats), eq. 26."""
        return entropy_from_log_weights(self.class_log_weights)

    @property
    def map_index(self) -> int:
        """Index of the most probable class."""
        return int(np.argmax(self.class_log_weights))

    @property
    def map_component(self) -> int:
        """Index of the most probable component of the most probable class (its pose is the estimate)."""
        if self.one_per_class:
            return int(np.argmax(self.log_weights))
        lw = np.where(self.classes == self.map_index, self.log_weights, -np.inf)
        return int(np.argmax(lw))

    def components_of(self, m: int) -> Array:
        """Indices of the components of class ``m``, shape (n_m,)."""
        return np.flatnonzero(self.classes == int(m))


def _is_one_per_class(classes: Array, n_classes: int) -> bool:
    return classes.shape[0] == n_classes and bool(np.all(classes == np.arange(n_classes)))


def _component_classes(classes: ArrayLike | None, n_classes: int | None, n: int) -> tuple[Array, int]:
    """Checked, read-only ``classes`` (N,) and ``n_classes`` of a belief with ``n`` components."""
    if classes is None:
        c = np.arange(n, dtype=np.int64)
    else:
        c = np.array(classes, dtype=np.int64)
        if c.shape != (n,):
            raise ValueError(f"belief.classes: expected shape ({n},), got {c.shape}")
    M = int(c.max()) + 1 if n_classes is None and n else int(n_classes or 0)
    if n and (c.min() < 0 or c.max() >= M):
        raise ValueError(f"belief.classes: expected classes in 0..{M - 1}, got {c.tolist()}")
    c.setflags(write=False)
    return c, M
