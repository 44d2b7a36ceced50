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
