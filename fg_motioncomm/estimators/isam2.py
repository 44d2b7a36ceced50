"""Factor-graph estimator: one GTSAM iSAM2 smoother per trajectory hypothesis (design centrepiece).

Each class m keeps its own graph over receiver poses ``P_k`` (``Pose3``) and sender positions
``X_k`` (``Point3``): a joint prior from the initialisation, a ``BetweenFactorPose3`` per step
from the control (eqs. 2, 5, noise ``Q_r, Q_t`` mapped to the ``Pose3`` tangent), a
``BetweenFactorPoint3`` per step with class m's waypoint displacement (noise ``Q_x``), and a
projection factor per observation (eqs. 6-10, ``R_cb``, ``t_cb``). Only the new factors are
given to iSAM2 each step. An ``IncrementalFixedLagSmoother`` marginalises states older than
``lag`` steps so that the cost per step does not grow with the episode.

Class weights (eqs. 14, 15): before the factor of ``z_{k+1}`` is added, the predictive density
``p(z_{k+1} | z_{1:k}, m) = N(z; h(s_hat), G Sigma G^T + R)`` is evaluated from the graph's
joint marginal ``Sigma`` of ``(P_{k+1}, X_{k+1})`` and the projection factor linearised at the
smoother's current estimate ``s_hat``: the EKF's innovation likelihood, with the smoother's
linearisation point. In the linear-Gaussian limit this *is* the Kalman filter's recursion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.factors import (
    body_P_sensor,
    calibration,
    motion_noise_covariance,
    params_from_pose3,
    params_from_tangent,
    pose3_from_params,
    projection_custom_factor,
    projection_factor,
    tangent_from_params,
)
from fg_motioncomm.geometry import Array
from fg_motioncomm.models import Camera, paper_camera, sender_displacement
from fg_motioncomm.scenario import paper_Q, paper_R

_LOG_2PI = math.log(2.0 * math.pi)


def pose_key(k: int) -> int:
    """GTSAM key of the receiver pose after ``k`` steps."""
    return gtsam.symbol("p", k)


def sender_key(k: int) -> int:
    """GTSAM key of the sender position after ``k`` steps."""
    return gtsam.symbol("x", k)


@dataclass(frozen=True)
class ISAM2Settings:
    """Settings of the per-hypothesis smoothers.

    Parameters
    ----------
    lag : float
        Fixed lag in steps: states older than ``lag`` steps are marginalised (bounded cost).
    relinearize_threshold : float
        iSAM2 relinearisation threshold on the tangent-space delta.
    relinearize_skip : int
        Check for relinearisation every ``relinearize_skip`` updates.
    relinearize : bool
        ``False`` keeps every factor at the linearisation point it was created with (the
        configuration in which the smoother reproduces the EKF exactly on a linear model).
    projection : {"builtin", "custom"}
        ``GenericProjectionFactorCal3_S2`` (default, faster) or our ``CustomFactor``.
    """

    lag: float = 5.0
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 1
    relinearize: bool = True
    projection: str = "builtin"

    def isam2_params(self) -> gtsam.ISAM2Params:
        """The ``gtsam.ISAM2Params`` for these settings."""
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.relinearize_threshold)
        p.relinearizeSkip = self.relinearize_skip
        p.enableRelinearization = self.relinearize
        return p


class HypothesisSmoother:
    """One hypothesis' fixed-lag iSAM2 smoother with a joint state ``(P_k, X_k)`` per step.

    Generic in the factors: the caller supplies the motion/sender factors and the observation
    factor; this class adds them, exports joint marginals and evaluates predictive densities.

    Parameters
    ----------
    prior_values : gtsam.Values
        Initial ``P_0`` and ``X_0``.
    prior_factors : gtsam.NonlinearFactorGraph
        The prior on ``(P_0, X_0)``.
    settings : ISAM2Settings
    """

    def __init__(self, prior_values: gtsam.Values, prior_factors: gtsam.NonlinearFactorGraph, settings: ISAM2Settings):
        self.settings = settings
        self.smoother = gtsam.IncrementalFixedLagSmoother(settings.lag, settings.isam2_params())
        self.k = 0
        self.smoother.update(prior_factors, prior_values, {pose_key(0): 0.0, sender_key(0): 0.0})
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

        The window's factors are linearised at the current estimate and every other variable is
        eliminated first (sequentially, in one C++ call); the information left on ``keys`` is
        inverted. This is the marginal at the same linearisation point as the factor scored in
        :meth:`condition`, and three times cheaper than ``ISAM2.jointMarginalCovariance`` on
        these small windows (which answers at iSAM2's own, slightly older, point, and is the
        fallback when the window is too ill-conditioned to eliminate at the estimate).
        """
        gfg = self.smoother.getFactors().linearize(self.estimate)
        wanted = set(keys)
        others = gtsam.Ordering([key for key in self.estimate.keys() if key not in wanted])
        last = gtsam.Ordering(keys)
        try:
            rest = gfg.eliminatePartialSequential(others)[1] if others.size() else gfg
            info, _ = rest.hessian(last)
            cov = np.linalg.inv(info)
        except (RuntimeError, np.linalg.LinAlgError):
            # Ill-conditioned at the estimate (e.g. a wrong hypothesis whose sender drifted close
            # to its camera plane, where a projection factor's Jacobian explodes): fall back to
            # iSAM2's own marginal at its linearisation point.
            cov = self.smoother.getISAM2().jointMarginalCovariance(keys).fullMatrix()
        return 0.5 * (cov + cov.T)

    def condition(self, factor: gtsam.NonlinearFactor, keys: list[int], R: Array) -> tuple[float, Array, Array]:
        """Predictive log-density of a not-yet-added factor, and the state conditioned on it.

        ``G`` and ``e = h(s_hat) - z`` come from linearising ``factor`` at the current estimate
        ``s_hat``, ``Sigma`` is the graph's joint marginal of ``keys`` (the factor's keys, in
        order). In whitened form, with ``R = L L^T``, the linearised factor is ``||A d - b||^2``
        with ``A = L^-1 G``, ``b = -L^-1 e``, and

        - ``log N(e; 0, G Sigma G^T + R) = log N(b; 0, A Sigma A^T + I) - log det L`` (eq. 15),
        - the conditioned tangent mean and covariance are the Kalman update
          ``d = K b``, ``Sigma' = (I - K A) Sigma (I - K A)^T + K K^T`` (Joseph form) with
          ``K = Sigma A^T (A Sigma A^T + I)^-1`` -- what iSAM2's own update computes for the
          marginal of these keys when the factor is added at this linearisation point.

        Returns
        -------
        loglik : float
        delta : ndarray, shape (d,)
            Tangent-space correction of ``keys`` (d = sum of their dimensions).
        cov : ndarray, shape (d, d)
            Conditioned joint covariance in the tangent at ``s_hat``.
        """
        jf = factor.linearize(self.estimate)
        if list(jf.keys()) != list(keys):
            raise RuntimeError(f"factor keys {list(jf.keys())} differ from marginal keys {keys}")
        A, b = jf.jacobian()
        Sigma = self.joint_marginal(keys)
        SAt = Sigma @ A.T
        Sw = A @ SAt
        Sw[0, 0] += 1.0
        Sw[1, 1] += 1.0
        det = Sw[0, 0] * Sw[1, 1] - Sw[0, 1] * Sw[1, 0]  # the observation is 2-D: closed form
        Sw_inv = np.array([[Sw[1, 1], -Sw[0, 1]], [-Sw[1, 0], Sw[0, 0]]]) / det
        logdet_R = math.log(R[0, 0] * R[1, 1] - R[0, 1] * R[1, 0])
        loglik = -0.5 * (float(b @ Sw_inv @ b) + math.log(det) + logdet_R + 2.0 * _LOG_2PI)
        K = SAt @ Sw_inv
        IKA = np.eye(Sigma.shape[0]) - K @ A
        cov = IKA @ Sigma @ IKA.T + K @ K.T
        return loglik, K @ b, 0.5 * (cov + cov.T)


def joint_prior_factor(mean: Array, cov: Array) -> tuple[gtsam.Values, gtsam.NonlinearFactorGraph]:
    """``(P_0, X_0)`` values and a joint Gaussian prior factor from a belief's (9,) mean and (9, 9) cov.

    The covariance on ``(omega, t, x)`` is mapped to GTSAM's tangent (:func:`tangent_from_params`)
    and kept whole (cross-covariances included) in a ``LinearContainerFactor``.
    """
    T = tangent_from_params(mean[0:3])
    C = T @ cov @ T.T
    L = np.linalg.cholesky(0.5 * (C + C.T))
    A = np.linalg.inv(L)  # whitening: ||A xi||^2 = xi^T C^-1 xi
    values = gtsam.Values()
    values.insert(pose_key(0), pose3_from_params(mean[0:3], mean[3:6]))
    values.insert(sender_key(0), np.asarray(mean[6:9], dtype=float))
    jf = gtsam.JacobianFactor(
        pose_key(0), A[:, 0:6], sender_key(0), A[:, 6:9], np.zeros(9), gtsam.noiseModel.Unit.Create(9)
    )
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.LinearContainerFactor(jf, values))
    return values, graph


class ISAM2Estimator:
    """Multi-hypothesis estimator with one iSAM2 smoother per class (Estimator protocol).

    Parameters
    ----------
    waypoints : ndarray, shape (M, n + 1, 3)
        Codebook waypoints (m), in the prior's hypothesis order.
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
        behind the camera; default ``log(1e-3 / (width * height))``.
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
    ) -> None:
        self.waypoints = np.asarray(waypoints, dtype=float)
        self.camera = paper_camera() if camera is None else camera
        self.Q = paper_Q() if Q is None else np.asarray(Q, dtype=float)
        self.R = paper_R() if R is None else np.asarray(R, dtype=float)
        self.settings = ISAM2Settings() if settings is None else settings
        if self.settings.projection not in ("builtin", "custom"):
            raise InputError(f"projection: expected 'builtin' or 'custom', got {self.settings.projection!r}")
        if self.settings.lag < 1:
            raise InputError(f"lag: must be at least 1 step, got {self.settings.lag}")
        if np.any(self.Q[0:6, 6:9] != 0.0):
            raise InputError("noise.Q: the isam2 estimator needs zero receiver-sender cross-covariance in Q")
        if self.waypoints.shape[0] != prior.n_hypotheses:
            raise ValueError(f"prior has {prior.n_hypotheses} hypotheses, the codebook {self.waypoints.shape[0]}")
        if clutter_loglik is None:
            clutter_loglik = self.camera.clutter_log_density()
        self.clutter_loglik = clutter_loglik
        self._k = prior.k
        self._log_w = np.array(prior.log_weights, dtype=float)
        self._r_noise = gtsam.noiseModel.Gaussian.Covariance(self.R)
        self._x_noise = gtsam.noiseModel.Gaussian.Covariance(self.Q[6:9, 6:9])
        self._camera_cache = (calibration(self.camera), body_P_sensor(self.camera))
        self.graphs = []
        for m in range(prior.n_hypotheses):
            values, factors = joint_prior_factor(prior.mean[m], prior.cov[m])
            self.graphs.append(HypothesisSmoother(values, factors, self.settings))
        self._pending = [gtsam.NonlinearFactorGraph() for _ in range(prior.n_hypotheses)]
        self._posterior = [
            (pose3_from_params(prior.mean[m, 0:3], prior.mean[m, 3:6]), np.array(prior.mean[m, 6:9]))
            for m in range(prior.n_hypotheses)
        ]
        self._belief = prior

    @property
    def belief(self) -> GaussianMixtureBelief:
        """Current belief: each graph's joint marginal of the latest (pose, sender) and its weight."""
        return self._belief

    def step(self, u: ArrayLike, z: ArrayLike | None) -> GaussianMixtureBelief:
        """One step: motion and sender factors of ``u``, then the observation ``z`` (or ``None``).

        Per hypothesis, one iSAM2 update commits the previous observation's factor together
        with this step's motion and sender factors; the graph's joint marginal of
        ``(P_{k+1}, X_{k+1})`` then gives the predictive density of ``z`` (eq. 15) and, conditioned
        on the linearised projection factor, the belief after ``z``. The factor itself is
        committed at the next update (or by :meth:`flush`).
        """
        u = np.asarray(u, dtype=float)
        delta = pose3_from_params(u[0:3], u[3:6])
        disp = sender_displacement(self.waypoints, self._k)
        M = len(self.graphs)
        loglik = np.zeros(M)
        mean = np.empty((M, 9))
        cov = np.empty((M, 9, 9))
        make = projection_factor if self.settings.projection == "builtin" else projection_custom_factor
        for m, g in enumerate(self.graphs):
            k0, k1 = g.k, g.k + 1
            pose0, x0 = self._posterior[m]
            pose_pred = pose0.compose(delta)
            omega_pred, _ = params_from_pose3(pose_pred)
            factors = self._pending[m]
            motion_noise = gtsam.noiseModel.Gaussian.Covariance(motion_noise_covariance(self.Q, omega_pred))
            factors.add(gtsam.BetweenFactorPose3(pose_key(k0), pose_key(k1), delta, motion_noise))
            factors.add(gtsam.BetweenFactorPoint3(sender_key(k0), sender_key(k1), disp[m], self._x_noise))
            values = gtsam.Values()
            values.insert(pose_key(k1), pose_pred)
            values.insert(sender_key(k1), x0 + disp[m])
            g.add(factors, values, new_step=True)
            self._pending[m] = gtsam.NonlinearFactorGraph()
            keys = [pose_key(k1), sender_key(k1)]
            pose, x = g.estimate.atPose3(keys[0]), g.estimate.atPoint3(keys[1])
            tangent_cov = None
            if z is not None:
                depth = float(self.camera.to_camera(pose.transformTo(x))[2])
                if depth <= self.camera.min_depth:
                    loglik[m] = self.clutter_loglik  # cannot explain a detection: no factor
                else:
                    factor = make(z, self._r_noise, keys[0], keys[1], self.camera, self._camera_cache)
                    loglik[m], d, tangent_cov = g.condition(factor, keys, self.R)
                    pose, x = pose.retract(d[0:6]), x + d[6:9]
                    self._pending[m].add(factor)
            if tangent_cov is None:
                tangent_cov = g.joint_marginal(keys)
            self._posterior[m] = (pose, x)
            omega, t = params_from_pose3(pose)
            mean[m] = np.concatenate([omega, t, x])
            B = params_from_tangent(omega)
            C = B @ tangent_cov @ B.T
            cov[m] = 0.5 * (C + C.T)
        self._k += 1
        if z is not None:
            self._log_w = normalize_log_weights(self._log_w + loglik)
        self._belief = GaussianMixtureBelief.trusted(mean, cov, self._log_w.copy(), self._k)
        return self._belief

    def flush(self) -> None:
        """Commit the pending observation factors to the graphs (e.g. before reading a smoothed path)."""
        for m, g in enumerate(self.graphs):
            if self._pending[m].size():
                g.add(self._pending[m])
                self._pending[m] = gtsam.NonlinearFactorGraph()
