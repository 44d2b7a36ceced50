"""``fgmc demo``: the main job. One episode of the paper scenario, decoded live, with pictures.

Physics world, MCTS planner, iSAM2 estimator (all changeable); prints the per-step table and
writes into one folder: the episode log, the estimator's trace, the class-probability figure,
the camera GIF with the detection and every hypothesis' predicted projection, and the
top-down plot of both robots.
"""

from __future__ import annotations

import argparse

from fg_motioncomm.cli.run_cmd import POLICIES


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc demo``."""
    p.add_argument("--out", default="fgmc-demo", help="folder for the log, trace and figures (default: fgmc-demo)")
    p.add_argument("--world", choices=["model", "physics"], default="physics", help="world (default: physics)")
    p.add_argument("--policy", choices=POLICIES, default="mcts", help="receiver policy (default: mcts)")
    p.add_argument("--estimator", default="isam2", help="running estimator: ekf or isam2 (default: isam2)")
    p.add_argument("--codebook", default="paper", help="codebook file or built-in name (default: paper)")
    p.add_argument("--class", dest="true_class", default=None, help="class the sender flies (default: drawn)")
    p.add_argument("--steps", type=int, default=30, help="steps after initialisation (default: 30)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")


def run(args: argparse.Namespace) -> int:
    """Run the episode (through ``fgmc run``), then write the trace and the pictures."""
    from fg_motioncomm.cli.options import check_seed

    check_seed(args.seed)
    import time
    from pathlib import Path

    from fg_motioncomm.cli import run_cmd
    from fg_motioncomm.episode import load_episode
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.experiment.demo import plot_probabilities
    from fg_motioncomm.experiment.replay import replay
    from fg_motioncomm.jsonio import write_json_atomic

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {str(out)!r} exists and is not a folder")
    t0 = time.perf_counter()
    run_args = argparse.Namespace(
        policy=args.policy, estimator=args.estimator, world=args.world, codebook=args.codebook,
        true_class=args.true_class, steps=args.steps, seed=args.seed, iterations=None, max_time=None,
        out=str(out / "episode.json"), quiet=False,
    )  # fmt: skip
    run_cmd.run(run_args)
    log = load_episode(out / "episode.json")
    result = replay(log, estimator=args.estimator)  # reproduces the live beliefs exactly
    write_json_atomic(out / "trace.json", result.to_trace())
    title = f"{args.policy} + {args.estimator}, {args.world} world, true class {log.truth_class}"
    probs = plot_probabilities(result.beliefs, result.class_names, log.truth_class, out / "probabilities.png", title)
    from sim.pictures import render_episode

    gif, topdown = render_episode(log, out / "camera.gif", plot=out / "topdown.png", estimator=args.estimator)
    print(f"wrote {out / 'trace.json'}, {probs}, {gif}, {topdown} ({time.perf_counter() - t0:.0f} s in all)")
    return 0
