"""Mixture components that carry classes: several Gaussians per class (issue "Trustworthy decoding").

The strongest check available without a reference posterior: splitting a component into two
identical halves changes nothing. Class probabilities, the class entropy, every estimator's and
the planner's results must then equal those of the unsplit belief; an error in the component ->
class bookkeeping (a wrong class's waypoints, weights normalised per class instead of over the
mixture, component instead of class entropy) breaks the equality.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_motioncomm.belief import GaussianMixtureBelief, class_log_weights
from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.estimators.init import fit_pose, fit_pose_modes, initialise_belief
from fg_motioncomm.estimators.isam2 import ISAM2Estimator
from fg_motioncomm.estimators.settings import StartSettings
from fg_motioncomm.formats.codebook import load_codebook, paper_codebook
from fg_motioncomm.planners import BeliefMDP, make_policy
from fg_motioncomm.running.closed_loop import run_episode, seed_sequence
from fg_motioncomm.running.replay import initial_belief
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.scenario import INIT_SIGMA

CB = paper_codebook()


def split(b: GaussianMixtureBelief, m: int) -> GaussianMixtureBelief:
    """``b`` with component ``m`` replaced, in place, by two identical halves (components m and m + 1).

    In place, so that the cumulative weights partition [0, 1) as before and a uniform draw picks
    the same (halved) component as it picked the whole one.
    """
    idx = list(range(m)) + [m, m] + list(range(m + 1, b.n_hypotheses))
    lw = b.log_weights[idx].copy()
    lw[m : m + 2] -= math.log(2.0)
    classes = np.array([b.classes[i] for i in idx])
    return GaussianMixtureBelief(b.mean[idx], b.cov[idx], lw, b.k, classes, b.n_classes)


@pytest.fixture(scope="module")
def log():
    return simulate_episode(CB, "tilted", 20, np.random.default_rng(3))


def test_class_weights_are_the_log_sum_exp_of_their_components() -> None:
    lw = np.log([0.1, 0.2, 0.3, 0.4])
    out = class_log_weights(lw, [2, 0, 2, 0], 3)
    np.testing.assert_allclose(np.exp(out), [0.6, 0.0, 0.4], atol=1e-15)
    b = GaussianMixtureBelief(np.zeros((4, 9)), np.tile(np.eye(9), (4, 1, 1)), lw, 0, [2, 0, 2, 0], 3)
    assert b.map_index == 0 and b.map_component == 3 and not b.one_per_class
    assert b.entropy == pytest.approx(-(0.6 * math.log(0.6) + 0.4 * math.log(0.4)), abs=1e-12)
    one = GaussianMixtureBelief(np.zeros((3, 9)), np.tile(np.eye(9), (3, 1, 1)), np.log([0.2, 0.3, 0.5]))
    assert one.one_per_class and one.class_log_weights is one.log_weights  # the paper's belief: the same numbers


def test_no_class_probability_exceeds_one_after_rounding(tmp_path) -> None:
    # Normalised log-weights whose class sum rounds to 2.2e-16 > 0 without the clamp (exp = 1 + 2 ulp):
    # a trace written from such a belief was refused by its own reader (seen on numpy 2.4).
    lw = np.array([-2.948087481481921, -0.05386491647871011, -799.7418986154338])
    out = class_log_weights(lw, [0, 0, 1], 2)
    assert out[0] <= 0.0 and np.exp(out[0]) <= 1.0
    assert out[0] == pytest.approx(0.0, abs=1e-15)
    from fg_motioncomm.formats.trace import load_trace, save_trace, trace_from_dict, trace_to_dict

    b = GaussianMixtureBelief(np.zeros((3, 9)), np.tile(np.eye(9), (3, 1, 1)), lw, 0, [0, 0, 1], 2)
    d = trace_to_dict("ekf", ("a", "b"), [b])
    assert d["steps"][0]["weights"]["a"] <= 1.0
    save_trace(trace_from_dict(d), tmp_path / "t.json")
    assert load_trace(tmp_path / "t.json").beliefs[0].weights[0] == pytest.approx(1.0, abs=1e-15)


def test_a_trace_weight_an_ulp_above_one_reads_back_and_one_far_above_is_refused() -> None:
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.trace import trace_from_dict, trace_to_dict

    b = GaussianMixtureBelief(np.zeros((2, 9)), np.tile(np.eye(9), (2, 1, 1)), np.log([1.0, 1e-300]))
    d = trace_to_dict("ekf", ("a", "b"), [b])
    d["steps"][0]["weights"] = {"a": 1.0000000000000004, "b": 0.0}  # written by another tool as exp(log w)
    assert trace_from_dict(d).beliefs[0].weights[0] <= 1.0
    d["steps"][0]["weights"] = {"a": 1.01, "b": -0.01}
    with pytest.raises(InputError, match=r"trace.steps\[0\].weights.a: expected a probability in \[0, 1\], got 1.01"):
        trace_from_dict(d)


def test_a_bad_class_map_is_refused() -> None:
    with pytest.raises(ValueError, match="belief.classes"):
        GaussianMixtureBelief(np.zeros((2, 9)), np.tile(np.eye(9), (2, 1, 1)), np.log([0.5, 0.5]), 0, [0, 3], 2)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_ekf_split_component_changes_nothing(log, backend: str) -> None:
    ekf = MultiHypothesisEKF(CB.waypoints, log.camera, log.Q, log.R, backend=backend)
    a = initial_belief(log)
    b = split(a, 1)
    for u, z in zip(log.controls, log.observations, strict=True):
        a, b = ekf.step(a, u, z), ekf.step(b, u, z)
        np.testing.assert_allclose(b.weights, a.weights, atol=1e-12)
        np.testing.assert_allclose(b.mean[1], a.mean[1], atol=1e-9)  # each half moved with class 1's waypoints
        np.testing.assert_allclose(b.mean[2], a.mean[1], atol=1e-9)
        assert b.entropy == pytest.approx(a.entropy, abs=1e-12) and b.map_index == a.map_index


def test_isam2_split_component_changes_nothing(log) -> None:
    a0 = initial_belief(log)
    ea = ISAM2Estimator(CB.waypoints, a0, log.camera, log.Q, log.R)
    eb = ISAM2Estimator(CB.waypoints, split(a0, 2), log.camera, log.Q, log.R)
    assert len(eb.graphs) == 4
    for u, z in zip(log.controls, log.observations, strict=True):
        a, b = ea.step(u, z), eb.step(u, z)
        np.testing.assert_allclose(b.weights, a.weights, atol=1e-9)
        np.testing.assert_allclose(b.mean[3], a.mean[2], atol=1e-7)


def test_planner_transition_of_a_split_belief_is_the_same(log) -> None:
    mdp = BeliefMDP(MultiHypothesisEKF(CB.waypoints, log.camera, log.Q, log.R))
    numpy_mdp = BeliefMDP(MultiHypothesisEKF(CB.waypoints, log.camera, log.Q, log.R), backend="numpy")
    a = initial_belief(log)
    b = split(a, 0)
    rng = np.random.default_rng(0)
    for _ in range(60):
        act, u, n = int(rng.integers(mdp.n_actions)), float(rng.random()), rng.standard_normal(2)
        ta, tb, tn = mdp.transition(a, act, u, n), mdp.transition(b, act, u, n), numpy_mdp.transition(b, act, u, n)
        assert ta.observed == tb.observed == tn.observed
        assert tb.reward == pytest.approx(ta.reward, abs=1e-10) and tn.reward == pytest.approx(tb.reward, abs=1e-10)
        np.testing.assert_allclose(tb.belief.weights, ta.belief.weights, atol=1e-12)
        np.testing.assert_allclose(tn.belief.log_weights, tb.belief.log_weights, atol=1e-10)


def test_mcts_plans_a_split_belief_as_the_unsplit_one(log) -> None:
    mdp = BeliefMDP(MultiHypothesisEKF(CB.waypoints, log.camera, log.Q, log.R))
    pol = make_policy("mcts", mdp)
    a = initial_belief(log)
    ua, ia = pol.plan(a, np.random.default_rng(5))
    ub, ib = pol.plan(split(a, 1), np.random.default_rng(5))  # reallocates its store for 4 components
    np.testing.assert_allclose(ib.action_values, ia.action_values, atol=1e-8)
    np.testing.assert_array_equal(ub, ua)
    uc, _ = pol.plan(a, np.random.default_rng(5))  # and back
    np.testing.assert_array_equal(uc, ua)


def test_multimodal_start_weighs_each_class_by_its_laplace_evidence_and_finds_the_minima(log) -> None:
    # the paper's flat eq. 22 (sigma = 100 px) keeps every minimum; the default sigma keeps the plausible ones
    one = initialise_belief(CB.waypoints, log.init_observations, log.camera, log.R, log.Q, sigma=INIT_SIGMA)
    many = initialise_belief(CB.waypoints, log.init_observations, log.camera, log.R, log.Q, modes=4, sigma=INIT_SIGMA)
    assert many.n_hypotheses > one.n_hypotheses and many.n_classes == CB.M
    evidence = []
    for m in range(CB.M):
        fits = fit_pose_modes(CB.waypoints[m], log.init_observations, log.camera, log.R, sender_cov=log.Q[6:9, 6:9])
        best = fit_pose(CB.waypoints[m], log.init_observations, log.camera, log.R)
        assert fits[0].residual_sq <= best.residual_sq * (1 + 1e-9) + 1e-9
        assert [f.residual_sq for f in fits] == sorted(f.residual_sq for f in fits)
        assert 1 <= many.components_of(m).size <= 4
        # by hand: sum over the minima of exp(-r / (2 sigma^2)) sqrt(det Sigma)
        laplace = [math.exp(-f.residual_sq / (2 * INIT_SIGMA**2)) * math.sqrt(np.linalg.det(f.cov)) for f in fits]
        evidence.append(sum(laplace))
    np.testing.assert_allclose(many.weights, np.array(evidence) / sum(evidence), rtol=1e-9)
    with pytest.raises(Exception, match="modes"):
        initialise_belief(CB.waypoints, log.init_observations, log.camera, log.R, log.Q, modes=0)


def test_a_planar_start_has_both_poses_of_the_ambiguity() -> None:
    """IPPE's two poses of a planar codebook seen near face-on are both kept when both fit."""
    cb = load_codebook("paper")
    counts = []
    for s in range(12):
        lg = simulate_episode(cb, cb.class_names[s % 3], 1, np.random.default_rng(100 + s))
        b = initialise_belief(cb.waypoints, lg.init_observations, lg.camera, lg.R, lg.Q, modes=4)
        counts.append(b.n_hypotheses)
    assert max(counts) > cb.M  # some start leaves a second plausible pose


@pytest.mark.parametrize("estimator", ["ekf", "isam2"])
def test_closed_loop_with_a_multimodal_start_runs_and_is_reproducible(estimator: str) -> None:
    runs = [
        run_episode(
            CB,
            "narrow",
            policy="greedy",
            decoder=DEFAULT_DECODER.replace(start=StartSettings(modes=3, split=1)),
            estimator=estimator,
            steps=8,
            seed=seed_sequence(7, 1),
        )
        for _ in range(2)
    ]
    assert runs[0].beliefs[0].n_hypotheses > CB.M
    for a, b in zip(runs[0].beliefs, runs[1].beliefs, strict=True):
        np.testing.assert_array_equal(a.log_weights, b.log_weights)
        np.testing.assert_array_equal(a.classes, b.classes)


def _class_moments(b: GaussianMixtureBelief, m: int) -> tuple[np.ndarray, np.ndarray, float]:
    idx = b.components_of(m)
    w = np.exp(b.log_weights[idx])
    p = float(w.sum())
    w = w / p
    mu = w @ b.mean[idx]
    cov = sum(wi * (b.cov[j] + np.outer(b.mean[j] - mu, b.mean[j] - mu)) for wi, j in zip(w, idx, strict=True))
    return mu, cov, p


@pytest.mark.parametrize("times", [1, 2])
def test_informative_split_keeps_every_class_moment(log, times: int) -> None:
    from fg_motioncomm.estimators.mixture import split_informative

    b = initial_belief(log)
    s = split_informative(b, CB.waypoints, log.camera, log.R, times)
    assert s.n_hypotheses == CB.M * 3**times and s.n_classes == CB.M
    for m in range(CB.M):
        mu, cov, p = _class_moments(s, m)
        assert p == pytest.approx(b.weights[m], abs=1e-12)
        np.testing.assert_allclose(mu, b.mean[m], atol=1e-12)
        np.testing.assert_allclose(cov, b.cov[m], atol=1e-12)
    assert np.all(np.linalg.eigvalsh(s.cov) > 0)
    # each split quarters the variance along one direction: det shrinks by 1/4 per split
    for m in range(CB.M):
        ratio = np.linalg.det(s.cov[s.components_of(m)]) / np.linalg.det(b.cov[m])
        np.testing.assert_allclose(ratio, 0.25**times, rtol=1e-6)


def test_informative_direction_is_where_one_execution_informs_most(log) -> None:
    """Pieces along the returned direction differ in the image more than along any other unit direction."""
    from fg_motioncomm.estimators.mixture import informative_direction
    from fg_motioncomm.models import observe_jacobian

    b = initial_belief(log)
    m = 0
    d = informative_direction(b.mean[m], b.cov[m], CB.waypoints[m], log.camera, log.R)
    L = np.linalg.cholesky(b.cov[m])
    e = np.linalg.solve(L, d)
    assert np.linalg.norm(e) == pytest.approx(1.0, abs=1e-9)

    def spread(v: np.ndarray) -> float:  # sum over waypoints of the squared pixel shift of a step L v
        total = 0.0
        for w in CB.waypoints[m]:
            s = b.mean[m].copy()
            s[6:9] = w
            total += float(np.sum((observe_jacobian(s, log.camera) @ (L @ v)) ** 2))
        return total

    rng = np.random.default_rng(0)
    others = rng.normal(size=(200, 9))
    others /= np.linalg.norm(others, axis=1, keepdims=True)
    assert spread(e) >= max(spread(v) for v in others) - 1e-9


def test_a_multimodal_trace_is_version_2_and_reads_back(log, tmp_path) -> None:
    import json

    from fg_motioncomm.estimators.mixture import split_informative
    from fg_motioncomm.formats.trace import TraceWriter, load_trace, trace_to_dict

    ekf = MultiHypothesisEKF(CB.waypoints, log.camera, log.Q, log.R)
    b0 = split_informative(initial_belief(log), CB.waypoints, log.camera, log.R, 1)
    beliefs = ekf.run(b0, log.controls[:5], log.observations[:5])
    d = trace_to_dict("ekf", CB.class_names, beliefs)
    assert d["format"] == "fgmc-trace/2" and len(d["steps"][0]["components"]) == 9
    path = tmp_path / "t.json"
    with TraceWriter(path, "ekf", CB.class_names) as w:
        for b in beliefs:
            w.write(b)
    assert json.loads(path.read_text()) == json.loads(json.dumps(d))  # streamed == in memory
    from fg_motioncomm.formats.trace import estimated_trace_bytes

    estimate = estimated_trace_bytes(b0, CB.class_names, len(beliefs) - 1)  # sized for the component table too
    assert 0.8 < estimate / path.stat().st_size < 1.25
    back = load_trace(path)
    for a, b in zip(beliefs, back.beliefs, strict=True):
        np.testing.assert_allclose(b.weights, a.weights, atol=1e-12)
        np.testing.assert_array_equal(b.classes, a.classes)
        np.testing.assert_allclose(b.mean, a.mean, atol=0)
    # version-1 keys keep their meaning: the class weights, and each class's moment-matched mean
    s = d["steps"][3]
    for m, c in enumerate(CB.class_names):
        assert s["weights"][c] == pytest.approx(beliefs[3].weights[m], abs=1e-15)
        mu, _, _ = _class_moments(beliefs[3], m)
        np.testing.assert_allclose(s["mean"][c], mu, atol=1e-12)
    # a one-component-per-class trace is version 1, as before
    assert (
        trace_to_dict("ekf", CB.class_names, ekf.run(initial_belief(log), log.controls[:2], log.observations[:2]))[
            "format"
        ]
        == "fgmc-trace/1"
    )
    bad = json.loads(path.read_text())
    bad["steps"][1]["components"][0]["weight"] += 0.01
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.trace import trace_from_dict

    with pytest.raises(InputError, match=r"steps\[1\]\.components: the weights of class"):
        trace_from_dict(bad)
