"""Independent reference implementation of the paper's Algorithm 1 (multi-hypothesis EKF).

Written from the paper (Sec. II, eqs. 1-10; Sec. III, eqs. 11-20 and Algorithm 1) and from
``CONVENTIONS.md`` ("Frames and state", "Episode log") only, in plain numpy. Nothing of
``fg_motioncomm`` is imported: the SO(3) maps, the motion and camera models, their Jacobians,
the Kalman update and the reading of a ``fgmc-episode/1`` object are all written out here, so
that ``tests/test_paper_decoder.py`` can hold the library's EKF against them.

One Gaussian per class ``m`` over the joint state ``s = (omega[3], t[3], x[3])`` (rad, m, m):

- **prediction** (lines 2-4): ``g(s, u, m)`` is eq. 2 ``t' = t + Exp(omega) u_trans``, eq. 5
  ``Exp(omega') = Exp(omega) Exp(u_rot)`` with ``omega' = Log(.)`` the principal rotation vector
  (norm in ``[0, pi]``), and the sender transition ``x' = x + w_m[j(k+1)] - w_m[j(k)]`` with the
  schedule ``j = 0, 1, ..., n, 1, ..., n, ...`` (Sec. II-D). ``F = dg/ds`` (eq. 16) is analytic:
  ``d omega'/d omega = J_r(omega')^-1 Exp(u_rot)^T J_r(omega)`` (the first-order Jacobian of the
  composition in the angle-axis chart, from ``Exp(omega + d) = Exp(omega) Exp(J_r(omega) d)``),
  ``d t'/d omega = -Exp(omega) [u_trans]_x J_r(omega)``, identity elsewhere on the diagonal.
  ``Sigma_bar = F Sigma F^T + Q``.
- **update** (lines 5-9): the pinhole ``h(s)`` of eqs. 6-9,
  ``p_cam = R_cb^T (Exp(omega)^T (x - t)) - R_cb^T t_cb``, ``z = (K p_cam)[:2] / (K p_cam)[2]``;
  ``G = dh/ds`` (eq. 17) analytic; ``H = R + G Sigma_bar G^T``; Kalman gain; the covariance in
  Joseph form ``(I - K G) Sigma_bar (I - K G)^T + K R K^T`` (algebraically line 9).
- **weights** (line 10, eq. 15): ``log phi += log N(z; h(mu_bar), H)``, then normalised in log
  space (line 12).
- ``z is None`` (no detection): prediction only, weights unchanged. The paper's Algorithm 1 has
  no other case: every hypothesis takes every detection with eq. 15, whatever depth or pixel it
  predicts for the sender (the paper never discusses a sender predicted behind the camera). The
  oracle follows the paper there and reports each hypothesis' predicted depth and pixel
  (:class:`StepRecord`) so that a caller can tell when a comparison leaves that domain.
- **chart**: after an update an attitude of norm ``> pi`` is re-expressed as the principal
  rotation vector of the same rotation, the covariance carried by the chart Jacobian
  ``J_r(omega_wrapped)^-1 J_r(omega)``. This is a change of coordinates only: the next
  prediction is the same either way (``F_wrapped J = F``), it only keeps the reported mean in the
  ``norm <= pi`` range that ``CONVENTIONS.md``'s angle-axis describes (``wrap=False`` skips it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LOG_2PI = math.log(2.0 * math.pi)
_SMALL = 1e-5  # rad: below it the SO(3) coefficients use their Taylor series


# ----------------------------------------------------------------------------------------------
# SO(3): eqs. 3-4 and the right Jacobian of the exponential
# ----------------------------------------------------------------------------------------------


def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix ``[v]_x`` of eq. 3.

    Parameters
    ----------
    v : ndarray, shape (3,)

    Returns
    -------
    ndarray, shape (3, 3)
        ``[v]_x``, with ``[v]_x a = v x a``.
    """
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector, Rodrigues' formula (eq. 4).

    Parameters
    ----------
    w : ndarray, shape (3,)
        Angle-axis (rad).

    Returns
    -------
    ndarray, shape (3, 3)
        ``I + sin(th)/th [w]_x + (1 - cos th)/th^2 [w]_x^2``, ``th = |w|``.
    """
    th = float(np.linalg.norm(w))
    W = hat(w)
    if th < _SMALL:
        a, b = 1.0 - th * th / 6.0, 0.5 - th * th / 24.0
    else:
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / (th * th)
    return np.eye(3) + a * W + b * (W @ W)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Principal rotation vector of a rotation matrix (inverse of eq. 4, norm in ``[0, pi]``).

    Through the unit quaternion (Shepperd's choice of the largest pivot, so it is accurate at any
    angle, including near ``pi``), with the scalar part made non-negative.

    Parameters
    ----------
    R : ndarray, shape (3, 3)
        Rotation matrix.

    Returns
    -------
    ndarray, shape (3,)
        ``w`` with ``exp_so3(w) = R`` and ``|w| <= pi`` (rad).
    """
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    pivots = (tr, R[0, 0], R[1, 1], R[2, 2])
    i = int(np.argmax(pivots))
    if i == 0:
        r = math.sqrt(1.0 + tr) * 2.0
        q = np.array([0.25 * r, (R[2, 1] - R[1, 2]) / r, (R[0, 2] - R[2, 0]) / r, (R[1, 0] - R[0, 1]) / r])
    elif i == 1:
        r = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2.0
        q = np.array([(R[2, 1] - R[1, 2]) / r, 0.25 * r, (R[0, 1] + R[1, 0]) / r, (R[0, 2] + R[2, 0]) / r])
    elif i == 2:
        r = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2.0
        q = np.array([(R[0, 2] - R[2, 0]) / r, (R[0, 1] + R[1, 0]) / r, 0.25 * r, (R[1, 2] + R[2, 1]) / r])
    else:
        r = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2.0
        q = np.array([(R[1, 0] - R[0, 1]) / r, (R[0, 2] + R[2, 0]) / r, (R[1, 2] + R[2, 1]) / r, 0.25 * r])
    if q[0] < 0.0:
        q = -q
    q = q / np.linalg.norm(q)
    nv = float(np.linalg.norm(q[1:]))
    if nv < 1e-15:
        return 2.0 * q[1:] / q[0]
    return (2.0 * math.atan2(nv, q[0]) / nv) * q[1:]


def right_jacobian(w: np.ndarray) -> np.ndarray:
    """Right Jacobian of the exponential, ``Exp(w + d) = Exp(w) Exp(J_r(w) d) + O(d^2)``.

    Parameters
    ----------
    w : ndarray, shape (3,)
        Angle-axis (rad).

    Returns
    -------
    ndarray, shape (3, 3)
        ``I - (1 - cos th)/th^2 [w]_x + (th - sin th)/th^3 [w]_x^2``.
    """
    th = float(np.linalg.norm(w))
    W = hat(w)
    if th < _SMALL:
        b, c = 0.5 - th * th / 24.0, 1.0 / 6.0 - th * th / 120.0
    else:
        b, c = (1.0 - math.cos(th)) / (th * th), (th - math.sin(th)) / (th**3)
    return np.eye(3) - b * W + c * (W @ W)


def right_jacobian_inv(w: np.ndarray) -> np.ndarray:
    """Inverse of :func:`right_jacobian` in closed form (valid for ``|w| < 2 pi``).

    Parameters
    ----------
    w : ndarray, shape (3,)
        Angle-axis (rad).

    Returns
    -------
    ndarray, shape (3, 3)
        ``I + 1/2 [w]_x + (1/th^2 - (1 + cos th) / (2 th sin th)) [w]_x^2``.
    """
    th = float(np.linalg.norm(w))
    W = hat(w)
    if th < _SMALL:
        d = 1.0 / 12.0 + th * th / 720.0
    else:
        d = 1.0 / (th * th) - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
    return np.eye(3) + 0.5 * W + d * (W @ W)


# ----------------------------------------------------------------------------------------------
# Models: receiver (eqs. 2, 5), sender schedule (Sec. II-A, II-D), camera (eqs. 6-9)
# ----------------------------------------------------------------------------------------------


def schedule_index(k: int, n: int) -> int:
    """Waypoint index ``j(k)``: 0, 1, ..., n, 1, ..., n, ... (``CONVENTIONS.md``, Sec. II-D).

    Parameters
    ----------
    k : int
        Step count, ``k >= 0`` (``k = 0``: the start of the episode, at waypoint 0).
    n : int
        Segments per execution (``n + 1`` waypoints per class).

    Returns
    -------
    int
        ``0`` at ``k = 0``; afterwards ``1 + (k - 1) mod n``.
    """
    if k == 0:
        return 0
    return 1 + (k - 1) % n


def motion(s: np.ndarray, u: np.ndarray, w_m: np.ndarray, k: int) -> np.ndarray:
    """Noise-free joint transition ``g_k(s, u, m)`` (eqs. 2, 5 and the sender's ``f_k``).

    Parameters
    ----------
    s : ndarray, shape (9,)
        ``(omega, t, x)`` at step ``k`` (rad, m, m).
    u : ndarray, shape (6,)
        ``(u_rot (rad), u_trans (m))`` in body axes.
    w_m : ndarray, shape (n + 1, 3)
        Class m's waypoints in the trajectory frame (m).
    k : int
        Step index: the sender moves from ``w_m[j(k)]`` to ``w_m[j(k + 1)]``.

    Returns
    -------
    ndarray, shape (9,)
        ``s_{k+1}`` without noise; ``omega'`` is the principal rotation vector.
    """
    n = w_m.shape[0] - 1
    R = exp_so3(s[0:3])
    out = np.empty(9)
    out[0:3] = log_so3(R @ exp_so3(u[0:3]))
    out[3:6] = s[3:6] + R @ u[3:6]
    out[6:9] = s[6:9] + (w_m[schedule_index(k + 1, n)] - w_m[schedule_index(k, n)])
    return out


def motion_jacobian(s: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``F = dg/ds`` at ``s`` (eq. 16), analytic.

    Parameters
    ----------
    s : ndarray, shape (9,)
    u : ndarray, shape (6,)

    Returns
    -------
    ndarray, shape (9, 9)
        Blocks ``d omega'/d omega = J_r(omega')^-1 Exp(u_rot)^T J_r(omega)``,
        ``d t'/d omega = -Exp(omega) [u_trans]_x J_r(omega)``, ``d t'/d t = I``,
        ``d x'/d x = I``; zero elsewhere.
    """
    w = s[0:3]
    R = exp_so3(w)
    Ru = exp_so3(u[0:3])
    w_next = log_so3(R @ Ru)
    Jr = right_jacobian(w)
    F = np.eye(9)
    F[0:3, 0:3] = right_jacobian_inv(w_next) @ Ru.T @ Jr
    F[3:6, 0:3] = -R @ hat(u[3:6]) @ Jr
    return F


@dataclass(frozen=True)
class PinholeCamera:
    """The receiver's pinhole camera (eqs. 6-9; frames of ``CONVENTIONS.md``).

    Parameters
    ----------
    K : ndarray, shape (3, 3)
        Intrinsics (px).
    R_cb : ndarray, shape (3, 3)
        Camera orientation in the body frame (``p_body = R_cb p_cam + t_cb``).
    t_cb : ndarray, shape (3,)
        Camera position in the body frame (m).
    width, height : int
        Image size (px).
    """

    K: np.ndarray
    R_cb: np.ndarray
    t_cb: np.ndarray
    width: int
    height: int

    def camera_point(self, s: np.ndarray) -> np.ndarray:
        """``p_cam = R_cb^T (Exp(omega)^T (x - t)) - R_cb^T t_cb`` (eqs. 8-9), shape (3,) (m)."""
        p_body = exp_so3(s[0:3]).T @ (s[6:9] - s[3:6])
        return self.R_cb.T @ p_body - self.R_cb.T @ self.t_cb

    def project(self, s: np.ndarray) -> tuple[np.ndarray, float]:
        """``h(s)`` (eq. 6) and the depth ``p_cam[2]`` of the sender.

        Parameters
        ----------
        s : ndarray, shape (9,)

        Returns
        -------
        z : ndarray, shape (2,)
            ``(K p_cam)[:2] / (K p_cam)[2]`` (px), computed whatever the sign of the depth.
        depth : float
            ``p_cam[2]`` (m); ``<= 0`` means the sender is behind the camera.
        """
        q = self.K @ self.camera_point(s)
        return q[0:2] / q[2], float(q[2])

    def jacobian(self, s: np.ndarray) -> np.ndarray:
        """``G = dh/ds`` at ``s`` (eq. 17), analytic.

        With ``p_b = Exp(omega)^T (x - t)``: ``dp_b/domega = [p_b]_x J_r(omega)``,
        ``dp_b/dt = -Exp(omega)^T``, ``dp_b/dx = Exp(omega)^T``; ``q = K R_cb^T (p_b - t_cb)``,
        ``dz/dq = [[1/q3, 0, -q1/q3^2], [0, 1/q3, -q2/q3^2]]``.

        Returns
        -------
        ndarray, shape (2, 9)
            px per rad (attitude columns) and px per m (position columns).
        """
        w = s[0:3]
        R = exp_so3(w)
        p_body = R.T @ (s[6:9] - s[3:6])
        A = self.K @ self.R_cb.T
        q = A @ (p_body - self.t_cb)
        dz_dq = np.array([[1.0 / q[2], 0.0, -q[0] / q[2] ** 2], [0.0, 1.0 / q[2], -q[1] / q[2] ** 2]])
        dz_dpb = dz_dq @ A
        G = np.empty((2, 9))
        G[:, 0:3] = dz_dpb @ hat(p_body) @ right_jacobian(w)
        G[:, 3:6] = -dz_dpb @ R.T
        G[:, 6:9] = dz_dpb @ R.T
        return G


def numerical_jacobian(f, s: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of ``f`` at ``s`` (a check of the analytic ones).

    Parameters
    ----------
    f : callable
        ``(9,) -> (p,)``.
    s : ndarray, shape (9,)
    eps : float
        Step (rad or m).

    Returns
    -------
    ndarray, shape (p, 9)
    """
    cols = []
    for i in range(s.size):
        d = np.zeros_like(s)
        d[i] = eps
        cols.append((np.asarray(f(s + d)) - np.asarray(f(s - d))) / (2.0 * eps))
    return np.stack(cols, axis=-1)


# ----------------------------------------------------------------------------------------------
# Algorithm 1
# ----------------------------------------------------------------------------------------------


def logsumexp(a: np.ndarray) -> float:
    """``log sum exp a`` without overflow, for the normalisation of line 12."""
    top = float(np.max(a))
    return top + math.log(float(np.sum(np.exp(a - top))))


def wrap_attitude(mean: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Re-express an attitude of norm ``> pi`` as the principal rotation vector of the same rotation.

    Parameters
    ----------
    mean : ndarray, shape (9,)
    cov : ndarray, shape (9, 9)

    Returns
    -------
    mean, cov
        Unchanged where ``|omega| <= pi``; else ``omega_w = Log(Exp(omega))`` and the covariance
        ``J cov J^T`` with ``J = diag(J_r(omega_w)^-1 J_r(omega), I, I)`` (the Jacobian of the
        change of chart, from ``Exp(omega_w + J d) = Exp(omega + d)`` to first order).
    """
    w = mean[0:3]
    if float(np.linalg.norm(w)) <= math.pi:
        return mean, cov
    w_wrapped = log_so3(exp_so3(w))
    J = np.eye(9)
    J[0:3, 0:3] = right_jacobian_inv(w_wrapped) @ right_jacobian(w)
    mean = mean.copy()
    mean[0:3] = w_wrapped
    cov = J @ cov @ J.T
    return mean, 0.5 * (cov + cov.T)


@dataclass(frozen=True)
class StepRecord:
    """What one step of Algorithm 1 did, per hypothesis.

    Attributes
    ----------
    mean : ndarray, shape (M, 9)
        ``mu_{k+1}`` (rad, m, m).
    cov : ndarray, shape (M, 9, 9)
        ``Sigma_{k+1}``.
    log_weights : ndarray, shape (M,)
        ``log phi_{k+1}``, normalised (``logsumexp = 0``).
    z_hat : ndarray, shape (M, 2)
        ``h(mu_bar_{k+1})`` (px).
    depth : ndarray, shape (M,)
        Camera depth of the predicted sender ``mu_bar`` (m).
    loglik : ndarray, shape (M,) or None
        ``log N(z; h(mu_bar), H)`` of eq. 15; ``None`` without an observation.
    """

    mean: np.ndarray
    cov: np.ndarray
    log_weights: np.ndarray
    z_hat: np.ndarray
    depth: np.ndarray
    loglik: np.ndarray | None


class Algorithm1:
    """The paper's multi-hypothesis EKF with one Gaussian per class (Algorithm 1).

    Parameters
    ----------
    waypoints : ndarray, shape (M, n + 1, 3)
        Codebook waypoints per class, trajectory frame (m).
    camera : PinholeCamera
    Q : ndarray, shape (9, 9)
        Process noise, additive on ``s`` (rad^2, m^2).
    R : ndarray, shape (2, 2)
        Pixel noise (px^2).
    mean : ndarray, shape (M, 9)
        Prior means ``mu_0^(m)``.
    cov : ndarray, shape (M, 9, 9)
        Prior covariances ``Sigma_0^(m)``.
    weights : ndarray, shape (M,)
        Prior class probabilities ``phi_0^(m)`` (normalised here).
    wrap : bool
        Keep attitudes principal after an update (:func:`wrap_attitude`).
    """

    def __init__(self, waypoints, camera, Q, R, mean, cov, weights, wrap: bool = True) -> None:
        self.waypoints = np.array(waypoints, dtype=float)
        self.camera = camera
        self.Q = np.array(Q, dtype=float)
        self.R = np.array(R, dtype=float)
        self.mean = np.array(mean, dtype=float)
        self.cov = np.array(cov, dtype=float)
        with np.errstate(divide="ignore"):
            lw = np.log(np.asarray(weights, dtype=float))
        self.log_weights = lw - logsumexp(lw)
        self.k = 0
        self.wrap = wrap

    @property
    def weights(self) -> np.ndarray:
        """Class probabilities ``phi_k``, shape (M,)."""
        return np.exp(self.log_weights)

    def step(self, u, z) -> StepRecord:
        """One pass of Algorithm 1: control ``u_k``, then observation ``z_{k+1}`` or ``None``.

        Parameters
        ----------
        u : array-like, shape (6,)
            ``(u_rot (rad), u_trans (m))``, body axes.
        z : array-like, shape (2,), or None
            Pixel detection taken after ``u`` (px); ``None``: not observed (prediction only,
            weights unchanged).

        Returns
        -------
        StepRecord
            The new belief (also kept in ``self``) and the step's predicted observations.
        """
        u = np.asarray(u, dtype=float)
        M = self.mean.shape[0]
        new_mean, new_cov = np.empty_like(self.mean), np.empty_like(self.cov)
        z_hat, depth, loglik = np.empty((M, 2)), np.empty(M), np.empty(M)
        for m in range(M):
            # lines 2-4: prediction (eqs. 2, 5, 16)
            F = motion_jacobian(self.mean[m], u)
            mu_bar = motion(self.mean[m], u, self.waypoints[m], self.k)
            P_bar = F @ self.cov[m] @ F.T + self.Q
            P_bar = 0.5 * (P_bar + P_bar.T)
            z_hat[m], depth[m] = self.camera.project(mu_bar)
            if z is None:
                new_mean[m], new_cov[m] = mu_bar, P_bar
                continue
            # lines 5-9: update (eqs. 6-9, 17), Joseph form
            G = self.camera.jacobian(mu_bar)
            H = self.R + G @ P_bar @ G.T
            H_inv = np.linalg.inv(H)
            Kg = P_bar @ G.T @ H_inv
            nu = np.asarray(z, dtype=float) - z_hat[m]
            mu = mu_bar + Kg @ nu
            A = np.eye(9) - Kg @ G
            P = A @ P_bar @ A.T + Kg @ self.R @ Kg.T
            P = 0.5 * (P + P.T)
            if self.wrap:
                mu, P = wrap_attitude(mu, P)
            new_mean[m], new_cov[m] = mu, P
            # line 10: eq. 15, log N(z; h(mu_bar), H)
            loglik[m] = -0.5 * (float(nu @ H_inv @ nu) + math.log(float(np.linalg.det(H)))) - LOG_2PI
        if z is not None:
            lw = self.log_weights + loglik
            self.log_weights = lw - logsumexp(lw)  # line 12
        self.mean, self.cov = new_mean, new_cov
        self.k += 1
        return StepRecord(
            new_mean.copy(), new_cov.copy(), self.log_weights.copy(), z_hat, depth, None if z is None else loglik
        )

    def run(self, controls, observations) -> list[StepRecord]:
        """Filter a whole episode: ``K`` controls and ``K`` observations (or ``None``).

        Returns
        -------
        list of StepRecord
            The belief after 1, ..., K steps.
        """
        return [self.step(u, z) for u, z in zip(controls, observations, strict=True)]


def from_episode_dict(d: dict) -> tuple[Algorithm1, np.ndarray, list]:
    """Algorithm 1 started at the prior of a parsed ``fgmc-episode/1`` object (``CONVENTIONS.md``).

    Parameters
    ----------
    d : dict
        The JSON object of an episode log; it must carry a ``prior``.

    Returns
    -------
    filter : Algorithm1
        At the log's prior; classes in the codebook's order.
    controls : ndarray, shape (K, 6)
        ``steps[k].u``.
    observations : list of (ndarray, shape (2,), or None)
        ``steps[k].z`` (px).
    """
    if d.get("format") != "fgmc-episode/1":
        raise ValueError(f"not a fgmc-episode/1 object: format {d.get('format')!r}")
    if "prior" not in d:
        raise ValueError("the log has no prior")
    classes = d["codebook"]["classes"]
    names = list(classes)
    waypoints = np.array([classes[c] for c in names], dtype=float)
    cam = d["camera"]
    camera = PinholeCamera(
        K=np.array(cam["K"], dtype=float),
        R_cb=np.array(cam["R_cb"], dtype=float),
        t_cb=np.array(cam["t_cb"], dtype=float),
        width=int(cam["width"]),
        height=int(cam["height"]),
    )
    prior = d["prior"]
    oracle = Algorithm1(
        waypoints,
        camera,
        d["noise"]["Q"],
        d["noise"]["R"],
        [prior["mean"][c] for c in names],
        [prior["cov"][c] for c in names],
        [prior["weights"][c] for c in names],
    )
    controls = np.array([step["u"] for step in d["steps"]], dtype=float).reshape(-1, 6)
    observations = [None if step["z"] is None else np.array(step["z"], dtype=float) for step in d["steps"]]
    return oracle, controls, observations
