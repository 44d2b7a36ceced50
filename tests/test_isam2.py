"""The iSAM2 estimator against the EKF: linear limit, low noise, nominal noise, bounded graph."""

from __future__ import annotations

import math
from functools import partial

import gtsam
import numpy as np
import pytest

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF, kalman_update
from fg_motioncomm.estimators.init import initialise_belief
from fg_motioncomm.estimators.isam2 import (
    HypothesisSmoother,
    ISAM2Estimator,
    ISAM2Settings,
    pose_key,
    sender_key,
)
from fg_motioncomm.formats.codebook import paper_codebook, separable_codebook
from fg_motioncomm.geometry import so3_exp
from fg_motioncomm.models import paper_camera, sender_displacement
from fg_motioncomm.running.replay import initial_belief
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.scenario import INIT_SIGMA, INNOVATION_DOF, PAPER_START, paper_Q, paper_R


def _linear_obs(C, c, z, this, values, H):
    x = values.atPoint3(this.keys()[1])
    if H is not None:
        H[0] = np.zeros((2, 6))
        H[1] = np.ascontiguousarray(C)
    return C @ x + c - z


#: The two presets: the decoder of record (relinearising, Pose3 chart, lag 15) and the EKF's twin.
PRESETS = [pytest.param(ISAM2Settings(), id="relinearising"), pytest.param(ISAM2Settings.ekf_twin(), id="ekf-twin")]


@pytest.mark.parametrize("settings", PRESETS)
def test_linear_gaussian_smoother_equals_kalman_filter(settings: ISAM2Settings) -> None:
    """On a model linear in the state, marginals and class weights equal the EKF's to 1e-8.

    For both presets: relinearising a linear model changes nothing, and the lag (5 or 15 steps)
    only decides how much of the past is still a variable.
    """
    rng = np.random.default_rng(0)
    M, K = 3, 25
    C = rng.normal(size=(2, 3))
    c = rng.normal(size=2)
    Qx = np.diag([0.02, 0.05, 0.03])
    R = np.array([[0.5, 0.1], [0.1, 0.3]])
    drifts = rng.normal(size=(M, 3))
    mu0, P0 = rng.normal(size=3), np.diag([1.0, 0.5, 2.0])
    smoothers = []
    for _ in range(M):
        values = gtsam.Values()
        values.insert(pose_key(0), gtsam.Pose3())
        values.insert(sender_key(0), mu0)
        prior = gtsam.NonlinearFactorGraph()
        prior.add(gtsam.PriorFactorPose3(pose_key(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
        prior.add(gtsam.PriorFactorPoint3(sender_key(0), mu0, gtsam.noiseModel.Gaussian.Covariance(P0)))
        smoothers.append(HypothesisSmoother(values, prior, settings))
    r_noise = gtsam.noiseModel.Gaussian.Covariance(R)
    x_noise = gtsam.noiseModel.Gaussian.Covariance(Qx)
    # the same bank as a Kalman filter
    mean, cov = np.tile(mu0, (M, 1)), np.tile(P0, (M, 1, 1))
    log_w_kf = log_w_sm = normalize_log_weights(np.log([0.5, 0.3, 0.2]))
    truth = mu0.copy()
    pending = [gtsam.NonlinearFactorGraph() for _ in range(M)]
    for k in range(K):
        truth = truth + drifts[2] + rng.multivariate_normal(np.zeros(3), Qx)
        z = None if k % 6 == 4 else C @ truth + c + rng.multivariate_normal(np.zeros(2), R)
        mean_bar, cov_bar = mean + drifts, cov + Qx
        if z is not None:
            G = np.broadcast_to(C, (M, 2, 3))
            S = G @ cov_bar @ np.swapaxes(G, 1, 2) + R
            mean, cov, ll_kf, _ = kalman_update(mean_bar, cov_bar, mean_bar @ C.T + c, G, S, R, z)
            log_w_kf = normalize_log_weights(log_w_kf + ll_kf)
        else:
            mean, cov = mean_bar, cov_bar
        ll_sm = np.zeros(M)
        for m, g in enumerate(smoothers):
            f = pending[m]
            tight = gtsam.noiseModel.Isotropic.Sigma(6, 0.1)
            f.add(gtsam.BetweenFactorPose3(pose_key(k), pose_key(k + 1), gtsam.Pose3(), tight))
            f.add(gtsam.BetweenFactorPoint3(sender_key(k), sender_key(k + 1), drifts[m], x_noise))
            values = gtsam.Values()
            values.insert(pose_key(k + 1), gtsam.Pose3())
            values.insert(sender_key(k + 1), g.estimate.atPoint3(sender_key(k)) + drifts[m])
            g.add(f, values, new_step=True)
            pending[m] = gtsam.NonlinearFactorGraph()
            keys = [pose_key(k + 1), sender_key(k + 1)]
            if z is None:
                tangent_cov = g.joint_marginal(keys)
                x_hat = g.estimate.atPoint3(keys[1])
            else:
                factor = gtsam.CustomFactor(r_noise, keys, partial(_linear_obs, C, c, z))
                ll_sm[m], _, d, tangent_cov = g.condition(factor, keys, R)
                x_hat = g.estimate.atPoint3(keys[1]) + d[6:9]
                pending[m].add(factor)
            np.testing.assert_allclose(x_hat, mean[m], atol=1e-8)
            np.testing.assert_allclose(tangent_cov[6:9, 6:9], cov[m], atol=1e-8)
        if z is not None:
            np.testing.assert_allclose(ll_sm, ll_kf, atol=1e-8)
            log_w_sm = normalize_log_weights(log_w_sm + ll_sm)
        np.testing.assert_allclose(np.exp(log_w_sm), np.exp(log_w_kf), atol=1e-8)
    # the fixed lag kept the graph bounded: only the last `lag` steps are still variables
    assert len(smoothers[0].estimate.keys()) <= 2 * (settings.lag + 2)


def _low_noise_episode(seed: int, scale: float, true_class: str = "narrow"):
    """An episode of the paper's model with ``Q, R`` scaled by ``scale`` (noise std by sqrt(scale)).

    The prior's class weights are eq. 22's with the paper's ``sigma = 100`` px
    (:data:`~fg_motioncomm.scenario.INIT_SIGMA`): nearly uniform, so that the class weights are
    decided by the estimators' innovation likelihoods. The default initialisation's ``sigma``
    (the residuals' own noise, scaled down here too) makes the prior one-hot in the true class
    before the first step, and a weight comparison from it holds whatever the estimators compute.
    """
    cb = paper_codebook()
    rng = np.random.default_rng(seed)
    log = simulate_episode(cb, true_class, 30, rng, Q=paper_Q() * scale, R=paper_R() * scale)
    prior = initial_belief(log, *PAPER_START)
    cov = prior.cov * scale  # an initialisation as precise as the scaled noise
    mean = prior.mean.copy()
    for m in range(cb.M):
        mean[m, :6] = log.truth_states[0, :6] + rng.multivariate_normal(np.zeros(6), cov[m, :6, :6])
    open_weights = initialise_belief(
        np.asarray(cb.waypoints), log.init_observations, log.camera, log.R, log.Q, sigma=INIT_SIGMA
    ).log_weights
    return cb, log, GaussianMixtureBelief(mean, cov, open_weights)


def _assert_weights_open_then_decided(prior: GaussianMixtureBelief, final: GaussianMixtureBelief, m: int) -> None:
    """The prior leaves the classes open and the run decides them: the likelihoods moved the weights."""
    assert prior.weights.max() < 0.9, prior.weights
    assert np.abs(final.weights - prior.weights).max() > 0.5, (prior.weights, final.weights)
    assert final.weights[m] > 0.99, final.weights


@pytest.mark.parametrize("settings", PRESETS)
@pytest.mark.parametrize(("seed", "true_class"), [(2, "narrow"), (3, "wide"), (4, "tilted"), (5, "narrow")])
def test_low_noise_agrees_with_ekf(seed: int, true_class: str, settings: ISAM2Settings) -> None:
    """0.01 x the paper's noise (std; Q and R x 1e-4): weights within 0.01, means within 1e-3.

    For both presets: near the linear limit the chart and the relinearisation no longer matter.
    The prior leaves the classes open (max weight < 0.9) and the run decides the true one, so the
    weights compared are the innovation likelihoods' doing, not the prior's. Means are compared
    for the true class and for every hypothesis both estimators still give more than 1e-3; a
    hypothesis the data have rejected sits tens of sigmas from its observations, where two
    linearisations need not agree (docs/estimators.md).
    """
    cb, log, prior = _low_noise_episode(seed, 1e-4, true_class)
    est = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R, settings=settings)
    ekf = MultiHypothesisEKF(cb.waypoints, log.camera, log.Q, log.R)
    b_ekf = prior
    m = cb.index(log.truth_class)
    for u, z in zip(log.controls, log.observations, strict=True):
        b = est.step(u, z)
        b_ekf = ekf.step(b_ekf, u, z)
        assert np.abs(b.weights - b_ekf.weights).max() < 1e-8  # the issue asks for 0.01
        live = np.flatnonzero((b.weights > 1e-3) & (b_ekf.weights > 1e-3))
        for j in {m, *live.tolist()}:
            assert np.abs(b.mean[j] - b_ekf.mean[j]).max() < 1e-3
    assert b.map_index == b_ekf.map_index == m
    _assert_weights_open_then_decided(prior, b, m)
    _assert_weights_open_then_decided(prior, b_ekf, m)


@pytest.mark.parametrize("settings", PRESETS)
@pytest.mark.parametrize("seed", [2, 3])
def test_low_noise_variance_agrees_with_ekf(seed: int, settings: ISAM2Settings) -> None:
    """0.01 x the paper's noise *variance* (std x 0.1): weights within 0.01, true-class means within half a sigma.

    From a prior that leaves the classes open, which the run decides (as above). The EKF's twin
    also keeps the true class's mean within 1e-3 of the EKF's; the relinearising
    default moves it by a few millimetres (its chart and linearisation point differ: measured
    2.6e-3), which is what relinearising is for.
    """
    cb, log, prior = _low_noise_episode(seed, 0.01)
    est = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R, settings=settings)
    ekf = MultiHypothesisEKF(cb.waypoints, log.camera, log.Q, log.R)
    b_ekf = prior
    m = cb.index(log.truth_class)
    worst = 0.0
    for u, z in zip(log.controls, log.observations, strict=True):
        b = est.step(u, z)
        b_ekf = ekf.step(b_ekf, u, z)
        assert np.abs(b.weights - b_ekf.weights).max() < 0.01
        worst = max(worst, float(np.abs(b.mean[m] - b_ekf.mean[m]).max()))
        d = b.mean[m] - b_ekf.mean[m]
        assert d @ np.linalg.solve(b_ekf.cov[m], d) < 0.25  # within half a standard deviation
    if settings == ISAM2Settings.ekf_twin():
        assert worst < 1e-3
    else:
        assert worst < 1e-2
    _assert_weights_open_then_decided(prior, b, m)
    _assert_weights_open_then_decided(prior, b_ekf, m)


def test_difference_to_ekf_shrinks_with_the_noise() -> None:
    """The smoother-EKF difference of the true class is a linearisation effect: O(noise)."""
    diffs = []
    for scale in (1e-2, 1e-4):
        cb, log, prior = _low_noise_episode(2, scale)
        est = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R, settings=ISAM2Settings.ekf_twin())
        ekf = MultiHypothesisEKF(cb.waypoints, log.camera, log.Q, log.R)
        b_ekf, m, worst = prior, cb.index(log.truth_class), 0.0
        for u, z in zip(log.controls, log.observations, strict=True):
            b, b_ekf = est.step(u, z), ekf.step(b_ekf, u, z)
            worst = max(worst, float(np.abs(b.mean[m] - b_ekf.mean[m]).max()))
        diffs.append(worst)
    assert diffs[1] < 1e-4
    assert diffs[1] < diffs[0] / 30  # 100x less noise variance: ~100x smaller difference


def _simulate_like_cli(codebook, seed: int):
    """The episode of ``fgmc simulate --codebook NAME --seed SEED`` (model world, 30 steps)."""
    from fg_motioncomm.running.world import make_world

    rng = np.random.default_rng(seed)
    true_class = codebook.class_names[int(rng.integers(codebook.M))]
    world = make_world("model", codebook, codebook.index(true_class))
    return simulate_episode(codebook, true_class, 30, rng, world=world, Q=world.Q, R=world.R)


def _nominal_comparison(codebook, seeds, settings: ISAM2Settings):
    from fg_motioncomm.metrics import pose_error_series

    same = total = 0
    err = {"ekf": [], "isam2": []}
    for seed in seeds:
        log = _simulate_like_cli(codebook, seed)
        prior = initial_belief(log, *PAPER_START)
        est = ISAM2Estimator(codebook.waypoints, prior, log.camera, log.Q, log.R, settings=settings)
        ekf = MultiHypothesisEKF(codebook.waypoints, log.camera, log.Q, log.R)
        b_ekf = prior
        for u, z in zip(log.controls, log.observations, strict=True):
            b, b_ekf = est.step(u, z), ekf.step(b_ekf, u, z)
            same += b.map_index == b_ekf.map_index
            total += 1
        for name, final in (("isam2", b), ("ekf", b_ekf)):
            # rows: start (sets d0 = |x_0 - t_0|) and last step
            means = np.stack([prior.mean[prior.map_index], final.mean[final.map_index]])
            att, pos = pose_error_series(log.truth_states[[0, -1]], means)
            err[name].append((att[1], pos[1]))
    return same / total, {name: np.array(v) for name, v in err.items()}


def _student_t_loglik(nu: np.ndarray, S: np.ndarray, dof: float) -> float:
    """``log t_dof(nu; 0, S)`` of a 2-D innovation, written from the multivariate t density."""
    p = nu.shape[0]
    d = float(nu @ np.linalg.solve(S, nu))
    return (
        math.lgamma((dof + p) / 2.0) - math.lgamma(dof / 2.0) - 0.5 * p * math.log(dof * math.pi)
        - 0.5 * np.linalg.slogdet(S)[1] - 0.5 * (dof + p) * math.log1p(d / dof)
    )  # fmt: skip


def _gauss_loglik(nu: np.ndarray, S: np.ndarray) -> float:
    """``log N(nu; 0, S)``."""
    d = float(nu @ np.linalg.solve(S, nu))
    return -0.5 * (nu.shape[0] * math.log(2.0 * math.pi) + np.linalg.slogdet(S)[1] + d)


def _isam2_predicted_observation(est: ISAM2Estimator, camera, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``z_hat, S = G Sigma G^T + R`` of hypothesis ``m`` before its observation factor is added.

    After :meth:`ISAM2Estimator.step` the step's projection factor is still pending, so the
    graph's estimate and joint marginal of the newest ``(P, X)`` are the prediction the weight
    was computed from; ``G`` is a central difference of the projection in the graph's tangent
    (``Pose3`` retraction, additive ``Point3``).
    """
    g = est.graphs[m]
    keys = [pose_key(g.k), sender_key(g.k)]
    pose, x = g.estimate.atPose3(keys[0]), g.estimate.atPoint3(keys[1])

    def h(d: np.ndarray) -> np.ndarray:
        return camera.pixels(camera.to_camera(pose.retract(d[0:6]).transformTo(x + d[6:9])))

    eps = 1e-6
    G = np.stack([(h(e) - h(-e)) / (2.0 * eps) for e in np.eye(9) * eps], axis=1)
    return h(np.zeros(9)), G @ g.joint_marginal(keys) @ G.T + est.R


@pytest.mark.parametrize("decoder", ["ekf-numba", "ekf-numpy", "isam2-relinearising", "isam2-ekf-twin"])
def test_default_weights_score_the_innovation_with_a_student_t(decoder: str) -> None:
    """The default estimators' weight update is the Student-t innovation density of ``INNOVATION_DOF``.

    One step from the paper's prior with uniform weights and a detection 4 sigmas off class
    0's prediction along its narrow axis (inside every class's gate): the change of the log
    class-weight ratios equals the closed-form 2-D Student-t log density of each class's
    innovation under its predicted ``S``, written here from the density; the Gaussian eq. 15
    would give ratios more than a nat away. With ``innovation_dof=None`` the same estimator
    gives the Gaussian ratios, which checks the predictions this test reads.
    """
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 1, np.random.default_rng(7))
    start = initial_belief(log, *PAPER_START)
    prior = GaussianMixtureBelief(start.mean, start.cov, np.full(cb.M, -math.log(cb.M)))
    u = log.controls[0]
    ekf_pred = MultiHypothesisEKF(cb.waypoints, log.camera, log.Q, log.R).predict(prior, u)
    w, V = np.linalg.eigh(ekf_pred.S[0])
    z = ekf_pred.z_hat[0] + 4.0 * math.sqrt(w[0]) * V[:, 0]

    def run(dof: object) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The step's log-weight change and each class's ``(z_hat, S)``, with ``dof`` (or the default)."""
        kw = {} if dof == "default" else {"innovation_dof": dof}
        if decoder.startswith("ekf"):
            ekf = MultiHypothesisEKF(cb.waypoints, log.camera, log.Q, log.R, backend=decoder[4:], **kw)
            pred = ekf.predict(prior, u)
            b = ekf.update(prior, pred, z)
            return b.log_weights - prior.log_weights, pred.z_hat, pred.S, ekf.clutter_loglik
        settings = ISAM2Settings() if decoder == "isam2-relinearising" else ISAM2Settings.ekf_twin()
        est = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R, settings=settings, **kw)
        b = est.step(u, z)
        zs, Ss = zip(*(_isam2_predicted_observation(est, log.camera, m) for m in range(cb.M)), strict=True)
        return b.log_weights - prior.log_weights, np.array(zs), np.array(Ss), est.clutter_loglik

    change, z_hat, S, clutter = run("default")
    t = np.array([_student_t_loglik(z - z_hat[m], S[m], INNOVATION_DOF) for m in range(cb.M)])
    gauss = np.array([_gauss_loglik(z - z_hat[m], S[m]) for m in range(cb.M)])
    assert np.all(gauss > clutter + 1.0)  # every class takes the detection: no gate, no clutter weight
    assert np.abs((t - t[0]) - (gauss - gauss[0])).max() > 1.0  # the two densities are told apart
    np.testing.assert_allclose(change - change[0], t - t[0], atol=1e-6)
    change_gauss, z_hat_g, S_g, _ = run(None)
    np.testing.assert_allclose(z_hat_g, z_hat, atol=1e-9)
    np.testing.assert_allclose(S_g, S, rtol=1e-9)
    np.testing.assert_allclose(change_gauss - change_gauss[0], gauss - gauss[0], atol=1e-6)


@pytest.mark.parametrize("settings", PRESETS)
def test_nominal_noise_paper_codebook_same_map_and_pose_no_worse(settings: ISAM2Settings) -> None:
    """40 seeded episodes at the paper's noise: final pose no worse; the twin: same MAP class on >= 95 % of steps.

    "No worse" is a paired test, not a sign on hand-picked seeds: the mean paired difference
    (isam2 - ekf) of the MAP hypothesis' final attitude and position errors must not exceed
    three standard errors above zero. A smoother worse by a degree on average fails it. The
    relinearising default is meant to differ from the EKF where the EKF's linearisation is
    poor, so only its pose is held to the EKF's.
    """
    from fg_motioncomm.metrics import mean_sem

    share, err = _nominal_comparison(paper_codebook(), range(40), settings)
    if settings == ISAM2Settings.ekf_twin():
        assert share >= 0.95
    mean, sem = mean_sem(err["isam2"] - err["ekf"])  # columns: attitude (deg), position / d0
    assert np.all(mean <= 3.0 * sem), (mean, sem)
    if settings == ISAM2Settings.ekf_twin():
        # the bound is tight enough to mean something (measured 0.58 deg, 0.006 d0 on the prior
        # that counts the sender's error at its waypoints; 0.25 deg before)
        assert sem[0] < 0.75 and sem[1] < 0.02
    else:  # measured 1.7 deg, 0.035: the MAP classes differ on 8 % of steps, and so do their poses
        assert sem[0] < 2.5 and sem[1] < 0.05


def test_nominal_noise_separable_codebook_same_map() -> None:
    share, _ = _nominal_comparison(separable_codebook(), range(6), ISAM2Settings.ekf_twin())
    assert share >= 0.95


def test_first_estimate_motion_factor_equals_the_custom_factor_in_the_graph() -> None:
    """The compiled, linearised-once motion factor gives the same beliefs as the CustomFactor.

    With relinearisation on but a threshold no delta reaches, iSAM2 linearises the
    ``CustomFactor``s only at their insertion points: the same graph as the EKF's twin.
    """
    cb = paper_codebook()
    log = simulate_episode(cb, "tilted", 25, np.random.default_rng(11))
    prior = initial_belief(log, *PAPER_START)
    fast = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R, settings=ISAM2Settings.ekf_twin())
    never = ISAM2Settings.ekf_twin(relinearize=True, relinearize_threshold=1e9)
    callbacks = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R, settings=never)
    assert isinstance(callbacks.graphs[0].smoother.getFactors().at(0), gtsam.CustomFactor)
    for u, z in zip(log.controls, log.observations, strict=True):
        a, b = fast.step(u, z), callbacks.step(u, z)
        np.testing.assert_allclose(a.mean, b.mean, atol=1e-9)
        np.testing.assert_allclose(a.cov, b.cov, atol=1e-9)
        np.testing.assert_allclose(a.log_weights, b.log_weights, atol=1e-9)


@pytest.mark.parametrize("settings", [ISAM2Settings(relinearize=False), ISAM2Settings()])
def test_pose3_chart_decodes_the_separable_codebook(settings: ISAM2Settings) -> None:
    cb = separable_codebook()
    for seed in range(3):
        log = _simulate_like_cli(cb, seed)
        prior = initial_belief(log, *PAPER_START)
        est = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R, settings=settings)
        for u, z in zip(log.controls, log.observations, strict=True):
            b = est.step(u, z)
            assert np.all(np.linalg.eigvalsh(b.cov) > 0)
        assert cb.class_names[b.map_index] == log.truth_class and b.weights.max() > 0.9


def test_missing_observation_and_behind_camera() -> None:
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 3, np.random.default_rng(5))
    prior = initial_belief(log, *PAPER_START)
    est = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R)
    b1 = est.step(log.controls[0], None)
    np.testing.assert_array_equal(b1.log_weights, prior.log_weights)  # predict only
    # prior + motion + sender factor, no projection factor (and none pending)
    assert all(
        g.smoother.getFactors().size() == 3 and p.size() == 0 for g, p in zip(est.graphs, est._pending, strict=True)
    )
    assert np.all(np.linalg.eigvalsh(b1.cov) > 0)
    assert np.all(np.trace(b1.cov, axis1=1, axis2=2) > np.trace(prior.cov, axis1=1, axis2=2))
    # a hypothesis whose sender is behind its camera gets the clutter likelihood, no factor
    mean = b1.mean.copy()
    mean[1, 6:9] = mean[1, 3:6] - 3.0 * np.array([np.cos(0.0), 0.0, 0.0])
    moved = GaussianMixtureBelief(mean, b1.cov * 1e-4 + np.eye(9) * 1e-8, b1.log_weights, b1.k)
    est2 = ISAM2Estimator(cb.waypoints, moved, log.camera, log.Q, log.R)
    est2.step(np.zeros(6), np.array([320.0, 240.0]))
    assert est2._pending[1].size() == 0 and est2._pending[0].size() == 1


def test_bounded_graph_over_a_long_episode() -> None:
    cb = paper_codebook()
    log = simulate_episode(cb, "tilted", 150, np.random.default_rng(9))
    ests = [
        ISAM2Estimator(
            cb.waypoints, initial_belief(log, *PAPER_START), log.camera, log.Q, log.R, settings=ISAM2Settings(lag=8.0)
        ),
        ISAM2Estimator(
            cb.waypoints,
            initial_belief(log, *PAPER_START),
            log.camera,
            log.Q,
            log.R,
            settings=ISAM2Settings(lag=8.0, reuse_factor_slots=False),
        ),
    ]
    sizes, slots, slots_unreused = [], [], []
    for u, z in zip(log.controls, log.observations, strict=True):
        b, b_unreused = (est.step(u, z) for est in ests)
        sizes.append(len(ests[0].graphs[0].estimate.keys()))
        slots.append(ests[0].graphs[0].smoother.getFactors().size())
        slots_unreused.append(ests[1].graphs[0].smoother.getFactors().size())
        assert np.all(np.isfinite(b.mean)) and np.all(np.linalg.eigvalsh(b.cov) > 0)
        # reusing emptied factor slots changes nothing but the bookkeeping
        np.testing.assert_allclose(b.mean, b_unreused.mean, atol=1e-8)
        np.testing.assert_allclose(b.log_weights, b_unreused.log_weights, atol=1e-8)
    assert max(sizes[50:]) <= 2 * (8 + 2) and max(sizes[50:]) == max(sizes[100:])
    # live factors: prior/marginal + 3 per step in the window; no empty slots pile up
    assert max(slots[50:]) == max(slots[100:]) <= 3 * (8 + 2) + 4
    assert slots_unreused[-1] > 3 * slots[-1]  # without reuse, the list grows with the episode


def test_settings_are_checked() -> None:
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 2, np.random.default_rng(0))
    from fg_motioncomm.errors import InputError

    with pytest.raises(InputError, match="chart"):
        ISAM2Estimator(cb.waypoints, initial_belief(log, *PAPER_START), settings=ISAM2Settings(chart="se3"))
    with pytest.raises(InputError, match="lag"):
        ISAM2Estimator(cb.waypoints, initial_belief(log, *PAPER_START), settings=ISAM2Settings(lag=0.5))
    with pytest.raises(InputError, match="relinearize: expected True or False, got 'off'"):
        ISAM2Settings(relinearize="off")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="preset: expected one of relinearising, ekf-twin, got 'ekf'"):
        ISAM2Settings.preset("ekf")
    assert ISAM2Settings.preset("ekf-twin") == ISAM2Settings(lag=5.0, chart="paper", relinearize=False)
    assert ISAM2Settings.preset("relinearising") == ISAM2Settings(lag=15.0, chart="pose3", relinearize=True)
    Q = paper_Q()
    Q[0, 6] = Q[6, 0] = 1e-4
    with pytest.raises(InputError, match="noise.Q"):
        ISAM2Estimator(cb.waypoints, initial_belief(log, *PAPER_START), Q=Q)


def _arm_episode_estimator(
    episode: int, monkeypatch: pytest.MonkeyPatch, far_off_factors: bool = True
) -> tuple[dict, list[ISAM2Estimator]]:
    """Run the experiment's random-policy isam2 arm episode ``episode``; return its record and estimator.

    Without the outlier gate and (``far_off_factors``) without ``Camera.can_explain``'s margin: the
    failures these regressions reproduce came from projection factors of a hypothesis far outside
    its camera's view, which the gate (on by default) and the margin now never add; the restart
    path they test is still the one any numerical failure takes.
    """
    from fg_motioncomm.models import camera as camera_mod
    from fg_motioncomm.running.experiment import ArmJob, run_arm_episode

    if far_off_factors:
        monkeypatch.setattr(camera_mod, "EXPLAIN_MARGIN", 1e9)

    made: list[ISAM2Estimator] = []
    real_init = ISAM2Estimator.__init__

    def init(self, *args, **kwargs):
        # the regressions were found with the EKF's twin, then the default, and before the outlier
        # gate (which removes the far-off projection factor they need); they stay pinned to that
        real_init(self, *args, **{**kwargs, "settings": ISAM2Settings.ekf_twin(), "outlier_gate": False})
        made.append(self)

    monkeypatch.setattr(ISAM2Estimator, "__init__", init)
    # ... and with the prior of that time: the paper's one Gaussian per class, from R alone with the
    # 4.5 inflation and eq. 22's sigma = 100 px
    from functools import partial

    import fg_motioncomm.estimators.factory as factory_mod
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
    from fg_motioncomm.estimators.settings import StartSettings

    monkeypatch.setattr(
        factory_mod, "initialise_belief", partial(factory_mod.initialise_belief, sender_noise=False)
    )
    modes, split = PAPER_START
    spec = DEFAULT_DECODER.replace(start=StartSettings(sigma_px=INIT_SIGMA, modes=modes, split=split))
    out = run_arm_episode(ArmJob(paper_codebook(), episode, "random", "isam2", "model", 30, 0, decoder=spec))
    assert len(made) == 1
    return out["record"], made


def test_an_indeterminate_window_restarts_its_graph_instead_of_failing(monkeypatch: pytest.MonkeyPatch) -> None:
    """Regression: a wrong hypothesis far outside its camera's view made iSAM2's update throw.

    In experiment episode 22 (random policy) hypothesis 0's update is indeterminate at step 25;
    its graph is restarted from its belief and the episode completes.
    """
    record, made = _arm_episode_estimator(22, monkeypatch)
    assert "error" not in record and len(record["entropy"]) == 31
    assert len(made[0].restarts) == 1
    assert made[0].restarts[0][:2] == (25, 0) and "ndetermin" in made[0].restarts[0][2]


def test_without_far_off_factors_the_window_does_not_become_indeterminate(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same episode 22 with the image margin of ``Camera.can_explain``: no restart is needed."""
    record, made = _arm_episode_estimator(22, monkeypatch, far_off_factors=False)
    assert "error" not in record and len(record["entropy"]) == 31
    assert made[0].restarts == []


def test_a_restart_that_fails_too_is_an_estimator_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """Regression: in experiment episode 75 the restarted graph of hypothesis 2 is indeterminate too.

    That used to escape as GTSAM's bare ``RuntimeError`` from the restart (a traceback from
    ``fgmc run``); it is an :class:`~fg_motioncomm.errors.EstimatorError` naming the hypothesis
    and the step, which the experiment records as a skipped arm episode.
    """
    record, made = _arm_episode_estimator(75, monkeypatch)
    assert record["error"].startswith("isam2: hypothesis 2 failed at step 18 even after restarting its graph")
    assert [r[:2] for r in made[0].restarts] == [(17, 2)]


def test_marginal_falls_back_to_the_bayes_tree(monkeypatch: pytest.MonkeyPatch) -> None:
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 6, np.random.default_rng(4))
    est = ISAM2Estimator(cb.waypoints, initial_belief(log, *PAPER_START), log.camera, log.Q, log.R)
    for u, z in zip(log.controls, log.observations, strict=True):
        est.step(u, z)
    g = est.graphs[2]
    keys = [pose_key(g.k), sender_key(g.k)]
    direct = g.joint_marginal(keys)

    def singular(self, keys, point):
        raise RuntimeError("the smoother's window is not positive definite")

    monkeypatch.setattr(HypothesisSmoother, "window_marginal", singular)
    np.testing.assert_allclose(g.joint_marginal(keys), direct, rtol=1e-7, atol=1e-10)


def test_only_gtsams_indeterminate_error_restarts_and_only_once(monkeypatch: pytest.MonkeyPatch) -> None:
    from fg_motioncomm.errors import EstimatorError

    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 3, np.random.default_rng(2))
    est = ISAM2Estimator(cb.waypoints, initial_belief(log, *PAPER_START), log.camera, log.Q, log.R)

    def other(self, factors, values=None, new_step=False):
        raise RuntimeError("factor keys differ")

    monkeypatch.setattr(HypothesisSmoother, "add", other)
    with pytest.raises(RuntimeError, match="factor keys differ"):
        est.step(log.controls[0], log.observations[0])
    assert est.restarts == []

    def always(self, factors, values=None, new_step=False):
        raise RuntimeError("\nIndeterminate linear system detected while working near variable x1")

    monkeypatch.setattr(HypothesisSmoother, "add", always)
    est = ISAM2Estimator(cb.waypoints, initial_belief(log, *PAPER_START), log.camera, log.Q, log.R)
    with pytest.raises(EstimatorError, match=r"hypothesis 0 failed at step 1 even after restarting"):
        est.step(log.controls[0], log.observations[0])
    assert len(est.restarts) == 1


def test_a_failing_graph_is_restarted_from_its_belief(monkeypatch: pytest.MonkeyPatch) -> None:
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 8, np.random.default_rng(2))
    prior = initial_belief(log, *PAPER_START)
    est = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R)
    ref = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R)
    for u, z in zip(log.controls[:4], log.observations[:4], strict=True):
        est.step(u, z)
        b_ref = ref.step(u, z)
    real = HypothesisSmoother.add
    calls = {"n": 0}

    def fail_once(self, factors, values=None, new_step=False):
        calls["n"] += 1
        if calls["n"] == 2:  # hypothesis 1 of the next step
            real(self, factors, values, new_step)
            raise RuntimeError("Indeterminate linear system detected while working near variable x5")
        return real(self, factors, values, new_step)

    monkeypatch.setattr(HypothesisSmoother, "add", fail_once)
    b = est.step(log.controls[4], log.observations[4])
    b_ref = ref.step(log.controls[4], log.observations[4])
    assert est.restarts == [(4, 1, "Indeterminate linear system detected while working near variable x5")]
    assert est.graphs[1].k == est.graphs[0].k == 5
    # the restarted hypothesis continues from its belief: close to the uninterrupted graph
    np.testing.assert_allclose(b.mean[1], b_ref.mean[1], atol=0.05)
    np.testing.assert_allclose(b.weights, b_ref.weights, atol=0.02)
    np.testing.assert_array_equal(b.mean[[0, 2]], b_ref.mean[[0, 2]])
    monkeypatch.undo()
    for u, z in zip(log.controls[5:], log.observations[5:], strict=True):
        b = est.step(u, z)
        assert np.all(np.isfinite(b.mean)) and np.all(np.linalg.eigvalsh(b.cov) > 0)


def test_window_marginal_equals_isam2_bayes_tree_marginal() -> None:
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 12, np.random.default_rng(3))
    est = ISAM2Estimator(cb.waypoints, initial_belief(log, *PAPER_START), log.camera, log.Q, log.R)
    for u, z in zip(log.controls, log.observations, strict=True):
        est.step(u, z)
        for g in est.graphs:
            keys = [pose_key(g.k), sender_key(g.k)]
            isam = g.smoother.getISAM2()
            ours = g.window_marginal(keys, isam.getLinearizationPoint())
            theirs = isam.jointMarginalCovariance(keys).fullMatrix()
            np.testing.assert_allclose(ours, theirs, rtol=1e-7, atol=1e-10)


def test_compiled_kernels_equal_their_numpy_definitions() -> None:
    """The smoother's numba algebra against the readable numpy definitions, to 1e-12."""
    from fg_motioncomm.estimators._smoother_kernels import (
        condition_kernel,
        motion_noise_kernel,
        paper_update_kernel,
        params_cov_kernel,
        trailing_marginal_kernel,
    )
    from fg_motioncomm.estimators.factors import motion_noise_covariance, params_from_tangent

    rng = np.random.default_rng(4)
    for omega in (rng.normal(size=3), np.array([1e-7, 0.0, -2e-7]), np.array([0.0, 0.0, 3.1])):
        out = np.empty((6, 6))
        motion_noise_kernel(paper_Q()[0:6, 0:6].copy(), omega, out)
        np.testing.assert_allclose(out, motion_noise_covariance(paper_Q(), omega), atol=1e-12)
        X = rng.normal(size=(9, 9))
        C = X @ X.T
        B = params_from_tangent(omega)
        params_cov_kernel(omega, C, out9 := np.empty((9, 9)))
        np.testing.assert_allclose(out9, B @ C @ B.T, atol=1e-12)
        t, x, d = rng.normal(size=3), rng.normal(size=3), rng.normal(size=9)
        mean, cov9 = np.empty(9), np.empty((9, 9))
        paper_update_kernel(omega, t, x, d, C, mean, cov9)
        np.testing.assert_allclose(mean, np.concatenate([omega, t, x]) + B @ d, atol=1e-12)
        np.testing.assert_allclose(cov9, B @ C @ B.T, atol=1e-12)
    X = rng.normal(size=(30, 30))
    H = X @ X.T + 0.1 * np.eye(30)
    cov = np.empty((9, 9))
    assert trailing_marginal_kernel(H, 9, cov)
    np.testing.assert_allclose(cov, np.linalg.inv(H)[-9:, -9:], rtol=1e-9, atol=1e-12)
    assert not trailing_marginal_kernel(H - 2.0 * np.linalg.eigvalsh(H)[-1] * np.eye(30), 9, cov)
    # a time-ordered chain: block-tridiagonal information, the envelope path of the kernel
    Hc = np.zeros((45, 45))
    for j in range(4):
        J = rng.normal(size=(9, 18))
        Hc[9 * j : 9 * j + 18, 9 * j : 9 * j + 18] += J.T @ J
    Hc += 0.5 * np.eye(45)
    assert trailing_marginal_kernel(Hc, 9, cov)
    np.testing.assert_allclose(cov, np.linalg.inv(Hc)[-9:, -9:], rtol=1e-9, atol=1e-12)
    # Kalman conditioning on a whitened 2-D factor
    A, b = rng.normal(size=(2, 9)), rng.normal(size=2)
    Sigma = np.linalg.inv(H[:9, :9])
    R = np.array([[4.0, 1.0], [1.0, 3.0]])
    delta, post = np.empty(9), np.empty((9, 9))
    ll, maha = condition_kernel(A, b, Sigma, float(np.log(np.linalg.det(R))), delta, post)
    S = A @ Sigma @ A.T + np.eye(2)
    ll_ref = -0.5 * (b @ np.linalg.solve(S, b) + np.log(np.linalg.det(S) * np.linalg.det(R)) + 2 * np.log(2 * np.pi))
    K = Sigma @ A.T @ np.linalg.inv(S)
    assert abs(ll - ll_ref) < 1e-12
    assert abs(maha - b @ np.linalg.solve(S, b)) < 1e-12
    np.testing.assert_allclose(delta, K @ b, atol=1e-12)
    np.testing.assert_allclose(post, Sigma - K @ S @ K.T, atol=1e-12)  # the Joseph form's value


@pytest.mark.parametrize("chart", ["paper", "pose3"])
def test_custom_projection_factor_inside_the_estimator_equals_the_builtin(chart: str) -> None:
    """The design's own CustomFactor projection path, run in the estimator, gives the built-in's beliefs.

    Both graphs hold the same factors but for the projection: GTSAM's
    ``GenericProjectionFactorCal3_S2`` against our ``CustomFactor`` with analytic Jacobians.
    """
    cb = paper_codebook()
    log = simulate_episode(cb, "narrow", 15, np.random.default_rng(21))
    prior = initial_belief(log, *PAPER_START)
    ests = {
        p: ISAM2Estimator(
            cb.waypoints, prior, log.camera, log.Q, log.R, settings=ISAM2Settings(chart=chart, projection=p)
        )
        for p in ("builtin", "custom")
    }
    observed = 0
    for u, z in zip(log.controls, log.observations, strict=True):
        a, b = ests["builtin"].step(u, z), ests["custom"].step(u, z)
        np.testing.assert_allclose(b.mean, a.mean, atol=1e-9)
        np.testing.assert_allclose(b.cov, a.cov, atol=1e-9)
        np.testing.assert_allclose(b.log_weights, a.log_weights, atol=1e-9)
        observed += z is not None
    assert observed >= 10
    kinds = {
        type(f).__name__
        for f in (
            ests["custom"].graphs[0].smoother.getFactors().at(i)
            for i in range(ests["custom"].graphs[0].smoother.getFactors().size())
        )
        if f is not None
    }
    assert "CustomFactor" in kinds and "GenericProjectionFactorCal3_S2" not in kinds


def test_a_component_whose_graph_fails_twice_is_dropped_when_its_class_has_another(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With several components per class, one whose restarted graph fails again gets weight 0.

    Its class keeps its other component, so the episode goes on (it used to end with an
    EstimatorError); a class left with no live component is still an error (see above).
    """
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 4, np.random.default_rng(2))
    prior = initial_belief(log, *PAPER_START)
    # two components per class: each class's Gaussian twice, at half its weight
    doubled = GaussianMixtureBelief(
        np.repeat(prior.mean, 2, axis=0), np.repeat(prior.cov, 2, axis=0),
        normalize_log_weights(np.repeat(prior.log_weights, 2)), k=0,
        classes=np.repeat(np.arange(3), 2), n_classes=3,
    )  # fmt: skip
    est = ISAM2Estimator(cb.waypoints, doubled, log.camera, log.Q, log.R)
    real = HypothesisSmoother.add

    def component_3_fails(self, factors, values=None, new_step=False):
        if self is est.graphs[3]:
            raise RuntimeError("\nIndeterminate linear system detected while working near variable x1")
        return real(self, factors, values, new_step)

    monkeypatch.setattr(HypothesisSmoother, "add", component_3_fails)
    b = est.step(log.controls[0], log.observations[0])
    assert [(k, h) for k, h, _ in est.restarts] == [(0, 3), (0, 3)]
    assert est.restarts[-1][2].startswith("dropped: ")
    assert b.log_weights[3] == -np.inf and np.isfinite(b.log_weights[2])
    for u, z in zip(log.controls[1:], log.observations[1:], strict=True):
        b = est.step(u, z)
    assert b.log_weights[3] == -np.inf
    np.testing.assert_allclose(np.exp(b.class_log_weights).sum(), 1.0, rtol=1e-12)
    # class 1 keeps its probability mass in component 2 alone: not ruled out
    assert b.weights[1] > 0.0


def test_a_hypothesis_predicting_the_sender_far_off_the_image_is_not_updated() -> None:
    """A sender predicted 2 cm in front of the lens projects ~10^4 px off: no update, clutter weight.

    Linearised there, the projection's Jacobian is huge, any detection has a small
    Mahalanobis distance, and the update leaves an almost singular covariance (what ended physics
    episodes with an indeterminate iSAM2 graph). Both estimators keep the prediction instead.
    """
    from fg_motioncomm.models import camera as camera_mod

    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 3, np.random.default_rng(5))
    prior = initial_belief(log, *PAPER_START)
    mean = prior.mean.copy()
    # component 1: the sender 2 cm ahead of the camera and 0.5 m to its side (body frame x fwd, y left)
    R1 = so3_exp(mean[1, 0:3])
    disp = sender_displacement(cb.waypoints, 0)[1]  # where the sender flies during the step
    mean[1, 6:9] = mean[1, 3:6] + R1 @ np.array([0.02, 0.5, 0.0]) - disp
    b0 = GaussianMixtureBelief(mean, prior.cov, prior.log_weights, prior.k)
    z = np.array([320.0, 240.0])
    ekf = MultiHypothesisEKF(cb.waypoints, log.camera, log.Q, log.R)
    pred = ekf.predict(b0, np.zeros(6))
    assert abs(pred.z_hat[1, 0] - 320.0) > 10 * log.camera.width and pred.depth[1] > log.camera.min_depth
    assert bool(log.camera.can_explain(pred.z_hat[0], pred.depth[0]))
    for backend in ("numba", "numpy"):
        e = MultiHypothesisEKF(cb.waypoints, log.camera, log.Q, log.R, backend=backend)
        b = e.update(b0, e.predict(b0, np.zeros(6)), z)
        np.testing.assert_array_equal(b.mean[1], pred.mean[1])  # prediction only
        assert not np.allclose(b.mean[0], pred.mean[0])  # the others are updated
    isam = ISAM2Estimator(cb.waypoints, b0, log.camera, log.Q, log.R)
    isam.step(np.zeros(6), z)
    assert isam._pending[1].size() == 0 and isam._pending[0].size() == 1
    # the rule is what keeps it: with an unbounded margin the far-off linearisation is used
    for raw in (
        MultiHypothesisEKF(cb.waypoints, log.camera, log.Q, log.R, backend=b, outlier_gate=False, explain_margin=m)
        for b in ("numba", "numpy")
        for m in (math.inf, 1e9)
    ):
        assert not np.allclose(raw.update(b0, pred, z).mean[1], pred.mean[1])
    with pytest.MonkeyPatch.context() as mp:  # the module's margin is the default, read at each call
        mp.setattr(camera_mod, "EXPLAIN_MARGIN", 1e9)
        assert bool(log.camera.can_explain(pred.z_hat[1], pred.depth[1]))


def test_camera_can_explain_only_what_it_could_have_seen() -> None:
    cam = paper_camera()
    z = np.array([[320.0, 240.0], [-600.0, 240.0], [-700.0, 240.0], [320.0, 1000.0], [np.nan, 1.0]])
    np.testing.assert_array_equal(cam.can_explain(z, np.ones(5)), [True, True, False, False, False])
    assert not cam.can_explain(z[0], -1.0)
