"""``fgmc codebook show``: print a codebook's waypoints and draw it to a PNG."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc codebook``."""
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = sub.add_parser("show", help="print the waypoints and draw the codebook to a PNG")
    show.add_argument("codebook", help="codebook file or built-in name (paper, separable)")
    show.add_argument("--out", default=None, help="PNG path (default: codebook-<name>.png)")


def run(args: argparse.Namespace) -> int:
    """Print the waypoint table and write the drawing."""
    from fg_motioncomm.formats.codebook import load_codebook
    from fg_motioncomm.reporting.plots import plot_codebook

    cb = load_codebook(args.codebook)
    print(f"codebook {cb.name}: {cb.M} classes, {cb.n + 1} waypoints each (n = {cb.n}), units {cb.units}")
    for name, w in zip(cb.class_names, cb.waypoints, strict=True):
        pts = "  ".join(f"({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f})" for p in w)
        print(f"  {name:<10} {pts}")
    out = args.out or f"codebook-{cb.name}.png"
    plot_codebook(cb, out)
    print(f"wrote {out}")
    return 0
