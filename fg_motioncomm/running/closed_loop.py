"""Closed-loop episodes: initialise, then plan -> world step -> estimator step (``fgmc run``).

One episode (Sec. VI-A):

1. ``world.reset`` gives the ``n + 1`` observations of the stationary first execution; the prior
   comes from them exactly as a replay computes it (:func:`~fg_motioncomm.estimators.factory.start_belief`
   under the decoder spec's start, i.e. Sec. IV's initialisation), and the estimator is the spec's
   (:func:`~fg_motioncomm.estimators.factory.make_estimator`).
   Both happen inside a :class:`~fg_motioncomm.running.receiver.Receiver` (the online API a robot
   uses), fed the world's views.
2. Each step the policy plans on the estimator's current belief (a Gaussian mixture; for a
   graph estimator its exported joint marginals), the world applies the control and returns
   ``z`` or ``None``, the estimator takes ``(u, z)``.

The run is recorded as an ``fgmc-episode/1`` log with ``prior = None``, the initialisation
observations, every ``(u, z)``, the truth, the decoder spec (``decoder``) and the planner's
settings (``planner``), so a plain ``fgmc replay`` reproduces the run's beliefs exactly.

Random streams (no global RNG): the episode seed is a :class:`numpy.random.SeedSequence`;
child ``(0,)`` drives the world (``(0, 0)`` its reset, ``(0, k + 1)`` step ``k``) and child
``(1,)`` the policy. Giving each world step its own stream keeps the true start, process noise
and pixel noise of step ``k`` identical across policies even when one policy loses the sender
(the model world draws pixel noise only when the sender is visible): paired comparisons compare
policies on the same episode.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.decoder import DEFAULT_DECODER, DecoderSpec, resolve_decoder
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.formats.episode import EpisodeLog
from fg_motioncomm.geometry import Array
from fg_motioncomm.metrics import Decision
from fg_motioncomm.models.camera import Camera
from fg_motioncomm.planners.base import PlanInfo, Policy
from fg_motioncomm.running.receiver import Receiver
from fg_motioncomm.running.symbol import make_receiver_policy, planner_record
from fg_motioncomm.running.verdict import Verdict, episode_verdict
from fg_motioncomm.running.world import World, make_world

if TYPE_CHECKING:
    from fg_motioncomm.planners import DPWParams


def seed_sequence(seed: int | np.random.SeedSequence, *keys: int) -> np.random.SeedSequence:
    """The child ``keys`` of ``seed``, built from its entropy and spawn key (no hidden spawn counter)."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
    return np.random.SeedSequence(entropy=ss.entropy, spawn_key=tuple(ss.spawn_key) + tuple(int(k) for k in keys))


def episode_header(
    codebook: Codebook, world: World, Q: Array, R: Array, init_observations: list[Array | None]
) -> EpisodeLog:
    """The log of an episode before its first step: no prior, the stationary execution's views.

    Parameters
    ----------
    codebook : Codebook
    world : World
        Gives the camera.
    Q, R : ndarray, shapes (9, 9) and (2, 2)
        The noise model the log declares.
    init_observations : list of (ndarray, shape (2,), or None)
        ``world.reset``'s ``n + 1`` observations (px).

    Returns
    -------
    EpisodeLog
        With no steps; ``dataclasses.replace`` adds them and the truth.
    """
    return EpisodeLog(
        codebook=codebook,
        camera=world.camera,
        Q=np.asarray(Q, dtype=float),
        R=np.asarray(R, dtype=float),
        Q_hold=getattr(world, "Q_hold", None),
        prior=None,
        init_observations=tuple(init_observations),
        controls=np.zeros((0, 6)),
        observations=(),
    )


@dataclass(frozen=True)
class StepRecord:
    """One closed-loop step.

    Attributes
    ----------
    k : int
        Step number, 1-based (the belief is the one after ``k`` steps).
    u : ndarray, shape (6,)
        The applied control (rad, m).
    z : ndarray, shape (2,), or None
        The observation taken after it (px).
    belief : GaussianMixtureBelief
        The estimator's belief after the step.
    plan : PlanInfo
    estimator_s : float
        Wall-clock time of the estimator step (s).
    """

    k: int
    u: Array
    z: Array | None
    belief: GaussianMixtureBelief
    plan: PlanInfo
    estimator_s: float


@dataclass(frozen=True)
class ClosedLoopResult:
    """A closed-loop episode.

    Attributes
    ----------
    log : EpisodeLog
        The recorded episode (``prior = None``, ``init_observations``, steps, truth).
    policy, estimator : str
    beliefs : list of GaussianMixtureBelief
        After 0 (the initialisation), 1, ..., K steps.
    steps : list of StepRecord
    verdict : Verdict
        Decoded or undecided, from the final belief (:mod:`~fg_motioncomm.running.verdict`).
    restarts : tuple of (step, hypothesis, message)
        Graphs the estimator restarted after a numerical failure (iSAM2 only).
    decoder : DecoderSpec
        The spec it decoded with (recorded in the log's ``decoder``).
    """

    log: EpisodeLog
    policy: str
    estimator: str
    beliefs: list[GaussianMixtureBelief]
    steps: list[StepRecord]
    verdict: Verdict
    restarts: tuple[tuple[int, int, str], ...] = ()
    decoder: DecoderSpec = DEFAULT_DECODER

    @property
    def decision(self) -> Decision | None:
        """The decoded class, its probability and the step since which it held; ``None``: undecided."""
        return self.verdict.decision

    @property
    def plan_seconds(self) -> Array:
        """Planning time of each step (s), shape (K,)."""
        return np.array([s.plan.search_time_s for s in self.steps])

    @property
    def no_observation_share(self) -> float:
        """Share of the steps whose observation was missing."""
        return float(np.mean([s.z is None for s in self.steps])) if self.steps else 0.0


@dataclass(frozen=True)
class Flight:
    """What one flown episode gave: the log before its steps, and per step the belief, state and record.

    Attributes
    ----------
    header : EpisodeLog
        The log of the stationary execution (no steps).
    beliefs : list of GaussianMixtureBelief
        After 0, 1, ..., K steps.
    states : list of ndarray, shape (9,)
        The true joint state after 0, 1, ..., K steps.
    steps : list of StepRecord
    """

    header: EpisodeLog
    beliefs: list[GaussianMixtureBelief]
    states: list[Array]
    steps: list[StepRecord]

    def log(self, **changes: Any) -> EpisodeLog:
        """The header with the steps flown and ``changes`` (truth, schedule, decoder, planner)."""
        return dataclasses.replace(
            self.header, controls=np.array([r.u for r in self.steps]), observations=tuple(r.z for r in self.steps),
            **changes,
        )  # fmt: skip


def fly(
    receiver: Any,
    world: World,
    codebook: Codebook,
    Q: Array,
    R: Array,
    steps: int,
    seed: int | np.random.SeedSequence,
    on_init: Callable[[GaussianMixtureBelief], None] | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    after_step: Callable[[], None] | None = None,
) -> Flight:
    """The one episode loop: reset the world, feed the stationary views, then plan -> act -> observe -> update.

    Parameters
    ----------
    receiver : Receiver
        Fed the views; a receiver that is ``holding`` (a message's) has the world hold still for
        the step instead of applying the control.
    world : World
    codebook : Codebook
    Q, R : ndarray, shapes (9, 9) and (2, 2)
        The noise model the log declares.
    steps : int
        Steps after the stationary execution.
    seed : int or SeedSequence
        Episode seed: world reset ``(0, 0)``, world step ``k`` ``(0, k + 1)`` (module docstring).
    on_init, on_step : callable, optional
        Called with the initial belief, and with each :class:`StepRecord` as soon as it is done.
    after_step : callable, optional
        Called after every step (a message reports its symbols).

    Returns
    -------
    Flight
    """
    init_obs = world.reset(np.random.default_rng(seed_sequence(seed, 0, 0)))
    for z in init_obs:
        receiver.observe_stationary(z)
    header = episode_header(codebook, world, Q, R, init_obs)
    beliefs = [receiver.belief]
    states = [world.true_state()]
    records: list[StepRecord] = []
    if on_init is not None:
        on_init(receiver.belief)
    for k in range(steps):
        u = receiver.plan()
        world_rng = np.random.default_rng(seed_sequence(seed, 0, k + 1))
        z = world.hold(world_rng) if getattr(receiver, "holding", False) else world.step(u, world_rng)
        b = receiver.step(u, z)
        beliefs.append(b)
        states.append(world.true_state())
        assert receiver.last_plan is not None
        rec = StepRecord(k + 1, u, z, b, receiver.last_plan, receiver.last_step_seconds)
        records.append(rec)
        if on_step is not None:
            on_step(rec)
        if after_step is not None:
            after_step()
    return Flight(header, beliefs, states, records)


def run_closed_loop(
    codebook: Codebook,
    world: World,
    policy: Policy | str,
    *,
    decoder: DecoderSpec | str | None = None,
    estimator: str | None = None,
    steps: int = 30,
    seed: int | np.random.SeedSequence = 0,
    Q: Array | None = None,
    R: Array | None = None,
    true_class: str | None = None,
    params: DPWParams | None = None,
    on_init: Callable[[GaussianMixtureBelief], None] | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
) -> ClosedLoopResult:
    """Run one closed-loop episode and record it.

    Parameters
    ----------
    codebook : Codebook
        The receiver's codebook (hypothesis order of the belief).
    world : World
        Where the episode happens; never seen by the policy or the estimator except through
        observations.
    policy : Policy or str
        ``plan(belief, rng) -> (u, info)``, or a policy name (``"mcts"``, ``"greedy"``, ``"random"``,
        ``"stay"``) planning on a belief MDP over the EKF with the world's camera and declared
        ``Q``, ``R`` (:func:`~fg_motioncomm.running.symbol.make_receiver_policy`).
    decoder : DecoderSpec or str, optional
        How the receiver decodes (a spec, a preset name or a file; default the ``default``
        preset); recorded in the log.
    estimator : {"isam2", "ekf"}, optional
        Overrides the decoder's estimator.
    steps : int
        Steps after initialisation (30 = 6 executions for n = 5).
    seed : int or SeedSequence
        Episode seed; see the module docstring for the streams derived from it.
    Q, R : ndarray, optional
        The estimator's noise model (default: the world's declared ``world.Q``, ``world.R``);
        written into the log.
    true_class : str, optional
        The class the world's sender flies, recorded as ``truth.class``.
    params : DPWParams, optional
        MCTS settings when ``policy`` is ``"mcts"`` (default: the paper's).
    on_init : callable, optional
        Called with the initialised belief (k = 0) before the first step (progress output).
    on_step : callable, optional
        Called with each :class:`StepRecord` as soon as the step is done (progress output).

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    InputError
        ``steps < 1``, an unknown decoder or estimator, or an initialisation that cannot be done.
    """
    if steps < 1:
        raise InputError(f"steps: must be at least 1, got {steps}")
    spec = resolve_decoder(decoder).with_estimator(estimator)
    Q = np.asarray(world.Q if Q is None else Q, dtype=float)
    R = np.asarray(world.R if R is None else R, dtype=float)
    if isinstance(policy, str):
        policy = make_receiver_policy(policy, codebook, world.camera, world.Q, world.R, params, decoder=spec)
    receiver = Receiver(
        codebook, world.camera, rng=np.random.default_rng(seed_sequence(seed, 1)), decoder=spec, Q=Q, R=R,
        policy=policy, Q_hold=getattr(world, "Q_hold", None),
    )  # fmt: skip
    flight = fly(receiver, world, codebook, Q, R, steps, seed, on_init, on_step)
    beliefs = flight.beliefs
    log = flight.log(
        truth_class=true_class,
        truth_states=np.array(flight.states) if true_class is not None else None,
        decoder=spec.to_dict(),
        planner=planner_record(policy),
    )
    restarts = receiver.restarts
    weights = np.array([b.weights for b in beliefs])
    verdict = episode_verdict(log, weights, beliefs[0], beliefs[-1], restarts, spec.threshold)
    return ClosedLoopResult(log, policy.name, receiver.estimator, beliefs, flight.steps, verdict, restarts, spec)


def run_episode(
    codebook: Codebook,
    true_class: str,
    *,
    world: str = "model",
    policy: str = "mcts",
    decoder: DecoderSpec | str | None = None,
    estimator: str | None = None,
    steps: int = 30,
    seed: int | np.random.SeedSequence = 0,
    params: DPWParams | None = None,
    camera: Camera | None = None,
    on_init: Callable[[GaussianMixtureBelief], None] | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
) -> ClosedLoopResult:
    """One closed-loop episode, assembled from names: world, policy, decoder (the one wiring).

    The world is :func:`~fg_motioncomm.running.world.make_world`'s; the policy plans on a
    belief MDP over a :class:`~fg_motioncomm.estimators.ekf.MultiHypothesisEKF` with the world's
    camera and declared ``Q``, ``R`` (built by the :class:`~fg_motioncomm.running.receiver.Receiver`
    that :func:`run_closed_loop` drives) (the planner always simulates beliefs with the batched EKF,
    whatever estimator runs the episode); the estimator decodes with the same noise model. This
    is what ``fgmc run``, ``fgmc demo``, ``fgmc experiment`` and ``examples/decode_one_message.py``
    run.

    Parameters
    ----------
    codebook : Codebook
    true_class : str
        The class the world's sender flies; must be in the codebook.
    world : {"model", "physics"}
    policy : {"mcts", "greedy", "random", "stay"}
    decoder : DecoderSpec or str, optional
        A spec, a preset name or a file (default the ``default`` preset).
    estimator : {"isam2", "ekf"}, optional
        Overrides the decoder's estimator.
    steps : int
        Steps after initialisation (``>= 1``).
    seed : int or SeedSequence
        Episode seed (streams as in :func:`run_closed_loop`).
    params : DPWParams, optional
        MCTS settings (default ``DPWParams()``, the paper's).
    camera : Camera, optional
        The receiver's camera (default: the paper's); the world simulates it as an ideal
        pinhole (``docs/real-robot.md``).
    on_init, on_step
        As for :func:`run_closed_loop`, which runs the episode and whose result is returned.

    Raises
    ------
    InputError
        An unknown name or class, a codebook the world cannot fly, ``steps < 1``, or an
        initialisation that cannot be done.
    """
    m = codebook.index(true_class)
    w = make_world(world, codebook, m, camera=camera)
    return run_closed_loop(
        codebook, w, policy, decoder=decoder, estimator=estimator, steps=steps, seed=seed, true_class=true_class,
        params=params, on_init=on_init, on_step=on_step,
    )  # fmt: skip
