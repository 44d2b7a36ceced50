"""Mixture management: split components whose linearisation the coming observations would strain.

One Gaussian per class is too coarse for the pose uncertainty the initialisation leaves (median
attitude std 15 deg, position 1 m on the paper's scenario): the EKF linearises the projection
(eqs. 6-10) at the mean, and over so wide a covariance the projection bends. The classical
remedy is a Gaussian sum with narrower components, each linearised near its own mean.

:func:`split_informative` splits every component along the direction in which one execution of
its class's trajectory would inform it most: the top eigenvector ``e`` of the whitened
information ``L^T (sum_j G_j^T R^-1 G_j) L`` (``Sigma = L L^T``, ``G_j`` the observation
Jacobian of eq. 17 with the sender at waypoint ``j``), i.e. where the data will cut the
component, and where its linearisation error matters most. Along ``e`` the component is
replaced by three pieces that keep its mean and covariance exactly: weights ``(1/4, 1/2, 1/4)``,
offsets ``(-a, 0, a) L e`` with ``a = sqrt(3/2)``, and the covariance ``Sigma - (1 - s^2) L e e^T
L^T`` with ``s = 1/2`` (each piece has half the standard deviation along ``e``;
``2 (1/4) a^2 + s^2 = 1``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.geometry import Array
from fg_motioncomm.models import Camera, observe, observe_jacobian

#: The three-piece split of a unit Gaussian along one axis: weights, offsets (std), piece std.
SPLIT_WEIGHTS = (0.25, 0.5, 0.25)
SPLIT_OFFSETS = (-math.sqrt(1.5), 0.0, math.sqrt(1.5))
SPLIT_STD = 0.5


def informative_direction(mean: ArrayLike, cov: ArrayLike, waypoints: ArrayLike, camera: Camera, R: ArrayLike) -> Array:
    """Unit direction ``L e`` (state units, shape (9,)) along which one execution informs a component most.

    Parameters
    ----------
    mean : array-like, shape (9,)
        The component's mean ``(omega, t, x)``.
    cov : array-like, shape (9, 9)
        Its covariance, ``L L^T`` (Cholesky).
    waypoints : array-like, shape (n + 1, 3)
        The component's class's waypoints (m): the sender is put at each in turn.
    camera : Camera
    R : array-like, shape (2, 2)
        Pixel noise (px^2).

    Returns
    -------
    ndarray, shape (9,)
        ``L e`` with ``e`` the unit top eigenvector of the whitened information (see the module
        docstring); the split moves the pieces by multiples of it.
    """
    mean = np.asarray(mean, dtype=float)
    L = np.linalg.cholesky(np.asarray(cov, dtype=float))
    Rinv = np.linalg.inv(np.asarray(R, dtype=float))
    info = np.zeros((9, 9))
    for w in np.asarray(waypoints, dtype=float):
        s = mean.copy()
        s[6:9] = w
        _, depth = observe(s, camera)
        if not depth > camera.min_depth:
            continue
        G = observe_jacobian(s, camera)
        info += G.T @ Rinv @ G
    M = L.T @ info @ L
    vals, vecs = np.linalg.eigh(0.5 * (M + M.T))
    return L @ vecs[:, -1]


def split_informative(
    belief: GaussianMixtureBelief, waypoints: ArrayLike, camera: Camera, R: ArrayLike, times: int = 1
) -> GaussianMixtureBelief:
    """Split every component ``times`` times along its most informative direction (module docstring).

    Parameters
    ----------
    belief : GaussianMixtureBelief
    waypoints : array-like, shape (M, n + 1, 3)
        Codebook waypoints of each class (m).
    camera : Camera
    R : array-like, shape (2, 2)
        Pixel noise (px^2).
    times : int
        Successive splits (each triples the components); 0 returns ``belief``.

    Returns
    -------
    GaussianMixtureBelief
        ``3^times`` components per component of ``belief``, with their class; every class's
        probability, mean and covariance are those of ``belief`` (moment preserving).
    """
    if int(times) != times or times < 0:
        raise ValueError(f"times: must be a whole number >= 0, got {times!r}")
    W = np.asarray(waypoints, dtype=float)
    for _ in range(int(times)):
        means, covs, lw, classes = [], [], [], []
        for i in range(belief.n_hypotheses):
            c = int(belief.classes[i])
            d = informative_direction(belief.mean[i], belief.cov[i], W[c], camera, R)
            shrink = (1.0 - SPLIT_STD**2) * np.outer(d, d)
            for wgt, off in zip(SPLIT_WEIGHTS, SPLIT_OFFSETS, strict=True):
                means.append(belief.mean[i] + off * d)
                cv = belief.cov[i] - shrink
                covs.append(0.5 * (cv + cv.T))
                lw.append(belief.log_weights[i] + math.log(wgt))
                classes.append(c)
        belief = GaussianMixtureBelief(
            np.array(means), np.array(covs), normalize_log_weights(np.array(lw)), belief.k,
            np.array(classes), belief.n_classes,
        )  # fmt: skip
    return belief


# ----------------------------------------------------------------------------- management over an episode


@dataclass(frozen=True)
class MixtureSettings:
    """How a Gaussian-sum belief is kept lean and linearisable along an episode (``manage_mixture``).

    Parameters
    ----------
    prune_below : float
        A component whose weight is below this share of its class's heaviest component is
        dropped (its weight goes to the class's other components, so class probabilities are
        unchanged). In ``[0, 1)``; 0 never prunes.
    merge_below : float
        Two components of one class are merged by moment matching while Runnalls' bound on the
        KL divergence the merge costs, ``B(i, j)`` (nats, weighted by the class-normalised
        weights, :func:`merge_cost`), is below this; >= 0, 0 never merges.
    max_per_class : int
        Cap on the components of a class, >= 1: the cheapest pairs by ``B`` are merged until
        the class fits.
    split_above : float or None
        Split a component along its most informative direction (:func:`split_informative`)
        when the curvature of the next observation over its covariance
        (:func:`curvature_ratio`: the second-order predictive spread over ``R``) exceeds
        this, and the class has room under ``max_per_class``; ``None`` never splits.
    """

    prune_below: float = 1e-3
    merge_below: float = 0.05
    max_per_class: int = 5
    split_above: float | None = None

    def __post_init__(self) -> None:
        """Refuse impossible settings (one line naming the field)."""
        from fg_motioncomm.errors import InputError

        for key in ("prune_below", "merge_below", "max_per_class", "split_above"):
            if isinstance(getattr(self, key), bool):  # a bool is an int to Python, never a setting here
                raise InputError(f"{key}: expected a number, got {getattr(self, key)!r}")
        if not (isinstance(self.prune_below, int | float) and 0.0 <= self.prune_below < 1.0):
            raise InputError(f"prune_below: must be a share in [0, 1), got {self.prune_below!r}")
        merge = self.merge_below
        if not (isinstance(merge, int | float) and math.isfinite(merge) and merge >= 0):
            raise InputError(f"merge_below: must be a number of nats >= 0, got {self.merge_below!r}")
        if not (isinstance(self.max_per_class, int) and self.max_per_class >= 1):
            raise InputError(f"max_per_class: must be a whole number >= 1, got {self.max_per_class!r}")
        if self.split_above is not None and not (
            isinstance(self.split_above, int | float) and math.isfinite(self.split_above) and self.split_above > 0
        ):
            raise InputError(f"split_above: must be a positive number or None, got {self.split_above!r}")


def moment_match(weights: ArrayLike, means: ArrayLike, covs: ArrayLike) -> tuple[Array, Array]:
    """Mean (9,) and covariance (9, 9) of a weighted Gaussian mixture (weights need not sum to 1).

    ``mu = sum w_i mu_i / W``, ``Sigma = sum w_i (Sigma_i + (mu_i - mu)(mu_i - mu)^T) / W``; the
    rotation vectors are averaged as vectors, which is what the components of one class that
    are close enough to merge allow (their attitudes differ by a fraction of a radian).
    """
    w = np.asarray(weights, dtype=float)
    w = w / w.sum()
    means = np.asarray(means, dtype=float)
    mu = w @ means
    d = means - mu
    cov = np.einsum("i,ijk->jk", w, np.asarray(covs, dtype=float)) + np.einsum("i,ij,ik->jk", w, d, d)
    return mu, 0.5 * (cov + cov.T)


def merge_cost(w_i: float, mean_i: Array, cov_i: Array, w_j: float, mean_j: Array, cov_j: Array) -> float:
    """Runnalls' upper bound on the KL divergence of merging two weighted components (nats).

    ``B = 0.5 [(w_i + w_j) log det Sigma_ij - w_i log det Sigma_i - w_j log det Sigma_j]`` with
    ``Sigma_ij`` the moment-matched covariance (Runnalls 2007, eq. 21); 0 for identical components.
    """
    _, cov = moment_match([w_i, w_j], [mean_i, mean_j], [cov_i, cov_j])
    logdet = [np.linalg.slogdet(c)[1] for c in (cov, cov_i, cov_j)]
    return 0.5 * ((w_i + w_j) * logdet[0] - w_i * logdet[1] - w_j * logdet[2])


def observation_hessian(s: ArrayLike, camera: Camera, step: float = 1e-5) -> Array:
    """Hessian of ``h(s)`` (eqs. 6-9) in ``s``, shape (2, 9, 9), by central differences of its Jacobian."""
    s = np.asarray(s, dtype=float)
    H = np.empty((2, 9, 9))
    for j in range(9):
        e = np.zeros(9)
        e[j] = step
        H[:, :, j] = (observe_jacobian(s + e, camera) - observe_jacobian(s - e, camera)) / (2.0 * step)
    return 0.5 * (H + np.swapaxes(H, 1, 2))


def curvature_ratio(mean: ArrayLike, cov: ArrayLike, camera: Camera, R: ArrayLike) -> float:
    """How much the projection bends over a component: ``tr(S2) / tr(R)``, dimensionless.

    ``S2_ab = 0.5 tr(H_a Sigma H_b Sigma)`` is the second-order filter's extra innovation
    covariance (the spread of ``h`` the linearisation at the mean misses; Gelb 1974, Sec. 6.1)
    for the sender at the component's own ``x``; above about 1 the linearised likelihood of
    eq. 15 is no longer a fair account of the component (docs/estimators.md). ``inf`` when the
    sender is behind the camera.
    """
    mean = np.asarray(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    _, depth = observe(mean, camera)
    if not depth > camera.min_depth:
        return math.inf
    HS = observation_hessian(mean, camera) @ cov
    S2 = 0.5 * np.einsum("aij,bji->ab", HS, HS)
    return float(np.trace(S2) / np.trace(np.asarray(R, dtype=float)))


def manage_mixture(
    belief: GaussianMixtureBelief,
    waypoints: ArrayLike,
    camera: Camera,
    R: ArrayLike,
    settings: MixtureSettings,
) -> tuple[GaussianMixtureBelief, Array]:
    """Prune, merge and cap each class's components, then split those the next observation strains.

    Parameters
    ----------
    belief : GaussianMixtureBelief
    waypoints : array-like, shape (M, n + 1, 3)
        Codebook waypoints (m), for the split direction.
    camera : Camera
    R : array-like, shape (2, 2)
        Pixel noise (px^2).
    settings : MixtureSettings

    Returns
    -------
    belief : GaussianMixtureBelief
        Every class keeps its probability (log-sum-exp of its components) and at least one
        component; a merged component has its parts' moments.
    origin : ndarray of int, shape (N',)
        For each new component the index of the old component it is, unchanged, or -1 for a
        merged or split one (an estimator restarts those from the belief, ``replace_belief``).
    """
    W = np.asarray(waypoints, dtype=float)
    means, covs, lws, classes, origin = [], [], [], [], []
    for c in range(belief.n_classes):
        idx = [int(i) for i in belief.components_of(c)]
        if not idx:
            continue
        lw = belief.log_weights[idx]
        keep = [i for i, v in zip(idx, lw, strict=True) if v >= lw.max() + math.log(settings.prune_below)] \
            if settings.prune_below > 0 else list(idx)  # fmt: skip
        total = np.logaddexp.reduce(lw)
        group = [[float(np.exp(belief.log_weights[i] - total)), belief.mean[i], belief.cov[i], i] for i in keep]
        s = sum(g[0] for g in group)
        for g in group:
            g[0] /= s  # the pruned weight goes to the rest: the class keeps its probability
        while len(group) > 1:
            best, pair = math.inf, None
            for a in range(len(group)):
                for b in range(a + 1, len(group)):
                    cost = merge_cost(group[a][0], group[a][1], group[a][2], group[b][0], group[b][1], group[b][2])
                    if cost < best:
                        best, pair = cost, (a, b)
            if best >= settings.merge_below and len(group) <= settings.max_per_class:
                break
            a, b = pair  # type: ignore[misc]
            mu, cv = moment_match([group[a][0], group[b][0]], [group[a][1], group[b][1]], [group[a][2], group[b][2]])
            merged = [group[a][0] + group[b][0], mu, cv, -1]
            group = [g for k, g in enumerate(group) if k not in (a, b)] + [merged]
        if settings.split_above is not None:
            room = settings.max_per_class - len(group)
            out = []
            for g in sorted(group, key=lambda g: -g[0]):
                if room >= 2 and curvature_ratio(g[1], g[2], camera, R) > settings.split_above:
                    d = informative_direction(g[1], g[2], W[c], camera, R)
                    shrink = (1.0 - SPLIT_STD**2) * np.outer(d, d)
                    for wgt, off in zip(SPLIT_WEIGHTS, SPLIT_OFFSETS, strict=True):
                        cv = g[2] - shrink
                        out.append([g[0] * wgt, g[1] + off * d, 0.5 * (cv + cv.T), -1])
                    room -= 2
                else:
                    out.append(g)
            group = out
        for w, mu, cv, o in group:
            means.append(mu)
            covs.append(cv)
            lws.append(total + math.log(w))
            classes.append(c)
            origin.append(o)
    out_belief = GaussianMixtureBelief(
        np.array(means), np.array(covs), normalize_log_weights(np.array(lws)), belief.k, np.array(classes),
        belief.n_classes,
    )  # fmt: skip
    return out_belief, np.array(origin, dtype=int)
