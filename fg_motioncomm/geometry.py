"""SO(3) helpers on angle-axis vectors: exp, log, composition and their Jacobians.

Implements the Rodrigues formula (eq. 4 of the paper), the skew operator (eq. 3) and the
composition of eq. 5, ``Exp(omega') = Exp(omega) Exp(u_rot)``. Every function is batched
over leading axes: an input of shape ``(..., 3)`` gives an output of shape ``(..., 3)`` or
``(..., 3, 3)``. Angles are in radians. Rotation vectors returned by :func:`so3_log`,
:func:`rotvec_compose` and :func:`wrap_rotvec` have norm in ``[0, pi]``.

Jacobians follow the *right* convention: ``Exp(w + d) ~= Exp(w) Exp(J_r(w) d)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

#: Below this angle (rad) the closed forms switch to their Taylor series.
SMALL_ANGLE = 1e-4


def skew(v: ArrayLike) -> Array:
    """Skew-symmetric matrix ``[v]_x`` of eq. 3.

    Parameters
    ----------
    v : array-like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``skew(v) @ a == cross(v, a)``.
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def _coefficients(w: Array) -> tuple[Array, Array, Array, Array]:
    """Return ``theta, sin(theta)/theta, (1-cos)/theta^2, (theta-sin)/theta^3`` per vector."""
    th2 = np.einsum("...i,...i->...", w, w)
    th = np.sqrt(th2)
    small = th < SMALL_ANGLE
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / ths**3)
    return th, a, b, c


def so3_exp(w: ArrayLike) -> Array:
    """Rotation matrix ``Exp(w)`` by the Rodrigues formula (eq. 4).

    Parameters
    ----------
    w : array-like, shape (..., 3)
        Rotation vectors (rad).

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    w = np.asarray(w, dtype=float)
    _, a, b, _ = _coefficients(w)
    W = skew(w)
    return np.eye(3) + a[..., None, None] * W + b[..., None, None] * (W @ W)


def right_jacobian(w: ArrayLike) -> Array:
    """Right Jacobian ``J_r(w)`` of SO(3): ``Exp(w + d) ~= Exp(w) Exp(J_r(w) d)``.

    Parameters
    ----------
    w : array-like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    w = np.asarray(w, dtype=float)
    _, _, b, c = _coefficients(w)
    W = skew(w)
    return np.eye(3) - b[..., None, None] * W + c[..., None, None] * (W @ W)


def right_jacobian_inv(w: ArrayLike) -> Array:
    """Inverse of :func:`right_jacobian`, valid for ``|w| < 2 pi``.

    Parameters
    ----------
    w : array-like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    w = np.asarray(w, dtype=float)
    th, a, b, _ = _coefficients(w)
    small = th < SMALL_ANGLE
    ths = np.where(small, 1.0, th)
    # 1/theta^2 - (1 + cos)/(2 theta sin) == (1 - a / (2 b)) / theta^2
    d = np.where(small, 1.0 / 12.0 + th**2 / 720.0, (1.0 - a / (2.0 * np.where(small, 1.0, b))) / ths**2)
    W = skew(w)
    return np.eye(3) + 0.5 * W + d[..., None, None] * (W @ W)


def quat_from_rotvec(w: ArrayLike) -> Array:
    """Unit quaternion ``(qw, qx, qy, qz)`` of a rotation vector.

    Parameters
    ----------
    w : array-like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    w = np.asarray(w, dtype=float)
    th = np.sqrt(np.einsum("...i,...i->...", w, w))
    half = 0.5 * th
    small = th < SMALL_ANGLE
    s = np.where(small, 0.5 - th**2 / 48.0, np.sin(half) / np.where(small, 1.0, th))
    return np.concatenate([np.cos(half)[..., None], s[..., None] * w], axis=-1)


def rotvec_from_quat(q: ArrayLike) -> Array:
    """Rotation vector (norm in ``[0, pi]``) of a unit quaternion ``(qw, qx, qy, qz)``.

    Parameters
    ----------
    q : array-like, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0.0, -q, q)  # the short way round: angle <= pi
    v = q[..., 1:]
    nv = np.sqrt(np.einsum("...i,...i->...", v, v))
    th = 2.0 * np.arctan2(nv, q[..., 0])
    small = nv < 1e-12
    scale = np.where(small, 2.0 / np.where(small, q[..., 0], 1.0), th / np.where(small, 1.0, nv))
    return scale[..., None] * v


def quat_multiply(p: ArrayLike, q: ArrayLike) -> Array:
    """Hamilton product ``p * q`` of quaternions ``(w, x, y, z)``, shape (..., 4)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pw, pv = p[..., :1], p[..., 1:]
    qw, qv = q[..., :1], q[..., 1:]
    w = pw * qw - np.einsum("...i,...i->...", pv, qv)[..., None]
    v = pw * qv + qw * pv + np.cross(pv, qv)
    return np.concatenate([w, v], axis=-1)


def so3_log(R: ArrayLike) -> Array:
    """Rotation vector of a rotation matrix, norm in ``[0, pi]``; robust near ``pi``.

    Goes through the quaternion (Shepperd's choice of the largest component), so it keeps
    full precision at every angle.

    Parameters
    ----------
    R : array-like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    R = np.asarray(R, dtype=float)
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cand = np.stack(
        [
            np.stack(
                [1 + tr, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
            ),
            np.stack(
                [
                    R[..., 2, 1] - R[..., 1, 2],
                    1 + 2 * R[..., 0, 0] - tr,
                    R[..., 0, 1] + R[..., 1, 0],
                    R[..., 0, 2] + R[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 0, 1] + R[..., 1, 0],
                    1 + 2 * R[..., 1, 1] - tr,
                    R[..., 1, 2] + R[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 1, 0] - R[..., 0, 1],
                    R[..., 0, 2] + R[..., 2, 0],
                    R[..., 1, 2] + R[..., 2, 1],
                    1 + 2 * R[..., 2, 2] - tr,
                ],
                -1,
            ),
        ],
        axis=-2,
    )  # (..., 4, 4): row i is 4 q_i q scaled; pick the row with the largest q_i^2
    diag = np.stack([1 + tr, 1 + 2 * R[..., 0, 0] - tr, 1 + 2 * R[..., 1, 1] - tr, 1 + 2 * R[..., 2, 2] - tr], -1)
    i = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cand, i[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return rotvec_from_quat(q)


def rotvec_compose(a: ArrayLike, b: ArrayLike) -> Array:
    """``Log(Exp(a) Exp(b))`` (eq. 5), norm of the result in ``[0, pi]``.

    Parameters
    ----------
    a, b : array-like, shape (..., 3)
        Rotation vectors (rad); they broadcast against each other.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    return rotvec_from_quat(quat_multiply(quat_from_rotvec(a), quat_from_rotvec(b)))


def wrap_rotvec(w: ArrayLike) -> tuple[Array, Array]:
    """Same rotation with norm in ``[0, pi]``, and the Jacobian of that change of chart.

    A rotation vector of norm ``theta > pi`` describes the same rotation as
    ``w (1 - 2 pi / theta)``. The Jacobian lets a covariance follow the wrap.

    Parameters
    ----------
    w : array-like, shape (..., 3)

    Returns
    -------
    wrapped : ndarray, shape (..., 3)
    jac : ndarray, shape (..., 3, 3)
        ``d wrapped / d w`` (the identity where nothing was wrapped).
    """
    w = np.asarray(w, dtype=float)
    th = np.sqrt(np.einsum("...i,...i->...", w, w))
    over = th > np.pi
    ths = np.where(over, th, 1.0)
    f = np.where(over, 1.0 - 2.0 * np.pi / ths, 1.0)
    wrapped = f[..., None] * w
    outer = np.einsum("...i,...j->...ij", w, w)
    jac = f[..., None, None] * np.eye(3) + np.where(over, 2.0 * np.pi / ths**3, 0.0)[..., None, None] * outer
    return wrapped, jac


def rotation_angle_between(w_true: ArrayLike, w_est: ArrayLike) -> Array:
    """Angle (rad) of ``R_true^T R_est``, the paper's attitude error (Sec. VI-B).

    Parameters
    ----------
    w_true, w_est : array-like, shape (..., 3)

    Returns
    -------
    ndarray, shape (...)
    """
    d = rotvec_compose(-np.asarray(w_true, dtype=float), w_est)
    return np.linalg.norm(d, axis=-1)
