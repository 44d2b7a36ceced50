"""Decode one message: a sender flies one class of the paper codebook, the receiver plans with
MCTS and decodes with the iSAM2 estimator, in the model world. Prints P(class) per step.

    python examples/decode_one_message.py --class tilted --seed 3
"""

from __future__ import annotations

import argparse

import numpy as np

from fg_motioncomm.codebook import load_codebook
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.experiment.closed_loop import run_closed_loop
from fg_motioncomm.experiment.worlds import make_world
from fg_motioncomm.planners import BeliefMDP, make_policy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--class", dest="true_class", default="narrow")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--world", default="model", choices=["model", "physics"])
    args = ap.parse_args()

    codebook = load_codebook("paper")
    world = make_world(args.world, codebook, codebook.index(args.true_class))
    # The planner simulates beliefs with the batched EKF, whatever estimator runs the episode.
    mdp = BeliefMDP(MultiHypothesisEKF(np.asarray(codebook.waypoints), camera=world.camera, Q=world.Q, R=world.R))
    result = run_closed_loop(
        codebook, world, make_policy("mcts", mdp), steps=30, estimator="isam2", seed=args.seed,
        Q=world.Q, R=world.R, true_class=args.true_class,
    )  # fmt: skip
    for k, b in enumerate(result.beliefs):
        probs = "  ".join(f"{n} {p:.2f}" for n, p in zip(codebook.class_names, b.weights, strict=True))
        print(f"k={k:2d}  {probs}  H={b.entropy:.3f}")
    final = result.beliefs[-1]
    print(f"decoded: {codebook.class_names[final.map_index]} (sent: {args.true_class})")


if __name__ == "__main__":
    main()
