"""Decode one message: a sender flies one class of the paper codebook, the receiver plans with
MCTS and decodes with the iSAM2 estimator, in the model world. Prints P(class) per step.

    python examples/decode_one_message.py --class tilted --seed 3
"""

from __future__ import annotations

import argparse

from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.running.closed_loop import run_episode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--class", dest="true_class", default="narrow")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--world", default="model", choices=["model", "physics"])
    args = ap.parse_args()

    codebook = load_codebook("paper")
    # The planner simulates beliefs with the batched EKF, whatever estimator runs the episode.
    result = run_episode(
        codebook, args.true_class, world=args.world, policy="mcts", estimator="isam2", steps=30, seed=args.seed
    )
    for k, b in enumerate(result.beliefs):
        probs = "  ".join(f"{n} {p:.2f}" for n, p in zip(codebook.class_names, b.weights, strict=True))
        print(f"k={k:2d}  {probs}  H={b.entropy:.3f}")
    print(result.verdict.describe())  # decoded <class>: P = ... > 0.95 since step k; right (sent: ...), or undecided


if __name__ == "__main__":
    main()
