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
    """Run the episode live (the step table as ``fgmc run`` prints it), then write the files and pictures."""
    from fg_motioncomm.cli.options import check_seed

    check_seed(args.seed)
    import time
    from pathlib import Path

    from fg_motioncomm.cli.live import pick_class, run_live
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.codebook import load_codebook
    from fg_motioncomm.reporting.demo import write_demo
    from fg_motioncomm.reporting.tables import closed_loop_summary

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {str(out)!r} exists and is not a folder")
    if args.steps < 1:
        raise InputError(f"--steps: must be at least 1, got {args.steps}")
    t0 = time.perf_counter()
    codebook = load_codebook(args.codebook)
    true_class = pick_class(codebook, args.true_class, args.seed)
    result = run_live(args, codebook, true_class)
    print(closed_loop_summary(result, time.perf_counter() - t0))
    paths = write_demo(result, out, world=args.world)
    print(f"wrote {', '.join(str(p) for p in paths)} ({time.perf_counter() - t0:.0f} s in all)")
    return 0
