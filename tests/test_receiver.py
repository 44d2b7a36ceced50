"""The online ``fg_motioncomm.Receiver``: what a robot drives, and what ``fgmc run`` and ``replay`` drive."""

from __future__ import annotations

import numpy as np
import pytest

import fg_motioncomm
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
from fg_motioncomm.estimators.factory import make_estimator
from fg_motioncomm.estimators.init import initialise_belief
from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.metrics import final_decision
from fg_motioncomm.models import paper_camera
from fg_motioncomm.running.closed_loop import run_episode
from fg_motioncomm.running.model_world import ModelWorld
from fg_motioncomm.running.replay import replay
from fg_motioncomm.scenario import DEFAULT_INIT_MODES

CB = load_codebook("paper")
W = np.asarray(CB.waypoints)


def test_the_package_exports_it() -> None:
    from fg_motioncomm.running.receiver import Receiver

    assert fg_motioncomm.Receiver is Receiver


@pytest.mark.parametrize("estimator", ["ekf", "isam2"])
def test_driven_by_hand_it_decodes_as_the_estimator_wired_directly(estimator: str) -> None:
    """Two routes to the same beliefs: the Receiver, and initialise_belief + the estimator by hand."""
    world = ModelWorld(W, 1, camera=paper_camera())
    rng = np.random.default_rng(5)
    views = world.reset(rng)
    rx = fg_motioncomm.Receiver(CB, paper_camera(), estimator=estimator, policy="random", rng=3)
    for j, z in enumerate(views):
        b0 = rx.observe_stationary(z)
        assert (b0 is None) == (j < CB.n) and rx.initialised == (j == CB.n)
    prior = initialise_belief(W, views, paper_camera(), rx.R, rx.Q, class_names=CB.class_names,
                              modes=DEFAULT_INIT_MODES)  # fmt: skip
    est = make_estimator(DEFAULT_DECODER.with_estimator(estimator), CB, paper_camera(), rx.Q, rx.R, prior)
    np.testing.assert_array_equal(rx.belief.mean, prior.mean)
    for _ in range(6):
        u = rx.plan()
        assert u.shape == (6,) and rx.last_plan is not None and rx.last_plan.policy == "random"
        z = world.step(u, rng)
        b = rx.step(u, z)
        ref = est.step(u, z)
        np.testing.assert_array_equal(b.log_weights, ref.log_weights)
        np.testing.assert_array_equal(b.mean, ref.mean)
    assert rx.k == 6 and rx.belief.k == 6
    np.testing.assert_array_equal(rx.posterior, ref.weights)
    e = rx.estimate
    i = ref.map_component
    np.testing.assert_array_equal(np.concatenate([e.omega, e.t, e.sender]), ref.mean[i])
    np.testing.assert_array_equal(e.pose_cov, ref.cov[i][:6, :6])
    assert e.class_name == CB.class_names[ref.map_index] and e.k == 6
    # what it was given replays to the same beliefs
    again = replay(rx.log, estimator)
    np.testing.assert_array_equal(again.final.log_weights, b.log_weights)


def test_the_decision_is_the_final_decision_of_the_history_at_every_step() -> None:
    """The constant-memory decision against metrics.final_decision over the weights so far."""
    res = run_episode(CB, "narrow", policy="random", estimator="ekf", steps=20, seed=2)
    for threshold in (0.4, 0.5, 0.6):  # this episode wavers: decisions come, go and change class
        spec = DEFAULT_DECODER.replace(threshold=threshold)
        rx = fg_motioncomm.Receiver(CB, res.log.camera, rng=0, decoder=spec, estimator="ekf", policy=None)
        for z in res.log.init_observations:
            rx.observe_stationary(z)
        history = [rx.posterior]
        changes = 0
        for u, z in zip(res.log.controls, res.log.observations, strict=True):
            before = rx.decision
            rx.step(u, z)
            history.append(rx.posterior)
            assert rx.decision == final_decision(np.array(history), CB.class_names, threshold)
            changes += before != rx.decision
        assert changes >= 1  # the run exercises the bookkeeping


def test_it_refuses_what_a_robot_could_get_wrong() -> None:
    rx = fg_motioncomm.Receiver(CB, paper_camera(), rng=0, estimator="ekf", policy=None)
    with pytest.raises(InputError, match="not initialised: 0 of the 6 stationary views"):
        rx.step(np.zeros(6), None)
    with pytest.raises(InputError, match="not initialised"):
        _ = rx.posterior
    world = ModelWorld(W, 0)
    for z in world.reset(np.random.default_rng(1)):
        rx.observe_stationary(z)
    with pytest.raises(InputError, match="already initialised"):
        rx.observe_stationary(None)
    with pytest.raises(InputError, match="built with policy=None"):
        rx.plan()
    with pytest.raises(InputError, match="z: .* is outside the 640 x 480 image"):
        rx.step(np.zeros(6), [700.0, 10.0])
    with pytest.raises(InputError, match="u: expected 6 finite numbers"):
        rx.step([0, 0, np.nan, 0, 0, 0], None)
    assert rx.k == 0  # nothing refused was taken
    with pytest.raises(InputError, match="policy: unknown policy 'fly'"):
        fg_motioncomm.Receiver(CB, paper_camera(), rng=0, policy="fly")
    with pytest.raises(InputError, match="estimator: unknown estimator"):
        fg_motioncomm.Receiver(CB, paper_camera(), rng=0, estimator="ukf")
    with pytest.raises(InputError, match="R: expected"):
        fg_motioncomm.Receiver(CB, paper_camera(), rng=0, R=np.eye(3))


def test_too_few_views_to_initialise_leave_it_waiting() -> None:
    rx = fg_motioncomm.Receiver(CB, paper_camera(), rng=0, estimator="ekf", policy=None)
    views = [None] * CB.n
    for z in views:
        rx.observe_stationary(z)
    with pytest.raises(InputError):
        rx.observe_stationary(None)  # 6 views, none seen: the initialisation cannot start
    assert not rx.initialised


def test_a_receiver_without_a_seed_or_generator_is_refused() -> None:
    """OS entropy would make a run irreproducible: the random stream must be given."""

    for rng in (None, -1, 1.5, "0"):
        with pytest.raises(InputError, match="rng: expected a numpy.random.Generator or a non-negative integer seed"):
            fg_motioncomm.Receiver(CB, paper_camera(), rng=rng, policy=None)
        with pytest.raises(InputError, match="rng: expected"):
            fg_motioncomm.Receiver(CB, paper_camera(), rng=rng, policy=None, symbols=2)
    with pytest.raises(TypeError):
        fg_motioncomm.Receiver(CB, paper_camera(), policy=None)  # type: ignore[call-arg]
    g = np.random.default_rng(5)
    assert fg_motioncomm.Receiver(CB, paper_camera(), rng=g, policy=None).rng is g
