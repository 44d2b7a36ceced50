"""Compiled (numba) dense algebra of the iSAM2 estimator's per-hypothesis step.

GTSAM does the graph work (iSAM2 updates, linearisation); what is left in Python per hypothesis
and step is small dense algebra on 2 x 9, 9 x 9 and window-sized matrices. Written with numpy
each of these is a dozen array calls of 2-15 us of overhead, which made up half of the step
time. The same equations as the readable numpy definitions they replace
(:func:`fg_motioncomm.estimators.factors.motion_noise_covariance`,
:func:`~fg_motioncomm.estimators.factors.params_from_tangent`, the Kalman conditioning of
``HypothesisSmoother.condition``); ``tests/test_isam2.py`` holds each to 1e-12 against them.

Compiled and cached with :func:`fg_motioncomm._jit.kernel`, like the EKF kernels they call.
"""

from __future__ import annotations

import math

import numpy as np

from fg_motioncomm._jit import kernel
from fg_motioncomm.estimators._ekf_kernels import LOG_2PI, _exp, _jr, _jr_inv, _mm, _mmt, _skew, symmetrise


@kernel
def _sandwich(T: np.ndarray, S: np.ndarray, out: np.ndarray) -> None:
    """out = T S T^T, symmetrised."""
    n = T.shape[0]
    tmp = np.empty((n, S.shape[1]))
    _mm(T, S, tmp)
    _mmt(tmp, T, out)
    symmetrise(out, n)


@kernel
def motion_noise_kernel(Q6: np.ndarray, omega: np.ndarray, out: np.ndarray) -> None:
    """``out = T Q6 T^T`` with ``T = blockdiag(J_r(omega), Exp(omega)^T)`` (6 x 6)."""
    W = np.empty((3, 3))
    J = np.empty((3, 3))
    E = np.empty((3, 3))
    _jr(omega, W, J)
    _exp(omega, W, E)
    T = np.zeros((6, 6))
    for i in range(3):
        for j in range(3):
            T[i, j] = J[i, j]
            T[3 + i, 3 + j] = E[j, i]
    _sandwich(T, Q6, out)


@kernel
def _params_matrix(omega: np.ndarray, B: np.ndarray) -> None:
    """``B = blockdiag(J_r(omega)^-1, Exp(omega), I_3)`` (9 x 9): tangent to ``(omega, t, x)``."""
    W = np.empty((3, 3))
    J = np.empty((3, 3))
    E = np.empty((3, 3))
    _jr_inv(omega, W, J)
    _exp(omega, W, E)
    B[:, :] = 0.0
    for i in range(3):
        for j in range(3):
            B[i, j] = J[i, j]
            B[3 + i, 3 + j] = E[i, j]
        B[6 + i, 6 + i] = 1.0


@kernel
def params_cov_kernel(omega: np.ndarray, tangent_cov: np.ndarray, out: np.ndarray) -> None:
    """``out = B C B^T`` with ``B = blockdiag(J_r(omega)^-1, Exp(omega), I_3)`` (9 x 9)."""
    B = np.empty((9, 9))
    _params_matrix(omega, B)
    _sandwich(B, tangent_cov, out)


@kernel
def trailing_marginal_kernel(H: np.ndarray, d: int, out: np.ndarray) -> bool:
    """Covariance of the last ``d`` coordinates of a Gaussian with information matrix ``H``.

    With ``H = L L^T`` (Cholesky, the wanted block last), the marginal information of the last
    block is ``L_kk L_kk^T`` (the Schur complement), so the marginal covariance is
    ``L_kk^-T L_kk^-1``. Returns ``False`` (``out`` untouched) when ``H`` is not numerically
    positive definite or the result is not finite.
    """
    n = H.shape[0]
    first = np.empty(n, dtype=np.int64)  # envelope: first non-zero column of each row
    for i in range(n):
        f = i
        for j in range(i):
            if H[i, j] != 0.0:
                f = j
                break
        first[i] = f
    L = np.zeros((n, n))  # has the envelope of H; time-ordered windows are banded
    for j in range(n):  # Cholesky-Banachiewicz, column by column
        s = H[j, j]
        for r in range(first[j], j):
            s -= L[j, r] * L[j, r]
        if not s > 0.0:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            if first[i] > j:
                continue
            s = H[i, j]
            for r in range(max(first[i], first[j]), j):
                s -= L[i, r] * L[j, r]
            L[i, j] = s / L[j, j]
    o = n - d
    Linv = np.zeros((d, d))  # inverse of the lower-triangular L_kk
    for i in range(d):
        Linv[i, i] = 1.0 / L[o + i, o + i]
        for j in range(i):
            s = 0.0
            for r in range(j, i):
                s += L[o + i, o + r] * Linv[r, j]
            Linv[i, j] = -s / L[o + i, o + i]
    res = np.empty((d, d))
    for i in range(d):
        for j in range(i, d):
            s = 0.0
            for r in range(max(i, j), d):
                s += Linv[r, i] * Linv[r, j]
            if not math.isfinite(s):
                return False
            res[i, j] = s
            res[j, i] = s
    out[:, :] = res
    return True


@kernel
def condition_kernel(
    A: np.ndarray, b: np.ndarray, Sigma: np.ndarray, logdet_R: float, delta: np.ndarray, cov: np.ndarray
) -> tuple[float, float]:
    """Predictive log-density of a whitened 2-D factor ``||A d - b||^2`` and the Kalman update.

    ``S = A Sigma A^T + I``; returns ``log N(b; 0, S) - 0.5 log det R`` (eq. 15) and the
    Mahalanobis distance ``b^T S^-1 b`` (that of the innovation in pixels), and writes
    ``delta = K b`` and the Joseph-form ``cov = (I - K A) Sigma (I - K A)^T + K K^T`` with
    ``K = Sigma A^T S^-1``.
    """
    n = Sigma.shape[0]
    SAt = np.empty((n, 2))
    _mmt(Sigma, A, SAt)
    S = np.empty((2, 2))
    _mm(A, SAt, S)
    S[0, 0] += 1.0
    S[1, 1] += 1.0
    s01 = 0.5 * (S[0, 1] + S[1, 0])
    det = S[0, 0] * S[1, 1] - s01 * s01
    i00, i01, i11 = S[1, 1] / det, -s01 / det, S[0, 0] / det
    maha = b[0] * (i00 * b[0] + i01 * b[1]) + b[1] * (i01 * b[0] + i11 * b[1])
    K = np.empty((n, 2))
    for i in range(n):
        K[i, 0] = SAt[i, 0] * i00 + SAt[i, 1] * i01
        K[i, 1] = SAt[i, 0] * i01 + SAt[i, 1] * i11
        delta[i] = K[i, 0] * b[0] + K[i, 1] * b[1]
    IKA = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            IKA[i, j] = (1.0 if i == j else 0.0) - K[i, 0] * A[0, j] - K[i, 1] * A[1, j]
    _sandwich(IKA, Sigma, cov)
    for i in range(n):
        for j in range(n):
            cov[i, j] += K[i, 0] * K[j, 0] + K[i, 1] * K[j, 1]
    return -0.5 * (maha + math.log(det) + logdet_R + 2.0 * LOG_2PI), maha


@kernel
def paper_update_kernel(
    omega: np.ndarray,
    t: np.ndarray,
    x: np.ndarray,
    d: np.ndarray,
    tangent_cov: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray,
) -> None:
    """A tangent correction ``d`` and covariance at ``(omega, t, x)`` in the paper's chart.

    With ``B = blockdiag(J_r(omega)^-1, Exp(omega), I_3)``: ``mean = (omega, t, x) + B d`` (the
    EKF's additive update, eq. 8) and ``cov = B C B^T``; both at the point ``(omega, t, x)`` where
    ``d`` and ``C`` live (the estimator passes the graph's current estimate of the newest state).
    """
    B = np.empty((9, 9))
    _params_matrix(omega, B)
    for i in range(3):
        mean[i] = omega[i]
        mean[3 + i] = t[i]
        mean[6 + i] = x[i]
    for i in range(9):
        acc = 0.0
        for j in range(9):
            acc += B[i, j] * d[j]
        mean[i] += acc
    _sandwich(B, tangent_cov, cov)


@kernel
def _near(w: np.ndarray, ref: np.ndarray, out: np.ndarray) -> None:
    """out = the rotation vector of the rotation ``w`` that is closest to ``ref``."""
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    f = 1.0
    if th > 1e-9:
        g = 1.0 - 2.0 * math.pi / th
        d_w = 0.0
        d_alt = 0.0
        for i in range(3):
            d_w += (w[i] - ref[i]) ** 2
            d_alt += (g * w[i] - ref[i]) ** 2
        if d_alt < d_w:
            f = g
    for i in range(3):
        out[i] = f * w[i]


@kernel
def paper_motion_kernel(
    w_pred: np.ndarray,
    w1: np.ndarray,
    R0: np.ndarray,
    R1: np.ndarray,
    Ru: np.ndarray,
    t0: np.ndarray,
    t1: np.ndarray,
    u_trans: np.ndarray,
    whitening: np.ndarray,
    A0: np.ndarray,
    A1: np.ndarray,
    b: np.ndarray,
) -> None:
    """Whitened linearisation ``A0 d0 + A1 d1 - b`` of the paper's motion residual (eqs. 2, 5).

    Same equations as ``factors.paper_motion_error_and_jacobians``: ``w_pred = Log(R0 Exp(u_rot))``
    and ``w1 = Log(R1)`` (taken nearest ``w_pred`` here), ``e = (w1 - w_pred,
    t1 - t0 - R0 u_trans)``, ``b = -L^-1 e``, ``A_i = L^-1 H_i``.
    """
    W = np.empty((3, 3))
    Jp = np.empty((3, 3))
    J1 = np.empty((3, 3))
    w1n = np.empty(3)
    _near(w1, w_pred, w1n)
    _jr_inv(w_pred, W, Jp)
    _jr_inv(w1n, W, J1)
    e = np.empty(6)
    for i in range(3):
        e[i] = w1n[i] - w_pred[i]
        e[3 + i] = t1[i] - t0[i] - (R0[i, 0] * u_trans[0] + R0[i, 1] * u_trans[1] + R0[i, 2] * u_trans[2])
    H0 = np.zeros((6, 6))
    H1 = np.zeros((6, 6))
    S = np.empty((3, 3))
    _skew(u_trans, S)
    for i in range(3):
        for j in range(3):
            a = 0.0  # -(J_r^-1(w_pred) Ru^T)
            c = 0.0  # R0 [u]_x
            for r in range(3):
                a += Jp[i, r] * Ru[j, r]
                c += R0[i, r] * S[r, j]
            H0[i, j] = -a
            H0[3 + i, j] = c
            H0[3 + i, 3 + j] = -R0[i, j]
            H1[i, j] = J1[i, j]
            H1[3 + i, 3 + j] = R1[i, j]
    _mm(whitening, H0, A0)
    _mm(whitening, H1, A1)
    for i in range(6):
        acc = 0.0
        for j in range(6):
            acc += whitening[i, j] * e[j]
        b[i] = -acc
