"""Why later symbols of the paper codebook decode slower than the first: the first symbol decoded
from the initialisation's per-class poses, and from one shared (moment-matched) pose, as a later
symbol starts after the boundary collapse (docs/messages.md).

    python examples/first_symbol_study.py --codebook paper --executions-per-symbol 4 --episodes 30

Episode ``e`` uses the seed and the class of ``fgmc experiment``'s episode ``e`` (``e mod M``).
"""

from __future__ import annotations

import argparse

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.codebooks.check import load_checked_codebook
from fg_motioncomm.estimators.mixture import moment_match
from fg_motioncomm.running.closed_loop import episode_header, seed_sequence
from fg_motioncomm.running.receiver import Receiver
from fg_motioncomm.running.replay import initial_belief
from fg_motioncomm.running.world import make_world


def shared_pose(prior: GaussianMixtureBelief) -> GaussianMixtureBelief:
    """The initialisation's components moment-matched into one Gaussian, given to every class."""
    mu, P = moment_match(prior.weights, prior.mean, prior.cov)
    M = prior.n_classes
    return GaussianMixtureBelief(np.tile(mu, (M, 1)), np.tile(P, (M, 1, 1)), np.full(M, -np.log(M)), 0)


def first_symbol_step(codebook, e: int, R: int, estimator: str, shared: bool) -> float:
    """Steps of the first symbol to its decision (inf: erased)."""
    msg = (e % codebook.M,)
    world = make_world("model", codebook, msg[0], message=msg, steps_per_symbol=R * codebook.n)
    seed = seed_sequence(0, e)
    views = world.reset(np.random.default_rng(seed_sequence(seed, 0, 0)))
    prior = initial_belief(episode_header(codebook, world, world.Q, world.R, views))
    if shared:
        prior = shared_pose(prior)
    rx = Receiver(
        codebook, world.camera, executions_per_symbol=R, symbols=1, policy="mcts", estimator=estimator,
        rng=np.random.default_rng(seed_sequence(seed, 1)), prior=prior, Q=world.Q, R=world.R,
        hold_action=False,  # moving, as measured (the loop below never holds the world)
    )  # fmt: skip
    for k in range(R * codebook.n):
        u = rx.plan()
        rx.step(u, world.step(u, np.random.default_rng(seed_sequence(seed, 0, k + 1))))
    d = rx.symbols[0].decision
    return np.inf if d is None else float(d.step)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--codebook", default="paper")
    ap.add_argument("--executions-per-symbol", type=int, default=4)
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--estimator", default="ekf", choices=["ekf", "isam2"])
    args = ap.parse_args()
    codebook, _ = load_checked_codebook(args.codebook)
    for shared in (False, True):
        steps = np.array(
            [
                first_symbol_step(codebook, e, args.executions_per_symbol, args.estimator, shared)
                for e in range(args.episodes)
            ]
        )
        what = "one shared pose (as a later symbol)" if shared else "the initialisation's per-class poses"
        print(
            f"from {what}: median steps to a decision {np.median(steps):g}, decided {np.mean(np.isfinite(steps)):.0%}"
        )


if __name__ == "__main__":
    main()
