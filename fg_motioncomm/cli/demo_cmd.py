"""``fgmc demo``: the main job. One episode of the paper scenario, decoded live, with pictures.

Physics world, MCTS planner, the default estimator (all changeable); prints the per-step table
and the verdict, and writes into one folder: the episode log, the estimator's trace, the
class-probability figure, the camera GIF with the detection and every hypothesis' predicted
position, and the top-down plot of both robots.
"""

from __future__ import annotations

import argparse

from fg_motioncomm.cli.run_cmd import add_episode_arguments, check_episode_arguments


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc demo``."""
    p.add_argument("--out", default="fgmc-demo", help="folder for the log, trace and figures (default: fgmc-demo)")
    add_episode_arguments(p, "physics")


def run(args: argparse.Namespace) -> int:
    """Run the episode live (the step table as ``fgmc run`` prints it), then write the files and pictures."""
    decoder = check_episode_arguments(args)
    import time
    from pathlib import Path

    from fg_motioncomm.cli.live import pick_class, run_live
    from fg_motioncomm.codebooks.check import load_checked_codebook
    from fg_motioncomm.formats.jsonio import check_output_folder
    from fg_motioncomm.reporting.demo import write_demo
    from fg_motioncomm.reporting.tables import closed_loop_summary

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        from fg_motioncomm.errors import InputError

        raise InputError(f"--out: {str(out)!r} exists and is not a folder")
    check_output_folder(out, "out")
    t0 = time.perf_counter()
    codebook, _ = load_checked_codebook(args.codebook)
    true_class = pick_class(codebook, args.true_class, args.seed)
    result = run_live(args, codebook, true_class, decoder)
    print(closed_loop_summary(result, time.perf_counter() - t0))
    print("(* = MAP class is the true class)")
    paths = write_demo(result, out, world=args.world)
    print(f"wrote {', '.join(str(p) for p in paths)} ({time.perf_counter() - t0:.0f} s in all)")
    return 0
