"""``fgmc simulate``: sample one episode and write it as a ``fgmc-episode/1`` log."""

from __future__ import annotations

import argparse
import os


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc simulate``."""
    p.add_argument(
        "--world",
        choices=["model", "physics"],
        default="model",
        help="world to sample from: model (the filter's equations) or physics (pymunk robots, rendered camera, "
        "OpenCV detection) (default: model)",
    )
    p.add_argument("--codebook", default="paper", help="codebook file or built-in name (paper, separable)")
    p.add_argument("--class", dest="true_class", default=None, help="class the sender flies (default: drawn)")
    p.add_argument("--steps", type=int, default=30, help="steps after initialisation (default: 30)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--out", required=True, help="where to write the episode log (JSON)")


def run(args: argparse.Namespace) -> int:
    """Simulate and write the log; prints one summary line."""
    from fg_motioncomm.cli.options import check_seed

    check_seed(args.seed)
    import numpy as np

    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.codebook import load_codebook
    from fg_motioncomm.formats.episode import save_episode
    from fg_motioncomm.running.simulate import simulate_episode
    from fg_motioncomm.running.world import make_world

    codebook = load_codebook(args.codebook)
    if args.steps < 1:
        raise InputError(f"--steps: must be at least 1, got {args.steps}")
    rng = np.random.default_rng(args.seed)
    true_class = args.true_class
    if true_class is None:
        true_class = codebook.class_names[int(rng.integers(codebook.M))]
    try:
        m = codebook.index(true_class)
    except InputError as err:
        raise InputError(f"--class: {err}") from None
    if os.path.isdir(args.out):
        raise InputError(f"--out: {args.out!r} is a folder, not a file name")
    world = make_world(args.world, codebook, m)
    log = simulate_episode(codebook, true_class, args.steps, rng, world=world, Q=world.Q, R=world.R)
    save_episode(log, args.out)
    missing = sum(z is None for z in log.observations)
    print(
        f"wrote {args.out}: codebook {codebook.name}, class {true_class}, {log.K} steps "
        f"({missing} without observation), world {args.world}, seed {args.seed}"
    )
    return 0
