"""Joint state ``s = (omega[3], t[3], x[3])``: transition ``g`` and observation ``h`` (Sec. II).

Both are batched over a leading hypothesis axis and come with exact Jacobians:
``F = dg/ds`` (eq. 16) and ``G = dh/ds`` (eq. 17).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array, right_jacobian, skew, so3_exp
from fg_motioncomm.models.camera import Camera
from fg_motioncomm.models.receiver import receiver_step, receiver_step_jacobian

STATE_DIM = 9


def transition(s: ArrayLike, u: ArrayLike, displacement: ArrayLike) -> Array:
    """Noise-free joint transition ``g(s, u, m)`` (eqs. 2, 5 and the sender's schedule).

    Parameters
    ----------
    s : array-like, shape (..., 9)
        Joint state ``(omega, t, x)``.
    u : array-like, shape (6,) or (..., 6)
        Control ``(u_rot, u_trans)`` in body axes.
    displacement : array-like, shape (..., 3)
        Sender displacement ``w[j(k+1)] - w[j(k)]`` of the hypothesis (m).

    Returns
    -------
    ndarray, shape (..., 9)
    """
    s = np.asarray(s, dtype=float)
    omega_next, t_next = receiver_step(s[..., 0:3], s[..., 3:6], u)
    x_next = s[..., 6:9] + np.asarray(displacement, dtype=float)
    return np.concatenate([omega_next, t_next, x_next], axis=-1)


def transition_jacobian(s: ArrayLike, u: ArrayLike) -> Array:
    """``F = dg/ds`` of :func:`transition` (eq. 16), shape (..., 9, 9)."""
    s = np.asarray(s, dtype=float)
    u = np.broadcast_to(np.asarray(u, dtype=float), s.shape[:-1] + (6,))
    d_omega, d_t = receiver_step_jacobian(s[..., 0:3], u)
    F = np.zeros(s.shape[:-1] + (9, 9))
    F[..., 0:3, 0:3] = d_omega
    F[..., 3:6, 0:3] = d_t
    F[..., 3:6, 3:6] = np.eye(3)
    F[..., 6:9, 6:9] = np.eye(3)
    return F


def observe(s: ArrayLike, camera: Camera) -> tuple[Array, Array]:
    """Observation function ``h(s)`` (eqs. 6-9) and the camera depth of the sender.

    Parameters
    ----------
    s : array-like, shape (..., 9)
    camera : Camera

    Returns
    -------
    z : ndarray, shape (..., 2)
        Pixel coordinates (px); meaningless where ``depth <= camera.min_depth``.
    depth : ndarray, shape (...)
        Sender depth along the optical axis (m).
    """
    s = np.asarray(s, dtype=float)
    R = so3_exp(s[..., 0:3])
    p_body = np.einsum("...ji,...j->...i", R, s[..., 6:9] - s[..., 3:6])
    p_cam = camera.to_camera(p_body)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = camera.pixels(p_cam)
    return z, p_cam[..., 2]


def observe_jacobian(s: ArrayLike, camera: Camera) -> Array:
    """``G = dh/ds`` of :func:`observe` (eq. 17), shape (..., 2, 9).

    With ``p_b = Exp(omega)^T (x - t)``: ``dp_b/domega = [p_b]_x J_r(omega)``,
    ``dp_b/dt = -Exp(omega)^T``, ``dp_b/dx = Exp(omega)^T``; then ``p_c = R_cb^T (p_b - t_cb)``,
    ``q = K p_c`` and ``dz/dq = [[1/q3, 0, -q1/q3^2], [0, 1/q3, -q2/q3^2]]``.
    """
    s = np.asarray(s, dtype=float)
    omega = s[..., 0:3]
    R = so3_exp(omega)
    Rt = np.swapaxes(R, -1, -2)
    p_body = np.einsum("...ij,...j->...i", Rt, s[..., 6:9] - s[..., 3:6])
    q = camera.to_camera(p_body) @ camera.K.T
    inv = 1.0 / q[..., 2]
    dz_dq = np.zeros(s.shape[:-1] + (2, 3))
    dz_dq[..., 0, 0] = inv
    dz_dq[..., 1, 1] = inv
    dz_dq[..., 0, 2] = -q[..., 0] * inv**2
    dz_dq[..., 1, 2] = -q[..., 1] * inv**2
    dz_dpb = dz_dq @ (camera.K @ camera.R_cb.T)
    G = np.empty(s.shape[:-1] + (2, 9))
    G[..., 0:3] = dz_dpb @ skew(p_body) @ right_jacobian(omega)
    dz_dx = dz_dpb @ Rt
    G[..., 3:6] = -dz_dx
    G[..., 6:9] = dz_dx
    return G
