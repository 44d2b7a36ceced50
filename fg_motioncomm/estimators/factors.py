"""GTSAM factors for one trajectory hypothesis, and the chart maps between the paper and GTSAM.

The paper's state is ``(omega, t, x)`` with *additive* noise on the angle-axis attitude and on
the position (Sec. II-B). GTSAM's ``Pose3`` is perturbed on the right, ``P Exp(xi)`` with
``xi = (d_theta, d_p)`` in body axes. To first order

``d_theta = J_r(omega) d_omega``  and  ``d_p = Exp(omega)^T d_t``,

so a covariance ``Sigma`` on ``(omega, t)`` is ``T Sigma T^T`` on ``xi`` with
``T = blockdiag(J_r(omega), Exp(omega)^T)`` (:func:`tangent_from_params`). The receiver's motion
noise ``Q_r, Q_t`` therefore becomes the ``BetweenFactorPose3`` noise
``blockdiag(J_r(omega') Q_r J_r(omega')^T, R'^T Q_t R')`` at the predicted pose
(:func:`motion_noise_covariance`); ``tests/test_isam2.py`` checks the mapping by sampling.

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


def _projection_error(
    z: Array, camera: Camera, this: gtsam.CustomFactor, values: gtsam.Values, H: list | None
) -> Array:
    keys = this.keys()
    pose = values.atPose3(keys[0])
    x = values.atPoint3(keys[1])
    err, H_pose, H_x = projection_error_and_jacobians(pose, x, z, camera)
    if H is not None:
        # Shapes are fixed by construction; checked anyway because a wrongly shaped Jacobian
        # handed to gtsam's C++ side crashes the process instead of raising.
        if H_pose.shape != (2, 6) or H_x.shape != (2, 3):
            raise RuntimeError(f"projection Jacobians have shapes {H_pose.shape}, {H_x.shape}; expected (2, 6), (2, 3)")
        H[0] = np.ascontiguousarray(H_pose)
        H[1] = np.ascontiguousarray(H_x)
    return err


def projection_custom_factor(
    z: ArrayLike, noise: gtsam.noiseModel.Base, pose_key: int, point_key: int, camera: Camera, cache: object = None
) -> gtsam.CustomFactor:
    """Eqs. 6-10 as a ``gtsam.CustomFactor`` with analytic Jacobians (error ``h(s) - z``)."""
    z = np.asarray(z, dtype=float)
    if z.shape != (2,) or not np.all(np.isfinite(z)):
        raise ValueError(f"z: expected 2 finite pixel coordinates, got {z.tolist()!r}")
    return gtsam.CustomFactor(noise, [pose_key, point_key], partial(_projection_error, z, camera))
