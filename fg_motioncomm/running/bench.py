"""Benchmarks behind ``fgmc bench`` (``fgmc-bench/1``): medians over repeated runs.

Timings are never asserted in tests; they are measured here and reported in ``docs/``.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.running.replay import initial_belief
from fg_motioncomm.running.simulate import simulate_episode


def cpu_name() -> str:
    """CPU model name from /proc/cpuinfo, else :func:`platform.processor`."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _median_per_call(fn, calls: int, repeats: int) -> float:
    """Median over ``repeats`` runs of the mean time (s) of one call in a run of ``calls``."""
    fn()  # warm-up (JIT compilation, caches)
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        runs.append((time.perf_counter() - t0) / calls)
    return float(np.median(runs))


def _plan_beliefs(ekf: MultiHypothesisEKF, prior, log) -> list:
    """Beliefs at steps 0, 6, 12, 18, 24 of the recorded episode (where the planners are timed)."""
    beliefs = ekf.run(prior, log.controls, log.observations)
    return beliefs[: log.K : 6]


def plan_benchmarks(ekf: MultiHypothesisEKF, beliefs: list, repeats: int, seed: int) -> tuple[dict, dict]:
    """Median planning time per action (s) of each planner preset, the hold search, greedy and random.

    Each run plans once at every belief of ``beliefs`` (fresh ``default_rng(seed + run)``) and
    takes the mean; the figure is the median over ``repeats`` runs, after one warm-up run.

    Returns
    -------
    plan_time_s : dict
        ``{"mcts"`` (the ``default`` planner preset, moves only), ``"mcts_paper"`` (the
        ``paper`` preset, Table I), ``"mcts_hold"`` (the ``default`` preset's search where the
        receiver may hold, as in a message, the hold's noise that of the model world's exact
        hold), ``"greedy"`` (350 samples), ``"random"}`` (s).
    breakdown : dict
        Where the default MCTS search spends its time (:func:`mcts_breakdown`): ``plan_ms``,
        ``generative_calls`` (mean per search), ``algorithm2_us`` (one Algorithm-2 call, timed
        inside greedy's batch), ``algorithm2_ms`` (= calls x that, capped at the search time),
        ``tree_and_overhead_ms`` (the rest: tree descent, UCB, widening, random draws, Python),
        ``algorithm2_share`` and ``capped``.
    """
    from fg_motioncomm.planners import BeliefMDP, GreedyPlanner, MCTSDPWPlanner, RandomPolicy, with_hold
    from fg_motioncomm.planners.spec import PLANNER_PRESETS
    from fg_motioncomm.running.symbol import hold_noise

    mdp = BeliefMDP(ekf)
    table, row = with_hold()
    hold_mdp = BeliefMDP(ekf, table, hold_action=row, hold_noise=hold_noise(None))
    default, paper = PLANNER_PRESETS["default"], PLANNER_PRESETS["paper"]
    policies = {
        "mcts": MCTSDPWPlanner(mdp, default.dpw(False)),
        "mcts_paper": MCTSDPWPlanner(mdp, paper.dpw(False)),
        "mcts_hold": MCTSDPWPlanner(hold_mdp, default.dpw(True)),
        "greedy": GreedyPlanner(mdp),
        "random": RandomPolicy(mdp.actions),
    }
    times: dict[str, float] = {}
    calls: list[int] = []
    for name, pol in policies.items():
        runs = []
        for r in range(repeats + 1):
            rng = np.random.default_rng(seed + r)
            t0 = time.perf_counter()
            for b in beliefs:
                _, info = pol.plan(b, rng)
                if name == "mcts" and r > 0:
                    calls.append(info.generative_calls)
            runs.append((time.perf_counter() - t0) / len(beliefs))
        times[name] = float(np.median(runs[1:]))
    greedy = policies["greedy"]
    per_call = []
    for r in range(repeats):
        rng = np.random.default_rng(seed + r)
        t0 = time.perf_counter()
        for b in beliefs:
            greedy.action_rewards(b, rng)
        per_call.append((time.perf_counter() - t0) / (len(beliefs) * mdp.n_actions * greedy.samples_per_action))
    alg2 = float(np.median(per_call))
    n_calls = float(np.mean(calls))
    return times, mcts_breakdown(times["mcts"], n_calls, alg2)


def mcts_breakdown(plan_s: float, generative_calls: float, algorithm2_s: float) -> dict[str, float | bool]:
    """Split an MCTS search's time into its Algorithm-2 calls and the rest (tree, UCB, widening, Python).

    One Algorithm-2 call is timed inside greedy's batch, where it runs back to back and may be
    faster or slower than inside a search; so ``calls x one call`` can exceed the search time. It
    is capped at the search time (``capped``), so that neither share is negative or above 100 %.

    Parameters
    ----------
    plan_s : float
        Median time of one search (s).
    generative_calls : float
        Mean Algorithm-2 calls per search.
    algorithm2_s : float
        Time of one call (s).

    Returns
    -------
    dict
        ``plan_ms``, ``generative_calls``, ``algorithm2_us``, ``algorithm2_ms`` (at most
        ``plan_ms``), ``tree_and_overhead_ms`` (at least 0), ``algorithm2_share`` in [0, 1],
        ``capped``.
    """
    plan_ms = max(float(plan_s), 0.0) * 1e3
    raw_ms = max(float(generative_calls) * float(algorithm2_s), 0.0) * 1e3
    alg2_ms = min(raw_ms, plan_ms)
    return {
        "plan_ms": plan_ms,
        "generative_calls": float(generative_calls),
        "algorithm2_us": float(algorithm2_s) * 1e6,
        "algorithm2_ms": alg2_ms,
        "tree_and_overhead_ms": plan_ms - alg2_ms,
        "algorithm2_share": alg2_ms / plan_ms if plan_ms > 0 else 0.0,
        "capped": raw_ms > plan_ms,
    }


def isam2_step_benchmark(repeats: int, seed: int, steps: int = 1000) -> dict[str, float]:
    """Per-step time (ms) of the iSAM2 estimator, M = 3, over a ``steps``-step episode.

    Returns ``{"isam2": median of steps 1-100, "isam2_late": median of steps 900-1000}`` (for
    ``steps = 1000``; generally the first and the last tenth), each the median over ``repeats``
    replays of the same recorded model-world episode.
    """
    from fg_motioncomm.estimators.isam2 import ISAM2Estimator

    cb = paper_codebook()
    log = simulate_episode(cb, cb.class_names[1], steps, np.random.default_rng(seed))
    prior = initial_belief(log)
    tenth = max(1, steps // 10)
    early, late = [], []
    for _ in range(repeats):
        est = ISAM2Estimator(np.asarray(cb.waypoints), prior, camera=log.camera, Q=log.Q, R=log.R)
        times = np.empty(steps)
        for i, (u, z) in enumerate(zip(log.controls, log.observations, strict=True)):
            t0 = time.perf_counter()
            est.step(u, z)
            times[i] = time.perf_counter() - t0
        early.append(np.median(times[:tenth]))
        late.append(np.median(times[-tenth:]))
    return {"isam2": float(np.median(early)) * 1e3, "isam2_late": float(np.median(late)) * 1e3}


def decoder_step_benchmark(repeats: int, seed: int, steps: int = 30) -> dict[str, float]:
    """Per-step time (ms) of the default decoder (iSAM2 hypotheses, particle class weights), M = 3.

    Replays of one recorded ``steps``-step model-world episode of the paper codebook with the
    ``default`` preset, as the receiver runs it. Returns ``{"median", "worst"}``: the median
    over ``repeats`` replays of each replay's median step time and of its slowest step.
    """
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
    from fg_motioncomm.estimators.factory import make_estimator, start_belief

    cb = paper_codebook()
    log = simulate_episode(cb, cb.class_names[2], steps, np.random.default_rng(seed + 1))
    prior = start_belief(log, DEFAULT_DECODER.start)
    medians, worst = [], []
    for _ in range(repeats):
        est = make_estimator(DEFAULT_DECODER, cb, log.camera, log.Q, log.R, prior)
        times = np.empty(steps)
        for i, (u, z) in enumerate(zip(log.controls, log.observations, strict=True)):
            t0 = time.perf_counter()
            est.step(u, z)
            times[i] = time.perf_counter() - t0
        medians.append(np.median(times))
        worst.append(np.max(times))
    return {"median": float(np.median(medians)) * 1e3, "worst": float(np.median(worst)) * 1e3}


def run_benchmarks(repeats: int = 7, seed: int = 0, breakdown: bool = False) -> dict:
    """Measure the figures of ``fgmc-bench/1``.

    Parameters
    ----------
    repeats : int
        Runs per figure; the median is reported.
    seed : int
        Seed of the recorded episode the timings run on.
    breakdown : bool
        Also return ``"mcts_breakdown"`` (see :func:`plan_benchmarks`); not part of ``fgmc-bench/1``.

    Returns
    -------
    dict
        ``{"format": "fgmc-bench/1", "cpu", "cores", "belief_update_us", "belief_update_floor_us"
        (the same step repeated inside compiled code: the cost without Python),
        "plan_time_s": {"mcts", "mcts_paper", "mcts_hold", "greedy", "random"},
        "estimator_step_ms": {"ekf", "isam2", "isam2_late"},
        "decoder_step_ms": {"median", "worst"}}``. The iSAM2 figures take the median
        over ``min(repeats, 3)`` replays of a 1000-step episode (about 3 s each).
    """
    cb = paper_codebook()
    rng = np.random.default_rng(seed)
    log = simulate_episode(cb, cb.class_names[0], 30, rng)
    prior = initial_belief(log)
    ekf = MultiHypothesisEKF(np.asarray(cb.waypoints), camera=log.camera, Q=log.Q, R=log.R)
    u, z = log.controls[0], next(z for z in log.observations if z is not None)
    update_s = _median_per_call(lambda: ekf.step(prior, u, z), 2000, repeats)
    floor_s = float(np.median([ekf.compiled_step_seconds(prior, u, z, 2000) for _ in range(repeats)]))

    def episode() -> None:
        b = prior
        for uu, zz in zip(log.controls, log.observations, strict=True):
            b = ekf.step(b, uu, zz)

    episode_s = _median_per_call(episode, 20, repeats) / log.K
    plan_s, parts = plan_benchmarks(ekf, _plan_beliefs(ekf, prior, log), repeats, seed)
    result = {
        "format": "fgmc-bench/1",
        "cpu": cpu_name(),
        "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "belief_update_us": update_s * 1e6,
        "belief_update_floor_us": floor_s * 1e6,
        "plan_time_s": plan_s,
        "estimator_step_ms": {"ekf": episode_s * 1e3, **isam2_step_benchmark(max(1, min(repeats, 3)), seed)},
        "decoder_step_ms": decoder_step_benchmark(max(1, min(repeats, 3)), seed),
    }
    if breakdown:
        result["mcts_breakdown"] = parts
    return result
