"""``fgmc plot DIR``: redraw the figures of an experiment run from its saved files alone."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc plot``."""
    p.add_argument("dir", help="run folder of fgmc experiment --out (summary.json, results.jsonl)")
    p.add_argument("--out", default=None, help="folder for the figures (default: DIR)")


def run(args: argparse.Namespace) -> int:
    """Draw Fig. 6, Fig. 7, the calibration plot, the planning-time table (and Fig. 8 for one episode)."""
    from pathlib import Path

    from fg_motioncomm.errors import InputError

    d = Path(args.dir)
    if not d.is_dir():
        problem = "is a file, not a folder" if d.exists() else "no such folder"
        raise InputError(f"{args.dir}: {problem} (expected a run folder of fgmc experiment --out)")
    if not (d / "summary.json").exists():
        raise InputError(f"{d / 'summary.json'}: no such file (rerun the fgmc experiment command to write it)")
    if args.out is not None and Path(args.out).exists() and not Path(args.out).is_dir():
        raise InputError(f"--out: {args.out!r} exists and is not a folder")
    from fg_motioncomm.reporting.figures import draw_all

    paths = draw_all(d, args.out)
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0
