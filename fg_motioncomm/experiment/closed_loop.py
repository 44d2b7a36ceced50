"""Closed-loop episodes: initialise, then plan -> world step -> estimator step (``fgmc run``).

One episode (Sec. VI-A):

1. ``world.reset`` gives the ``n + 1`` observations of the stationary first execution; the prior
   comes from them exactly as a replay computes it (:func:`~fg_motioncomm.experiment.replay.initial_belief`,
   i.e. Sec. IV's initialisation), and the estimator is :func:`~fg_motioncomm.experiment.replay.make_estimator`'s.
2. Each step the policy plans on the estimator's current belief (a Gaussian mixture; for a
   graph estimator its exported joint marginals), the world applies the control and returns
   ``z`` or ``None``, the estimator takes ``(u, z)``.

The run is recorded as an ``fgmc-episode/1`` log with ``prior = None``, the initialisation
observations, every ``(u, z)`` and the truth, so ``fgmc replay`` with the same estimator
reproduces the run's beliefs exactly.

Random streams (no global RNG): the episode seed is a :class:`numpy.random.SeedSequence`;
child ``(0,)`` drives the world (``(0, 0)`` its reset, ``(0, k + 1)`` step ``k``) and child
``(1,)`` the policy. Giving each world step its own stream keeps the true start, process noise
and pixel noise of step ``k`` identical across policies even when one policy loses the sender
(the model world draws pixel noise only when the sender is visible): paired comparisons compare
policies on the same episode.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.codebook import Codebook
from fg_motioncomm.episode import EpisodeLog
from fg_motioncomm.errors import InputError
from fg_motioncomm.experiment.replay import initial_belief, make_estimator
from fg_motioncomm.experiment.world import World
from fg_motioncomm.geometry import Array
from fg_motioncomm.planners.base import PlanInfo, Policy
from fg_motioncomm.scenario import paper_Q, paper_R


def seed_sequence(seed: int | np.random.SeedSequence, *keys: int) -> np.random.SeedSequence:
    """The child ``keys`` of ``seed``, built from its entropy and spawn key (no hidden spawn counter)."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
    return np.random.SeedSequence(entropy=ss.entropy, spawn_key=tuple(ss.spawn_key) + tuple(int(k) for k in keys))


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
    """

    log: EpisodeLog
    policy: str
    estimator: str
    beliefs: list[GaussianMixtureBelief]
    steps: list[StepRecord]

    @property
    def plan_seconds(self) -> Array:
        """Planning time of each step (s), shape (K,)."""
        return np.array([s.plan.search_time_s for s in self.steps])

    @property
    def no_observation_share(self) -> float:
        """Share of the steps whose observation was missing."""
        return float(np.mean([s.z is None for s in self.steps])) if self.steps else 0.0


def run_closed_loop(
    codebook: Codebook,
    world: World,
    policy: Policy,
    *,
    steps: int = 30,
    estimator: str = "ekf",
    seed: int | np.random.SeedSequence = 0,
    Q: Array | None = None,
    R: Array | None = None,
    true_class: str | None = None,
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
    policy : Policy
        ``plan(belief, rng) -> (u, info)``.
    steps : int
        Steps after initialisation (30 = 6 executions for n = 5).
    estimator : str
        Any name :func:`~fg_motioncomm.experiment.replay.make_estimator` accepts.
    seed : int or SeedSequence
        Episode seed; see the module docstring for the streams derived from it.
    Q, R : ndarray, optional
        The estimator's noise model (default: the paper's); written into the log.
    true_class : str, optional
        The class the world's sender flies, recorded as ``truth.class``.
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
        ``steps < 1``, an unknown estimator, or an initialisation that cannot be done.
    """
    if steps < 1:
        raise InputError(f"--steps: must be at least 1, got {steps}")
    Q = paper_Q() if Q is None else np.asarray(Q, dtype=float)
    R = paper_R() if R is None else np.asarray(R, dtype=float)
    init_obs = world.reset(np.random.default_rng(seed_sequence(seed, 0, 0)))
    header = EpisodeLog(
        codebook=codebook,
        camera=world.camera,
        Q=Q,
        R=R,
        prior=None,
        init_observations=tuple(init_obs),
        controls=np.zeros((0, 6)),
        observations=(),
    )
    prior = initial_belief(header)
    est = make_estimator(estimator, header, prior)
    plan_rng = np.random.default_rng(seed_sequence(seed, 1))
    beliefs = [est.belief]
    states = [world.true_state()]
    records: list[StepRecord] = []
    if on_init is not None:
        on_init(est.belief)
    for k in range(steps):
        u, info = policy.plan(est.belief, plan_rng)
        u = np.asarray(u, dtype=float)
        z = world.step(u, np.random.default_rng(seed_sequence(seed, 0, k + 1)))
        t0 = time.perf_counter()
        b = est.step(u, z)
        dt = time.perf_counter() - t0
        beliefs.append(b)
        states.append(world.true_state())
        rec = StepRecord(k + 1, u, z, b, info, dt)
        records.append(rec)
        if on_step is not None:
            on_step(rec)
    log = dataclasses.replace(
        header,
        controls=np.array([r.u for r in records]),
        observations=tuple(r.z for r in records),
        truth_class=true_class,
        truth_states=np.array(states) if true_class is not None else None,
    )
    return ClosedLoopResult(log, policy.name, est.name, beliefs, records)
