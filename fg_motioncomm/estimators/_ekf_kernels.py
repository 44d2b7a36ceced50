"""Compiled (numba) kernels of Algorithm 1: the fast path of :mod:`fg_motioncomm.estimators.ekf`.

The same equations as the numpy reference in ``ekf.py`` (eqs. 2-9, 15-17 and the Joseph
form), written as loops over the hypothesis axis so that one belief update for M = 3 costs a
few microseconds instead of a millisecond of numpy call overhead. The planner runs about
1200 of them per action (Algorithm 2), which is why this exists. The numpy path stays the
readable reference; ``tests/test_ekf.py`` holds the two to 1e-10.

Compiled with :func:`fg_motioncomm._jit.kernel`: cached on disk, so only the first run after an
install or an edit of a kernel module pays for the compilation.
"""

from __future__ import annotations

import math

import numpy as np

from fg_motioncomm._jit import kernel

_SMALL = 1e-4  # |omega| below which the series expansions of the SO(3) coefficients are used
#: log(2 pi), of the Gaussian log-densities (eq. 15); shared by the kernel modules.
LOG_2PI = math.log(2.0 * math.pi)


@kernel
def _coeffs(w0: float, w1: float, w2: float) -> tuple[float, float, float, float]:
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    th = math.sqrt(th2)
    if th < _SMALL:
        return th, 1.0 - th2 / 6.0, 0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0
    s = math.sin(th)
    return th, s / th, (1.0 - math.cos(th)) / th2, (th - s) / (th2 * th)


@kernel
def _skew(w: np.ndarray, out: np.ndarray) -> None:
    out[0, 0] = 0.0
    out[0, 1] = -w[2]
    out[0, 2] = w[1]
    out[1, 0] = w[2]
    out[1, 1] = 0.0
    out[1, 2] = -w[0]
    out[2, 0] = -w[1]
    out[2, 1] = w[0]
    out[2, 2] = 0.0


@kernel
def _poly(W: np.ndarray, c1: float, c2: float, out: np.ndarray) -> None:
    """out = I + c1 W + c2 W^2 for a skew matrix W."""
    for i in range(3):
        for j in range(3):
            ww = W[i, 0] * W[0, j] + W[i, 1] * W[1, j] + W[i, 2] * W[2, j]
            out[i, j] = (1.0 if i == j else 0.0) + c1 * W[i, j] + c2 * ww


@kernel
def _exp(w: np.ndarray, W: np.ndarray, out: np.ndarray) -> None:
    _, a, b, _ = _coeffs(w[0], w[1], w[2])
    _skew(w, W)
    _poly(W, a, b, out)


@kernel
def _jr(w: np.ndarray, W: np.ndarray, out: np.ndarray) -> None:
    _, _, b, c = _coeffs(w[0], w[1], w[2])
    _skew(w, W)
    _poly(W, -b, c, out)


@kernel
def _jr_inv(w: np.ndarray, W: np.ndarray, out: np.ndarray) -> None:
    th, a, b, _ = _coeffs(w[0], w[1], w[2])
    if th < _SMALL:
        d = 1.0 / 12.0 + th * th / 720.0
    else:
        d = (1.0 - a / (2.0 * b)) / (th * th)
    _skew(w, W)
    _poly(W, 0.5, d, out)


@kernel
def _quat(w: np.ndarray, q: np.ndarray) -> None:
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    if th < _SMALL:
        s = 0.5 - th * th / 48.0
    else:
        s = math.sin(0.5 * th) / th
    q[0] = math.cos(0.5 * th)
    q[1] = s * w[0]
    q[2] = s * w[1]
    q[3] = s * w[2]


@kernel
def _compose(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = Log(Exp(a) Exp(b)), norm <= pi (eq. 5)."""
    p = np.empty(4)
    q = np.empty(4)
    _quat(a, p)
    _quat(b, q)
    rw = p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3]
    rx = p[0] * q[1] + q[0] * p[1] + p[2] * q[3] - p[3] * q[2]
    ry = p[0] * q[2] + q[0] * p[2] + p[3] * q[1] - p[1] * q[3]
    rz = p[0] * q[3] + q[0] * p[3] + p[1] * q[2] - p[2] * q[1]
    if rw < 0.0:
        rw, rx, ry, rz = -rw, -rx, -ry, -rz
    nv = math.sqrt(rx * rx + ry * ry + rz * rz)
    if nv < 1e-12:
        scale = 2.0 / rw
    else:
        scale = 2.0 * math.atan2(nv, rw) / nv
    out[0] = scale * rx
    out[1] = scale * ry
    out[2] = scale * rz


@kernel
def _mm(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A @ B, summed in index order (no reassociation: results are reproducible)."""
    n, k = A.shape
    m = B.shape[1]
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for r in range(k):
                acc += A[i, r] * B[r, j]
            out[i, j] = acc


@kernel
def _mmt(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A @ B.T (:func:`_mm` on the transposed view: the same sums in the same order)."""
    _mm(A, B.T, out)


@kernel(inline="always")
def _mm3(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A @ B for 3 x 3 blocks, summed in index order (inlined into the prediction)."""
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for r in range(3):
                acc += A[i, r] * B[r, j]
            out[i, j] = acc


@kernel(inline="always")
def symmetrise(A: np.ndarray, n: int) -> None:
    """``A = (A + A^T) / 2`` in place for ``A`` of shape (n, n): each off-diagonal pair set to its mean.

    Inlined, so that a literal ``n`` (9 for the state covariances) unrolls as the loops written out
    at each call site did.
    """
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (A[i, j] + A[j, i])
            A[i, j] = v
            A[j, i] = v


@kernel(inline="always")
def schedule_position(k: int, n: int) -> int:
    """``j(k) = (k - 1) mod n + 1``, ``j(0) = 0``: the waypoint the sender reaches at step ``k`` (Sec. II-D).

    The compiled twin of ``models.sender.waypoint_index`` (kernel modules import no package code).
    """
    return 0 if k == 0 else (k - 1) % n + 1


@kernel
def camera_maps(Kcam, R_cb, t_cb):
    """``P = K R_cb^T`` (3, 3) and ``Pt = P t_cb`` (3,): body point to homogeneous pixel (eq. 6)."""
    P = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            P[i, j] = Kcam[i, 0] * R_cb[j, 0] + Kcam[i, 1] * R_cb[j, 1] + Kcam[i, 2] * R_cb[j, 2]
    Pt = np.empty(3)
    for i in range(3):
        Pt[i] = P[i, 0] * t_cb[0] + P[i, 1] * t_cb[1] + P[i, 2] * t_cb[2]
    return P, Pt


@kernel
def predict_kernel(mean, cov, u, disp, Q, Kcam, R_cb, t_cb, Rz, mean_bar, cov_bar, z_hat, depth, G, S):
    """Lines 2-6 of Algorithm 1 for every hypothesis, written into the output arrays.

    Shapes: mean (M, 9), cov (M, 9, 9), u (6,), disp (M, 3), Q (9, 9), Kcam (3, 3), R_cb (3, 3),
    t_cb (3,), Rz (2, 2); outputs mean_bar (M, 9), cov_bar (M, 9, 9), z_hat (M, 2), depth (M,),
    G (M, 2, 9), S (M, 2, 2).
    """
    M = mean.shape[0]
    W = np.empty((3, 3))
    Rw = np.empty((3, 3))
    Jr = np.empty((3, 3))
    Jri = np.empty((3, 3))
    Ru = np.empty((3, 3))
    T1 = np.empty((3, 3))
    F = np.zeros((9, 9))
    FS = np.empty((9, 9))
    wn = np.empty(3)
    urot = u[0:3].copy()
    _exp(urot, W, Ru)
    ut = u[3:6]
    Ut = np.empty((3, 3))
    _skew(ut, Ut)
    P, Pt = camera_maps(Kcam, R_cb, t_cb)  # body point -> homogeneous pixel
    for m in range(M):
        w = mean[m, 0:3]
        _exp(w, W, Rw)
        _jr(w, W, Jr)
        _compose(w, urot, wn)
        _jr_inv(wn, W, Jri)
        # F blocks (eq. 16): d omega'/d omega = Jr(w')^-1 Ru^T Jr(w); d t'/d omega = -R [u_t]x Jr(w)
        for i in range(9):
            for j in range(9):
                F[i, j] = 1.0 if (i == j and i >= 3) else 0.0
        _mm3(Ru.T, Jr, T1)
        for i in range(3):
            for j in range(3):
                F[i, j] = Jri[i, 0] * T1[0, j] + Jri[i, 1] * T1[1, j] + Jri[i, 2] * T1[2, j]
        _mm3(Rw, Ut, T1)
        for i in range(3):
            for j in range(3):
                F[3 + i, j] = -(T1[i, 0] * Jr[0, j] + T1[i, 1] * Jr[1, j] + T1[i, 2] * Jr[2, j])
        # mean (eqs. 2, 5, sender transition)
        mb = mean_bar[m]
        mb[0] = wn[0]
        mb[1] = wn[1]
        mb[2] = wn[2]
        for i in range(3):
            mb[3 + i] = mean[m, 3 + i] + Rw[i, 0] * ut[0] + Rw[i, 1] * ut[1] + Rw[i, 2] * ut[2]
            mb[6 + i] = mean[m, 6 + i] + disp[m, i]
        _mm(F, cov[m], FS)
        _mmt(FS, F, cov_bar[m])
        for i in range(9):
            for j in range(9):
                cov_bar[m, i, j] += Q[i, j]
        symmetrise(cov_bar[m], 9)
        # observation at mean_bar (eqs. 6-9, 17)
        _exp(mb[0:3], W, Rw)
        _jr(mb[0:3], W, Jr)
        d0 = mb[6] - mb[3]
        d1 = mb[7] - mb[4]
        d2 = mb[8] - mb[5]
        pb = np.empty(3)
        for i in range(3):
            pb[i] = Rw[0, i] * d0 + Rw[1, i] * d1 + Rw[2, i] * d2
        q0 = P[0, 0] * pb[0] + P[0, 1] * pb[1] + P[0, 2] * pb[2] - Pt[0]
        q1 = P[1, 0] * pb[0] + P[1, 1] * pb[1] + P[1, 2] * pb[2] - Pt[1]
        q2 = P[2, 0] * pb[0] + P[2, 1] * pb[1] + P[2, 2] * pb[2] - Pt[2]
        depth[m] = q2
        inv = 1.0 / q2
        z_hat[m, 0] = q0 * inv
        z_hat[m, 1] = q1 * inv
        # dz/dpb = dz/dq @ P  (2x3)
        D = np.empty((2, 3))
        for j in range(3):
            D[0, j] = inv * P[0, j] - q0 * inv * inv * P[2, j]
            D[1, j] = inv * P[1, j] - q1 * inv * inv * P[2, j]
        _skew(pb, W)
        _mm(W, Jr, T1)
        Gm = G[m]
        for i in range(2):
            for j in range(3):
                Gm[i, j] = D[i, 0] * T1[0, j] + D[i, 1] * T1[1, j] + D[i, 2] * T1[2, j]
                dx = D[i, 0] * Rw[j, 0] + D[i, 1] * Rw[j, 1] + D[i, 2] * Rw[j, 2]  # D @ R^T
                Gm[i, 3 + j] = -dx
                Gm[i, 6 + j] = dx
        GS = np.empty((2, 9))
        _mm(Gm, cov_bar[m], GS)
        _mmt(GS, Gm, S[m])
        for i in range(2):
            for j in range(2):
                S[m, i, j] += Rz[i, j]


@kernel(inline="always")
def _keep_prediction(m: int, pmean: np.ndarray, pcov: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> None:
    """Hypothesis ``m`` keeps its prediction (no observation it can use): ``mean[m], cov[m] = pmean[m], pcov[m]``."""
    for i in range(9):
        mean[m, i] = pmean[m, i]
        for j in range(9):
            cov[m, i, j] = pcov[m, i, j]


@kernel
def student_t_shift(maha: float, dof: float) -> float:
    """``log t_dof(z; z_hat, S) - log N(z; z_hat, S)`` for a 2-D innovation of Mahalanobis ``maha``.

    ``0`` for ``dof <= 0`` (the Gaussian); see ``ekf.innovation_loglik``.
    """
    if dof <= 0.0:
        return 0.0
    return 0.5 * maha - 0.5 * (dof + 2.0) * math.log1p(maha / dof)


@kernel
def update_kernel(pmean, pcov, z_hat, depth, G, S, logw, z, Rz, min_depth, clutter, gate, dof, mean, cov, logw_out):
    """Lines 7-12 of Algorithm 1 (Joseph form, log weights) into ``mean, cov, logw_out``.

    Hypotheses with ``depth <= min_depth`` are predicted only and get ``clutter`` as their
    log-likelihood. With ``gate``, every hypothesis under which ``z`` is less likely than clutter
    (``log N(z; z_hat, S) < clutter``: the outlier gate of ``MultiHypothesisEKF``) keeps its
    prediction too. Weights take the Student-t innovation density of ``dof`` degrees of freedom
    (``dof <= 0``: the Gaussian, eq. 15), floored at ``clutter`` with the gate. Returns nothing;
    attitude wrapping is done by :func:`wrap_kernel`.
    """
    M = pmean.shape[0]
    Kg = np.empty((9, 2))
    A = np.empty((9, 9))
    AS = np.empty((9, 9))
    KR = np.empty((9, 2))
    ll = np.empty(M)
    for m in range(M):
        if depth[m] <= min_depth:
            _keep_prediction(m, pmean, pcov, mean, cov)
            ll[m] = clutter
            continue
        s00 = S[m, 0, 0]
        s01 = S[m, 0, 1]
        s10 = S[m, 1, 0]
        s11 = S[m, 1, 1]
        det = s00 * s11 - s01 * s10
        i00 = s11 / det
        i01 = -s01 / det
        i10 = -s10 / det
        i11 = s00 / det
        n0 = z[0] - z_hat[m, 0]
        n1 = z[1] - z_hat[m, 1]
        maha = n0 * (i00 * n0 + i01 * n1) + n1 * (i10 * n0 + i11 * n1)
        ll[m] = -0.5 * (maha + math.log(det)) - LOG_2PI
        if gate and ll[m] < clutter:
            # an outlier for the state (chi-square gate on the Gaussian); its weight still takes
            # the sender's density where that beats clutter (the max-mixture, continuous in z)
            _keep_prediction(m, pmean, pcov, mean, cov)
            ll[m] = max(ll[m] + student_t_shift(maha, dof), clutter)
            continue
        ll[m] += student_t_shift(maha, dof)
        for i in range(9):
            g0 = 0.0
            g1 = 0.0
            for r in range(9):
                g0 += pcov[m, i, r] * G[m, 0, r]
                g1 += pcov[m, i, r] * G[m, 1, r]
            Kg[i, 0] = g0 * i00 + g1 * i10
            Kg[i, 1] = g0 * i01 + g1 * i11
        for i in range(9):
            mean[m, i] = pmean[m, i] + Kg[i, 0] * n0 + Kg[i, 1] * n1
        for i in range(9):
            for j in range(9):
                A[i, j] = (1.0 if i == j else 0.0) - Kg[i, 0] * G[m, 0, j] - Kg[i, 1] * G[m, 1, j]
        _mm(A, pcov[m], AS)
        _mmt(AS, A, cov[m])
        _mm(Kg, Rz, KR)
        for i in range(9):
            for j in range(9):
                cov[m, i, j] += KR[i, 0] * Kg[j, 0] + KR[i, 1] * Kg[j, 1]
        symmetrise(cov[m], 9)
    top = -np.inf
    for m in range(M):
        v = logw[m] + ll[m]
        logw_out[m] = v
        if v > top:
            top = v
    acc = 0.0
    for m in range(M):
        acc += math.exp(logw_out[m] - top)
    lse = top + math.log(acc)
    for m in range(M):
        logw_out[m] -= lse


@kernel
def wrap_kernel(mean, cov):
    """Wrap attitudes with norm > pi in place, carrying the covariance (see geometry.wrap_rotvec)."""
    M = mean.shape[0]
    J = np.zeros((9, 9))
    JS = np.empty((9, 9))
    for m in range(M):
        th = math.sqrt(mean[m, 0] ** 2 + mean[m, 1] ** 2 + mean[m, 2] ** 2)
        if th <= math.pi:
            continue
        f = 1.0 - 2.0 * math.pi / th
        g = 2.0 * math.pi / th**3
        for i in range(9):
            for j in range(9):
                J[i, j] = 1.0 if i == j else 0.0
        for i in range(3):
            for j in range(3):
                J[i, j] = (f if i == j else 0.0) + g * mean[m, i] * mean[m, j]
        for i in range(3):
            mean[m, i] *= f
        _mm(J, cov[m], JS)
        _mmt(JS, J, cov[m])
        symmetrise(cov[m], 9)


@kernel
def step_kernel(
    mean, cov, logw, u, table, k, classes, z, Q, Kcam, R_cb, t_cb, Rz, limits, gate, dof, mean_out, cov_out, logw_out
):
    """One whole step of Algorithm 1 with an observation (lines 2-12 and the wrap) in one call.

    :func:`predict_kernel`, the estimators' explain rule, :func:`update_kernel` and
    :func:`wrap_kernel`, number for number as ``MultiHypothesisEKF.update`` runs them after
    ``predict``; one call instead of four and no Python between them, because the step's
    arithmetic is a few microseconds and each crossing into Python costs as much.

    Shapes: mean (M, 9), cov (M, 9, 9), logw (M,), u (6,), z (2,), Q (9, 9),
    Kcam, R_cb (3, 3), t_cb (3,), Rz (2, 2); ``limits`` (5,) = ``(min_depth, clutter_loglik,
    width, height, margin)`` (m, log px^-2, px, px, image sizes: a hypothesis that predicts its
    sender behind the camera or beyond ``margin`` image sizes off the image keeps its prediction
    and scores ``clutter_loglik``, ``Camera.can_explain``); outputs ``mean_out, cov_out, logw_out``
    shaped as the inputs. The sender moves by ``table[j(k), classes[m]]`` (``table`` (n + 1, C, 3),
    the displacement per schedule position ``j(k) = (k - 1) mod n + 1``, ``j(0) = 0``, and class
    (m); ``classes`` (M,) the class of each component), for the belief after ``k`` steps.
    """
    M = mean.shape[0]
    j = schedule_position(k, table.shape[0] - 1)
    disp = np.empty((M, 3))
    for m in range(M):
        for i in range(3):
            disp[m, i] = table[j, classes[m], i]
    pmean = np.empty((M, 9))
    pcov = np.empty((M, 9, 9))
    z_hat = np.empty((M, 2))
    depth = np.empty(M)
    G = np.empty((M, 2, 9))
    S = np.empty((M, 2, 2))
    predict_kernel(mean, cov, u, disp, Q, Kcam, R_cb, t_cb, Rz, pmean, pcov, z_hat, depth, G, S)
    min_depth, clutter = limits[0], limits[1]
    mw, mh = limits[4] * limits[2], limits[4] * limits[3]
    for m in range(M):
        zu, zv = z_hat[m, 0], z_hat[m, 1]
        inside = -mw <= zu < limits[2] + mw and -mh <= zv < limits[3] + mh
        if not (depth[m] > min_depth and inside and math.isfinite(zu) and math.isfinite(zv)):
            depth[m] = -1.0
    update_kernel(
        pmean, pcov, z_hat, depth, G, S, logw, z, Rz, min_depth, clutter, gate, dof, mean_out, cov_out, logw_out
    )
    wrap_kernel(mean_out, cov_out)


@kernel
def step_floor(reps, args):
    """:func:`step_kernel` of the tuple ``args`` ``reps`` times inside compiled code: the step's cost
    without Python (``fgmc bench``)."""
    for _ in range(reps):
        step_kernel(*args)
