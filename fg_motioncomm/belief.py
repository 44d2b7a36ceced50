"""Gaussian-mixture belief over (trajectory class, joint state), eq. 23.

One leading axis indexes the hypotheses: means ``(M, 9)``, covariances ``(M, 9, 9)``,
log-weights ``(M,)``. Beliefs are immutable (read-only arrays) so a planner can branch them
thousands of times without defensive copies.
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
    """
    log_w = np.asarray(log_w, dtype=float)
    top = np.max(log_w)
    if not np.isfinite(top):
        raise ValueError(f"log-weights: no finite entry to normalise: {log_w.tolist()}")
    return log_w - (top + np.log(np.sum(np.exp(log_w - top))))


def entropy_from_log_weights(log_w: ArrayLike) -> float:
    """Entropy (nats) of a normalised categorical distribution given as log-weights (eq. 26)."""
    log_w = np.asarray(log_w, dtype=float)
    p = np.exp(log_w)
    terms = np.where(p > 0.0, -p * np.where(p > 0.0, log_w, 0.0), 0.0)
    return float(max(np.sum(terms), 0.0))


@dataclass(frozen=True, eq=False)
class GaussianMixtureBelief:
    """Belief ``b = {(phi_m, mu_m, Sigma_m)}`` of eq. 23 after ``k`` steps.

    Parameters
    ----------
    mean : ndarray, shape (M, 9)
        Per-hypothesis mean of ``s = (omega, t, x)`` (rad, m, m).
    cov : ndarray, shape (M, 9, 9)
        Per-hypothesis covariance, symmetric positive definite.
    log_weights : ndarray, shape (M,)
        Normalised log class probabilities (``logsumexp == 0``).
    k : int
        Number of steps already applied (selects the sender's next waypoint displacement).
    """

    mean: Array
    cov: Array
    log_weights: Array
    k: int = 0

    def __post_init__(self) -> None:
        mean = np.array(self.mean, dtype=float)
        cov = np.array(self.cov, dtype=float)
        lw = np.array(self.log_weights, dtype=float)
        M = mean.shape[0] if mean.ndim == 2 else -1
        if mean.ndim != 2 or mean.shape[1] != 9:
            raise ValueError(f"belief.mean: expected shape (M, 9), got {mean.shape}")
        if cov.shape != (M, 9, 9):
            raise ValueError(f"belief.cov: expected shape ({M}, 9, 9), got {cov.shape}")
        if lw.shape != (M,):
            raise ValueError(f"belief.log_weights: expected shape ({M},), got {lw.shape}")
        for a in (mean, cov, lw):
            a.setflags(write=False)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)
        object.__setattr__(self, "log_weights", lw)
        object.__setattr__(self, "k", int(self.k))

    @classmethod
    def trusted(cls, mean: Array, cov: Array, log_weights: Array, k: int) -> GaussianMixtureBelief:
        """Wrap freshly computed arrays without validating or copying them (estimators' hot path).

        The arrays are made read-only; the caller must not keep writable references to them.
        """
        self = object.__new__(cls)
        for name, a in (("mean", mean), ("cov", cov), ("log_weights", log_weights)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "k", int(k))
        return self

    @classmethod
    def from_weights(cls, mean: ArrayLike, cov: ArrayLike, weights: ArrayLike, k: int = 0) -> GaussianMixtureBelief:
        """Build from linear (not necessarily normalised) class weights."""
        w = np.asarray(weights, dtype=float)
        if np.any(~np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
            raise ValueError(f"weights: expected non-negative finite numbers, not all zero, got {w.tolist()}")
        with np.errstate(divide="ignore"):
            return cls(mean, cov, normalize_log_weights(np.log(w)), k)

    @property
    def n_hypotheses(self) -> int:
        """Number of hypotheses ``M``."""
        return int(self.mean.shape[0])

    @property
    def weights(self) -> Array:
        """Class probabilities ``phi``, shape (M,)."""
        return np.exp(self.log_weights)

    @property
    def entropy(self) -> float:
        """Entropy of the class distribution (nats), eq. 26."""
        return entropy_from_log_weights(self.log_weights)

    @property
    def map_index(self) -> int:
        """Index of the most probable hypothesis."""
        return int(np.argmax(self.log_weights))
