"""``fgmc run``: one closed-loop episode (initialise, then plan -> act -> observe -> update)."""

from __future__ import annotations

import argparse
import math
import os
import sys

#: The policies of ``fg_motioncomm.planners.POLICIES`` (repeated here so --help stays fast).
POLICIES = ("mcts", "greedy", "random", "stay")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc run``."""
    p.add_argument("--policy", choices=POLICIES, default="mcts", help="receiver policy (default: mcts)")
    p.add_argument("--estimator", default="ekf", help="running estimator (default: ekf)")
    p.add_argument(
        "--world", choices=["model", "physics"], default="model", help="world the episode runs in (default: model)"
    )
    p.add_argument("--codebook", default="paper", help="codebook file or built-in name (paper, separable)")
    p.add_argument("--class", dest="true_class", default=None, help="class the sender flies (default: drawn)")
    p.add_argument("--steps", type=int, default=30, help="steps after initialisation (default: 30)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--iterations", type=int, default=None, help="MCTS iterations per action (default: 400)")
    p.add_argument("--max-time", type=float, default=None, help="MCTS wall-clock budget per action (s)")
    p.add_argument("--out", default=None, help="write the episode as a fgmc-episode/1 log (JSON)")
    p.add_argument("--quiet", action="store_true", help="print only the final summary")


def _check(args: argparse.Namespace) -> None:
    from fg_motioncomm.errors import InputError

    if args.steps < 1:
        raise InputError(f"--steps: must be at least 1, got {args.steps}")
    if args.iterations is not None and args.iterations < 1:
        raise InputError(f"--iterations: must be at least 1, got {args.iterations}")
    if args.max_time is not None and not (math.isfinite(args.max_time) and args.max_time > 0):
        raise InputError(f"--max-time: must be a positive number of seconds, got {args.max_time}")
    if args.out is not None and os.path.isdir(args.out):
        raise InputError(f"--out: {args.out!r} is a folder, not a file name")


def run(args: argparse.Namespace) -> int:
    """Run the episode; prints one table row per step as it is taken, then a summary."""
    from fg_motioncomm.cli.live import pick_class, run_live
    from fg_motioncomm.cli.options import check_seed

    check_seed(args.seed)
    _check(args)
    import time

    from fg_motioncomm.formats.codebook import load_codebook
    from fg_motioncomm.formats.episode import save_episode
    from fg_motioncomm.reporting.tables import closed_loop_summary
    from fg_motioncomm.running.replay import check_estimator

    check_estimator(args.estimator)
    codebook = load_codebook(args.codebook)
    true_class = pick_class(codebook, args.true_class, args.seed)
    out = sys.stdout
    t0 = time.perf_counter()
    result = run_live(args, codebook, true_class, out)
    elapsed = time.perf_counter() - t0
    summary = closed_loop_summary(result, elapsed)
    print(summary, file=out)
    if not args.quiet:
        print("(* = MAP class is the true class)", file=out)
    if args.out:
        save_episode(result.log, args.out)
        print(f"wrote {args.out}", file=out)
    return 0
