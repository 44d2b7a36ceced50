"""Benchmarks behind ``fgmc bench`` (``fgmc-bench/1``): medians over repeated runs.

Timings are never asserted in tests; they are measured here and reported in ``docs/``.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from fg_motioncomm.codebook import paper_codebook
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.experiment.replay import initial_belief
from fg_motioncomm.experiment.simulate import simulate_episode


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


def run_benchmarks(repeats: int = 7, seed: int = 0) -> dict:
    """Measure the figures of ``fgmc-bench/1`` that exist so far.

    Returns
    -------
    dict
        ``{"format": "fgmc-bench/1", "cpu", "cores", "belief_update_us",
        "estimator_step_ms": {"ekf": ...}}``.
    """
    cb = paper_codebook()
    rng = np.random.default_rng(seed)
    log = simulate_episode(cb, cb.class_names[0], 30, rng)
    prior = initial_belief(log)
    ekf = MultiHypothesisEKF(np.asarray(cb.waypoints), camera=log.camera, Q=log.Q, R=log.R)
    u, z = log.controls[0], next(z for z in log.observations if z is not None)
    update_s = _median_per_call(lambda: ekf.step(prior, u, z), 2000, repeats)

    def episode() -> None:
        b = prior
        for uu, zz in zip(log.controls, log.observations, strict=True):
            b = ekf.step(b, uu, zz)

    episode_s = _median_per_call(episode, 20, repeats) / log.K
    return {
        "format": "fgmc-bench/1",
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "belief_update_us": update_s * 1e6,
        "estimator_step_ms": {"ekf": episode_s * 1e3},
    }
