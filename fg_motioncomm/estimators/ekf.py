"""Batched multi-hypothesis extended Kalman filter: Algorithm 1 of the paper (Sec. III-B).

All hypotheses are processed at once along a leading axis: means ``(M, 9)``, covariances
``(M, 9, 9)``, log-weights ``(M,)``. The covariance update is in Joseph form and re-symmetrised,
the class weights are updated in log space (line 10 of Algorithm 1 as an addition of the
innovation log-likelihood, eq. 15), and angle-axis attitudes are wrapped back to norm <= pi
with the covariance carried through the change of chart. A missing observation (``None``) is
a prediction only.

Hypotheses whose predicted sender lies behind their camera cannot explain a detection: they
are predicted only and receive the clutter log-likelihood (a false detection uniformly spread
over the image, see :attr:`MultiHypothesisEKF.clutter_loglik`) instead of eq. 15.

**Outliers** (``outlier_gate``, on by default): a detection that a hypothesis explains less
well than clutter, ``N(z; h(mu_bar), H) < exp(clutter_loglik)``, is treated by that hypothesis
as clutter in the same way: no update of its mean and covariance, log-likelihood
``clutter_loglik`` (or the Student-t weight below, where that is larger). This is the
max-mixture of the sender's Gaussian and a uniform clutter density (:func:`gate_outliers`), a
chi-square gate on the normalised innovation
``nu^T H^-1 nu > -2 clutter_loglik - log det(2 pi H)`` (for the default clutter density and
``H = diag(100, 100)`` px^2: 25.1, a 2-dof tail probability of 3.5e-6). A detection far from
every hypothesis leaves the weights unchanged; none can be pushed down by more than
``clutter_loglik`` against the best one by a single false detection.

**Weights** (``innovation_dof``, default :data:`~fg_motioncomm.scenario.INNOVATION_DOF`): a
hypothesis scores the detection with the Student-t density of the innovation,
``log t_nu(z; h(mu_bar), H) = -log 2 pi - 1/2 log det H - (nu + 2)/2 log(1 + nu^T H^-1 nu / nu)``
(:func:`innovation_loglik`), instead of eq. 15's Gaussian; the mean and covariance take the
Kalman update as before. The t is the Gaussian with its scale known only to within an
inverse-gamma factor: a linearised ``H`` is too narrow where ``h`` bends, and a 5-sigma
innovation then costs a class ``~ 3 log(1 + 25 / nu)`` nats instead of 12.5. ``None`` is eq. 15
itself (the paper's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators import _ekf_kernels as _k
from fg_motioncomm.geometry import Array, wrap_rotvec
from fg_motioncomm.models import (
    Camera,
    observe,
    observe_jacobian,
    paper_camera,
    sender_displacement,
    transition,
    transition_jacobian,
    waypoint_index,
)
from fg_motioncomm.models.camera import EXPLAIN_MARGIN
from fg_motioncomm.scenario import INNOVATION_DOF, paper_Q, paper_R

_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True)
class Prediction:
    """Predicted belief and predicted observation statistics of every hypothesis.

    Attributes
    ----------
    mean : ndarray, shape (M, 9)
        ``mu_bar`` (Algorithm 1, line 3).
    cov : ndarray, shape (M, 9, 9)
        ``Sigma_bar`` (line 4).
    z_hat : ndarray, shape (M, 2)
        ``h(mu_bar)`` (px).
    depth : ndarray, shape (M,)
        Camera depth of the predicted sender (m); ``<= min_depth`` means behind the camera.
    G : ndarray, shape (M, 2, 9)
        Observation Jacobian (line 5).
    S : ndarray, shape (M, 2, 2)
        Innovation covariance ``H = R + G Sigma_bar G^T`` (line 6).
    """

    mean: Array
    cov: Array
    z_hat: Array
    depth: Array
    G: Array
    S: Array


def empty_prediction(M: int) -> Prediction:
    """Uninitialised :class:`Prediction` arrays for ``M`` hypotheses (output of the compiled kernels)."""
    return Prediction(
        np.empty((M, 9)), np.empty((M, 9, 9)), np.empty((M, 2)), np.empty(M), np.empty((M, 2, 9)), np.empty((M, 2, 2))
    )


@dataclass(frozen=True, eq=False)
class MultiHypothesisEKF:
    """Algorithm 1 for a codebook, camera and noise model.

    Parameters
    ----------
    waypoints : ndarray, shape (M, n + 1, 3)
        Codebook waypoints of each class (m). A belief's component ``i`` moves with the
        waypoints of its class ``belief.classes[i]`` (with one component per class, component
        ``m`` is class ``m``).
    camera : Camera
    Q : ndarray, shape (9, 9)
        Process noise, additive on ``s = (omega, t, x)``.
    R : ndarray, shape (2, 2)
        Pixel noise (px^2).
    clutter_loglik : float, optional
        Log-density (per px^2) assigned to a detection by a hypothesis that puts the sender
        behind its camera, or that it gates out; default ``log(1e-3 / (width * height))``.
    outlier_gate : bool
        Treat a detection as clutter under every hypothesis that explains it less well than
        clutter (module docstring); default on.
    innovation_dof : float or None
        Degrees of freedom of the Student-t innovation density of the weights (module
        docstring); ``None`` = the Gaussian eq. 15.
    backend : {"numba", "numpy"}
        ``"numba"`` runs the compiled kernels of :mod:`._ekf_kernels` (the fast path used by
        planners); ``"numpy"`` the vectorised reference below. They agree to 1e-10.
    explain_margin : float or None
        How far off the image (in image sizes) a hypothesis may predict its sender and still be
        updated by a detection (:meth:`Camera.can_explain`); ``None`` =
        :data:`~fg_motioncomm.models.camera.EXPLAIN_MARGIN`, ``inf`` = any pixel in front of the
        camera (the planners' belief simulation, ``docs/planners.md``).
    """

    waypoints: Array
    camera: Camera = field(default_factory=paper_camera)
    Q: Array = field(default_factory=paper_Q)
    R: Array = field(default_factory=paper_R)
    clutter_loglik: float | None = None
    outlier_gate: bool = True
    innovation_dof: float | None = INNOVATION_DOF
    backend: str = "numba"
    explain_margin: float | None = None
    _displacements: Array = field(init=False, repr=False)
    _limits: Array = field(init=False, repr=False)
    _dof: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        w = np.array(self.waypoints, dtype=float)
        if w.ndim != 3 or w.shape[2] != 3 or w.shape[1] < 2:
            raise ValueError(f"waypoints: expected shape (M, n + 1, 3), got {w.shape}")
        n = w.shape[1] - 1
        # Displacement table indexed by the schedule position j(k) (period n for k >= 1).
        table = np.stack([sender_displacement(w, k) for k in range(n + 1)])
        for name, value in (("waypoints", w), ("_displacements", table)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        for name, shape in (("Q", (9, 9)), ("R", (2, 2))):
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {value.shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if self.backend not in ("numba", "numpy"):
            raise ValueError(f"backend: expected 'numba' or 'numpy', got {self.backend!r}")
        if self.explain_margin is not None and not float(self.explain_margin) > 0.0:
            raise ValueError(f"explain_margin: must be positive (image sizes) or None, got {self.explain_margin!r}")
        if self.clutter_loglik is None:
            object.__setattr__(self, "clutter_loglik", self.camera.clutter_log_density())
        object.__setattr__(self, "innovation_dof", check_innovation_dof(self.innovation_dof))
        cam = self.camera
        margin = EXPLAIN_MARGIN if self.explain_margin is None else float(self.explain_margin)
        limits = np.array([cam.min_depth, self.clutter_loglik, cam.width, cam.height, margin], dtype=float)
        limits.setflags(write=False)
        object.__setattr__(self, "_limits", limits)
        object.__setattr__(self, "_dof", kernel_dof(self.innovation_dof))

    @property
    def n_hypotheses(self) -> int:
        """Number of hypotheses ``M``."""
        return int(self.waypoints.shape[0])

    def displacement(self, k: int) -> Array:
        """Sender displacement of step ``k`` per hypothesis, shape (M, 3) (m)."""
        return self._displacements[waypoint_index(k, self.waypoints.shape[1] - 1)]

    def predict(
        self, belief: GaussianMixtureBelief, u: ArrayLike, receiver_noise: ArrayLike | None = None
    ) -> Prediction:
        """Lines 2-6 of Algorithm 1 for every hypothesis.

        Parameters
        ----------
        belief : GaussianMixtureBelief
            Belief after ``belief.k`` steps.
        u : array-like, shape (6,)
            Control ``(u_rot, u_trans)`` in body axes (rad, m).
        receiver_noise : array-like, shape (6, 6), optional
            This step's process noise of the receiver's ``(omega, t)`` (rad^2, m^2) in place of
            ``Q``'s receiver block (a step the receiver held, :func:`step_noise`); the sender's
            block stays ``Q``'s.
        """
        u = np.asarray(u, dtype=float)
        Q = self.Q if receiver_noise is None else step_noise(self.Q, receiver_noise)
        mean = belief.mean
        disp = self.displacement(belief.k)
        if not belief.one_per_class:  # components carry classes: each moves with its class's waypoints
            disp = np.ascontiguousarray(disp[belief.classes])
        if self.backend == "numba":
            return self._predict_numba(mean, belief.cov, u, disp, Q)
        F = transition_jacobian(mean, u)  # eq. 16
        mean_bar = transition(mean, u, disp)
        cov_bar = F @ belief.cov @ np.swapaxes(F, -1, -2) + Q
        cov_bar = 0.5 * (cov_bar + np.swapaxes(cov_bar, -1, -2))
        z_hat, depth = observe(mean_bar, self.camera)
        G = observe_jacobian(mean_bar, self.camera)  # eq. 17
        S = G @ cov_bar @ np.swapaxes(G, -1, -2) + self.R
        return Prediction(mean_bar, cov_bar, z_hat, depth, G, S)

    def _predict_numba(self, mean: Array, cov: Array, u: Array, disp: Array, Q: Array) -> Prediction:
        out = empty_prediction(mean.shape[0])
        cam = self.camera
        _k.predict_kernel(
            mean, cov, u, disp, Q, cam.K, cam.R_cb, cam.t_cb, self.R,
            out.mean, out.cov, out.z_hat, out.depth, out.G, out.S,
        )  # fmt: skip
        return out

    def step(
        self,
        belief: GaussianMixtureBelief,
        u: ArrayLike,
        z: ArrayLike | None,
        receiver_noise: ArrayLike | None = None,
    ) -> GaussianMixtureBelief:
        """One full step of Algorithm 1: apply ``u``, then take ``z`` (or ``None``).

        Parameters
        ----------
        belief : GaussianMixtureBelief
        u : array-like, shape (6,)
        z : array-like, shape (2,), or None
            Pixel observation taken after ``u`` was applied (px); ``None`` = not observed.
        receiver_noise : array-like, shape (6, 6), optional
            As for :meth:`predict`.

        Returns
        -------
        GaussianMixtureBelief
            Belief after ``belief.k + 1`` steps.
        """
        if self.backend == "numba" and z is not None:
            return self._step_numba(belief, u, z, receiver_noise)
        return self.update(belief, self.predict(belief, u, receiver_noise), z)

    def _step_args(
        self, belief: GaussianMixtureBelief, u: ArrayLike, z: ArrayLike, receiver_noise: ArrayLike | None
    ) -> tuple:
        """The arguments of ``_ekf_kernels.step_kernel`` for one step, its outputs freshly allocated (last three)."""
        u = np.asarray(u, dtype=float)
        z = np.asarray(z, dtype=float)
        if u.shape != (6,) or z.shape != (2,):
            raise ValueError(f"u, z: expected shapes (6,) and (2,), got {u.shape} and {z.shape}")
        if belief.n_classes > self._displacements.shape[1]:
            raise ValueError(f"belief: {belief.n_classes} classes, the codebook has {self._displacements.shape[1]}")
        Q = self.Q if receiver_noise is None else step_noise(self.Q, receiver_noise)
        M = belief.mean.shape[0]
        cam = self.camera
        return (
            belief.mean, belief.cov, belief.log_weights, u, self._displacements, belief.k, belief.classes, z, Q,
            cam.K, cam.R_cb, cam.t_cb, self.R, self._limits, self.outlier_gate, self._dof,
            np.empty((M, 9)), np.empty((M, 9, 9)), np.empty(M),
        )  # fmt: skip

    def _step_numba(
        self, belief: GaussianMixtureBelief, u: ArrayLike, z: ArrayLike, receiver_noise: ArrayLike | None
    ) -> GaussianMixtureBelief:
        """:meth:`step` with an observation as one compiled call (``_ekf_kernels.step_kernel``)."""
        args = self._step_args(belief, u, z, receiver_noise)
        _k.step_kernel(*args)
        mean, cov, log_w = args[-3:]
        return GaussianMixtureBelief.trusted(mean, cov, log_w, belief.k + 1, like=belief)

    def compiled_step_seconds(self, belief: GaussianMixtureBelief, u: ArrayLike, z: ArrayLike, reps: int) -> float:
        """Time (s) of one :meth:`step` with observation ``z`` repeated ``reps`` times inside compiled code.

        The floor of the step's cost: the same kernel :meth:`step` calls, without the crossing
        from Python and the belief's wrapping (``fgmc bench`` reports both side by side).
        """
        import time

        args = self._step_args(belief, u, z, None)
        _k.step_floor(1, args)
        t0 = time.perf_counter()
        _k.step_floor(int(reps), args)
        return (time.perf_counter() - t0) / int(reps)

    def update(self, belief: GaussianMixtureBelief, pred: Prediction, z: ArrayLike | None) -> GaussianMixtureBelief:
        """Lines 7-12 of Algorithm 1 given a :meth:`predict` result."""
        tags = (belief.classes, belief.n_classes)
        if z is None:
            return GaussianMixtureBelief.trusted(*_wrap(pred.mean, pred.cov), belief.log_weights, belief.k + 1, *tags)
        z = np.asarray(z, dtype=float)
        if self.backend == "numba":
            M = pred.mean.shape[0]
            mean, cov, log_w = np.empty((M, 9)), np.empty((M, 9, 9)), np.empty(M)
            # the kernel keeps the prediction of a hypothesis "behind the camera": so is one that
            # cannot explain a detection in the image (Camera.can_explain)
            depth = np.where(self.camera.can_explain(pred.z_hat, pred.depth, self.explain_margin), pred.depth, -1.0)
            _k.update_kernel(
                pred.mean, pred.cov, pred.z_hat, depth, pred.G, pred.S, belief.log_weights, z, self.R,
                self.camera.min_depth, self.clutter_loglik, self.outlier_gate, kernel_dof(self.innovation_dof),
                mean, cov, log_w,
            )  # fmt: skip
            _k.wrap_kernel(mean, cov)
            return GaussianMixtureBelief.trusted(mean, cov, log_w, belief.k + 1, *tags)
        mean, cov, gauss, maha = kalman_update(pred.mean, pred.cov, pred.z_hat, pred.G, pred.S, self.R, z)
        behind = ~self.camera.can_explain(pred.z_hat, pred.depth, self.explain_margin)
        loglik = innovation_loglik(gauss, maha, self.innovation_dof)
        if self.outlier_gate:
            # the state gate is eq. 15's; the weight is the max-mixture of the sender's density and clutter
            outlier = ~gate_outliers(gauss, self.clutter_loglik)
            loglik = np.where(outlier, np.maximum(loglik, self.clutter_loglik), loglik)
            behind_or_out = behind | outlier
        else:
            behind_or_out = behind
        loglik = np.where(behind, self.clutter_loglik, loglik)
        if np.any(behind_or_out):
            mean = np.where(behind_or_out[:, None], pred.mean, mean)
            cov = np.where(behind_or_out[:, None, None], pred.cov, cov)
        log_w = normalize_log_weights(belief.log_weights + loglik)  # line 12
        return GaussianMixtureBelief.trusted(*_wrap(mean, cov), log_w, belief.k + 1, *tags)

    def log_likelihood(self, pred: Prediction, z: ArrayLike) -> Array:
        """Innovation log-likelihood of the weights per hypothesis, shape (M,).

        ``log N(z; h(mu_bar), H)`` (eq. 15) with ``innovation_dof=None``, else the Student-t's
        (:func:`innovation_loglik`); no gate.
        """
        z = np.asarray(z, dtype=float)
        _, _, loglik, maha = kalman_update(pred.mean, pred.cov, pred.z_hat, pred.G, pred.S, self.R, z)
        return innovation_loglik(loglik, maha, self.innovation_dof)

    def run(self, prior: GaussianMixtureBelief, controls: ArrayLike, observations) -> list[GaussianMixtureBelief]:
        """Filter a whole episode; returns the beliefs after 0, 1, ..., K steps."""
        beliefs = [prior]
        for u, z in zip(np.asarray(controls, dtype=float), observations, strict=True):
            beliefs.append(self.step(beliefs[-1], u, z))
        return beliefs


def step_noise(Q: ArrayLike, receiver_noise: ArrayLike, field: str = "receiver_noise") -> Array:
    """``Q`` (9, 9) with its receiver block replaced by ``receiver_noise`` (6, 6) and no receiver-sender terms.

    ``field`` names ``receiver_noise`` in the error (the caller's parameter).

    Raises
    ------
    InputError
        ``receiver_noise`` is not a symmetric positive definite (6, 6) matrix of finite numbers.
    """
    P = np.asarray(receiver_noise, dtype=float)
    if P.shape != (6, 6) or not np.all(np.isfinite(P)) or not np.allclose(P, P.T):
        raise InputError(f"{field}: expected a symmetric (6, 6) matrix of finite numbers, got shape {P.shape}")
    smallest = float(np.linalg.eigvalsh(P).min())
    if smallest <= 0.0:
        raise InputError(f"{field}: must be positive definite (smallest eigenvalue {smallest:.3g})")
    out = np.array(Q, dtype=float)
    out[:6, :] = 0.0
    out[:, :6] = 0.0
    out[:6, :6] = P
    return out


def check_innovation_dof(dof: object) -> float | None:
    """``innovation_dof`` as a float, ``None`` kept; anything but a positive finite number is an ``InputError``."""
    if dof is None:
        return None
    try:
        value = float(dof)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and value > 0.0) or isinstance(dof, bool):
        raise InputError(f"innovation_dof: expected a positive number or None, got {dof!r}")
    return value


def kernel_dof(dof: float | None) -> float:
    """``innovation_dof`` as the compiled kernels take it: ``0.0`` for the Gaussian (``None``)."""
    return 0.0 if dof is None else float(dof)


def innovation_loglik(gauss_loglik: ArrayLike, maha: ArrayLike, dof: float | None) -> Array:
    """The weights' innovation log-density from eq. 15's Gaussian one.

    Parameters
    ----------
    gauss_loglik : array-like, shape (M,)
        ``log N(z; z_hat, H)`` (eq. 15).
    maha : array-like, shape (M,)
        ``nu^T H^-1 nu`` of the same innovations (2-D).
    dof : float or None
        Degrees of freedom ``n`` of the Student-t; ``None`` returns ``gauss_loglik``.

    Returns
    -------
    ndarray, shape (M,)
        ``log t_n(z; z_hat, H) = gauss_loglik + maha / 2 - (n + 2) / 2 log(1 + maha / n)``: the
        2-D t with scale ``H`` (``Gamma((n + 2) / 2) / Gamma(n / 2) = n / 2``), which tends to
        the Gaussian as ``n -> inf``.
    """
    ll = np.asarray(gauss_loglik, dtype=float)
    if dof is None:
        return ll
    d = np.asarray(maha, dtype=float)
    return ll + 0.5 * d - 0.5 * (dof + 2.0) * np.log1p(d / dof)


def gate_outliers(loglik: ArrayLike, clutter_loglik: float) -> Array:
    """Which hypotheses take a detection: those under which it is at least as likely as clutter.

    The outlier rule of both estimators (max-mixture of the sender's Gaussian and a uniform
    clutter density): hypothesis ``m`` uses ``z`` if ``log N(z; z_hat_m, H_m) >= clutter_loglik``;
    otherwise it treats ``z`` as a false detection (no update, log-likelihood ``clutter_loglik``).

    Parameters
    ----------
    loglik : array-like, shape (M,)
        ``log N(z; z_hat, H)`` per hypothesis (eq. 15).
    clutter_loglik : float
        Log-density of a false detection (per px^2).

    Returns
    -------
    ndarray of bool, shape (M,)
        ``True`` where the detection is used.
    """
    return np.asarray(loglik, dtype=float) >= clutter_loglik


def kalman_update(
    mean_bar: Array, cov_bar: Array, z_hat: Array, G: Array, S: Array, R: Array, z: Array
) -> tuple[Array, Array, Array, Array]:
    """Batched Kalman measurement update, lines 7-10 of Algorithm 1, for any dimensions.

    Parameters
    ----------
    mean_bar : ndarray, shape (M, n)
    cov_bar : ndarray, shape (M, n, n)
    z_hat : ndarray, shape (M, p)
        Predicted observations ``h(mu_bar)``.
    G : ndarray, shape (M, p, n)
        Observation Jacobians.
    S : ndarray, shape (M, p, p)
        Innovation covariances ``R + G Sigma_bar G^T``.
    R : ndarray, shape (p, p)
        Observation noise.
    z : ndarray, shape (p,)
        The observation.

    Returns
    -------
    mean : ndarray, shape (M, n)
    cov : ndarray, shape (M, n, n)
        Joseph form ``(I - K G) Sigma_bar (I - K G)^T + K R K^T``, symmetrised.
    loglik : ndarray, shape (M,)
        ``log N(z; z_hat, S)`` (eq. 15).
    maha : ndarray, shape (M,)
        ``nu^T S^-1 nu``, the innovations' Mahalanobis distances.
    """
    S_inv = np.linalg.inv(S)
    nu = z - z_hat  # innovation
    K = cov_bar @ np.swapaxes(G, -1, -2) @ S_inv  # line 7
    mean = mean_bar + np.einsum("mij,mj->mi", K, nu)  # line 8
    A = np.eye(mean_bar.shape[1]) - K @ G
    # Joseph form of line 9: stays symmetric positive definite despite round-off.
    cov = A @ cov_bar @ np.swapaxes(A, -1, -2) + K @ R @ np.swapaxes(K, -1, -2)
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    _, logdet = np.linalg.slogdet(S)
    maha = np.einsum("mi,mij,mj->m", nu, S_inv, nu)
    loglik = -0.5 * (maha + logdet + z_hat.shape[1] * _LOG_2PI)  # eq. 15, line 10 in log space
    return mean, cov, loglik, maha


def _wrap(mean: Array, cov: Array) -> tuple[Array, Array]:
    """Wrap attitudes to norm <= pi, carrying the covariance through the chart change."""
    th2 = np.einsum("mi,mi->m", mean[:, 0:3], mean[:, 0:3])
    if not np.any(th2 > np.pi**2):
        return mean, cov
    mean = mean.copy()
    mean[:, 0:3], J3 = wrap_rotvec(mean[:, 0:3])
    J = np.broadcast_to(np.eye(9), cov.shape).copy()
    J[:, 0:3, 0:3] = J3
    cov = J @ cov @ np.swapaxes(J, -1, -2)
    return mean, 0.5 * (cov + np.swapaxes(cov, -1, -2))
