"""Compiled (numba) dense algebra of the iSAM2 estimator's per-hypothesis step.

GTSAM does the graph work (iSAM2 updates, linearisation); what is left in Python per hypothesis
and step is small dense algebra on 2 x 9, 9 x 9 and window-sized matrices. Written with numpy
each of these is a dozen array calls of 2-15 us of overhead, which made up half of the step
time. The same equations as the readable numpy definitions they replace
(:func:`fg_motioncomm.estimators.factors.motion_noise_covariance`,
:func:`~fg_motioncomm.estimators.factors.params_from_tangent`, the Kalman conditioning of
``HypothesisSmoother.condition``); ``tests/test_isam2.py`` holds each to 1e-12 against them.

Compilation is cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np

from fg_motioncomm.estimators._ekf_kernels import _exp, _jr, _jr_inv, _mm, _mmt, jit

_LOG_2PI = math.log(2.0 * math.pi)


@jit
def _sandwich(T: np.ndarray, S: np.ndarray, out: np.ndarray) -> None:
    """out = T S T^T, symmetrised."""
    n = T.shape[0]
    tmp = np.empty((n, S.shape[1]))
    _mm(T, S, tmp)
    _mmt(tmp, T, out)
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (out[i, j] + out[j, i])
            out[i, j] = s
            out[j, i] = s


@jit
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


@jit
def params_cov_kernel(omega: np.ndarray, tangent_cov: np.ndarray, out: np.ndarray) -> None:
    """``out = B C B^T`` with ``B = blockdiag(J_r(omega)^-1, Exp(omega), I_3)`` (9 x 9)."""
    W = np.empty((3, 3))
    J = np.empty((3, 3))
    E = np.empty((3, 3))
    _jr_inv(omega, W, J)
    _exp(omega, W, E)
    B = np.zeros((9, 9))
    for i in range(3):
        for j in range(3):
            B[i, j] = J[i, j]
            B[3 + i, 3 + j] = E[i, j]
        B[6 + i, 6 + i] = 1.0
    _sandwich(B, tangent_cov, out)


@jit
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


@jit
def condition_kernel(
    A: np.ndarray, b: np.ndarray, Sigma: np.ndarray, logdet_R: float, delta: np.ndarray, cov: np.ndarray
) -> float:
    """Predictive log-density of a whitened 2-D factor ``||A d - b||^2`` and the Kalman update.

    ``S = A Sigma A^T + I``; returns ``log N(b; 0, S) - 0.5 log det R`` (eq. 15) and writes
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
    return -0.5 * (maha + math.log(det) + logdet_R + 2.0 * _LOG_2PI)
