"""``fgmc codebook show`` / ``fgmc codebook check``: draw a codebook, or check that the model can decode it."""

from __future__ import annotations

import argparse

CODEBOOK_HELP = "codebook file or built-in name (paper, separable)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc codebook``."""
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show_help = "check the codebook, print its waypoints and draw it to a PNG"
    show = sub.add_parser("show", help=show_help, description=show_help)
    show.add_argument("codebook", help=CODEBOOK_HELP)
    show.add_argument(
        "--out", default=None, help="PNG path (default: codebook-<name>.png in this folder, the name made file-safe)"
    )
    check = sub.add_parser(
        "check",
        help="refuse a codebook the model cannot initialise from or decode (exit 2)",
        description="refuse a codebook the model cannot initialise from or decode: collinear or coincident "
        "waypoints, two classes alike (also after a rigid motion), a class too large or too small to be seen from the "
        "scenario's start (docs/cli.md)",
    )
    check.add_argument("codebook", help=CODEBOOK_HELP)


def run(args: argparse.Namespace) -> int:
    """Check the codebook; ``show`` then prints the waypoint table and writes the drawing."""
    from fg_motioncomm.formats.codebook_check import load_checked_codebook

    if args.action == "check":
        cb, report = load_checked_codebook(args.codebook)
        print(f"codebook {cb.name}: {cb.M} classes, {cb.n + 1} waypoints each: the model can initialise from and "
              "decode every class")  # fmt: skip
        print(report.describe())
        return 0
    from fg_motioncomm.formats.jsonio import check_output_path, safe_file_stem

    cb, _ = load_checked_codebook(args.codebook)
    out = args.out if args.out is not None else f"codebook-{safe_file_stem(cb.name, 'codebook')}.png"
    check_output_path(out, "out")
    from fg_motioncomm.reporting.plots import plot_codebook

    print(f"codebook {cb.name}: {cb.M} classes, {cb.n + 1} waypoints each (n = {cb.n}), units {cb.units}")
    for name, w in zip(cb.class_names, cb.waypoints, strict=True):
        pts = "  ".join(f"({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f})" for p in w)
        print(f"  {name:<10} {pts}")
    plot_codebook(cb, out)
    print(f"wrote {out}")
    return 0
