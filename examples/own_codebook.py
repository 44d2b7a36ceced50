"""Write your own codebook, then measure how ambiguous it is.

Builds a three-class codebook (a square, a diamond and a 'house') in the plane x = 0, saves it as
fgmc-codebook/1, checks that the model can decode it (``fgmc codebook check``), draws it, and
measures over seeded episodes (a) the prior weights right after initialisation (how ambiguous the
shapes look from the start) and (b) how often the EKF decodes the true class after 30 steps of
the keep-in-view receiver (decoded: the final probability above 0.95; the verdict of every command).

    python examples/own_codebook.py --episodes 12
"""

from __future__ import annotations

import argparse

import numpy as np

from fg_motioncomm.codebooks.check import check_codebook
from fg_motioncomm.formats.codebook import Codebook, load_codebook, save_codebook
from fg_motioncomm.reporting.plots import plot_codebook
from fg_motioncomm.running.replay import initial_belief, replay
from fg_motioncomm.running.simulate import simulate_episode


def my_codebook() -> Codebook:
    top = (0.0, 0.0, 0.8)
    classes = {
        "square": [top, (0, 0.7, 0.8), (0, 0.7, 0.1), (0, 0.7, -0.6), (0, -0.7, -0.6), (0, -0.7, 0.8)],
        "diamond": [top, (0, 0.5, 0.3), (0, 0.8, -0.2), (0, 0.0, -0.8), (0, -0.8, -0.2), (0, -0.5, 0.3)],
        "house": [top, (0, 0.6, 0.3), (0, 0.6, -0.6), (0, 0.0, -0.6), (0, -0.6, -0.6), (0, -0.6, 0.3)],
    }
    names = tuple(classes)
    return Codebook("my-shapes", names, np.array([classes[n] for n in names], dtype=float))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=12)
    args = ap.parse_args()
    save_codebook(my_codebook(), "my-codebook.json")
    cb = load_codebook("my-codebook.json")  # the file round-trips through the validator
    print(check_codebook(cb).describe())  # refuses (InputError) what the model cannot decode
    plot_codebook(cb, "my-codebook.png")
    print("wrote my-codebook.json and my-codebook.png")
    prior_max, right, wrong = [], 0, 0
    for e in range(args.episodes):
        true_class = cb.class_names[e % cb.M]
        log = simulate_episode(cb, true_class, 30, np.random.default_rng(e))
        prior_max.append(initial_belief(log).weights.max())
        verdict = replay(log, estimator="ekf").verdict
        right += verdict.correct is True
        wrong += verdict.correct is False
    undecided = args.episodes - right - wrong
    print(f"after initialisation: largest class weight median {np.median(prior_max):.3f} (1/M = {1 / cb.M:.3f})")
    print(f"after 30 steps: decoded {right} of {args.episodes} episodes right, {wrong} wrong, {undecided} undecided")


if __name__ == "__main__":
    main()
