"""Receiver kinematics, eqs. 1-5: ``t' = t + Exp(omega) u_trans``, ``Exp(omega') = Exp(omega) Exp(u_rot)``.

The control ``u = (u_rot[3], u_trans[3])`` is expressed in the receiver's body axes.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import (
    Array,
    right_jacobian,
    right_jacobian_inv,
    rotvec_compose,
    skew,
    so3_exp,
)


def receiver_step(omega: ArrayLike, t: ArrayLike, u: ArrayLike) -> tuple[Array, Array]:
    """Apply one control to a receiver pose (eqs. 2 and 5), noise-free.

    Parameters
    ----------
    omega : array-like, shape (..., 3)
        Attitude, angle-axis of body w.r.t. the trajectory frame (rad).
    t : array-like, shape (..., 3)
        Body origin in the trajectory frame (m).
    u : array-like, shape (..., 6)
        Control ``(u_rot (rad), u_trans (m))`` in body axes.

    Returns
    -------
    omega_next : ndarray, shape (..., 3)
        Norm in ``[0, pi]``.
    t_next : ndarray, shape (..., 3)
    """
    omega = np.asarray(omega, dtype=float)
    u = np.asarray(u, dtype=float)
    R = so3_exp(omega)
    t_next = np.asarray(t, dtype=float) + np.einsum("...ij,...j->...i", R, u[..., 3:])
    return rotvec_compose(omega, u[..., :3]), t_next


def receiver_step_jacobian(omega: ArrayLike, u: ArrayLike, omega_next: ArrayLike | None = None) -> tuple[Array, Array]:
    """Jacobians of :func:`receiver_step` with respect to ``omega``.

    ``d omega'/d omega = J_r(omega')^-1 Exp(u_rot)^T J_r(omega)`` and
    ``d t'/d omega = -Exp(omega) [u_trans]_x J_r(omega)``; ``d t'/d t = I``,
    ``d omega'/d t = 0``.

    Parameters
    ----------
    omega : array-like, shape (..., 3)
    u : array-like, shape (..., 6)
    omega_next : array-like, shape (..., 3), optional
        The result of :func:`receiver_step`, if already known.

    Returns
    -------
    d_omega : ndarray, shape (..., 3, 3)
    d_t : ndarray, shape (..., 3, 3)
    """
    omega = np.asarray(omega, dtype=float)
    u = np.asarray(u, dtype=float)
    if omega_next is None:
        omega_next = rotvec_compose(omega, u[..., :3])
    Jr = right_jacobian(omega)
    Ru = so3_exp(u[..., :3])
    d_omega = right_jacobian_inv(omega_next) @ np.swapaxes(Ru, -1, -2) @ Jr
    d_t = -so3_exp(omega) @ skew(u[..., 3:]) @ Jr
    return d_omega, d_t
