"""GTSAM factors for one trajectory hypothesis, and the chart maps between the paper and GTSAM.

The paper's state is ``(omega, t, x)`` with *additive* noise on the angle-axis attitude and on
the position (Sec. II-B). GTSAM's ``Pose3`` is perturbed on the right, ``P Exp(xi)`` with
``xi = (d_theta, d_p)`` in body axes. To first order

``d_theta = J_r(omega) d_omega``  and  ``d_p = Exp(omega)^T d_t``,

so a covariance ``Sigma`` on ``(omega, t)`` is ``T Sigma T^T`` on ``xi`` with
``T = blockdiag(J_r(omega), Exp(omega)^T)`` (:func:`tangent_from_params`). The receiver's motion
noise ``Q_r, Q_t`` therefore becomes the ``BetweenFactorPose3`` noise
``blockdiag(J_r(omega') Q_r J_r(omega')^T, R'^T Q_t R')`` at the predicted pose
(:func:`motion_noise_covariance`); ``tests/test_factors.py`` checks the mapping by sampling.

That mapping is first order only: a Gaussian on ``xi`` is not the paper's Gaussian on
``(omega, t)``, and with the initialisation's wide priors (tens of degrees, metres) the
difference is not small (SE(3)'s exponential couples rotation and translation). The estimator
therefore models the prior and the motion in the paper's own chart by default:
:func:`paper_prior_factor` and :func:`paper_motion_factor` are ``CustomFactor``s whose errors
are the paper's residuals, ``Log(R) - omega_bar`` (the rotation vector nearest the reference,
so nothing jumps at ``|omega| = pi``) and ``t - t_bar``, with the paper's covariances as they
are. The ``Pose3`` variables only carry the state; the probabilistic model is the EKF's.

The projection factor of eqs. 6-10 exists twice: GTSAM's built-in
``GenericProjectionFactorCal3_S2`` with ``body_P_sensor`` (used by the estimator, it is faster)
and :func:`projection_custom_factor`, a ``gtsam.CustomFactor`` with analytic Jacobians, kept as
an independent check (``tests/test_factors.py``: same error and Jacobians to 1e-9).
"""

from __future__ import annotations

from functools import partial

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.estimators._smoother_kernels import paper_motion_kernel
from fg_motioncomm.geometry import Array, skew
from fg_motioncomm.models import Camera


def pose3_from_params(omega: ArrayLike, t: ArrayLike) -> gtsam.Pose3:
    """``Pose3`` of the receiver body from the paper's ``(omega, t)``."""
    return gtsam.Pose3(gtsam.Rot3.Expmap(np.asarray(omega, dtype=float)), np.asarray(t, dtype=float))


def params_from_pose3(pose: gtsam.Pose3) -> tuple[Array, Array]:
    """The paper's ``(omega (3,), t (3,))`` of a ``Pose3`` (``|omega| <= pi``)."""
    return gtsam.Rot3.Logmap(pose.rotation()), np.asarray(pose.translation(), dtype=float)


def tangent_from_params(omega: ArrayLike) -> Array:
    """``T`` (9, 9): first-order map from ``d(omega, t, x)`` to GTSAM's ``(xi_pose, d_x)``.

    ``T = blockdiag(J_r(omega), Exp(omega)^T, I_3)``; a covariance maps as ``T Sigma T^T``.
    (GTSAM's ``Rot3.ExpmapDerivative`` is our :func:`~fg_motioncomm.geometry.right_jacobian`;
    ``tests/test_factors.py`` checks that.)
    """
    T = np.eye(9)
    T[0:6, 0:6] = _pose_tangent_from_params(omega)
    return T


def _pose_tangent_from_params(omega: ArrayLike) -> Array:
    """The (6, 6) pose block ``blockdiag(J_r(omega), Exp(omega)^T)`` of :func:`tangent_from_params`."""
    omega = np.asarray(omega, dtype=float)
    T = np.zeros((6, 6))
    T[0:3, 0:3] = gtsam.Rot3.ExpmapDerivative(omega)
    T[3:6, 3:6] = gtsam.Rot3.Expmap(omega).matrix().T
    return T


def params_from_tangent(omega: ArrayLike) -> Array:
    """Inverse of :func:`tangent_from_params`, shape (9, 9)."""
    omega = np.asarray(omega, dtype=float)
    T = np.eye(9)
    T[0:3, 0:3] = gtsam.Rot3.LogmapDerivative(omega)
    T[3:6, 3:6] = gtsam.Rot3.Expmap(omega).matrix()
    return T


def motion_noise_covariance(Q: ArrayLike, omega_next: ArrayLike) -> Array:
    """Covariance (6, 6) of the ``BetweenFactorPose3`` error for additive ``(omega, t)`` noise.

    Parameters
    ----------
    Q : array-like, shape (9, 9)
        Process noise on ``(omega, t, x)``; only its ``(omega, t)`` block is used.
    omega_next : array-like, shape (3,)
        Predicted attitude at which the chart is evaluated (rad).
    """
    T = _pose_tangent_from_params(omega_next)
    C = T @ np.asarray(Q, dtype=float)[0:6, 0:6] @ T.T
    return 0.5 * (C + C.T)


def calibration(camera: Camera) -> gtsam.Cal3_S2:
    """GTSAM calibration of a :class:`Camera` (fx, fy, skew, cx, cy)."""
    K = camera.K
    return gtsam.Cal3_S2(K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2])


def body_P_sensor(camera: Camera) -> gtsam.Pose3:
    """Camera pose in the body frame, ``p_body = R_cb p_cam + t_cb``."""
    return gtsam.Pose3(gtsam.Rot3(camera.R_cb), camera.t_cb)


def projection_factor(
    z: ArrayLike,
    noise: gtsam.noiseModel.Base,
    pose_key: int,
    point_key: int,
    camera: Camera,
    cache: tuple[gtsam.Cal3_S2, gtsam.Pose3] | None = None,
) -> gtsam.GenericProjectionFactorCal3_S2:
    """GTSAM's built-in projection factor for eqs. 6-10 (error ``h(s) - z``, px).

    ``cache`` may hold ``(calibration(camera), body_P_sensor(camera))`` to skip rebuilding them.
    """
    cal, bps = cache if cache is not None else (calibration(camera), body_P_sensor(camera))
    return gtsam.GenericProjectionFactorCal3_S2(
        np.asarray(z, dtype=float), noise, pose_key, point_key, cal, False, False, bps
    )


def projection_error_and_jacobians(
    pose: gtsam.Pose3, x: ArrayLike, z: ArrayLike, camera: Camera
) -> tuple[Array, Array, Array]:
    """Error ``h(P, x) - z`` (2,) and its Jacobians w.r.t. the ``Pose3`` tangent (2, 6) and ``x`` (2, 3).

    With ``p_b = R^T (x - t)``: ``dp_b/d theta = [p_b]_x``, ``dp_b/d p = -I``, ``dp_b/dx = R^T``;
    ``q = K R_cb^T (p_b - t_cb)``, ``z = q[:2] / q[2]``.
    """
    R = pose.rotation().matrix()
    t = np.asarray(pose.translation(), dtype=float)
    p_b = R.T @ (np.asarray(x, dtype=float) - t)
    P = camera.K @ camera.R_cb.T
    q = P @ (p_b - camera.t_cb)
    inv = 1.0 / q[2]
    err = q[:2] * inv - np.asarray(z, dtype=float)
    dz_dq = np.array([[inv, 0.0, -q[0] * inv**2], [0.0, inv, -q[1] * inv**2]])
    D = dz_dq @ P
    H_pose = np.hstack([D @ skew(p_b), -D])
    H_x = D @ R.T
    return err, H_pose, H_x


def _set_jacobians(H: list, blocks: tuple[Array, ...], shapes: tuple[tuple[int, int], ...], what: str) -> None:
    """Hand a custom factor's Jacobian blocks to GTSAM after checking their shapes.

    A wrongly shaped Jacobian handed to gtsam's C++ side crashes the process instead of
    raising; the shapes are fixed by construction and checked here anyway.
    """
    got = tuple(b.shape for b in blocks)
    if got != shapes:
        raise RuntimeError(f"{what} Jacobians have shapes {got}; expected {shapes}")
    for i, b in enumerate(blocks):
        H[i] = np.ascontiguousarray(b)


def _projection_error(
    z: Array, camera: Camera, this: gtsam.CustomFactor, values: gtsam.Values, H: list | None
) -> Array:
    keys = this.keys()
    pose = values.atPose3(keys[0])
    x = values.atPoint3(keys[1])
    err, H_pose, H_x = projection_error_and_jacobians(pose, x, z, camera)
    if H is not None:
        _set_jacobians(H, (H_pose, H_x), ((2, 6), (2, 3)), "projection")
    return err


def projection_custom_factor(
    z: ArrayLike, noise: gtsam.noiseModel.Base, pose_key: int, point_key: int, camera: Camera, cache: object = None
) -> gtsam.CustomFactor:
    """Eqs. 6-10 as a ``gtsam.CustomFactor`` with analytic Jacobians (error ``h(s) - z``)."""
    z = np.asarray(z, dtype=float)
    if z.shape != (2,) or not np.all(np.isfinite(z)):
        raise ValueError(f"z: expected 2 finite pixel coordinates, got {z.tolist()!r}")
    return gtsam.CustomFactor(noise, [pose_key, point_key], partial(_projection_error, z, camera))


def rotvec_near(omega: ArrayLike, reference: ArrayLike) -> Array:
    """The rotation vector of the same rotation as ``omega`` that is closest to ``reference``.

    ``omega`` (norm ``theta <= pi``) and ``omega (1 - 2 pi / theta)`` (norm ``2 pi - theta``) are
    the same rotation; near ``theta = pi`` the second may be the continuous one.
    """
    omega = np.asarray(omega, dtype=float)
    reference = np.asarray(reference, dtype=float)
    th = float(np.linalg.norm(omega))
    if th > 1e-9:
        alt = omega * (1.0 - 2.0 * np.pi / th)
        if np.linalg.norm(alt - reference) < np.linalg.norm(omega - reference):
            return alt
    return omega


def paper_prior_error_and_jacobians(pose: gtsam.Pose3, x: ArrayLike, mean: Array) -> tuple[Array, Array, Array]:
    """Error ``(omega - omega_bar, t - t_bar, x - x_bar)`` (9,) and its Jacobians (9, 6), (9, 3).

    ``omega = Log(R)`` (nearest ``omega_bar``); w.r.t. the ``Pose3`` tangent ``(d_theta, d_p)``:
    ``d omega / d theta = J_r(omega)^-1``, ``d t / d p = R``.
    """
    R = pose.rotation()
    w = rotvec_near(gtsam.Rot3.Logmap(R), mean[0:3])
    err = np.concatenate([w - mean[0:3], np.asarray(pose.translation()) - mean[3:6], np.asarray(x) - mean[6:9]])
    H_pose = np.zeros((9, 6))
    H_pose[0:3, 0:3] = gtsam.Rot3.LogmapDerivative(w)
    H_pose[3:6, 3:6] = R.matrix()
    H_x = np.zeros((9, 3))
    H_x[6:9, :] = np.eye(3)
    return err, H_pose, H_x


def _paper_prior_error(mean: Array, this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> Array:
    keys = this.keys()
    err, H_pose, H_x = paper_prior_error_and_jacobians(values.atPose3(keys[0]), values.atPoint3(keys[1]), mean)
    if H is not None:
        _set_jacobians(H, (H_pose, H_x), ((9, 6), (9, 3)), "prior")
    return err


def paper_prior_factor(mean: ArrayLike, cov: ArrayLike, pose_key: int, point_key: int) -> gtsam.CustomFactor:
    """The initial belief ``N((omega, t, x); mean, cov)`` on ``(P_0, X_0)`` in the paper's chart.

    Parameters
    ----------
    mean : array-like, shape (9,)
        ``(omega (rad), t (m), x (m))``.
    cov : array-like, shape (9, 9)
        Its covariance, cross-covariances included.
    """
    mean = np.array(mean, dtype=float)
    cov = np.asarray(cov, dtype=float)
    noise = gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov + cov.T))
    return gtsam.CustomFactor(noise, [pose_key, point_key], partial(_paper_prior_error, mean))


def paper_motion_error_and_jacobians(
    pose0: gtsam.Pose3, pose1: gtsam.Pose3, u: Array, Ru: gtsam.Rot3
) -> tuple[Array, Array, Array]:
    """Residual of eqs. 2 and 5 in the paper's chart, (6,), and its Jacobians (6, 6) x 2.

    ``e = (omega_1 - Log(R_0 Exp(u_rot)), t_1 - t_0 - R_0 u_trans)`` with ``omega_1 = Log(R_1)``
    taken nearest the prediction. W.r.t. the tangents ``(d_theta, d_p)`` of ``P_0`` and ``P_1``:
    ``de_r/d theta_0 = -J_r(omega_pred)^-1 Exp(u_rot)^T``, ``de_t/d theta_0 = R_0 [u_trans]_x``,
    ``de_t/dp_0 = -R_0``, ``de_r/d theta_1 = J_r(omega_1)^-1``, ``de_t/dp_1 = R_1``.
    """
    R0 = pose0.rotation()
    R1 = pose1.rotation()
    w_pred = gtsam.Rot3.Logmap(R0.compose(Ru))
    w1 = rotvec_near(gtsam.Rot3.Logmap(R1), w_pred)
    R0m = R0.matrix()
    err = np.concatenate([w1 - w_pred, np.asarray(pose1.translation()) - pose0.translation() - R0m @ u[3:6]])
    H0 = np.zeros((6, 6))
    H0[0:3, 0:3] = -gtsam.Rot3.LogmapDerivative(w_pred) @ Ru.matrix().T
    H0[3:6, 0:3] = R0m @ skew(u[3:6])
    H0[3:6, 3:6] = -R0m
    H1 = np.zeros((6, 6))
    H1[0:3, 0:3] = gtsam.Rot3.LogmapDerivative(w1)
    H1[3:6, 3:6] = R1.matrix()
    return err, H0, H1


def _paper_motion_error(
    u: Array, Ru: gtsam.Rot3, this: gtsam.CustomFactor, values: gtsam.Values, H: list | None
) -> Array:
    keys = this.keys()
    err, H0, H1 = paper_motion_error_and_jacobians(values.atPose3(keys[0]), values.atPose3(keys[1]), u, Ru)
    if H is not None:
        _set_jacobians(H, (H0, H1), ((6, 6), (6, 6)), "motion")
    return err


def paper_motion_factor(u: ArrayLike, noise: gtsam.noiseModel.Base, key0: int, key1: int) -> gtsam.CustomFactor:
    """The receiver's motion (eqs. 2, 5) with additive ``(omega, t)`` noise ``Q_r, Q_t`` (``noise``).

    Parameters
    ----------
    u : array-like, shape (6,)
        Control ``(u_rot (rad), u_trans (m))`` in body axes.
    noise : gtsam.noiseModel.Base
        Gaussian with covariance ``blockdiag(Q_r, Q_t)``, as it is (no chart mapping).
    """
    u = np.array(u, dtype=float)
    if u.shape != (6,) or not np.all(np.isfinite(u)):
        raise ValueError(f"u: expected 6 finite control values, got {u.tolist()!r}")
    return gtsam.CustomFactor(noise, [key0, key1], partial(_paper_motion_error, u, gtsam.Rot3.Expmap(u[0:3])))


def paper_motion_linear_factor(
    u: Array, pose0: gtsam.Pose3, pose1: gtsam.Pose3, whitening: Array, key0: int, key1: int
) -> gtsam.LinearContainerFactor:
    """:func:`paper_motion_factor` linearised once, at ``(pose0, pose1)``, for a graph that never relinearises.

    The first-estimate form of the motion factor: error and Jacobians of
    :func:`paper_motion_error_and_jacobians` (here compiled, ``paper_motion_kernel``) at the
    points where the graph linearises ``P_k`` and ``P_k+1``, i.e. their values when inserted,
    as a linear factor on the tangents there. Valid only while those linearisation points do
    not move (iSAM2 with relinearisation off); it is then the same factor as the
    ``CustomFactor`` (``tests/test_isam2.py``), and GTSAM evaluates it without calling back
    into Python.

    Parameters
    ----------
    u : ndarray, shape (6,)
        Control ``(u_rot (rad), u_trans (m))``.
    pose0, pose1 : gtsam.Pose3
        Linearisation points of ``P_k`` and ``P_k+1``.
    whitening : ndarray, shape (6, 6)
        ``L^-1`` with ``blockdiag(Q_r, Q_t) = L L^T``.
    """
    Ru = gtsam.Rot3.Expmap(u[0:3])
    R0, R1 = pose0.rotation(), pose1.rotation()
    A0, A1, b = np.empty((6, 6)), np.empty((6, 6)), np.empty(6)
    paper_motion_kernel(
        gtsam.Rot3.Logmap(R0.compose(Ru)), gtsam.Rot3.Logmap(R1), R0.matrix(), R1.matrix(), Ru.matrix(),
        pose0.translation(), pose1.translation(), u[3:6], whitening, A0, A1, b,
    )  # fmt: skip
    return gtsam.LinearContainerFactor(gtsam.JacobianFactor(key0, A0, key1, A1, b, _UNIT6))


_UNIT6 = gtsam.noiseModel.Unit.Create(6)
