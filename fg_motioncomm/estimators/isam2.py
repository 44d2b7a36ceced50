"""Factor-graph estimator: one GTSAM iSAM2 smoother per trajectory hypothesis (design centrepiece).

Each class m keeps its own graph over receiver poses ``P_k`` (``Pose3``) and sender positions
``X_k`` (``Point3``): a joint prior from the initialisation, a motion factor per step from the
control (eqs. 2, 5), a ``BetweenFactorPoint3`` per step with class m's waypoint displacement
(noise ``Q_x``), and a projection factor per observation (eqs. 6-10, ``R_cb``, ``t_cb``). By
default (the decoder of record, ``ISAM2Settings()``) the prior and the motion noise are a
Gaussian on the ``Pose3`` tangent (``BetweenFactorPose3``, the paper's ``Q_r, Q_t`` mapped to
first order) and iSAM2 relinearises over a lag of 15 steps: the configuration closest to the
particle reference posterior (``docs/estimators.md``). ``ISAM2Settings.ekf_twin()`` is the
paper's model instead, additive noise on ``(omega, t)`` (``factors.paper_*``) kept at its
first-estimate linearisation over 5 steps: the EKF's model and linearisation as a smoother.
Only the new factors are given to iSAM2 each step. An ``IncrementalFixedLagSmoother``
marginalises states older than ``lag`` steps so that the cost per step does not grow with the
episode.

Class weights (eqs. 14, 15): before the factor of ``z_{k+1}`` is added, the predictive density
``p(z_{k+1} | z_{1:k}, m) = N(z; h(s_hat), G Sigma G^T + R)`` is evaluated from the graph's
joint marginal ``Sigma`` of ``(P_{k+1}, X_{k+1})`` and the projection factor linearised at the
smoother's current estimate ``s_hat``: the EKF's innovation likelihood, with the smoother's
linearisation point. In the linear-Gaussian limit this *is* the Kalman filter's recursion.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.errors import EstimatorError, InputError, first_line
from fg_motioncomm.estimators._ekf_kernels import wrap_kernel
from fg_motioncomm.estimators._smoother_kernels import (
    condition_kernel,
    motion_noise_kernel,
    paper_update_kernel,
    params_cov_kernel,
    trailing_marginal_kernel,
)
from fg_motioncomm.estimators.ekf import check_innovation_dof, gate_outliers, innovation_loglik, step_noise
from fg_motioncomm.estimators.factors import (
    body_P_sensor,
    calibration,
    paper_motion_factor,
    paper_motion_linear_factor,
    paper_prior_factor,
    params_from_pose3,
    pose3_from_params,
    projection_custom_factor,
    projection_factor,
    tangent_from_params,
)
from fg_motioncomm.estimators.settings import ISAM2Settings
from fg_motioncomm.geometry import Array
from fg_motioncomm.models import Camera, paper_camera, sender_displacement
from fg_motioncomm.scenario import INNOVATION_DOF, paper_Q, paper_R


def pose_key(k: int) -> int:
    """GTSAM key of the receiver pose after ``k`` steps."""
    return gtsam.symbol("p", k)


def sender_key(k: int) -> int:
    """GTSAM key of the sender position after ``k`` steps."""
    return gtsam.symbol("x", k)


class HypothesisSmoother:
    """One hypothesis' fixed-lag iSAM2 smoother with a joint state ``(P_k, X_k)`` per step.

    Generic in the factors: the caller supplies the motion/sender factors and the observation
    factor; this class adds them, exports joint marginals and evaluates predictive densities.

    Parameters
    ----------
    prior_values : gtsam.Values
        Initial ``P_k`` and ``X_k``.
    prior_factors : gtsam.NonlinearFactorGraph
        The prior on ``(P_k, X_k)``.
    settings : ISAM2Settings
    k : int
        Step of the prior (0 at the start of an episode).
    """

    def __init__(
        self,
        prior_values: gtsam.Values,
        prior_factors: gtsam.NonlinearFactorGraph,
        settings: ISAM2Settings,
        k: int = 0,
    ) -> None:
        self.settings = settings
        self.smoother = gtsam.IncrementalFixedLagSmoother(settings.lag, settings.isam2_params())
        self.k = k
        self.smoother.update(prior_factors, prior_values, {pose_key(k): float(k), sender_key(k): float(k)})
        self.estimate = self.smoother.calculateEstimate()

    def add(
        self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values | None = None, new_step: bool = False
    ) -> None:
        """Give iSAM2 the new factors (and new variables of step ``k + 1`` if ``new_step``)."""
        stamps: dict[int, float] = {}
        if new_step:
            self.k += 1
            stamps = {pose_key(self.k): float(self.k), sender_key(self.k): float(self.k)}
        self.smoother.update(factors, values if values is not None else gtsam.Values(), stamps)
        self.estimate = self.smoother.calculateEstimate()

    def joint_marginal(self, keys: list[int]) -> Array:
        """Joint marginal covariance of ``keys`` in GTSAM's tangent coordinates, blocks in order.

        The marginal of the window's factors linearised at iSAM2's linearisation point (with
        relinearisation off: every factor at its first estimate), computed by
        :meth:`window_marginal` (one banded Cholesky; no Python callbacks unless the graph holds
        ``CustomFactor``s, i.e. ``chart="paper"`` with relinearisation). It is the marginal
        iSAM2's Bayes tree holds; ``ISAM2.jointMarginalCovariance`` gives the same to round-off
        (``tests/test_isam2.py``) at 2.5 times the cost and is the fallback should the dense
        window not be numerically positive definite.
        """
        isam = self.smoother.getISAM2()
        try:
            return self.window_marginal(keys, isam.getLinearizationPoint())
        except RuntimeError:
            cov = isam.jointMarginalCovariance(keys).fullMatrix()
            return 0.5 * (cov + cov.T)

    def window_marginal(self, keys: list[int], point: gtsam.Values) -> Array:
        """Joint marginal of ``keys`` from the window's factors linearised at ``point``.

        The dense information matrix of the window, time-ordered (banded) with ``keys`` last, is
        factored once (Cholesky) and the marginal read from its trailing block
        (``_smoother_kernels.trailing_marginal_kernel``). Raises ``RuntimeError`` if it is not
        numerically positive definite.
        """
        gfg = self.smoother.getFactors().linearize(point)
        wanted = set(keys)
        # time order (P_j, X_j, P_j+1, ...) keeps the chain's information matrix banded
        others = sorted((key for key in point.keys() if key not in wanted), key=_time_then_kind)
        H, _ = gfg.hessian(gtsam.Ordering(others + list(keys)))
        d = sum(_key_dim(key) for key in keys)
        cov = np.empty((d, d))
        if not trailing_marginal_kernel(H, d, cov):
            raise RuntimeError(f"the smoother's window is not positive definite at step {self.k}")
        return cov

    def condition(self, factor: gtsam.NonlinearFactor, keys: list[int], R: Array) -> tuple[float, float, Array, Array]:
        """Predictive log-density of a not-yet-added factor, and the state conditioned on it.

        ``G`` and ``e = h(s_hat) - z`` come from linearising ``factor`` at the current estimate
        ``s_hat``, ``Sigma`` is the graph's joint marginal of ``keys`` (the factor's keys, in
        order). In whitened form, with ``R = L L^T``, the linearised factor is ``||A d - b||^2``
        with ``A = L^-1 G``, ``b = -L^-1 e``, and

        - ``log N(e; 0, G Sigma G^T + R) = log N(b; 0, A Sigma A^T + I) - log det L`` (eq. 15),
        - the conditioned tangent mean and covariance are the Kalman update
          ``d = K b``, ``Sigma' = (I - K A) Sigma (I - K A)^T + K K^T`` (Joseph form) with
          ``K = Sigma A^T (A Sigma A^T + I)^-1`` -- what iSAM2's own update computes for the
          marginal of these keys when the factor is added (up to the small difference between
          the estimate, where the factor is linearised here, and iSAM2's linearisation point,
          where ``Sigma`` is taken and where iSAM2 will linearise the factor: about 0.02 in the
          tangent on nominal logs, zero in the linear limit).

        Returns
        -------
        loglik : float
            ``log N(e; 0, G Sigma G^T + R)`` (eq. 15).
        maha : float
            The innovation's Mahalanobis distance ``b^T (A Sigma A^T + I)^-1 b``.
        delta : ndarray, shape (d,)
            Tangent-space correction of ``keys`` (d = sum of their dimensions).
        cov : ndarray, shape (d, d)
            Conditioned joint covariance in the tangent at ``s_hat``.
        """
        jf = factor.linearize(self.estimate)
        if list(jf.keys()) != list(keys):
            raise RuntimeError(f"factor keys {list(jf.keys())} differ from marginal keys {keys}")
        A, b = jf.jacobian()
        if A.shape[0] != 2:
            raise ValueError(f"condition: expects a 2-D observation factor, got {A.shape[0]} rows")
        Sigma = self.joint_marginal(keys)
        delta = np.empty(Sigma.shape[0])
        cov = np.empty_like(Sigma)
        logdet_R = math.log(R[0, 0] * R[1, 1] - R[0, 1] * R[1, 0])
        loglik, maha = condition_kernel(A, b, Sigma, logdet_R, delta, cov)
        return loglik, maha, delta, cov


_POSE_CHR = ord("p")


def _is_indeterminate(err: BaseException) -> bool:
    """Whether GTSAM raised its indeterminate-linear-system error."""
    return "ndetermin" in str(err)


def _key_dim(key: int) -> int:
    """Tangent dimension of a pose (6) or sender (3) key."""
    return 6 if gtsam.Symbol(key).chr() == _POSE_CHR else 3


def _time_then_kind(key: int) -> tuple[int, int]:
    """Sort key: step index, then the pose (``p``) before the sender (``x``)."""
    s = gtsam.Symbol(key)
    return s.index(), s.chr()


def joint_prior_factor(mean: Array, cov: Array, k: int = 0) -> tuple[gtsam.Values, gtsam.NonlinearFactorGraph]:
    """``(P_k, X_k)`` values and a joint Gaussian prior factor from a belief's (9,) mean and (9, 9) cov.

    The covariance on ``(omega, t, x)`` is mapped to GTSAM's tangent (:func:`tangent_from_params`)
    and kept whole (cross-covariances included) in a ``LinearContainerFactor``.
    """
    T = tangent_from_params(mean[0:3])
    C = T @ cov @ T.T
    L = np.linalg.cholesky(0.5 * (C + C.T))
    A = np.linalg.inv(L)  # whitening: ||A xi||^2 = xi^T C^-1 xi
    values = gtsam.Values()
    values.insert(pose_key(k), pose3_from_params(mean[0:3], mean[3:6]))
    values.insert(sender_key(k), np.asarray(mean[6:9], dtype=float))
    jf = gtsam.JacobianFactor(
        pose_key(k), A[:, 0:6], sender_key(k), A[:, 6:9], np.zeros(9), gtsam.noiseModel.Unit.Create(9)
    )
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.LinearContainerFactor(jf, values))
    return values, graph


def paper_joint_prior(mean: Array, cov: Array, k: int = 0) -> tuple[gtsam.Values, gtsam.NonlinearFactorGraph]:
    """``(P_k, X_k)`` values and the joint prior in the paper's chart (``factors.paper_prior_factor``)."""
    values = gtsam.Values()
    values.insert(pose_key(k), pose3_from_params(mean[0:3], mean[3:6]))
    values.insert(sender_key(k), np.asarray(mean[6:9], dtype=float))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(paper_prior_factor(mean, cov, pose_key(k), sender_key(k)))
    return values, graph


class ISAM2Estimator:
    """Multi-hypothesis estimator with one iSAM2 smoother per class (Estimator protocol).

    Parameters
    ----------
    waypoints : ndarray, shape (M, n + 1, 3)
        Codebook waypoints of each class (m). The prior's component ``i`` gets a graph of its own
        whose sender flies the waypoints of class ``prior.classes[i]``.
    prior : GaussianMixtureBelief
        Initial belief (``k`` is taken from it).
    camera : Camera
    Q : ndarray, shape (9, 9)
        Process noise on ``(omega, t, x)``; its receiver-sender cross block must be zero
        (the motion and sender factors are independent).
    R : ndarray, shape (2, 2)
        Pixel noise (px^2).
    settings : ISAM2Settings
    clutter_loglik : float, optional
        As in the EKF: the log-density given to a detection by a hypothesis that puts its sender
        behind the camera, or that gates it out; default ``log(1e-3 / (width * height))``.
    outlier_gate : bool
        The EKF's outlier rule (``ekf.gate_outliers``): a hypothesis under which the detection
        is less likely than clutter adds no projection factor and scores ``clutter_loglik``.
    innovation_dof : float or None
        As in the EKF: the weights score a detection with the Student-t innovation density of
        this many degrees of freedom (``ekf.innovation_loglik``); ``None`` = eq. 15's Gaussian.
    """

    name = "isam2"

    def __init__(
        self,
        waypoints: ArrayLike,
        prior: GaussianMixtureBelief,
        camera: Camera | None = None,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        settings: ISAM2Settings | None = None,
        clutter_loglik: float | None = None,
        outlier_gate: bool = True,
        innovation_dof: float | None = INNOVATION_DOF,
    ) -> None:
        self.waypoints = np.asarray(waypoints, dtype=float)
        self.camera = paper_camera() if camera is None else camera
        self.Q = paper_Q() if Q is None else np.asarray(Q, dtype=float)
        self.R = paper_R() if R is None else np.asarray(R, dtype=float)
        self.settings = ISAM2Settings() if settings is None else settings
        if np.any(self.Q[0:6, 6:9] != 0.0):
            raise InputError("noise.Q: the isam2 estimator needs zero receiver-sender cross-covariance in Q")
        if self.waypoints.shape[0] != prior.n_classes:
            raise ValueError(f"prior has {prior.n_classes} classes, the codebook {self.waypoints.shape[0]}")
        #: component -> class of the prior (one graph per component, moving with its class's waypoints)
        self._tags = (prior.classes, prior.n_classes)
        self._component_class = None if prior.one_per_class else np.asarray(prior.classes)
        if clutter_loglik is None:
            clutter_loglik = self.camera.clutter_log_density()
        self.clutter_loglik = clutter_loglik
        self.outlier_gate = bool(outlier_gate)
        self.innovation_dof = check_innovation_dof(innovation_dof)
        self._k = prior.k
        self._log_w = np.array(prior.log_weights, dtype=float)
        self._r_noise = gtsam.noiseModel.Gaussian.Covariance(self.R)
        self._x_noise = gtsam.noiseModel.Gaussian.Covariance(self.Q[6:9, 6:9])
        self._camera_cache = (calibration(self.camera), body_P_sensor(self.camera))
        self._Q6 = np.ascontiguousarray(self.Q[0:6, 0:6])
        self._motion_noise = gtsam.noiseModel.Gaussian.Covariance(self.Q[0:6, 0:6])  # chart "paper"
        self._motion_whitening = np.linalg.inv(np.linalg.cholesky(self.Q[0:6, 0:6]))
        # Linearised at its mean, the paper-chart prior *is* the tangent prior of
        # joint_prior_factor; only a relinearising graph needs the CustomFactor.
        relinearised_paper = self.settings.chart == "paper" and self.settings.relinearize
        self._prior_factor = paper_joint_prior if relinearised_paper else joint_prior_factor
        self._no_correction = np.zeros(9)
        #: (step, hypothesis, reason) of every graph restarted after a numerical failure
        self.restarts: list[tuple[int, int, str]] = []
        #: components dropped after their graph failed twice (their class kept another component)
        self._dropped: set[int] = set()
        M = prior.n_hypotheses
        self.graphs: list[HypothesisSmoother] = [None] * M  # type: ignore[list-item]
        self._pending: list[gtsam.NonlinearFactorGraph] = [None] * M  # type: ignore[list-item]
        self._lin_pose: list[gtsam.Pose3] = [None] * M  # type: ignore[list-item]
        self._posterior: list[tuple[gtsam.Pose3, Array]] = [None] * M  # type: ignore[list-item]
        for m in range(M):
            self._start_hypothesis(m, prior.mean[m], prior.cov[m], 0)
        self._belief = prior

    @property
    def belief(self) -> GaussianMixtureBelief:
        """Current belief: each graph's joint marginal of the latest (pose, sender) and its weight."""
        return self._belief

    def step(self, u: ArrayLike, z: ArrayLike | None, receiver_noise: ArrayLike | None = None) -> GaussianMixtureBelief:
        """One step: motion and sender factors of ``u``, then the observation ``z`` (or ``None``).

        ``receiver_noise`` (6, 6, rad^2 and m^2), when given, is this step's motion-factor noise
        in place of ``Q``'s receiver block (a step the receiver held); the sender factor keeps ``Q``'s.

        Per hypothesis, one iSAM2 update commits the previous observation's factor together
        with this step's motion and sender factors; the graph's joint marginal of
        ``(P_{k+1}, X_{k+1})`` then gives the predictive density of ``z`` (eq. 15) and, conditioned
        on the linearised projection factor, the belief after ``z``. The factor itself is
        committed at the next update (or by :meth:`flush`).
        """
        u = np.asarray(u, dtype=float)
        Q6 = None if receiver_noise is None else np.ascontiguousarray(step_noise(self.Q, receiver_noise)[0:6, 0:6])
        delta = pose3_from_params(u[0:3], u[3:6])
        disp = sender_displacement(self.waypoints, self._k)
        if self._component_class is not None:
            disp = disp[self._component_class]
        M = len(self.graphs)
        loglik = np.zeros(M)
        mean = np.empty((M, 9))
        cov = np.empty((M, 9, 9))
        for m in range(M):
            if m in self._dropped:  # a component whose graph failed twice: predicted nowhere, weight 0
                mean[m], cov[m], loglik[m] = self._belief.mean[m], self._belief.cov[m], -np.inf
                continue
            k_graph = self.graphs[m].k
            try:
                loglik[m] = self._advance(m, u, delta, disp[m], z, mean[m], cov[m], Q6)
            except RuntimeError as err:
                # GTSAM found this hypothesis' window numerically indeterminate (seen with a
                # wrong hypothesis far outside its camera's view): restart its graph from its
                # belief at this step, which already holds everything the window knew to first
                # order, and redo the step once. Any other error, or a second failure, is raised.
                if not _is_indeterminate(err):
                    raise
                self.restarts.append((self._k, m, first_line(err)))
                try:
                    self._start_hypothesis(m, self._belief.mean[m], self._belief.cov[m], k_graph)
                    loglik[m] = self._advance(m, u, delta, disp[m], z, mean[m], cov[m], Q6)
                except RuntimeError as again:
                    if not self._can_drop(m):
                        raise EstimatorError(
                            f"isam2: hypothesis {m} failed at step {self._k + 1} even after restarting its graph: "
                            f"{first_line(again)}"
                        ) from again
                    # one of several components of its class: drop it (weight 0) rather than the episode
                    self._dropped.add(m)
                    self.restarts.append((self._k, m, f"dropped: {first_line(again)}"))
                    mean[m], cov[m], loglik[m] = self._belief.mean[m], self._belief.cov[m], -np.inf
        self._k += 1
        if self._dropped:
            self._log_w[list(self._dropped)] = -np.inf
        if z is not None:
            self._log_w = normalize_log_weights(self._log_w + loglik)
        self._belief = GaussianMixtureBelief.trusted(mean, cov, self._log_w.copy(), self._k, *self._tags)
        return self._belief

    def _can_drop(self, m: int) -> bool:
        """Whether component ``m`` may be dropped: its class keeps another live component of non-zero weight."""
        if self._component_class is None:
            return False  # one component per class: dropping it would silently rule its class out
        same = np.flatnonzero(self._component_class == self._component_class[m])
        return any(i != m and i not in self._dropped and np.isfinite(self._log_w[i]) for i in same)

    def _advance(
        self, m: int, u: Array, delta: gtsam.Pose3, disp: Array, z: Array | None, mean: Array, cov: Array,
        Q6: Array | None = None,
    ) -> float:  # fmt: skip
        """One step of hypothesis ``m``: writes its belief into ``mean`` (9,) and ``cov`` (9, 9).

        ``Q6`` (6, 6) replaces ``Q``'s receiver block for this step's motion factor. Returns the
        log-likelihood of ``z`` under the hypothesis (0 without an observation).
        """
        g = self.graphs[m]
        k0, k1 = g.k, g.k + 1
        pose0, x0 = self._posterior[m]
        pose_pred = pose0.compose(delta)
        factors = self._pending[m]
        paper = self.settings.chart == "paper"
        if paper and not self.settings.relinearize:
            W = self._motion_whitening if Q6 is None else np.linalg.inv(np.linalg.cholesky(Q6))
            factors.add(paper_motion_linear_factor(u, self._lin_pose[m], pose_pred, W, pose_key(k0), pose_key(k1)))
        elif paper:
            noise = self._motion_noise if Q6 is None else gtsam.noiseModel.Gaussian.Covariance(Q6)
            factors.add(paper_motion_factor(u, noise, pose_key(k0), pose_key(k1)))
        else:
            omega_pred, _ = params_from_pose3(pose_pred)
            motion_cov = np.empty((6, 6))
            motion_noise_kernel(self._Q6 if Q6 is None else Q6, omega_pred, motion_cov)
            motion_noise = gtsam.noiseModel.Gaussian.Covariance(motion_cov)
            factors.add(gtsam.BetweenFactorPose3(pose_key(k0), pose_key(k1), delta, motion_noise))
        factors.add(gtsam.BetweenFactorPoint3(sender_key(k0), sender_key(k1), disp, self._x_noise))
        values = gtsam.Values()
        values.insert(pose_key(k1), pose_pred)
        values.insertPoint3(sender_key(k1), x0 + disp)
        g.add(factors, values, new_step=True)
        self._lin_pose[m] = pose_pred
        self._pending[m] = gtsam.NonlinearFactorGraph()
        keys = [pose_key(k1), sender_key(k1)]
        pose, x = g.estimate.atPose3(keys[0]), g.estimate.atPoint3(keys[1])
        loglik = 0.0
        tangent_cov = None
        pending = None
        d = self._no_correction
        if z is not None:
            p_cam = self.camera.to_camera(pose.transformTo(x))
            depth = float(p_cam[2])
            z_hat = self.camera.pixels(p_cam) if depth > self.camera.min_depth else np.full(2, np.nan)
            if not self.camera.can_explain(z_hat, depth):
                loglik = self.clutter_loglik  # behind the camera or far off the image: no factor
            else:
                make = projection_factor if self.settings.projection == "builtin" else projection_custom_factor
                pending = make(z, self._r_noise, keys[0], keys[1], self.camera, self._camera_cache)
                gauss, maha, d, tangent_cov = g.condition(pending, keys, self.R)
                loglik = float(innovation_loglik([gauss], [maha], self.innovation_dof)[0])
                if self.outlier_gate and not gate_outliers([gauss], self.clutter_loglik)[0]:
                    # the EKF's rule: no factor; the weight is the max-mixture of sender and clutter
                    loglik = max(loglik, self.clutter_loglik)
                    d, tangent_cov, pending = self._no_correction, None, None
        if tangent_cov is None:
            tangent_cov = g.joint_marginal(keys)
        if pending is not None:
            self._pending[m].add(pending)
        omega, t = params_from_pose3(pose)
        if paper:
            # the EKF's additive update at the linearisation point, in (omega, t, x)
            paper_update_kernel(omega, t, x, d, tangent_cov, mean, cov)
            wrap_kernel(mean[None], cov[None])  # |omega| <= pi, as the EKF keeps it
            self._posterior[m] = (pose3_from_params(mean[0:3], mean[3:6]), mean[6:9].copy())
        else:
            pose, x = pose.retract(d[0:6]), x + d[6:9]
            omega, t = params_from_pose3(pose)
            self._posterior[m] = (pose, x)
            mean[:] = np.concatenate([omega, t, x])
            params_cov_kernel(omega, tangent_cov, cov)
        return loglik

    def replace_belief(self, belief: GaussianMixtureBelief, origin: ArrayLike) -> None:
        """Carry on from ``belief`` (same step), e.g. after :func:`~fg_motioncomm.estimators.mixture.manage_mixture`.

        Parameters
        ----------
        belief : GaussianMixtureBelief
            ``N'`` components over the same classes, at the current step.
        origin : array-like of int, shape (N',)
            The current component each new one is, unchanged (its graph, with its smoothing
            window, is kept), or -1: a new component, whose graph starts from its mean and
            covariance (as a restart does).
        """
        origin = np.asarray(origin, dtype=int)
        if belief.k != self._k or origin.shape != (belief.n_hypotheses,) or belief.n_classes != self._tags[1]:
            raise ValueError(
                f"replace_belief: expected a belief at step {self._k} over {self._tags[1]} classes with one origin "
                f"per component, got step {belief.k}, {belief.n_classes} classes, origin shape {origin.shape}"
            )
        old = (self.graphs, self._pending, self._lin_pose, self._posterior)
        N = belief.n_hypotheses
        self.graphs, self._pending = [None] * N, [None] * N  # type: ignore[list-item]
        self._lin_pose, self._posterior = [None] * N, [None] * N  # type: ignore[list-item]
        for i, o in enumerate(origin):
            if o >= 0:
                self.graphs[i], self._pending[i], self._lin_pose[i], self._posterior[i] = (x[o] for x in old)
            else:
                self._start_hypothesis(i, belief.mean[i], belief.cov[i], self._k)
        self._dropped = {i for i, o in enumerate(origin) if o >= 0 and int(o) in self._dropped}
        self._tags = (belief.classes, belief.n_classes)
        self._component_class = None if belief.one_per_class else np.asarray(belief.classes)
        self._log_w = np.array(belief.log_weights, dtype=float)
        self._belief = belief

    def _start_hypothesis(self, m: int, mean: Array, cov: Array, k: int) -> None:
        """(Re)start hypothesis ``m``'s graph at graph step ``k`` from the belief ``mean`` (9,), ``cov`` (9, 9)."""
        values, factors = self._prior_factor(mean, cov, k)
        self.graphs[m] = HypothesisSmoother(values, factors, self.settings, k=k)
        self._pending[m] = gtsam.NonlinearFactorGraph()
        pose = pose3_from_params(mean[0:3], mean[3:6])
        self._lin_pose[m] = pose  # where the graph first linearises its newest pose
        self._posterior[m] = (pose, np.array(mean[6:9], dtype=float))

    def flush(self) -> None:
        """Commit the pending observation factors to the graphs (e.g. before reading a smoothed path)."""
        for m, g in enumerate(self.graphs):
            if self._pending[m].size():
                g.add(self._pending[m])
                self._pending[m] = gtsam.NonlinearFactorGraph()
