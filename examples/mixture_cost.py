"""What larger mixtures cost: MCTS per action, EKF and iSAM2 per step, for 3, 9 and 15 components.

    python examples/mixture_cost.py

One model-world episode of the paper's codebook; the start belief with one component per class
(the paper's), split once (9 components) and four modes split once (about 15). Medians of 7 MCTS
searches (paper settings), 200 EKF steps and the episode's 10 iSAM2 steps, after a warm-up.
"""

from __future__ import annotations

import time

import numpy as np

from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.estimators.isam2 import ISAM2Estimator
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.planners import BeliefMDP, make_policy
from fg_motioncomm.running.replay import initial_belief
from fg_motioncomm.running.simulate import simulate_episode


def median_s(fn, n: int) -> float:
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 10, np.random.default_rng(0))
    ekf = MultiHypothesisEKF(cb.waypoints, log.camera, log.Q, log.R)
    policy = make_policy("mcts", BeliefMDP(ekf))
    for modes, split in ((1, 0), (1, 1), (4, 1)):
        b = initial_belief(log, modes, split)
        policy.plan(b, np.random.default_rng(0))  # warm-up (and the store for this layout)
        mcts = median_s(lambda r, b=b: policy.plan(b, np.random.default_rng(r)), 7)
        step = median_s(lambda _, b=b: ekf.step(b, log.controls[0], log.observations[0]), 200)
        est = ISAM2Estimator(cb.waypoints, b, log.camera, log.Q, log.R)
        steps = list(zip(log.controls, log.observations, strict=True))
        isam2 = median_s(lambda i, est=est, steps=steps: est.step(*steps[i]), len(steps))
        print(
            f"modes {modes} split {split}: {b.n_hypotheses:2d} components; MCTS {mcts * 1e3:5.1f} ms per action, "
            f"EKF {step * 1e6:4.0f} us per step, iSAM2 {isam2 * 1e3:5.2f} ms per step"
        )


if __name__ == "__main__":
    main()
