"""Compiled (numba) kernels of the SMC sampler: the fast path of :mod:`fg_motioncomm.estimators.smc`.

The same equations as ``models.joint.observe_jacobian`` (eqs. 6-9, 17) and the numpy
``smc.linearised_proposal_numpy``, written as one loop over the particles, so that the
sampler's per-step cost is arithmetic rather than numpy call overhead on (N, 2, 2) arrays.
``tests/test_particle_decoder.py`` holds the kernels to the numpy path to 1e-9.
"""

from __future__ import annotations

import math

import numpy as np

from fg_motioncomm._jit import kernel
from fg_motioncomm.estimators._ekf_kernels import _exp, _jr, _skew, camera_maps


@kernel(inline="always")
def _project(s, P, Pt, R_cb, t_cb, Rw, pb):
    """Body point ``pb = Exp(omega)^T (x - t)`` into ``pb``; returns (q0, q1, q2, camera depth)."""
    d0 = s[6] - s[3]
    d1 = s[7] - s[4]
    d2 = s[8] - s[5]
    for i in range(3):
        pb[i] = Rw[0, i] * d0 + Rw[1, i] * d1 + Rw[2, i] * d2
    q0 = P[0, 0] * pb[0] + P[0, 1] * pb[1] + P[0, 2] * pb[2] - Pt[0]
    q1 = P[1, 0] * pb[0] + P[1, 1] * pb[1] + P[1, 2] * pb[2] - Pt[1]
    q2 = P[2, 0] * pb[0] + P[2, 1] * pb[1] + P[2, 2] * pb[2] - Pt[2]
    depth = (
        R_cb[0, 2] * (pb[0] - t_cb[0]) + R_cb[1, 2] * (pb[1] - t_cb[1]) + R_cb[2, 2] * (pb[2] - t_cb[2])
    )
    return q0, q1, q2, depth


@kernel
def linearised_proposal_kernel(f, z, Kcam, R_cb, t_cb, min_depth, Q, Rp, iterations, ok, G, gain, S_inv, innov):
    """:func:`~fg_motioncomm.estimators.smc.linearised_proposal` per particle, into the outputs.

    Shapes: f (N, 9), z (2,), Q (9, 9), Rp (2, 2); outputs ok (N,) bool, G (N, 2, 9),
    gain (N, 9, 2), S_inv (N, 2, 2), innov (N, 2). A particle where ``h`` is undefined at the
    first point has ``ok`` false, zeros and ``S_inv = Rp^-1``; one where it becomes undefined at a later point keeps
    the last point's pieces (a later point is where the last pieces put it, the same failing one).
    """
    P, Pt = camera_maps(Kcam, R_cb, t_cb)
    W = np.empty((3, 3))
    Rw = np.empty((3, 3))
    Jr = np.empty((3, 3))
    T1 = np.empty((3, 3))
    pb = np.empty(3)
    x = np.empty(9)
    Gx = np.empty((2, 9))
    GQ = np.empty((2, 9))
    D = np.empty((2, 3))
    rdet = Rp[0, 0] * Rp[1, 1] - Rp[0, 1] * Rp[1, 0]
    Rp_inv = np.empty((2, 2))  # S^-1 where h is undefined (G = 0: S = Rp), as the numpy path has it
    Rp_inv[0, 0] = Rp[1, 1] / rdet
    Rp_inv[0, 1] = -Rp[0, 1] / rdet
    Rp_inv[1, 0] = -Rp[1, 0] / rdet
    Rp_inv[1, 1] = Rp[0, 0] / rdet
    for n in range(f.shape[0]):
        fn = f[n]
        for i in range(9):
            x[i] = fn[i]
        ok[n] = False
        for i in range(2):
            innov[n, i] = 0.0
            for j in range(9):
                G[n, i, j] = 0.0
                gain[n, j, i] = 0.0
            for j in range(2):
                S_inv[n, i, j] = Rp_inv[i, j]
        for it in range(iterations):
            _exp(x[0:3], W, Rw)
            q0, q1, q2, depth = _project(x, P, Pt, R_cb, t_cb, Rw, pb)
            if not depth > min_depth:
                break
            inv = 1.0 / q2
            zh0 = q0 * inv
            zh1 = q1 * inv
            for j in range(3):
                D[0, j] = inv * P[0, j] - q0 * inv * inv * P[2, j]
                D[1, j] = inv * P[1, j] - q1 * inv * inv * P[2, j]
            _jr(x[0:3], W, Jr)
            _skew(pb, W)
            for i in range(3):
                for j in range(3):
                    T1[i, j] = W[i, 0] * Jr[0, j] + W[i, 1] * Jr[1, j] + W[i, 2] * Jr[2, j]
            finite = math.isfinite(zh0) and math.isfinite(zh1)
            for i in range(2):
                for j in range(3):
                    Gx[i, j] = D[i, 0] * T1[0, j] + D[i, 1] * T1[1, j] + D[i, 2] * T1[2, j]
                    dx = D[i, 0] * Rw[j, 0] + D[i, 1] * Rw[j, 1] + D[i, 2] * Rw[j, 2]
                    Gx[i, 3 + j] = -dx
                    Gx[i, 6 + j] = dx
                for j in range(9):
                    finite = finite and math.isfinite(Gx[i, j])
            if not finite:
                break
            for i in range(2):
                for j in range(9):
                    acc = 0.0
                    for r in range(9):
                        acc += Gx[i, r] * Q[r, j]
                    GQ[i, j] = acc
            s00 = Rp[0, 0]
            s01 = Rp[0, 1]
            s10 = Rp[1, 0]
            s11 = Rp[1, 1]
            for r in range(9):
                s00 += GQ[0, r] * Gx[0, r]
                s01 += GQ[0, r] * Gx[1, r]
                s10 += GQ[1, r] * Gx[0, r]
                s11 += GQ[1, r] * Gx[1, r]
            det = s00 * s11 - s01 * s10
            i00 = s11 / det
            i01 = -s01 / det
            i10 = -s10 / det
            i11 = s00 / det
            # innovation z - h(x) - G (f - x)
            e0 = z[0] - zh0
            e1 = z[1] - zh1
            for r in range(9):
                e0 -= Gx[0, r] * (fn[r] - x[r])
                e1 -= Gx[1, r] * (fn[r] - x[r])
            ok[n] = True
            innov[n, 0] = e0
            innov[n, 1] = e1
            S_inv[n, 0, 0] = i00
            S_inv[n, 0, 1] = i01
            S_inv[n, 1, 0] = i10
            S_inv[n, 1, 1] = i11
            for i in range(2):
                for j in range(9):
                    G[n, i, j] = Gx[i, j]
            for j in range(9):
                gain[n, j, 0] = GQ[0, j] * i00 + GQ[1, j] * i10
                gain[n, j, 1] = GQ[0, j] * i01 + GQ[1, j] * i11
            if it + 1 < iterations:
                for j in range(9):
                    x[j] = fn[j] + gain[n, j, 0] * e0 + gain[n, j, 1] * e1
