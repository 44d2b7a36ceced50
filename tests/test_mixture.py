"""Mixture management over an episode: prune, merge, cap, split (estimators/mixture.py); estimators carry on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.isam2 import ISAM2Estimator
from fg_motioncomm.estimators.mixture import (
    MixtureSettings,
    curvature_ratio,
    manage_mixture,
    merge_cost,
    moment_match,
    split_informative,
)
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.running.replay import initial_belief
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.scenario import PAPER_START


@pytest.fixture(scope="module")
def episode():
    cb = paper_codebook()
    log = simulate_episode(cb, "tilted", 12, np.random.default_rng(3))
    return cb, log, initial_belief(log, *PAPER_START)


def _class_moments(b: GaussianMixtureBelief, c: int) -> tuple[np.ndarray, np.ndarray]:
    idx = b.components_of(c)
    return moment_match(np.exp(b.log_weights[idx]), b.mean[idx], b.cov[idx])


def test_moment_match_of_the_three_split_pieces_is_the_component(episode) -> None:
    cb, log, prior = episode
    split = split_informative(prior, np.asarray(cb.waypoints), log.camera, log.R)
    for c in range(3):
        mu, cov = _class_moments(split, c)
        np.testing.assert_allclose(mu, prior.mean[c], atol=1e-12)
        np.testing.assert_allclose(cov, prior.cov[c], atol=1e-12)


def test_merge_cost_is_zero_for_twins_and_grows_with_the_distance() -> None:
    cov = np.eye(9) * 0.01
    mu = np.zeros(9)
    assert merge_cost(0.5, mu, cov, 0.5, mu, cov) == pytest.approx(0.0, abs=1e-12)
    near, far = mu.copy(), mu.copy()
    near[0], far[0] = 0.01, 1.0
    # two halves one sigma apart along one axis: Sigma_ij = diag(1.25 s^2, s^2, ...): B = 0.5 log 1.25
    assert merge_cost(0.5, mu, cov, 0.5, near * 20, cov) == pytest.approx(0.5 * math.log(1.0 + 0.25 * 4.0), rel=1e-9)
    assert merge_cost(0.5, mu, cov, 0.5, near, cov) < merge_cost(0.5, mu, cov, 0.5, far, cov)


def test_a_split_belief_merges_back_to_its_moments_and_keeps_class_probabilities(episode) -> None:
    cb, log, prior = episode
    split = split_informative(prior, np.asarray(cb.waypoints), log.camera, log.R)
    merged, origin = manage_mixture(split, cb.waypoints, log.camera, log.R, MixtureSettings(merge_below=10.0))
    assert merged.n_hypotheses == 3 and np.all(origin == -1)
    np.testing.assert_allclose(merged.weights, prior.weights, atol=1e-12)
    for c in range(3):
        j = int(merged.components_of(c)[0])
        np.testing.assert_allclose(merged.mean[j], prior.mean[c], atol=1e-12)
        np.testing.assert_allclose(merged.cov[j], prior.cov[c], atol=1e-12)


def test_nothing_to_do_keeps_every_component_as_it_is(episode) -> None:
    cb, log, prior = episode
    out, origin = manage_mixture(prior, cb.waypoints, log.camera, log.R, MixtureSettings())
    assert origin.tolist() == [0, 1, 2]
    np.testing.assert_array_equal(out.mean, prior.mean)
    np.testing.assert_allclose(out.log_weights, prior.log_weights, atol=1e-15)


def test_a_negligible_component_is_pruned_and_its_class_keeps_its_probability(episode) -> None:
    cb, log, prior = episode
    lw = np.log([0.3, 0.2, 0.2 * 1e-5, 0.5 - 0.2 * 1e-5])
    b = GaussianMixtureBelief(
        np.concatenate([prior.mean, prior.mean[1:2] + 0.5]), np.concatenate([prior.cov, prior.cov[1:2]]), lw,
        classes=[0, 1, 1, 2], n_classes=3,
    )  # fmt: skip
    out, origin = manage_mixture(b, cb.waypoints, log.camera, log.R, MixtureSettings(merge_below=0.0))
    assert origin.tolist() == [0, 1, 3]
    np.testing.assert_allclose(out.weights, b.weights, atol=1e-12)


def test_the_cap_merges_the_cheapest_pairs(episode) -> None:
    cb, log, prior = episode
    split = split_informative(prior, np.asarray(cb.waypoints), log.camera, log.R)
    out, _ = manage_mixture(split, cb.waypoints, log.camera, log.R, MixtureSettings(merge_below=0.0, max_per_class=2))
    assert [out.components_of(c).size for c in range(3)] == [2, 2, 2]
    np.testing.assert_allclose(out.weights, prior.weights, atol=1e-12)
    for c in range(3):  # merging by moments keeps each class's moments
        for got, want in zip(_class_moments(out, c), (prior.mean[c], prior.cov[c]), strict=True):
            np.testing.assert_allclose(got, want, atol=1e-10)


def test_a_strained_component_is_split_up_to_the_cap_and_its_moments_are_kept(episode) -> None:
    cb, log, prior = episode
    ratios = [curvature_ratio(prior.mean[c], prior.cov[c], log.camera, log.R) for c in range(3)]
    bound = float(np.median(ratios))  # splits the component(s) above the median only
    s = MixtureSettings(merge_below=0.0, max_per_class=3, split_above=bound)
    out, origin = manage_mixture(prior, cb.waypoints, log.camera, log.R, s)
    sizes = [out.components_of(c).size for c in range(3)]
    assert sizes == [3 if r > bound else 1 for r in ratios]
    np.testing.assert_allclose(out.weights, prior.weights, atol=1e-12)
    for c in range(3):
        for got, want in zip(_class_moments(out, c), (prior.mean[c], prior.cov[c]), strict=True):
            np.testing.assert_allclose(got, want, atol=1e-10)
    assert (origin == -1).sum() == 3 * sum(r > bound for r in ratios)


def test_curvature_ratio_shrinks_with_the_covariance(episode) -> None:
    """The second-order spread is quadratic in Sigma: a quarter of the covariance, a sixteenth of the ratio."""
    _, log, prior = episode
    r1 = curvature_ratio(prior.mean[0], prior.cov[0], log.camera, log.R)
    r2 = curvature_ratio(prior.mean[0], prior.cov[0] / 4.0, log.camera, log.R)
    assert r2 == pytest.approx(r1 / 16.0, rel=1e-9)


@pytest.mark.parametrize(
    ("field", "value"),
    [("prune_below", 1.0), ("prune_below", -0.1), ("merge_below", -1.0), ("max_per_class", 0), ("split_above", 0.0)],
)
def test_impossible_settings_are_refused(field: str, value: float) -> None:
    with pytest.raises(InputError, match=f"^{field}: "):
        MixtureSettings(**{field: value})


def test_an_isam2_estimator_restarted_from_its_belief_equals_one_started_there(episode) -> None:
    """replace_belief with every origin -1 restarts each graph: the same as a new estimator at that belief."""
    cb, log, prior = episode
    a = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R)
    pairs = list(zip(log.controls, log.observations, strict=True))
    for u, z in pairs[:5]:
        a.step(u, z)
    b = ISAM2Estimator(cb.waypoints, a.belief, log.camera, log.Q, log.R)
    a.replace_belief(a.belief, [-1, -1, -1])
    for u, z in pairs[5:]:
        ba, bb = a.step(u, z), b.step(u, z)
        np.testing.assert_allclose(ba.mean, bb.mean, atol=1e-9)
        np.testing.assert_allclose(ba.log_weights, bb.log_weights, atol=1e-9)


def test_kept_graphs_keep_their_window(episode) -> None:
    """Identity origins change nothing, bit for bit; a restart forgets the smoothing window, which shows."""
    cb, log, prior = episode
    pairs = list(zip(log.controls, log.observations, strict=True))
    ests = [ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R) for _ in range(3)]
    for u, z in pairs[:5]:
        for e in ests:
            e.step(u, z)
    ests[1].replace_belief(ests[1].belief, [0, 1, 2])
    ests[2].replace_belief(ests[2].belief, [-1, -1, -1])
    for u, z in pairs[5:]:
        b0, b1, b2 = (e.step(u, z) for e in ests)
        np.testing.assert_array_equal(b0.mean, b1.mean)
    assert np.abs(b2.mean - b0.mean).max() > 1e-6


def test_replace_belief_refuses_a_belief_of_another_step(episode) -> None:
    cb, log, prior = episode
    a = ISAM2Estimator(cb.waypoints, prior, log.camera, log.Q, log.R)
    a.step(log.controls[0], log.observations[0])
    with pytest.raises(ValueError, match="expected a belief at step 1"):
        a.replace_belief(prior, [0, 1, 2])


@pytest.mark.parametrize("estimator", ["isam2", "ekf"])
def test_a_managed_receiver_splits_and_merges_and_its_classes_stay_normalised(estimator: str) -> None:
    from fg_motioncomm.running.closed_loop import run_episode

    cb = paper_codebook()
    mix = MixtureSettings(max_per_class=3, split_above=1.0)
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
    from fg_motioncomm.estimators.settings import StartSettings

    spec = DEFAULT_DECODER.replace(mixture=mix, start=StartSettings(modes=1))
    res = run_episode(cb, "wide", policy="greedy", decoder=spec, estimator=estimator, steps=8, seed=2)
    counts = [b.n_hypotheses for b in res.beliefs]
    assert counts[0] == 3 and max(counts) > 3 and max(counts) <= 9
    for b in res.beliefs:
        assert b.weights.sum() == pytest.approx(1.0) and all(b.components_of(c).size >= 1 for c in range(3))
        assert np.all(np.linalg.eigvalsh(b.cov) > 0)


def test_an_undecided_managed_episode_gets_its_verdict() -> None:
    """Regression: the undecided verdict indexed the prior with a component of the (larger) final belief."""
    from fg_motioncomm.running.closed_loop import run_episode

    cb = paper_codebook()
    mix = MixtureSettings(max_per_class=5, split_above=1e-6)
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER

    spec = DEFAULT_DECODER.replace(mixture=mix, threshold=0.999999)
    res = run_episode(cb, "wide", policy="stay", decoder=spec, estimator="ekf", steps=2, seed=2)
    assert res.beliefs[-1].n_hypotheses > res.beliefs[0].n_hypotheses
    assert res.verdict.decision is None and "undecided" in res.verdict.describe()
