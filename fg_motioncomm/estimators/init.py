"""Belief initialisation of Sec. IV: a pose per class from one stationary execution.

While the receiver holds its start pose the sender flies its trajectory once and the receiver
collects ``n + 1`` observations ``z_0 .. z_n`` (some may be missing). For every class ``m`` the
receiver pose ``rho = (omega, t)`` is fitted to those pixels and the class's noiseless waypoints by
least squares (eq. 21):

1. *Linear step.* Codebooks are usually planar (the paper's ellipses lie in one vertical plane),
   where a full-``P`` DLT is degenerate. Coplanar waypoints go to OpenCV's IPPE
   (``cv2.SOLVEPNP_IPPE``), which returns the two poses of the planar ambiguity; both are refined
   and the one with the lower eq. 21 residual is kept. Non-planar waypoints go to SQPnP
   (``cv2.SOLVEPNP_SQPNP``, globally optimal, one solution).
2. *Levenberg-Marquardt* on the body pose in the state's own parametrisation, with the analytic
   Jacobian of :func:`~fg_motioncomm.models.observe_jacobian`; the cost is eq. 21 exactly (the
   unweighted sum of squared pixel residuals).
3. *Prior covariance* from the Gauss-Newton approximation at the optimum, inflated by a factor
   measured with ``examples/init_study.py`` (see ``docs/initialisation.md``).

The prior (Sec. IV-B) has ``mu_0 = (rho_m, w_m[0])``, ``Sigma_0 = blockdiag(pose cov, Q_x)`` and
class weights from eq. 22, ``log phi_m = -residual_m / (2 sigma^2)`` normalised in log space, with
``sigma`` the pixel noise the residuals have under the declared noise (:func:`noise_sigma`; the
paper's 100 px on request).

OpenCV camera pose vs. body pose: OpenCV's ``(rvec, tvec)`` maps trajectory-frame points to
camera-frame points, ``p_cam = R_cw p + t_cw``. Our model (eqs. 8, 9) has
``p_cam = R_cb^T Exp(omega)^T (p - t) - R_cb^T t_cb``, so

* ``R_cw = R_cb^T Exp(omega)^T``, ``t_cw = -R_cb^T (Exp(omega)^T t + t_cb)``;
* ``Exp(omega) = R_cw^T R_cb^T``, ``t = -Exp(omega) (R_cb t_cw + t_cb)``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.episode import check_hold
from fg_motioncomm.geometry import Array, right_jacobian_inv, rotation_angle_between, rotvec_compose, so3_exp, so3_log
from fg_motioncomm.models import Camera, observe, observe_jacobian

#: Fewest usable observations a pose fit accepts (6 unknowns; IPPE and SQPnP need 4 points).
MIN_OBSERVATIONS = 4
#: The used waypoints are coplanar when the smallest singular value of the centred points is at
#: most this fraction of the largest (i.e. an out-of-plane spread of ~1e-6 m per metre of extent).
PLANAR_TOL = 1e-6
#: Default scalar inflation of the Gauss-Newton pose covariance: the factor that makes the median
#: NEES of the true class's pose match chi2(6) on the paper's scenario (raw median 23.7 / 5.35;
#: ``examples/init_study.py --episodes 200 --seed 0``). It leaves the 82 % of fits on the right
#: side of the planar ambiguity consistent (mean NEES 6.5); the 18 % mirror-side fits are a second
#: mode no Gaussian inflation covers, and covering them (c = 23) made decoding and pose estimates
#: worse for both estimators (``docs/initialisation.md``).
DEFAULT_COV_INFLATION = 4.5
#: Default floor on the prior attitude standard deviation (rad, :func:`inflate_covariance`); the
#: study found that no floor improves the NEES distribution of the scalar inflation, so none.
ATTITUDE_STD_FLOOR = 0.0
#: Multi-modal initialisation (``modes > 1``): two local minima of eq. 21 are the same pose when
#: their attitudes differ by less than this (rad) and their positions by less than
#: :data:`MODE_POSITION_TOL` (m).
MODE_ATTITUDE_TOL = math.radians(3.0)
MODE_POSITION_TOL = 0.1
#: A minimum is kept as a component only while its weight (eq. 22 with the Laplace volume term)
#: is at least this fraction of its class's best minimum's.
MODE_MIN_RELATIVE_WEIGHT = 1e-3
#: Yaws (rad) of the extra Levenberg-Marquardt starts about the vertical through the waypoints'
#: centroid (the receiver moved round it at the same distance and turned to face it): the valley
#: of poses a near-planar trajectory seen face-on leaves plausible.
MODE_START_YAWS = tuple(math.radians(a) for a in (-40.0, -20.0, 20.0, 40.0))
#: False detections in the stationary execution (:func:`find_false_detection`): a fit is
#: inconsistent with the declared noise when its eq. 21 residual exceeds the chi-square quantile
#: at this probability of its ``2 N - 6`` degrees of freedom, scaled by ``residual_expected``.
FALSE_DETECTION_PROBABILITY = 0.999
#: A multi-modal start whose views no class explains (:func:`_consistency` above 1) is a mixture
#: over which of them are false detections: every way of leaving out up to this many views
#: (:func:`_multimodal_belief`'s ``max_false``), each weighed by its evidence.
MAX_FALSE_DETECTIONS = 2
#: Probability that a view of the stationary execution is a false detection, in the weights of
#: that mixture: the physics world's detector reports clutter in 3.9 % of the frames with the
#: sender in view (``docs/sim.md``), rounded up. A view left out costs ``log(rho / (W H))`` (the
#: clutter density of the estimators) against its Gaussian density when kept.
FALSE_DETECTION_RATE = 0.04
#: Smallest span (px, largest distance between two detections) of a stationary execution the
#: initialisation accepts. Below it the views are a static object taken for the sender (the
#: physics world's clutter spans 30-38 px over an execution), or a sender so far away that its
#: classes cannot be told apart; either way a prior from them is a confident wrong one (fits 20-39
#: m away, docs/initialisation.md). The smallest span of a true execution in the scenario's start
#: regions is 46 px (``designed-C16-N5`` in the physics world; the paper's codebook 124 px).
MIN_SPAN_PX = 40.0
#: Levenberg-Marquardt limits.
LM_MAX_ITERATIONS = 200
_LM_STEP_TOL = 1e-13
_LM_COST_TOL = 1e-12


@dataclass(frozen=True, eq=False)
class PoseFit:
    """Receiver pose fitted to one class's waypoints (eq. 21).

    Attributes
    ----------
    omega : ndarray, shape (3,)
        Attitude, angle-axis of body w.r.t. the trajectory frame (rad), norm in ``[0, pi]``.
    t : ndarray, shape (3,)
        Body origin in the trajectory frame (m).
    cov : ndarray, shape (6, 6)
        Prior covariance of ``(omega, t)`` (rad^2, m^2; additive on the state's parameters):
        the Gauss-Newton covariance at the optimum times the inflation factor.
    residual_sq : float
        Sum over the used observations of the squared pixel residuals of eq. 21 (px^2).
    residual_expected : float
        What ``residual_sq`` is expected to be at the true class under the declared noise, to
        first order: ``tr((I - P) Sigma)`` with ``Sigma`` the stacked pixel-error covariance of
        :func:`_gauss_newton_cov` and ``P = G A^-1 G^T`` the fit's projection (px^2). Divided by
        the ``2 n_used - 6`` degrees of freedom it is the ``sigma^2`` of eq. 22 that
        :func:`initialise_belief` uses by default (:func:`noise_sigma`).
    n_used : int
        Number of observations used (the non-``None`` ones).
    method : str
        ``"ippe+lm"`` (IPPE's first candidate kept), ``"ippe-alt+lm"`` (IPPE's second candidate
        kept after both were refined) or ``"sqpnp+lm"`` (non-planar waypoints).
    """

    omega: Array
    t: Array
    cov: Array
    residual_sq: float
    n_used: int
    method: str
    residual_expected: float = math.nan

    def __post_init__(self) -> None:
        for name in ("omega", "t", "cov"):
            value = np.array(getattr(self, name), dtype=float)
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def pose(self) -> Array:
        """``(omega, t)``, shape (6,)."""
        return np.concatenate([self.omega, self.t])


# ----------------------------------------------------------------------------------------------
# Frames
# ----------------------------------------------------------------------------------------------


def camera_pose_from_body_pose(omega: ArrayLike, t: ArrayLike, camera: Camera) -> tuple[Array, Array]:
    """OpenCV extrinsics ``(rvec, tvec)`` of a body pose (eqs. 7-9).

    Parameters
    ----------
    omega : array-like, shape (3,)
        Body attitude (rad).
    t : array-like, shape (3,)
        Body origin in the trajectory frame (m).
    camera : Camera
        Mounting ``R_cb``, ``t_cb``.

    Returns
    -------
    rvec : ndarray, shape (3,)
        Rotation vector of ``R_cw = R_cb^T Exp(omega)^T`` (eq. 8).
    tvec : ndarray, shape (3,)
        ``t_cw = -R_cb^T (Exp(omega)^T t + t_cb)`` (m, eq. 9), so that ``p_cam = R_cw p + t_cw``.
    """
    R = so3_exp(np.asarray(omega, dtype=float))
    R_cw = camera.R_cb.T @ R.T
    t_cw = -camera.R_cb.T @ (R.T @ np.asarray(t, dtype=float) + camera.t_cb)
    return so3_log(R_cw), t_cw


def body_pose_from_camera_pose(rvec: ArrayLike, tvec: ArrayLike, camera: Camera) -> tuple[Array, Array]:
    """Body pose ``(omega, t)`` of OpenCV extrinsics; the inverse of :func:`camera_pose_from_body_pose`.

    Parameters
    ----------
    rvec : array-like, 3 numbers
        Rotation vector of ``R_cw`` (OpenCV: ``p_cam = R_cw p + t_cw``).
    tvec : array-like, 3 numbers
        ``t_cw`` (m).
    camera : Camera

    Returns
    -------
    omega : ndarray, shape (3,)
        ``Log(R_cw^T R_cb^T)`` (rad), norm in ``[0, pi]``.
    t : ndarray, shape (3,)
        ``-Exp(omega) (R_cb t_cw + t_cb)`` (m).
    """
    R_cw = so3_exp(np.asarray(rvec, dtype=float).reshape(3))
    R = R_cw.T @ camera.R_cb.T
    t = -R @ (camera.R_cb @ np.asarray(tvec, dtype=float).reshape(3) + camera.t_cb)
    return so3_log(R), t


# ----------------------------------------------------------------------------------------------
# Input checks
# ----------------------------------------------------------------------------------------------


def _check_waypoints(waypoints: ArrayLike, ndim: int, name: str = "waypoints") -> Array:
    try:
        w = np.array(waypoints, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"{name}: expected an array of numbers, got {waypoints!r}") from err
    expected = "(n + 1, 3)" if ndim == 2 else "(M, n + 1, 3)"
    if w.ndim != ndim or w.shape[-1] != 3 or w.shape[-2] < 1 or (ndim == 3 and w.shape[0] < 1):
        raise InputError(f"{name}: expected shape {expected}, got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise InputError(f"{name}: waypoints must be finite numbers")
    return w


def _sender_cov(sender_cov: ArrayLike | None) -> Array | None:
    """A checked (3, 3) sender position covariance (m^2), or ``None``."""
    if sender_cov is None:
        return None
    S = np.asarray(sender_cov, dtype=float)
    if S.shape != (3, 3) or not np.all(np.isfinite(S)) or np.linalg.eigvalsh(0.5 * (S + S.T))[0] < 0.0:
        raise InputError(f"sender_cov: expected a finite positive semi-definite 3x3 matrix (m^2), got {S.tolist()}")
    return 0.5 * (S + S.T)


def _hold_cov(hold_cov: ArrayLike | None) -> Array | None:
    """The checked receiver hold noise of :func:`fit_pose` as ``(walk, jitter)``, shape (2, 6, 6), or ``None``.

    A single (6, 6) matrix is a walk without jitter. The checks are the log's ``noise.Q_hold``
    (:func:`~fg_motioncomm.formats.episode.check_hold`).
    """
    if hold_cov is None:
        return None
    try:
        H = np.array(hold_cov, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"hold_cov: expected 6x6 matrices of numbers (rad^2, m^2), got {hold_cov!r}") from None
    if H.shape == (6, 6):
        H = np.stack([H, np.zeros((6, 6))])
    if H.shape != (2, 6, 6):
        raise InputError(f"hold_cov: expected (walk, jitter), two 6x6 matrices (rad^2, m^2), got shape {H.shape}")
    return check_hold(H, "hold_cov")


def _check_R(R: ArrayLike) -> Array:
    try:
        R = np.array(R, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"R: expected a 2x2 matrix of numbers, got {R!r}") from err
    if R.shape != (2, 2) or not np.all(np.isfinite(R)) or not np.allclose(R, R.T):
        raise InputError(f"R: expected a finite symmetric 2x2 matrix (px^2), got {R.tolist()}")
    if np.linalg.eigvalsh(R)[0] <= 0.0:
        raise InputError(f"R: must be positive definite, got {R.tolist()}")
    return R


def _usable_observations(observations: Sequence[ArrayLike | None], n_waypoints: int) -> tuple[Array, Array]:
    """Indices and pixels (N, 2) of the non-``None`` observations, validated."""
    if isinstance(observations, np.ndarray) and observations.dtype != object:
        observations = list(observations)
    try:
        n_obs = len(observations)
    except TypeError as err:
        raise InputError(f"init_observations: expected a sequence of [u, v] or None, got {observations!r}") from err
    if n_obs != n_waypoints:
        raise InputError(f"init_observations: {n_obs} entries for {n_waypoints} waypoints; one per waypoint is needed")
    idx: list[int] = []
    pix: list[Array] = []
    for j, z in enumerate(observations):
        if z is None:
            continue
        try:
            zz = np.array(z, dtype=float).reshape(-1)
        except (TypeError, ValueError) as err:
            raise InputError(f"init_observations[{j}]: expected [u, v] or None, got {z!r}") from err
        if zz.shape != (2,) or not np.all(np.isfinite(zz)):
            raise InputError(f"init_observations[{j}]: expected two finite pixel coordinates or None, got {z!r}")
        idx.append(j)
        pix.append(zz)
    if len(idx) < MIN_OBSERVATIONS:
        raise InputError(
            f"init_observations: {len(idx)} usable observations, at least {MIN_OBSERVATIONS} are needed to initialise"
        )
    return np.array(idx, dtype=int), np.array(pix)


# ----------------------------------------------------------------------------------------------
# Linear step
# ----------------------------------------------------------------------------------------------


def _is_planar(points: Array) -> bool:
    """Whether the points (N, 3) are coplanar; raises for collinear or coincident points."""
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[0] <= 0.0 or s[1] <= PLANAR_TOL * s[0]:
        raise InputError(
            "waypoints: the waypoints with an observation are collinear or coincide; the pose cannot be fitted"
        )
    return bool(s[2] <= PLANAR_TOL * s[0])


def _linear_candidates(points: Array, pixels: Array, camera: Camera) -> tuple[str, list[tuple[Array, Array]]]:
    """Candidate camera poses ``(rvec, tvec)`` from IPPE (coplanar points) or SQPnP.

    The pixels are normalised with ``K^-1`` first and OpenCV is given the identity camera
    matrix, so a skewed ``K`` is handled exactly.
    """
    homog = np.column_stack([pixels, np.ones(len(pixels))])
    normalised = np.linalg.solve(camera.K, homog.T).T
    img = np.ascontiguousarray(normalised[:, :2] / normalised[:, 2:3]).reshape(-1, 1, 2)
    obj = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 1, 3)
    eye = np.eye(3)
    dist = np.zeros(5)
    planar = _is_planar(points)
    attempts = [("sqpnp", cv2.SOLVEPNP_SQPNP)]
    if planar:  # IPPE first; SQPnP (which also handles planar points) only if IPPE fails
        attempts.insert(0, ("ippe", cv2.SOLVEPNP_IPPE))
    errors: list[str] = []
    for name, flag in attempts:
        try:
            n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, eye, dist, flags=flag)
        except cv2.error as err:
            errors.append(f"{name}: {str(err).strip().splitlines()[-1]}")
            continue
        cands = [
            (np.asarray(r, dtype=float).reshape(3), np.asarray(tv, dtype=float).reshape(3))
            for r, tv in zip(rvecs[:n_sol], tvecs[:n_sol], strict=True)
        ]
        cands = [c for c in cands if np.all(np.isfinite(c[0])) and np.all(np.isfinite(c[1]))]
        if cands:
            return name, cands
        errors.append(f"{name}: no solution")
    raise InputError(f"init_observations: no pose explains the observations ({'; '.join(errors)})")


# ----------------------------------------------------------------------------------------------
# Levenberg-Marquardt on eq. 21
# ----------------------------------------------------------------------------------------------


def _states(omega: Array, t: Array, points: Array) -> Array:
    n = points.shape[0]
    return np.column_stack([np.broadcast_to(omega, (n, 3)), np.broadcast_to(t, (n, 3)), points])


def _residual(omega: Array, t: Array, points: Array, pixels: Array, camera: Camera) -> tuple[Array, float]:
    """Residuals ``z - h`` (2N,) and their squared sum (eq. 21); ``inf`` if a point is behind."""
    z, depth = observe(_states(omega, t, points), camera)
    r = (pixels - z).reshape(-1)
    if np.any(depth <= camera.min_depth) or not np.all(np.isfinite(r)):
        return r, float("inf")
    return r, float(r @ r)


def _pose_jacobian(omega: Array, t: Array, points: Array, camera: Camera) -> Array:
    """``dh/d(omega, t)`` stacked over the points, shape (N, 2, 6), additive parametrisation."""
    return observe_jacobian(_states(omega, t, points), camera)[:, :, :6]


def _levenberg_marquardt(
    omega: Array, t: Array, points: Array, pixels: Array, camera: Camera
) -> tuple[Array, Array, float]:
    """Minimise eq. 21 from ``(omega, t)``; returns the optimum and its residual (px^2).

    The attitude is updated on the manifold, ``Exp(omega') = Exp(omega) Exp(delta)``, with the
    local Jacobian ``dh/domega J_r(omega)^-1`` (no singularity at any angle), the translation
    additively. Marquardt's diagonal scaling with Nielsen's damping update; a step that puts a
    waypoint behind the camera is rejected.
    """
    r, cost = _residual(omega, t, points, pixels, camera)
    if not np.isfinite(cost):
        return omega, t, cost
    lam, nu = 1e-3, 2.0
    for _ in range(LM_MAX_ITERATIONS):
        G = _pose_jacobian(omega, t, points, camera)
        G[:, :, :3] = G[:, :, :3] @ right_jacobian_inv(omega)
        J = G.reshape(-1, 6)
        A = J.T @ J
        g = J.T @ r
        d = np.maximum(np.diag(A), 1e-12 * max(float(np.max(np.diag(A))), 1e-300))
        converged = False
        while True:
            if lam > 1e16:
                return omega, t, cost
            try:
                delta = np.linalg.solve(A + lam * np.diag(d), g)
            except np.linalg.LinAlgError:
                lam, nu = lam * nu, 2.0 * nu
                continue
            omega_new = rotvec_compose(omega, delta[:3])
            t_new = t + delta[3:]
            r_new, cost_new = _residual(omega_new, t_new, points, pixels, camera)
            predicted = float(delta @ (2.0 * g - A @ delta))  # cost decrease of the linear model
            gain = cost - cost_new
            if np.isfinite(cost_new) and gain >= 0.0 and predicted > 0.0:
                rho = gain / predicted
                converged = (
                    np.linalg.norm(delta) <= _LM_STEP_TOL * (np.linalg.norm(t) + 1.0)
                    or predicted <= _LM_COST_TOL * cost
                )
                omega, t, r, cost = omega_new, t_new, r_new, cost_new
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                break
            if predicted <= _LM_COST_TOL * cost or np.linalg.norm(delta) <= _LM_STEP_TOL * (np.linalg.norm(t) + 1.0):
                return omega, t, cost  # no descent left at machine precision
            lam, nu = lam * nu, 2.0 * nu
        if converged:
            break
    return omega, t, cost


def _pixel_error_cov(
    G: Array, full: Array, R: Array, sender_cov: Array | None, hold_cov: Array | None, holds: Array | None
) -> Array:
    """Stacked covariance of the N used views' pixel errors around ``h`` at the fit, shape (2N, 2N) (px^2).

    Block ``(k, l)``: ``delta_kl (R + X_k sender_cov X_k^T) + G_k (min(holds_k, holds_l) W +
    (1 + delta_kl) J) G_l^T`` (:func:`_gauss_newton_cov` explains each term); ``G`` (N, 2, 6) and
    ``full`` (N, 2, 9) are the pose and full observation Jacobians of the views.
    """
    N = G.shape[0]
    Rk = np.broadcast_to(R, (N, 2, 2))
    if sender_cov is not None:
        X = full[:, :, 6:9]
        Rk = Rk + X @ sender_cov @ np.swapaxes(X, 1, 2)
    Sigma = np.zeros((N, 2, N, 2))
    Sigma[np.arange(N), :, np.arange(N), :] = Rk
    if hold_cov is not None and holds is not None:
        walk, jitter = hold_cov
        shared = np.minimum.outer(np.asarray(holds, dtype=float), np.asarray(holds, dtype=float))
        cross = shared[:, :, None, None] * walk + jitter + np.eye(N)[:, :, None, None] * jitter  # (N, N, 6, 6)
        Sigma += np.einsum("kia,klab,ljb->kilj", G, cross, G)
    return Sigma.reshape(2 * N, 2 * N)


def _gauss_newton_cov(
    omega: Array,
    t: Array,
    points: Array,
    camera: Camera,
    R: Array,
    sender_cov: Array | None = None,
    hold_cov: Array | None = None,
    holds: Array | None = None,
) -> tuple[Array, float]:
    """Covariance of the eq. 21 estimate of ``(omega, t)`` to first order, and the expected residual.

    Eq. 21 is an unweighted least-squares problem, so for pixel errors ``e`` of covariance
    ``Sigma`` (2N x 2N) the first-order covariance is the sandwich ``A^-1 G^T Sigma G A^-1`` with
    ``A = G^T G``, ``G`` (2N x 6) the stacked first six columns of ``observe_jacobian`` at the N
    used waypoints. ``Sigma`` is block-diagonal with blocks ``R_k = R`` or, with ``sender_cov``
    (the sender's position error at a waypoint, m^2, (3, 3)), ``R_k = R + X_k sender_cov X_k^T``
    with ``X_k`` the Jacobian in the sender position: the pixel error a sender off its waypoint
    adds to that view (the stationary execution's sender is where its controller put it, not on
    the codebook's point). With ``hold_cov = (W, J)`` (2, 6, 6) and ``holds`` (N,), the receiver
    moved while it held (a hovering robot is not fixed): the pose at view ``k`` differs from the
    pose at ``k = 0`` (the one the prior describes, ``holds[k]`` periods later) by a random walk of
    ``W`` per period and by the capture jitter ``J`` of both instants (roll, pitch and height of a
    hover are bounded, not a walk): ``Sigma_kl += G_k (min(holds_k, holds_l) W + (1 + delta_kl) J)
    G_l^T``. For an isotropic ``R = r I`` and none of these errors this is exactly
    ``(G^T R^-1 G)^-1``.

    Returns
    -------
    cov : ndarray, shape (6, 6)
        The sandwich (rad^2, m^2).
    residual_expected : float
        ``E[residual_sq] = tr((I - G A^-1 G^T) Sigma)`` to first order (px^2): the residual left
        where the fit cannot absorb the errors (``PoseFit.residual_expected``).
    """
    full = observe_jacobian(_states(omega, t, points), camera)
    G = full[:, :, :6]
    N = G.shape[0]
    Sigma = _pixel_error_cov(G, full, R, sender_cov, hold_cov, holds)
    Gs = G.reshape(2 * N, 6)
    A = Gs.T @ Gs
    try:
        A_inv = np.linalg.inv(A)
    except np.linalg.LinAlgError as err:
        raise InputError("init_observations: the pose is not observable from these observations") from err
    cov = A_inv @ (Gs.T @ Sigma @ Gs) @ A_inv
    residual_expected = float(np.trace(Sigma) - np.trace(Gs @ A_inv @ Gs.T @ Sigma))
    return 0.5 * (cov + cov.T), residual_expected


def inflate_covariance(cov: ArrayLike, cov_inflation: float, attitude_std_floor: float = 0.0) -> Array:
    """The prior pose covariance from the Gauss-Newton one: scale, then floor the attitude.

    Parameters
    ----------
    cov : array-like, shape (..., 6, 6)
        Gauss-Newton covariance of ``(omega, t)`` (rad^2, m^2).
    cov_inflation : float
        Scalar factor ``c > 0``.
    attitude_std_floor : float
        ``f >= 0`` (rad), added in quadrature to every attitude direction:
        ``Sigma = c Sigma_GN + blockdiag(f^2 I_3, 0)``, so no attitude direction has a standard
        deviation below ``f``.

    Returns
    -------
    ndarray, shape (..., 6, 6)
        Symmetric positive definite when ``cov`` is.
    """
    cov = np.array(cov, dtype=float)
    c = float(cov_inflation)
    f = float(attitude_std_floor)
    if not np.isfinite(c) or c <= 0.0:
        raise InputError(f"cov_inflation: must be a positive number, got {cov_inflation!r}")
    if not np.isfinite(f) or f < 0.0:
        raise InputError(f"attitude_std_floor: must be a non-negative number (rad), got {attitude_std_floor!r}")
    out = c * cov
    out[..., :3, :3] += f**2 * np.eye(3)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------


def _fit_inputs(
    waypoints: ArrayLike,
    observations: Sequence[ArrayLike | None],
    R: ArrayLike,
    cov_inflation: float | None,
    attitude_std_floor: float | None,
) -> tuple[Array, Array, Array, Array, float, float]:
    """Checked inputs of a pose fit: used indices, their waypoints and pixels, ``R``, inflation and floor."""
    w = _check_waypoints(waypoints, 2)
    R = _check_R(R)
    idx, pixels = _usable_observations(observations, w.shape[0])
    factor = DEFAULT_COV_INFLATION if cov_inflation is None else cov_inflation
    floor = ATTITUDE_STD_FLOOR if attitude_std_floor is None else attitude_std_floor
    inflate_covariance(np.eye(6), factor, floor)  # validates both before the work
    return idx, w[idx], pixels, R, factor, floor


def fit_pose(
    waypoints: ArrayLike,
    observations: Sequence[ArrayLike | None],
    camera: Camera,
    R: ArrayLike,
    *,
    cov_inflation: float | None = None,
    attitude_std_floor: float | None = None,
    sender_cov: ArrayLike | None = None,
    hold_cov: ArrayLike | None = None,
) -> PoseFit:
    """Receiver pose that best explains the observations of one class's waypoints (eq. 21).

    Parameters
    ----------
    waypoints : array-like, shape (n + 1, 3)
        The class's noiseless waypoints ``w[0..n]`` in the trajectory frame (m).
    observations : sequence of n + 1 entries, each ndarray (2,) or None
        Pixels ``z_k`` (px) taken while the sender was at ``w[k]``; ``None`` = not observed.
    camera : Camera
        Intrinsics and mounting.
    R : array-like, shape (2, 2)
        Pixel noise covariance (px^2); enters the covariance only, not the fit (eq. 21 is unweighted).
    cov_inflation : float, optional
        Factor on the Gauss-Newton covariance (:func:`inflate_covariance`); ``None`` uses
        :data:`DEFAULT_COV_INFLATION`.
    attitude_std_floor : float, optional
        Attitude standard-deviation floor (rad) of :func:`inflate_covariance`; ``None`` uses
        :data:`ATTITUDE_STD_FLOOR`. ``cov_inflation=1.0, attitude_std_floor=0.0`` gives the raw
        Gauss-Newton covariance.
    sender_cov : array-like, shape (3, 3), optional
        The sender's position error at each waypoint (m^2): its pixel effect is added to ``R``
        per view in the covariance (:func:`_gauss_newton_cov`); ``None``: the sender is exactly
        on its waypoints.
    hold_cov : array-like, shape (2, 6, 6) or (6, 6), optional
        How the receiver moves while it holds during the stationary execution (rad^2, m^2):
        ``(walk, jitter)``, a random walk per period ``P`` (view ``j`` is ``n + 1 - j`` periods
        before ``k = 0``, the pose the fit estimates) and an independent pose error at each
        capture (:func:`_gauss_newton_cov`); one matrix is a walk without jitter. ``None``: the
        receiver holds exactly (the paper's assumption).

    Returns
    -------
    PoseFit

    Raises
    ------
    InputError
        Fewer than 4 usable observations, malformed inputs, collinear waypoints, or no pose found.

    Notes
    -----
    With coplanar used waypoints IPPE gives two poses (the planar ambiguity: the plane's normal
    mirrored about the line of sight). Both are refined and the lower eq. 21 residual wins; the
    second candidate is kept only if it is lower by more than a relative ``1e-9``, so that two
    candidates converging to the same minimum count as the first.
    """
    idx, points, pixels, R, factor, attitude_std_floor = _fit_inputs(
        waypoints, observations, R, cov_inflation, attitude_std_floor
    )
    sender = _sender_cov(sender_cov)  # checked before the work
    hold = _hold_cov(hold_cov)
    holds = len(observations) - idx

    solver, candidates = _linear_candidates(points, pixels, camera)
    best: tuple[Array, Array, float, int] | None = None
    for i, (rvec, tvec) in enumerate(candidates):
        omega0, t0 = body_pose_from_camera_pose(rvec, tvec, camera)
        omega, t, cost = _levenberg_marquardt(omega0, t0, points, pixels, camera)
        if not np.isfinite(cost):
            continue
        if best is None or cost < best[2] * (1.0 - 1e-9) - 1e-12:
            best = (omega, t, cost, i)
    if best is None:
        raise InputError("init_observations: no pose puts every observed waypoint in front of the camera")
    omega, t, cost, i = best
    gn_cov, expected = _gauss_newton_cov(omega, t, points, camera, R, sender, hold, holds)
    cov = inflate_covariance(gn_cov, factor, attitude_std_floor)
    method = f"{solver}{'-alt' if i > 0 else ''}+lm"
    return PoseFit(omega=omega, t=t, cov=cov, residual_sq=cost, n_used=int(len(idx)), method=method,
                   residual_expected=expected)  # fmt: skip


def fit_pose_modes(
    waypoints: ArrayLike,
    observations: Sequence[ArrayLike | None],
    camera: Camera,
    R: ArrayLike,
    *,
    cov_inflation: float | None = None,
    attitude_std_floor: float | None = None,
    sender_cov: ArrayLike | None = None,
    hold_cov: ArrayLike | None = None,
) -> list[PoseFit]:
    """Every distinct local minimum of eq. 21 that the stationary execution leaves plausible, best first.

    Starts: the linear step's candidates (IPPE's two poses of the planar ambiguity, or SQPnP's)
    and, from the best refined one, the receiver moved round the vertical through the waypoints'
    centroid by each of :data:`MODE_START_YAWS` at the same distance and turned by the same yaw.
    Each start is refined by Levenberg-Marquardt; minima closer than :data:`MODE_ATTITUDE_TOL` and
    :data:`MODE_POSITION_TOL` are one. ``fit_pose_modes(...)[0]`` has the residual of
    :func:`fit_pose` or a lower one.

    Parameters and errors are those of :func:`fit_pose`.

    Returns
    -------
    list of PoseFit
        Sorted by residual; each with its own Gauss-Newton covariance (inflated as in
        :func:`fit_pose`).
    """
    idx, points, pixels, R, factor, attitude_std_floor = _fit_inputs(
        waypoints, observations, R, cov_inflation, attitude_std_floor
    )
    sender = _sender_cov(sender_cov)  # checked before the work
    hold = _hold_cov(hold_cov)
    holds = len(observations) - idx
    solver, candidates = _linear_candidates(points, pixels, camera)
    found: list[tuple[Array, Array, float, str]] = []

    def add(omega0: Array, t0: Array, method: str) -> None:
        omega, t, cost = _levenberg_marquardt(omega0, t0, points, pixels, camera)
        if not np.isfinite(cost):
            return
        for om, tt, _, _ in found:
            if rotation_angle_between(om, omega) < MODE_ATTITUDE_TOL and np.linalg.norm(tt - t) < MODE_POSITION_TOL:
                return
        found.append((omega, t, cost, method))

    for i, (rvec, tvec) in enumerate(candidates):
        add(*body_pose_from_camera_pose(rvec, tvec, camera), f"{solver}{'-alt' if i > 0 else ''}+lm")
    if not found:
        raise InputError("init_observations: no pose puts every observed waypoint in front of the camera")
    best = min(found, key=lambda f: f[2])
    centre = points.mean(axis=0)
    for yaw in MODE_START_YAWS:
        Rz = so3_exp(np.array([0.0, 0.0, yaw]))
        t0 = centre + Rz @ (best[1] - centre)
        add(rotvec_compose(np.array([0.0, 0.0, yaw]), best[0]), t0, f"yaw{math.degrees(yaw):+.0f}+lm")
    fits = []
    for omega, t, cost, method in sorted(found, key=lambda f: f[2]):
        try:
            gn_cov, expected = _gauss_newton_cov(omega, t, points, camera, R, sender, hold, holds)
        except InputError:
            continue  # a degenerate minimum (pose not observable there) is no component
        cov = inflate_covariance(gn_cov, factor, attitude_std_floor)
        fits.append(PoseFit(omega=omega, t=t, cov=cov, residual_sq=cost, n_used=int(len(idx)), method=method,
                            residual_expected=expected))  # fmt: skip
    if not fits:
        raise InputError("init_observations: the pose is not observable from these observations")
    return fits


def initialise_belief(
    waypoints: ArrayLike,
    observations: Sequence[ArrayLike | None],
    camera: Camera,
    R: ArrayLike,
    Q: ArrayLike,
    sigma: float | None = None,
    cov_inflation: float | None = None,
    *,
    attitude_std_floor: float | None = None,
    class_names: Sequence[str] | None = None,
    modes: int = 1,
    sender_noise: bool = True,
    hold_cov: ArrayLike | None = None,
    reject_false_detection: bool = True,
    min_span_px: float = MIN_SPAN_PX,
) -> GaussianMixtureBelief:
    """Prior belief of Sec. IV-B from one stationary execution, ``k = 0``.

    Parameters
    ----------
    waypoints : array-like, shape (M, n + 1, 3)
        Codebook waypoints (m); every class starts at the shared ``w[:, 0]``.
    observations : sequence of n + 1 entries, each ndarray (2,) or None
        The stationary execution's pixels (px).
    camera : Camera
    R : array-like, shape (2, 2)
        Pixel noise (px^2).
    Q : array-like, shape (9, 9)
        Process noise; its sender block ``Q[6:9, 6:9]`` is the prior covariance of ``x``.
    sigma : float, optional
        The ``sigma`` of eq. 22 (px). ``None`` (default): the pixel noise the residuals actually
        have under the declared ``R``, ``Q`` and ``hold_cov`` (:func:`noise_sigma`), so that the
        weights are the likelihood of the stationary execution; the paper uses 100
        (:data:`~fg_motioncomm.scenario.INIT_SIGMA`), which leaves the prior nearly flat.
    cov_inflation, attitude_std_floor : float, optional
        See :func:`fit_pose`.
    class_names : sequence of str, optional
        The classes' names, for messages (``codebook.classes.<name>: ...``; ``waypoints[m]`` without).
    modes : int
        Most components per class. ``1`` (default): the paper's prior, one Gaussian per class at
        eq. 21's best minimum. ``> 1``: the plausible local minima of :func:`fit_pose_modes`
        (up to ``modes``) are components of their class, weighted by their Laplace evidence
        ``exp(-residual_j / (2 sigma^2)) det(Sigma_j)^(1/2)``: the class's weight is the sum over
        all its minima (the marginal likelihood of the stationary execution under the class, to
        second order about each minimum), its components share it in proportion to their own;
        minima below :data:`MODE_MIN_RELATIVE_WEIGHT` of their class's best are dropped.
    sender_noise : bool
        ``True`` (default): each view's pixel noise in the pose covariance is ``R`` plus the
        projection of the sender's position error ``Q[6:9, 6:9]`` at that waypoint (the sender
        is where its controller put it, ``fit_pose``'s ``sender_cov``); ``False``: ``R`` alone,
        the paper's (with ``cov_inflation=4.5``, the inflation measured for it, the prior of
        the releases before this one).
    hold_cov : array-like, shape (2, 6, 6) or (6, 6), optional
        The receiver's motion while it holds during the stationary execution, ``(walk,
        jitter)`` (rad^2, m^2; :func:`fit_pose`); ``None`` (default): it holds exactly, the paper's
        assumption and the model world's truth. The physics world declares its measured drift
        (``sim.world.PHYSICS_Q_HOLD``).
    reject_false_detection : bool
        ``True`` (default): a view that no class's pose can explain under the declared noise is
        left out of every class's fit (:func:`find_false_detection`; at most one) with
        ``modes = 1``; with ``modes > 1`` the prior is a mixture over which views are false (up to
        :data:`MAX_FALSE_DETECTIONS`, each set weighed by its evidence, :func:`_multimodal_belief`),
        and views that no pose explains even so are refused. Neither triggers on views that a class
        explains, so without false detections (the model world) the prior is unchanged.
    min_span_px : float
        Smallest span (px) of the observed views accepted (:data:`MIN_SPAN_PX`; 0 = any).

    Returns
    -------
    GaussianMixtureBelief
        With ``modes = 1``: ``mean[m] = (omega_m, t_m, w_m[0])``, ``cov[m] = blockdiag(PoseFit.cov,
        Q[6:9, 6:9])``, ``log_weights[m] = -residual_m / (2 sigma^2)`` normalised (eq. 22), ``k = 0``;
        with ``modes > 1`` such components, several per class, ``classes`` telling whose, and each
        class weighted by its Laplace evidence (the sum over its minima ``j`` of
        ``exp(-residual_j / (2 sigma^2)) det(Sigma_j)^(1/2)``, eq. 22 with the volume of each basin).

    Raises
    ------
    InputError
        As :func:`fit_pose` (the message names the class once), or bad ``Q`` / ``sigma``, or views
        spanning less than ``min_span_px``, or (``modes > 1``) more false detections than can be
        left out.

    Notes
    -----
    The sender block is ``Q_x``: at ``k = 0`` the sender is at ``w[0]`` up to one draw of the
    sender's transition noise, independent of the receiver pose, so the pose/sender
    cross-covariance is zero.
    """
    W = _check_waypoints(waypoints, 3)
    try:
        Q = np.array(Q, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"Q: expected a 9x9 matrix of numbers, got {Q!r}") from err
    if Q.shape != (9, 9) or not np.all(np.isfinite(Q)):
        raise InputError(f"Q: expected a finite 9x9 matrix, got shape {Q.shape}")
    Qx = 0.5 * (Q[6:9, 6:9] + Q[6:9, 6:9].T)
    if np.linalg.eigvalsh(Qx)[0] <= 0.0:
        raise InputError(f"Q: the sender block Q[6:9, 6:9] must be positive definite, got {Qx.tolist()}")
    if sigma is not None:
        try:
            sigma = float(sigma)
        except (TypeError, ValueError) as err:
            raise InputError(f"sigma: expected a positive number (px), got {sigma!r}") from err
        if not np.isfinite(sigma) or sigma <= 0.0:
            raise InputError(f"sigma: expected a positive number (px), got {sigma!r}")

    if int(modes) != modes or modes < 1:
        raise InputError(f"modes: must be a whole number >= 1, got {modes!r}")
    _, pixels = _usable_observations(observations, W.shape[1])  # the same for every class: one clear message
    hold = _hold_cov(hold_cov)
    if not (math.isfinite(float(min_span_px)) and min_span_px >= 0.0):
        raise InputError(f"min_span_px: expected a number >= 0 (px), got {min_span_px!r}")
    _check_span(pixels, float(min_span_px))
    if modes > 1:
        max_false = 0
        if reject_false_detection:
            consistent = _consistency(W, observations, camera, R, Qx if sender_noise else None, hold) <= 1.0
            max_false = 0 if consistent else MAX_FALSE_DETECTIONS
        return _multimodal_belief(W, observations, camera, R, Qx, sigma, cov_inflation, attitude_std_floor,
                                  class_names, int(modes), sender_noise, hold, max_false)  # fmt: skip
    if reject_false_detection:
        j = find_false_detection(W, observations, camera, R, Qx if sender_noise else None, hold)
        if j is not None:
            observations = [None if i == j else z for i, z in enumerate(observations)]
    M = W.shape[0]
    mean = np.zeros((M, 9))
    cov = np.zeros((M, 9, 9))
    log_w = np.zeros(M)
    failed: dict[int, str] = {}
    fits: dict[int, PoseFit] = {}
    for m in range(M):
        fit = _fit_class(
            fit_pose, W, m, observations, camera, R, cov_inflation, attitude_std_floor, class_names, failed,
            Qx if sender_noise else None, hold,
        )  # fmt: skip
        if fit is not None:
            fits[m] = fit
    if len(failed) == M:
        raise _no_class_fits(failed[0], observations)
    if sigma is None:
        sigma = noise_sigma(list(fits.values()))
    for m, fit in fits.items():
        mean[m] = np.concatenate([fit.omega, fit.t, W[m, 0]])
        cov[m, :6, :6] = fit.cov
        cov[m, 6:, 6:] = Qx
        cov[m] = 0.5 * (cov[m] + cov[m].T)
        log_w[m] = -fit.residual_sq / (2.0 * sigma**2)
    if failed:
        best = max((m for m in range(M) if m not in failed), key=lambda m: log_w[m])
        for m in failed:
            # Placeholder state (the best class's pose, the class's own first waypoint) with
            # weight exactly 0: log-space arithmetic keeps it at 0, it never wins the MAP.
            mean[m] = np.concatenate([mean[best, :6], W[m, 0]])
            cov[m] = cov[best]
            log_w[m] = -np.inf
    return GaussianMixtureBelief(mean, cov, normalize_log_weights(log_w), k=0)


def _no_class_fits(reason: str, observations: Sequence[ArrayLike | None]) -> InputError:
    """The one-line error for a stationary execution that no class explains (names the views)."""
    seen = sum(z is not None for z in observations)
    why = reason.removeprefix("init_observations: ")
    return InputError(
        f"init_observations: no class fits the stationary execution's {seen} observed views ({why}); "
        "false detections among them (clutter taken for the sender) can leave no pose that explains them"
    )


def _chi2_quantile(p: float, dof: int) -> float:
    """Chi-square quantile for an even ``dof`` (``2 N - 6`` always is): bisection on the exact cdf.

    For ``dof = 2 k`` the cdf is ``1 - exp(-x / 2) sum_{i < k} (x / 2)^i / i!``.
    """
    k = dof // 2

    def cdf(x: float) -> float:
        term, total = 1.0, 1.0
        for i in range(1, k):
            term *= 0.5 * x / i
            total += term
        return 1.0 - math.exp(-0.5 * x) * total

    lo, hi = 0.0, 10.0 * dof + 50.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
    return 0.5 * (lo + hi)


def _fit_consistency(f: PoseFit) -> float:
    """``residual / (residual_expected q / dof)`` of one fit (:func:`_consistency`'s per-class figure)."""
    dof = max(2 * f.n_used - 6, 2)
    return f.residual_sq / (max(f.residual_expected, 1e-12) * _chi2_quantile(FALSE_DETECTION_PROBABILITY, dof) / dof)


def _consistency(
    W: Array, observations: Sequence[ArrayLike | None], camera: Camera, R: ArrayLike,
    sender_cov: Array | None, hold_cov: Array | None,
) -> float:  # fmt: skip
    """The smallest over the classes of ``residual / (residual_expected q / dof)``; ``inf`` if none fits.

    ``q`` is the chi-square quantile at :data:`FALSE_DETECTION_PROBABILITY` of ``dof = 2 N - 6``:
    a value above 1 says that no class's best pose explains the views under the declared noise.
    """
    best = math.inf
    for m in range(W.shape[0]):
        try:
            f = fit_pose(W[m], observations, camera, R, sender_cov=sender_cov, hold_cov=hold_cov)
        except InputError:  # no pose, or a class the main fit refuses (and names) afterwards
            continue
        best = min(best, _fit_consistency(f))
    return best


def _check_span(pix: Array, min_span_px: float) -> None:
    """Refuse a stationary execution whose detections ``pix`` (N, 2) span less than ``min_span_px`` (px)."""
    span = max(float(np.linalg.norm(pix[a] - pix[b])) for a in range(len(pix)) for b in range(a + 1, len(pix)))
    if span < min_span_px:
        raise InputError(
            f"init_observations: the {len(pix)} observed views stay within {span:.0f} px of one another "
            f"(min_span_px = {min_span_px:g}): a static object taken for the sender, or a sender too far "
            "away to tell its classes apart"
        )


def find_false_detection(
    waypoints: ArrayLike,
    observations: Sequence[ArrayLike | None],
    camera: Camera,
    R: ArrayLike,
    sender_cov: ArrayLike | None = None,
    hold_cov: ArrayLike | None = None,
) -> int | None:
    """The view of the stationary execution that no class can explain, if there is one.

    A detector's false detection (clutter, a reflection) in the stationary execution bends every
    class's fit (eq. 21 is unweighted least squares), and eq. 22 then weighs the classes by how
    well they absorb it: a prior certain of a wrong class. The view is found by consistency with
    the declared noise: if every class's best-pose residual is above the chi-square quantile at
    :data:`FALSE_DETECTION_PROBABILITY` of its ``2 N - 6`` degrees of freedom (scaled by its
    ``residual_expected``), or no class fits at all, each view is left out in turn, and the one
    whose removal makes some class consistent (the most consistent, if several do) is the false
    detection. Views that one class explains are never removed: they are evidence, not clutter.

    Parameters
    ----------
    waypoints : array-like, shape (M, n + 1, 3)
    observations : sequence of n + 1 entries, each ndarray (2,) or None
    camera : Camera
    R : array-like, shape (2, 2)
    sender_cov, hold_cov : optional
        As for :func:`fit_pose`.

    Returns
    -------
    int or None
        Index of the view to leave out (at most one), ``None`` when the views are consistent, too
        few to leave one out, or no single removal makes them so.
    """
    W = _check_waypoints(waypoints, 3)
    sender, hold = _sender_cov(sender_cov), _hold_cov(hold_cov)
    used, _ = _usable_observations(observations, W.shape[1])
    if len(used) <= MIN_OBSERVATIONS or _consistency(W, observations, camera, R, sender, hold) <= 1.0:
        return None
    best: tuple[float, int] | None = None
    for j in used:
        left = [None if i == j else z for i, z in enumerate(observations)]
        c = _consistency(W, left, camera, R, sender, hold)
        if c <= 1.0 and (best is None or c < best[0]):
            best = (c, int(j))
    return None if best is None else best[1]


def noise_sigma(fits: Sequence[PoseFit]) -> float:
    """The ``sigma`` of eq. 22 that the declared noise gives the residuals (px).

    ``sigma^2`` is the mean over the classes' fits of ``residual_expected / (2 n_used - 6)``:
    the residual per degree of freedom that the true class leaves, to first order, under the
    pixel noise ``R``, the sender's position error and the receiver's hold (``PoseFit``). With
    it, eq. 22's ``exp(-residual / (2 sigma^2))`` is the likelihood of the stationary execution
    under each class's best pose instead of the paper's nearly flat ``sigma = 100`` px.
    One ``sigma`` for all classes, so that the weights compare residuals alone, as eq. 22 does.

    Parameters
    ----------
    fits : sequence of PoseFit
        One fit per class that fits (at least one).

    Returns
    -------
    float
        ``sigma`` (px), positive.
    """
    per_dof = [f.residual_expected / max(2 * f.n_used - 6, 1) for f in fits]
    return float(math.sqrt(max(float(np.mean(per_dof)), 1e-12)))


def _fit_class(
    fitter: Callable[..., Any],
    W: Array,
    m: int,
    observations: Sequence[ArrayLike | None],
    camera: Camera,
    R: ArrayLike,
    cov_inflation: float | None,
    attitude_std_floor: float | None,
    class_names: Sequence[str] | None,
    failed: dict[int, str],
    sender_cov: Array | None = None,
    hold_cov: Array | None = None,
) -> Any:
    """``fitter`` (:func:`fit_pose` or :func:`fit_pose_modes`) on class ``m``, or ``None`` if no pose fits it.

    A class whose waypoints no pose can put in front of the camera cannot have produced these
    observations: its likelihood is zero (recorded in ``failed[m]``), not a user error. Any other
    refusal is the user's and names the class once.
    """
    try:
        return fitter(
            W[m], observations, camera, R, cov_inflation=cov_inflation, attitude_std_floor=attitude_std_floor,
            sender_cov=sender_cov, hold_cov=hold_cov,
        )  # fmt: skip
    except InputError as err:
        if "in front of the camera" not in str(err):
            where = f"waypoints[{m}]" if class_names is None else f"codebook.classes.{class_names[m]}"
            raise InputError(f"{where}: {str(err).removeprefix('waypoints: ')}") from err
        failed[m] = str(err)
        return None


def _multimodal_belief(
    W: Array,
    observations: Sequence[ArrayLike | None],
    camera: Camera,
    R: ArrayLike,
    Qx: Array,
    sigma: float | None,
    cov_inflation: float | None,
    attitude_std_floor: float | None,
    class_names: Sequence[str] | None,
    modes: int,
    sender_noise: bool,
    hold: Array | None = None,
    max_false: int = 0,
) -> GaussianMixtureBelief:
    """The prior of :func:`initialise_belief` with up to ``modes`` components per class.

    ``max_false > 0``: the views are a mixture over which of them are false detections. Every
    set ``F`` of at most ``max_false`` views (leaving at least :data:`MIN_OBSERVATIONS`) is fitted
    without them, and a minimum's log evidence is its Laplace evidence on the kept views
    ``-residual / (2 sigma^2) + log det(Sigma)^(1/2) - N_kept log(2 pi sigma^2)`` plus
    ``N_kept log(1 - rho) + |F| log(rho / (W H))`` (:data:`FALSE_DETECTION_RATE` ``rho``, the
    estimators' clutter density for each view left out). A class's weight sums its minima over all
    sets; its components are its best minima over all sets, distinct poses only. If no minimum of
    any set is consistent with the declared noise (:func:`_fit_consistency` above 1), there are more
    false detections than can be left out and the views are refused. With
    ``max_false = 0`` the terms beyond the Laplace evidence are one constant, and the weights are
    those of the views as they are.
    """
    used = [j for j, z in enumerate(observations) if z is not None]
    variants: list[tuple[list[ArrayLike | None], int]] = [(list(observations), 0)]
    for k in range(1, max_false + 1):
        if len(used) - k < MIN_OBSERVATIONS:
            break
        for out in itertools.combinations(used, k):
            variants.append(([None if j in out else z for j, z in enumerate(observations)], k))
    failed: dict[int, str] = {}
    per_class: dict[int, list[tuple[PoseFit, int]]] = {}
    for obs, k in variants:
        for m in range(W.shape[0]):
            fits = _fit_class(
                fit_pose_modes, W, m, obs, camera, R, cov_inflation, attitude_std_floor, class_names, failed,
                Qx if sender_noise else None, hold,
            )  # fmt: skip
            if fits is not None:  # no pose fits: the class gets no component (probability 0)
                per_class.setdefault(m, []).extend((f, k) for f in fits)
    if not per_class:
        raise _no_class_fits(next(iter(failed.values())), observations)
    if max_false and min(_fit_consistency(f) for fits in per_class.values() for f, _ in fits) > 1.0:
        # more false detections than can be left out (a static object in three views of six, say):
        # a prior from bent fits would be a confident wrong one
        raise _no_class_fits(
            f"init_observations: no pose explains them under the declared noise, even with {max_false} of them "
            "left out", observations,
        )  # fmt: skip
    if sigma is None:
        full = [fits[0][0] for fits in per_class.values() if fits[0][1] == 0]
        sigma = noise_sigma(full or [min(f, key=lambda fk: fk[0].residual_sq)[0] for f in per_class.values()])
    log_clutter = math.log(FALSE_DETECTION_RATE / (camera.width * camera.height))
    log_kept = math.log1p(-FALSE_DETECTION_RATE) - math.log(2.0 * math.pi * sigma**2)
    means, covs, log_w, classes = [], [], [], []
    for m, fits in per_class.items():
        # the class's weight is its evidence summed over its minima (and sets); its kept minima share it
        rel = np.array([
            -f.residual_sq / (2.0 * sigma**2) + 0.5 * np.linalg.slogdet(f.cov)[1]
            + (f.n_used * log_kept + k * log_clutter if max_false else 0.0)
            for f, k in fits
        ])  # fmt: skip
        keep: list[int] = []
        for j in np.argsort(-rel, kind="stable"):
            if len(keep) == modes or rel[j] < rel.max() + math.log(MODE_MIN_RELATIVE_WEIGHT):
                break
            f = fits[j][0]
            if any(
                rotation_angle_between(fits[i][0].omega, f.omega) < MODE_ATTITUDE_TOL
                and np.linalg.norm(fits[i][0].t - f.t) < MODE_POSITION_TOL
                for i in keep
            ):
                continue  # the same pose from another set of views: counted in the weight, one component
            keep.append(int(j))
        share = normalize_log_weights(rel[keep])
        class_lw = float(np.logaddexp.reduce(rel))
        for j, sh in zip(keep, share, strict=True):
            f = fits[j][0]
            c = np.zeros((9, 9))
            c[:6, :6] = f.cov
            c[6:, 6:] = Qx
            means.append(np.concatenate([f.omega, f.t, W[m, 0]]))
            covs.append(0.5 * (c + c.T))
            log_w.append(class_lw + sh)
            classes.append(m)
    return GaussianMixtureBelief(
        np.array(means), np.array(covs), normalize_log_weights(np.array(log_w)), k=0,
        classes=np.array(classes), n_classes=W.shape[0],
    )  # fmt: skip
