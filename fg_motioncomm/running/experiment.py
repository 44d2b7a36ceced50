"""Paired closed-loop experiments (Sec. VI-B): episodes x policies x estimators x worlds.

An *arm* is one (policy, estimator, world); an *arm episode* is one episode of one arm, the
unit of work, of result records and of resuming. Every arm runs the same episodes: episode
``e`` has the seed ``seed_sequence(seed, e)`` and the true class ``classes[e % M]`` (balanced:
10 per class for 30 episodes of the paper's 3 classes), so the true class, the true start and
the world's noise streams are the same in every arm
(:mod:`~fg_motioncomm.running.closed_loop` derives one stream per world step from the
episode seed); arm differences are paired. This is the design of
``examples/compare_policies.py``, whose numbers the model-world EKF arms reproduce.

Execution (:func:`run_experiment`): the pending arm episodes (those without a record in
``results.jsonl``) are run by :func:`run_arm_episode` in-process (``workers = 1``), in local
processes (``concurrent.futures.ProcessPoolExecutor``, ``spawn``), or on a Dask cluster
(``scheduler="tcp://host:port"``, ``dask.distributed.Client.submit``); the same function and
the same records either way. Only this process writes files (:mod:`.results`): per finished
arm episode its log, then its result line, so an interrupted run loses only what was in flight.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fg_motioncomm.errors import InputError, first_line
from fg_motioncomm.estimators.decoder import DEFAULT_DECODER, DecoderSpec, decoder_from_dict
from fg_motioncomm.estimators.settings import StartSettings
from fg_motioncomm.formats.codebook import BUILTINS, Codebook, codebook_from_dict
from fg_motioncomm.formats.jsonio import write_json_atomic
from fg_motioncomm.formats.results import (
    RESULT_FORMAT,
    RESULTS_FILE,
    ResultKey,
    ResultsWriter,
    check_resumable,
    log_relpath,
    read_results,
    result_key,
    write_config,
)
from fg_motioncomm.scenario import MESSAGE_HOLD, PAPER_START
from fg_motioncomm.version import __version__

#: Seconds to wait for a Dask scheduler to answer.
DASK_CONNECT_TIMEOUT_S = 20.0


def stored_decoder(d: dict[str, Any]) -> DecoderSpec:
    """The decoder of a stored ``experiment.json``: its ``decoder``, or, in a folder from before
    decoder specs, the ``default`` preset with the start its ``init_modes``/``init_split`` keys give
    (``scenario.PAPER_START`` without them)."""
    if "decoder" in d:
        return decoder_from_dict(d["decoder"], "experiment.json: decoder")
    modes, split = int(d.get("init_modes", PAPER_START[0])), int(d.get("init_split", PAPER_START[1]))
    return DEFAULT_DECODER.replace(start=StartSettings(modes=modes, split=split))


#: The planner's keys that ``experiment.json`` stores on their own (``iterations``, ``hold``, ``hold_action``).
PLANNER_RUN_KEYS = ("iterations", "hold", "hold_action")


def stored_planner(d: dict[str, Any]) -> Any:
    """The planner of a stored ``experiment.json``: its ``planner``, or the ``default`` preset."""
    from fg_motioncomm.planners.spec import DEFAULT_PLANNER, planner_from_dict

    return planner_from_dict(d["planner"], "experiment.json: planner") if "planner" in d else DEFAULT_PLANNER


@dataclass(frozen=True)
class ExperimentConfig:
    """What an experiment runs.

    Parameters
    ----------
    codebook : Codebook
    episodes : int
        Episodes per arm (``>= 1``).
    policies, estimators, worlds : tuple of str
        Names from ``POLICIES``, ``ESTIMATORS``, ``WORLDS``.
    steps : int
        Steps after initialisation (30 = 6 executions for n = 5).
    seed : int
        Run seed (``>= 0``); episode ``e`` uses ``seed_sequence(seed, e)``.
    iterations : int, optional
        MCTS iterations per action (default: the planner's for its action set,
        ``DPWParams.for_actions``: the paper's 400, or ``HOLD_ITERATIONS`` with the hold action).
    codebook_spec : str
        How the codebook was given (``"paper"`` or a path); recorded in the summary.
    message_length : int, optional
        Send messages of this many symbols instead of one class per episode
        (:mod:`~fg_motioncomm.running.message`); ``steps`` must then be ``L R n``. Episode ``e``'s
        message starts with class ``e % M`` (balanced first symbols), the others drawn uniformly
        from ``seed_sequence(seed, e, 2)``: the same message in every arm.
    executions_per_symbol : int
        ``R`` of a message run.
    hold : bool
        In a message run, the receiver holds still through the whole message
        (:class:`~fg_motioncomm.running.receiver.Receiver`); default
        ``scenario.MESSAGE_HOLD`` for a message run; stored only when true (a stored
        ``experiment.json`` without it did not hold).
    hold_action : bool
        In a message run, the planner may choose to hold still at any step
        (:class:`~fg_motioncomm.running.receiver.Receiver` ``hold_action``); default
        ``scenario.MESSAGE_HOLD_ACTION`` for a message run with a search (mcts, greedy) among the
        policies and without ``hold``; stored only when true.
    planner : PlannerSpec, optional
        How the searches plan (``planners.spec``; default the ``default`` preset). Its budget and
        holds are the fields ``iterations``, ``hold`` and ``hold_action`` above; its other
        settings (MCTS-DPW's constants, ``max_time_s``) apply to every mcts arm as given.
    decoder : DecoderSpec
        How every arm decodes, single-class and message runs alike (default the ``default``
        preset); each arm decodes with it under its own estimator (``estimators``), and every
        result row records the spec it decoded with.
    """

    codebook: Codebook
    episodes: int
    policies: tuple[str, ...]
    estimators: tuple[str, ...]
    worlds: tuple[str, ...] = ("model",)
    steps: int = 30
    seed: int = 0
    iterations: int | None = None
    codebook_spec: str = ""
    message_length: int | None = None
    executions_per_symbol: int = 1
    decoder: DecoderSpec = DEFAULT_DECODER
    hold: bool | None = None
    hold_action: bool | None = None
    planner: Any = None

    def __post_init__(self) -> None:
        if not isinstance(self.decoder, DecoderSpec):
            raise InputError(f"decoder: expected a DecoderSpec, got {self.decoder!r}")
        if self.planner is None:
            from fg_motioncomm.planners.spec import DEFAULT_PLANNER

            object.__setattr__(self, "planner", DEFAULT_PLANNER)
        if self.hold is None:  # the default for a message run; a single-class run has nothing to hold
            object.__setattr__(self, "hold", MESSAGE_HOLD and self.message_length is not None)
        if self.hold_action is None:  # a message run's default: its searches may hold, unless it holds throughout
            from fg_motioncomm.running.receiver import default_hold_action

            default = self.message_length is not None and default_hold_action(bool(self.hold), self.policies)
            object.__setattr__(self, "hold_action", default)
        if self.message_length is not None:
            L, R = int(self.message_length), int(self.executions_per_symbol)
            if L < 1:
                raise InputError(f"message_length: must be at least 1, got {self.message_length}")
            if R < 1:
                raise InputError(f"executions_per_symbol: must be at least 1, got {self.executions_per_symbol}")
            if self.steps != L * R * self.codebook.n:
                raise InputError(f"steps: a message run has L R n = {L * R * self.codebook.n} steps, got {self.steps}")
        elif self.hold:
            raise InputError("hold: holds the receiver through a message; give message_length")
        elif self.hold_action:
            raise InputError("hold_action: lets the planner hold during a message; give message_length")
        if self.hold and self.hold_action:
            raise InputError("hold_action: the receiver already holds through the whole message (hold); give one")

    def to_dict(self) -> dict[str, Any]:
        """Settings as stored in ``experiment.json`` (without its ``format`` tag)."""
        from fg_motioncomm.planners import HOLD_ITERATIONS  # here: the planners compile on import

        spec = self.codebook_spec if self.codebook_spec in BUILTINS else self.codebook.name
        return {
            "codebook_spec": spec,
            "codebook": self.codebook.to_dict(),
            "episodes": self.episodes,
            "policies": list(self.policies),
            "estimators": list(self.estimators),
            "worlds": list(self.worlds),
            "steps": self.steps,
            "seed": self.seed,
            "iterations": self.iterations,
            # the arms' estimators are "estimators"; the spec's own estimator decodes no arm
            "decoder": {k: v for k, v in self.decoder.to_dict().items() if k != "estimator"},
            # the search's settings; its budget and holds are "iterations", "hold", "hold_action"
            "planner": {k: v for k, v in self.planner.to_dict().items() if k not in PLANNER_RUN_KEYS},
            "version": __version__,
            **(
                {}
                if self.message_length is None
                else {"message_length": self.message_length, "executions_per_symbol": self.executions_per_symbol}
            ),
            **({"hold": True} if self.hold else {}),
            **({"hold_action": True} if self.hold_action else {}),
            # The searches' default budget with the hold (planners.HOLD_ITERATIONS since 2026-12-24;
            # a folder without the key searched 400): a resumed run must search the same.
            **({"hold_iterations": HOLD_ITERATIONS} if self.hold_action and self.iterations is None else {}),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ExperimentConfig:
        """Inverse of :meth:`to_dict` (accepts the stored ``experiment.json``)."""
        return cls(
            codebook=codebook_from_dict(d["codebook"]),
            episodes=int(d["episodes"]),
            policies=tuple(d["policies"]),
            estimators=tuple(d["estimators"]),
            worlds=tuple(d["worlds"]),
            steps=int(d["steps"]),
            seed=int(d["seed"]),
            iterations=d.get("iterations"),
            codebook_spec=str(d.get("codebook_spec", "")),
            message_length=d.get("message_length"),
            executions_per_symbol=int(d.get("executions_per_symbol", 1)),
            decoder=stored_decoder(d),
            planner=stored_planner(d),
            hold=bool(d.get("hold", False)),
            hold_action=bool(d.get("hold_action", False)),
        )

    @property
    def _message(self) -> tuple[int | None, int]:
        return self.message_length, self.executions_per_symbol

    def jobs(self) -> list[ArmJob]:
        """Every arm episode, episode-major (all arms of episode 0 first), then world, estimator, policy.

        Episode-major order keeps an interrupted run's finished episodes paired across arms.
        """
        from fg_motioncomm.running.receiver import SEARCHES

        extra = self._message
        return [
            ArmJob(
                self.codebook,
                e,
                p,
                est,
                w,
                self.steps,
                self.seed,
                self.iterations,
                *extra,
                decoder=self.decoder.with_estimator(est),
                planner=self.planner,
                hold=self.hold,
                hold_action=self.hold_action and p in SEARCHES,  # random and stay only move
            )
            for e in range(self.episodes)
            for w in self.worlds
            for est in self.estimators
            for p in self.policies
        ]


@dataclass(frozen=True)
class ArmJob:
    """One arm episode: what :func:`run_arm_episode` needs (picklable, sent to workers)."""

    codebook: Codebook
    episode: int
    policy: str
    estimator: str
    world: str
    steps: int
    seed: int
    iterations: int | None = None
    message_length: int | None = None
    executions_per_symbol: int = 1
    decoder: DecoderSpec = DEFAULT_DECODER
    hold: bool = False
    hold_action: bool = False
    planner: Any = None

    @property
    def key(self) -> ResultKey:
        """``(episode, policy, estimator, world)``."""
        return (self.episode, self.policy, self.estimator, self.world)

    @property
    def class_index(self) -> int:
        """True class of the episode: ``episode % M``."""
        return self.episode % self.codebook.M

    @property
    def message(self) -> tuple[int, ...] | None:
        """The episode's message (class indices), ``None`` for a single-class run.

        Symbol 0 is :attr:`class_index`; the others are uniform draws from child ``(e, 2)`` of the
        run seed (the closed loop uses children ``(e, 0, ...)`` and ``(e, 1)``).
        """
        if self.message_length is None:
            return None
        from fg_motioncomm.running.closed_loop import seed_sequence

        rng = np.random.default_rng(seed_sequence(self.seed, self.episode, 2))
        rest = rng.integers(self.codebook.M, size=int(self.message_length) - 1)
        return (self.class_index, *(int(c) for c in rest))


def search_iterations(job: ArmJob) -> int | None:
    """MCTS iterations per action of an mcts arm (the planner's ``iterations``, else the default for its action
    set, :meth:`~fg_motioncomm.planners.DPWParams.for_actions`); ``job.iterations`` for the others."""
    if job.policy != "mcts" or job.iterations is not None:
        return job.iterations
    from fg_motioncomm.planners import DPWParams

    return DPWParams.for_actions(job.hold_action).iterations


def run_arm_episode(job: ArmJob) -> dict[str, Any]:
    """Run one arm episode; return its result record and episode log.

    Assembled by :func:`~fg_motioncomm.running.closed_loop.run_episode` (as ``fgmc run`` is).

    Parameters
    ----------
    job : ArmJob

    Returns
    -------
    dict
        ``{"record": <fgmc-result/1 record>, "log": <fgmc-episode/1 object> or None}``. The
        record has per step ``k = 0 .. K``: ``weights`` (M class probabilities), ``entropy``
        (nats), ``attitude_error_deg``, ``position_error`` (normalised by ``initial_distance_m``);
        per action ``k = 1 .. K``: ``observed``, ``plan_time_s``, ``estimator_time_s``; and
        ``episode_s`` (wall clock). An initialisation that cannot be done gives a record with
        ``error`` (and, for a message, ``message`` and ``executions_per_symbol``) and no log.
    """
    from fg_motioncomm.formats.episode import episode_to_dict
    from fg_motioncomm.metrics import pose_error_series
    from fg_motioncomm.planners import DPWParams
    from fg_motioncomm.running.closed_loop import run_episode, seed_sequence

    cb = job.codebook
    m = job.class_index
    base: dict[str, Any] = {
        "format": RESULT_FORMAT,
        "episode": job.episode,
        "policy": job.policy,
        "estimator": job.estimator,
        "world": job.world,
        "seed": job.seed,
        "steps": job.steps,
        "iterations": search_iterations(job),
        "class": cb.class_names[m],
        "decoder": job.decoder.to_dict(),
    }
    message = job.message
    if message is not None:  # also on a failed start: the channel counts its message as sent and erased
        base["message"] = [cb.class_names[c] for c in message]
        base["executions_per_symbol"] = job.executions_per_symbol
    t0 = time.perf_counter()
    # No iterations given: the planner's default for its action set (DPWParams.for_actions).
    if job.planner is None:
        params = None if job.iterations is None else DPWParams(iterations=job.iterations)
    else:  # the planner's settings over the budget of its action set (DPWParams.for_actions)
        params = job.planner.replace(iterations=job.iterations).dpw(job.hold_action)
    try:
        if message is None:
            res = run_episode(
                cb, cb.class_names[m], world=job.world, policy=job.policy, decoder=job.decoder, steps=job.steps,
                seed=seed_sequence(job.seed, job.episode), params=params,
            )  # fmt: skip
        else:
            from fg_motioncomm.running.message import message_episode

            res = message_episode(
                cb, message, world=job.world, policy=job.policy, decoder=job.decoder,
                executions_per_symbol=job.executions_per_symbol, seed=seed_sequence(job.seed, job.episode),
                params=params, hold=job.hold, hold_action=job.hold_action,
            )  # fmt: skip
    except (InputError, RuntimeError, np.linalg.LinAlgError) as err:
        # A failed initialisation, or a numerical failure of an estimator: recorded (and counted
        # as skipped in the summary) rather than ending the whole run.
        return {"record": {**base, "error": first_line(err)}, "log": None}
    S = res.log.truth_states
    att, pos = pose_error_series(S, np.array([b.mean[b.map_component] for b in res.beliefs]))
    record = {
        **base,
        "classes": list(cb.class_names),
        "weights": [b.weights.tolist() for b in res.beliefs],
        "entropy": [float(b.entropy) for b in res.beliefs],
        "attitude_error_deg": att.tolist(),
        "position_error": pos.tolist(),
        "initial_distance_m": float(np.linalg.norm(S[0, 6:9] - S[0, 3:6])),
        "observed": [s.z is not None for s in res.steps],
        "plan_time_s": [float(s.plan.search_time_s) for s in res.steps],
        "estimator_time_s": [float(s.estimator_s) for s in res.steps],
        "episode_s": time.perf_counter() - t0,
        "log": log_relpath(job.key),
    }
    if message is not None:
        record["symbols"] = [s.to_dict(cb.class_names, c) for s, c in zip(res.symbols, message, strict=True)]
    return {"record": record, "log": episode_to_dict(res.log)}


# ----------------------------------------------------------------------------- executors


def _ignore_sigint() -> None:
    """Worker initialiser: Ctrl-C is the parent's to handle (it stops the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _Executor:
    """Runs jobs and yields ``(job, result)`` as they finish; :meth:`stop` abandons the rest."""

    def results(self, jobs: list[ArmJob]) -> Iterator[tuple[ArmJob, dict[str, Any]]]:
        raise NotImplementedError

    def stop(self) -> None:
        """Abandon unfinished jobs and release the workers (idempotent)."""


class _Serial(_Executor):
    def results(self, jobs: list[ArmJob]) -> Iterator[tuple[ArmJob, dict[str, Any]]]:
        for job in jobs:
            yield job, run_arm_episode(job)


class _Processes(_Executor):
    def __init__(self, workers: int) -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # spawn: no state inherited from this process; every worker loads the cached kernels
        self.pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_ignore_sigint)

    def results(self, jobs: list[ArmJob]) -> Iterator[tuple[ArmJob, dict[str, Any]]]:
        from concurrent.futures import as_completed

        futures = {self.pool.submit(run_arm_episode, job): job for job in jobs}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
        self.drained = True

    drained = False

    def stop(self) -> None:
        if self.drained:
            self.pool.shutdown(wait=True)
            return
        # interrupted or failed: stop the workers now rather than after their current job
        procs = list((getattr(self.pool, "_processes", None) or {}).values())
        self.pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)


class _Dask(_Executor):
    def __init__(self, scheduler: Any) -> None:
        try:
            from dask.distributed import Client
        except ImportError:
            raise InputError("scheduler: needs dask.distributed (pip install 'fg-motioncomm[dask]')") from None
        if isinstance(scheduler, Client):
            self.client, self.own = scheduler, False
        else:
            try:
                self.client, self.own = Client(scheduler, timeout=DASK_CONNECT_TIMEOUT_S), True
            except Exception as err:  # noqa: BLE001 - any failure to connect is the user's address
                reason = str(err).splitlines()[0] if str(err) else type(err).__name__
                raise InputError(f"scheduler: cannot connect to {scheduler}: {reason}") from None
        self.futures: list[Any] = []

    def results(self, jobs: list[ArmJob]) -> Iterator[tuple[ArmJob, dict[str, Any]]]:
        from dask.distributed import as_completed

        by_future = {}
        for job in jobs:
            fut = self.client.submit(run_arm_episode, job, pure=False)
            by_future[fut] = job
            self.futures.append(fut)
        for fut in as_completed(self.futures):
            yield by_future[fut], fut.result()

    def stop(self) -> None:
        if self.futures:
            self.client.cancel(self.futures)
            self.futures = []
        if self.own:
            self.client.close()


def make_executor(workers: int = 1, scheduler: Any = None, jobs: int | None = None) -> _Executor:
    """In-process, local processes or Dask (a scheduler address or a ``dask.distributed.Client``)."""
    if scheduler is not None:
        return _Dask(scheduler)
    n = workers if jobs is None else min(workers, jobs)
    return _Serial() if n <= 1 else _Processes(n)


# ----------------------------------------------------------------------------- the run


@dataclass
class RunOutcome:
    """What :func:`run_experiment` did.

    Attributes
    ----------
    total : int
        Arm episodes of the settings.
    done_before : int
        Already in ``results.jsonl`` when the run started (skipped).
    finished : int
        Finished by this run.
    seconds : float
        Wall-clock time of this run.
    """

    total: int
    done_before: int
    finished: int = 0
    seconds: float = 0.0


def pending_jobs(config: ExperimentConfig, out_dir: str | os.PathLike[str]) -> tuple[list[ArmJob], int]:
    """Jobs of ``config`` without a record in ``out_dir/results.jsonl``, and how many have one."""
    done = {result_key(r) for r in read_results(Path(out_dir) / RESULTS_FILE)}
    jobs = config.jobs()
    todo = [j for j in jobs if j.key not in done]
    return todo, len(jobs) - len(todo)


def run_experiment(
    config: ExperimentConfig,
    out_dir: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: Any = None,
    on_result: Callable[[RunOutcome, dict[str, Any]], None] | None = None,
    on_start: Callable[[RunOutcome], None] | None = None,
) -> RunOutcome:
    """Run the pending arm episodes of ``config`` into ``out_dir`` (resumable).

    Parameters
    ----------
    config : ExperimentConfig
    out_dir : str or path-like
        Run folder (created); see :mod:`.results` for its files. A folder of a run with other
        codebook, seed, steps or iterations is refused.
    workers : int, optional
        Local processes (default ``os.cpu_count()``); 1 runs in this process. Ignored with
        ``scheduler``.
    scheduler : str or dask.distributed.Client, optional
        Run on a Dask cluster instead (``"tcp://host:port"``).
    on_result : callable, optional
        ``on_result(outcome, record)`` after each arm episode is written (progress output).
    on_start : callable, optional
        ``on_start(outcome)`` once the pending work is known, before any is started.

    Returns
    -------
    RunOutcome

    Raises
    ------
    InputError
        Incompatible folder, unreachable scheduler, unwritable files.
    KeyboardInterrupt
        Passed on after the workers were stopped; every finished arm episode is on disk.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"out_dir: {os.fspath(out_dir)!r} exists and is not a folder")
    settings = config.to_dict()
    check_resumable(out, settings)
    todo, done_before = pending_jobs(config, out)
    # connect (or start workers) before writing anything: a bad scheduler leaves no folder behind
    executor = make_executor(workers or os.cpu_count() or 1, scheduler, len(todo)) if todo else None
    outcome = RunOutcome(total=done_before + len(todo), done_before=done_before)
    t0 = time.perf_counter()
    writer = None
    try:
        writer = ResultsWriter(out / RESULTS_FILE)  # locks the folder against a second run
        write_config(out, settings)
        if on_start is not None:
            on_start(outcome)
        if executor is None:
            return outcome
        for _job, result in executor.results(todo):
            record = result["record"]
            if result["log"] is not None:
                write_json_atomic(out / record["log"], result["log"])
            writer.append(record)
            outcome.finished += 1
            outcome.seconds = time.perf_counter() - t0
            if on_result is not None:
                on_result(outcome, record)
    finally:
        if executor is not None:
            executor.stop()
        if writer is not None:
            writer.close()
        outcome.seconds = time.perf_counter() - t0
    return outcome
