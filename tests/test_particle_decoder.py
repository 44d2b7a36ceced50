"""The online SMC sampler and the decoder whose class weights it gives (``estimators.smc``, ``estimators.particle``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.decoder import PRESETS, decoder_from_dict
from fg_motioncomm.estimators.factory import make_estimator
from fg_motioncomm.estimators.particle import ParticleWeighted
from fg_motioncomm.estimators.settings import ParticleSettings
from fg_motioncomm.estimators.smc import ClassSampler, pixel_log_likelihood_mixed
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.running.replay import replay
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.scenario import paper_Q
from tests.test_reference import _ekf_log_evidence, _near_linear_episode


def _sampler(log, prior, m: int, seed: int, **kw) -> ClassSampler:
    return ClassSampler(prior, m, np.asarray(log.codebook.waypoints), log.camera, log.Q, log.R, particles=500,
                        rng=np.random.default_rng(seed), **kw)  # fmt: skip


def test_dropping_old_columns_changes_no_bit() -> None:
    """A sampler that keeps only its window's columns (a long message) draws and weighs as one that keeps all."""
    cb = paper_codebook()
    log = simulate_episode(cb, "narrow", 25, np.random.default_rng(4))
    from fg_motioncomm.estimators.factory import start_belief

    prior = start_belief(log)
    runs = []
    for cap in (None, 4):
        s = _sampler(log, prior, 1, 0)
        if cap is not None:  # the smallest room the window needs: columns are dropped every few steps
            s._cap = cap
            s.S, s.G, s.L, s.LQ = s.S[:, :cap].copy(), s.G[:, :cap].copy(), s.L[:, :cap].copy(), s.LQ[:, :cap].copy()
        ev = [s.advance(u, z).log_increment for u, z in zip(log.controls, log.observations, strict=True)]
        runs.append((np.array(ev), *s.particle_states()))
        if cap is not None:
            assert s.base > 0  # columns were dropped
    for a, b in zip(*runs, strict=True):
        assert np.array_equal(a, b)


def test_online_evidence_equals_the_linear_gaussian_limit() -> None:
    """Near-linear model: every class's online log-evidence within 0.05 + 3 / sqrt(N) of the EKF's exact one."""
    cb, log, prior = _near_linear_episode()
    exact = _ekf_log_evidence(cb, log, prior)
    n = 2000
    settings = ParticleSettings(count=n)
    inner = make_estimator(PRESETS["paper"], cb, log.camera, log.Q, log.R, prior)
    est = ParticleWeighted(inner, prior, np.asarray(cb.waypoints), log.camera, log.Q, log.R, settings,
                           np.random.default_rng(0), class_names=tuple(cb.class_names))  # fmt: skip
    m = cb.index(log.truth_class)
    for k, (u, z) in enumerate(zip(log.controls, log.observations, strict=True), start=1):
        est.step(u, z)
        assert abs(est.samplers[m].log_evidence - exact[k, m]) < 0.05 + 3.0 / math.sqrt(n)
    # the belief's class weights are the samplers' posterior, the components' split kept
    assert np.allclose(est.belief.class_log_weights, est.class_log_posterior)
    assert est.belief.weights.argmax() == m


def test_a_held_step_uses_the_hold_noise() -> None:
    """``advance(..., Q=...)`` replaces the process noise: a step held with a tiny receiver noise keeps the pose."""
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 2, np.random.default_rng(1))
    from fg_motioncomm.estimators.factory import start_belief

    prior = start_belief(log)
    spread = {}
    for name, Q in (("moving", None), ("held", np.diag([1e-12] * 6 + list(np.diag(paper_Q())[6:])))):
        s = _sampler(log, prior, 0, 3)
        s.advance(np.zeros(6), None, Q)
        noise = s.S[:, s._c(1)] - s.G[:, s._c(1)]  # each particle's draw of the process noise
        spread[name] = noise[:, 0:6].std(axis=0)
    moving = np.sqrt(np.diag(paper_Q())[0:6])
    assert np.all(np.abs(spread["moving"] / moving - 1.0) < 0.15)  # 500 draws: a few percent
    assert np.all(spread["held"] < 1e-5)


def test_the_false_alarm_share_bounds_a_detection_s_likelihood() -> None:
    """With ``clutter_share = e`` a far detection costs ``log(e / (W H))``, not the Gaussian's tail."""
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 1, np.random.default_rng(2))
    s = np.asarray(log.truth_states[1:2])
    from fg_motioncomm.estimators.smc import GaussianDensity

    pixel = GaussianDensity(np.asarray(log.R))
    cam = log.camera
    z0 = log.observations[0]
    far = np.array([1.0, 1.0]) if z0 is None or z0[0] > 320 else np.array([630.0, 470.0])
    plain = pixel_log_likelihood_mixed(s, far, cam, pixel, 0.0)[0]
    mixed = pixel_log_likelihood_mixed(s, far, cam, pixel, 0.01)[0]
    floor = math.log(0.01 / (cam.width * cam.height))
    assert plain < floor - 10
    assert floor <= mixed < floor + 1e-6


def test_replay_reproduces_the_particle_weights_bit_for_bit() -> None:
    """The samplers' stream is seeded by the spec and the start: two replays of a log give the same weights."""
    cb = paper_codebook()
    log = simulate_episode(cb, "tilted", 6, np.random.default_rng(5))
    spec = PRESETS["default"].replace(particles=ParticleSettings(count=300, clutter_share=0.01))
    a = [b.log_weights for b in replay(log, decoder=spec).beliefs]
    b = [b.log_weights for b in replay(log, decoder=spec).beliefs]
    reseeded = spec.replace(particles=ParticleSettings(count=300, seed=1, clutter_share=0.01))
    other = [b.log_weights for b in replay(log, decoder=reseeded).beliefs]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, other, strict=True))


@pytest.mark.parametrize(
    ("particles", "needle"),
    [
        ({"count": 50}, "particles.count: expected 0 (off) or a whole number >= 100, got 50"),
        ({"clutter_share": 0.9}, "particles.clutter_share: expected a number in [0, 0.5], got 0.9"),
        ({"window": 0}, "particles.window: expected a whole number >= 1, got 0"),
        ({"particles": 3}, "particles.particles: unknown key"),
    ],
)
def test_impossible_particle_settings_are_refused_in_one_line(particles: dict, needle: str) -> None:
    with pytest.raises(InputError) as err:
        decoder_from_dict({"particles": particles})
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_the_paper_s_receiver_has_no_samplers() -> None:
    """``paper`` and ``ekf-twin`` keep their hypotheses' own weights (Algorithm 1; the EKF's twin)."""
    assert not PRESETS["paper"].particles.enabled
    assert not PRESETS["ekf-twin"].particles.enabled
    assert PRESETS["default"].particles.enabled


@pytest.mark.parametrize("iterations", [1, 3])
def test_the_compiled_proposal_is_the_numpy_one(iterations: int) -> None:
    """The compiled ``linearised_proposal`` is the numpy one to 1e-9, particles behind the camera included."""
    from fg_motioncomm.estimators.smc import linearised_proposal, linearised_proposal_numpy
    from fg_motioncomm.scenario import paper_R

    cb = paper_codebook()
    log = simulate_episode(cb, "narrow", 3, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    f = log.truth_states[2] + rng.multivariate_normal(np.zeros(9), paper_Q() * 25.0, size=400)
    f[:7, 6] -= 40.0  # these senders are behind the camera: h is undefined there
    z = np.array([300.0, 200.0])
    a = linearised_proposal(f, z, log.camera, paper_Q(), 1.5 * paper_R(), iterations)
    b = linearised_proposal_numpy(f, z, log.camera, paper_Q(), 1.5 * paper_R(), iterations)
    assert np.array_equal(a[0], b[0]) and (~a[0]).sum() >= 7
    for x, y in zip(a[1:], b[1:], strict=True):
        assert np.allclose(x, y, rtol=1e-9, atol=1e-9)
