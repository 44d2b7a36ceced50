"""The receiver knows which way is down: condition a belief on its tilt (roll and pitch).

A multirotor's flight controller estimates its roll and pitch from its accelerometers to a degree
or two, and the trajectory frame is gravity-aligned ("z up", ``CONVENTIONS.md``). The camera sees
only bearings, so the stationary execution of a planar codebook leaves the receiver's pitch
poorly determined (the depth-rotation valley of eq. 21, ``docs/initialisation.md``); the tilt
pins it. The scenario's start draws roll and pitch ``N(0, (2 deg)^2)`` (``scenario.START_TILT_SD_DEG``).

The tilt is the world's up direction in body axes, ``g_b(omega) = R(omega)^T e_z``; a level body has
``g_b = (0, 0, 1)``. Its first two components ``h(omega) = (g_b)_{x, y}`` (``~ (-pitch, roll)``
for small angles, rad) are a pseudo-measurement ``0 = h(omega) + v``, ``v ~ N(0, sigma^2 I_2)``,
applied to every component by an iterated extended Kalman update (Gauss-Newton on the
component's Gaussian, eqs. 11-13 with the paper's ``(omega, t, x)`` parametrisation); each
component's weight gains the predictive likelihood of the pseudo-measurement (eq. 15), so a
component whose pose is far from level loses weight, as a class does for a poor fit of eq. 21.
"""

from __future__ import annotations

import math

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.errors import InputError
from fg_motioncomm.geometry import Array, right_jacobian, skew, so3_exp, wrap_rotvec

#: Iterations of the iterated update (Gauss-Newton steps; the tilt is mildly nonlinear).
TILT_ITERATIONS = 8
_LOG_2PI = math.log(2.0 * math.pi)


def tilt(omega: Array) -> Array:
    """``h(omega)``: the x and y components of the world's up direction in body axes, shape (..., 2)."""
    R = so3_exp(omega)
    return np.swapaxes(R, -1, -2)[..., :2, 2]


def tilt_jacobian(omega: Array) -> Array:
    """``dh / d omega``, shape (2, 3), for one rotation vector ``omega`` (3,).

    With ``R(omega + d) ~= R(omega) Exp(J_r(omega) d)``: ``g_b(omega + d) ~= g_b + [g_b]_x J_r d``.
    """
    g_b = so3_exp(omega).T[:, 2]
    return (skew(g_b) @ right_jacobian(omega))[:2]


def condition_on_tilt(belief: GaussianMixtureBelief, tilt_std: float) -> GaussianMixtureBelief:
    """Every component conditioned on a level receiver, ``h(omega) = 0`` with noise ``tilt_std``.

    Parameters
    ----------
    belief : GaussianMixtureBelief
        ``N`` components over ``s = (omega, t, x)`` (rad, m, m).
    tilt_std : float
        Standard deviation of the receiver's roll and pitch (rad), > 0: how well the receiver
        knows its tilt (its flight controller's attitude estimate and how level it holds).

    Returns
    -------
    GaussianMixtureBelief
        The same components and classes, each mean and covariance after the iterated update
        (Joseph form, symmetrised), each log-weight plus ``log N(0; h_hat, H Sigma H^T + tilt_std^2 I)``,
        normalised. Class probabilities change only through those likelihoods.

    Raises
    ------
    InputError
        ``tilt_std`` not a positive finite number.
    """
    if not (isinstance(tilt_std, int | float) and math.isfinite(tilt_std) and tilt_std > 0):
        raise InputError(f"tilt_std: must be a positive number of radians, got {tilt_std!r}")
    V = np.eye(2) * float(tilt_std) ** 2
    means, covs, log_w = belief.mean.copy(), belief.cov.copy(), belief.log_weights.copy()
    for i in range(means.shape[0]):
        mu0, P0 = belief.mean[i], belief.cov[i]
        mu = mu0.copy()
        for _ in range(TILT_ITERATIONS):
            H = np.zeros((2, 9))
            H[:, :3] = tilt_jacobian(mu[:3])
            S = H @ P0 @ H.T + V
            K = P0 @ H.T @ np.linalg.inv(S)
            predicted = tilt(mu[:3]) + H @ (mu0 - mu)  # h linearised at mu, evaluated at mu0
            mu_next = mu0 - K @ predicted
            done = np.max(np.abs(mu_next - mu)) < 1e-12
            mu = mu_next
            if done:
                break
        A = np.eye(9) - K @ H
        P = A @ P0 @ A.T + K @ V @ K.T  # Joseph form
        mu[:3], J = wrap_rotvec(mu[:3])  # the covariance follows the change of chart
        T = np.eye(9)
        T[:3, :3] = J
        P = T @ P @ T.T
        means[i], covs[i] = mu, 0.5 * (P + P.T)
        _, logdet = np.linalg.slogdet(S)
        log_w[i] += -0.5 * (predicted @ np.linalg.solve(S, predicted) + logdet + 2.0 * _LOG_2PI)
    return GaussianMixtureBelief(
        means, covs, normalize_log_weights(log_w), k=belief.k, classes=belief.classes, n_classes=belief.n_classes
    )
