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
    analyze_help = "how distinguishable the classes are from where the receiver may stand: ambiguity map, confusions"
    analyze = sub.add_parser("analyze", help=analyze_help, description=analyze_help + " (docs/messages.md)")
    analyze.add_argument("codebook", help=CODEBOOK_HELP)
    analyze.add_argument("--out", default=None, help="draw the ambiguity map to this PNG (default: not drawn)")
    analyze.add_argument("--grid", type=int, default=9, help="viewpoints per side of the map's grid (default: 9)")
    design_help = "design a codebook for messages: classes as distinguishable as possible from the start region"
    design = sub.add_parser("design", help=design_help, description=design_help + " (docs/messages.md)")
    design.add_argument("--classes", type=int, required=True, help="number of classes C (required)")
    design.add_argument("--waypoints", type=int, required=True, help="waypoints per class, n + 1 >= 4 (required)")
    design.add_argument(
        "--extent", type=float, default=1.6, help="side of the square the waypoints stay in, metres (default: 1.6)"
    )
    design.add_argument("--seed", type=int, default=0, help="seed of the optimisation (default: 0)")
    design.add_argument("--moves", type=int, default=400, help="waypoint moves the hill climb tries (default: 400)")
    # the flag's old name, kept for scripts: "iterations" means search iterations elsewhere
    design.add_argument("--iterations", type=int, dest="moves", help=argparse.SUPPRESS)
    design.add_argument("--out", required=True, help="the fgmc-codebook/1 file to write (required)")
    look_help = "draw a seeded look-alike codebook (affine, mirror, projective, depth or loop copies of a random loop)"
    look = sub.add_parser(
        "lookalike", help=look_help, description=look_help + ", for evaluations on codebooks no setting was chosen on"
    )
    look.add_argument(
        "--family", choices=("affine", "mirror", "projective", "depth", "loop"), default="affine",
        help="how the classes resemble one another (default: affine)",
    )  # fmt: skip
    look.add_argument("--seed", type=int, default=0, help="the instance: one seed, one codebook (default: 0)")
    look.add_argument("--classes", type=int, default=3, help="number of classes, 2-8 (default: 3)")
    look.add_argument("--waypoints", type=int, default=6, help="waypoints per class, 4-12 (default: 6)")
    look.add_argument("--out", required=True, help="the fgmc-codebook/1 file to write (required)")


def run_analyze(args: argparse.Namespace) -> int:
    """``fgmc codebook analyze``: the steps proxy at the nominal start, the confusions, the map."""
    import numpy as np

    from fg_motioncomm.codebooks.check import load_checked_codebook
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.jsonio import check_output_path

    if args.grid < 2:
        raise InputError(f"--grid: must be at least 2, got {args.grid}")
    if args.out is not None:
        check_output_path(args.out, "out")
    cb, _ = load_checked_codebook(args.codebook)
    from fg_motioncomm.codebooks.design import analyze_codebook

    amap = analyze_codebook(cb, grid=args.grid)
    names = cb.class_names
    print(f"codebook {cb.name}: {cb.M} classes, {cb.n + 1} waypoints each ({cb.n} steps per execution)")
    print(f"expected steps to a 0.95 decision from the nominal start (proxy, median over classes): "
          f"{amap.nominal_steps:.1f}")  # fmt: skip
    E = amap.evidence
    off = ~np.eye(cb.M, dtype=bool)
    a, b = np.unravel_index(np.argmin(np.where(off, E, np.inf)), E.shape)
    print(f"least evidence per execution: {names[a]} sent vs {names[b]}: {E[a, b]:.2f} nats")
    width = max(6, *(len(n) + 1 for n in names))
    print("confusion proxy softmax(-E) after one execution from the nominal start (row: sent, column: preferred):")
    print(" " * width + "".join(f"{n:>{width}}" for n in names))
    for i, n in enumerate(names):
        print(f"{n:<{width}}" + "".join(f"{p:>{width}.3f}" for p in amap.confusion[i]))
    finite = amap.steps[np.isfinite(amap.steps)]
    if finite.size:
        blind = int(np.sum(~np.isfinite(amap.steps)))
        print(f"over the {args.grid} x {args.grid} viewpoints: proxy steps {finite.min():.1f} to {finite.max():.1f} "
              f"(median {np.median(finite):.1f}); {blind} without evidence")  # fmt: skip
    if args.out is not None:
        from fg_motioncomm.reporting.plots import plot_ambiguity_map

        plot_ambiguity_map(cb, amap, args.out)
        print(f"wrote {args.out}")
    return 0


def run_design(args: argparse.Namespace) -> int:
    """``fgmc codebook design``: optimise, check, write."""
    from fg_motioncomm.cli.options import check_seed
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.codebook import save_codebook
    from fg_motioncomm.formats.jsonio import check_output_path

    check_seed(args.seed)
    if args.moves < 0:
        raise InputError(f"--moves: must be at least 0, got {args.moves}")
    check_output_path(args.out, "out")
    from fg_motioncomm.codebooks.design import design_codebook

    result = design_codebook(args.classes, args.waypoints, extent=args.extent, seed=args.seed, iterations=args.moves)
    cb = result.codebook
    save_codebook(cb, args.out)
    print(f"codebook {cb.name}: {cb.M} classes, {cb.n + 1} waypoints each in the plane x = 0, within "
          f"{args.extent:g} m; union bound on the symbol error {result.union_bound:.3g}, least evidence "
          f"{result.min_evidence:.2f} nats per execution ({result.iterations} moves tried)")  # fmt: skip
    print(f"wrote {args.out}")
    return 0


def run_lookalike(args: argparse.Namespace) -> int:
    """``fgmc codebook lookalike``: draw an instance of a family, write it."""
    import numpy as np

    from fg_motioncomm.cli.options import check_seed
    from fg_motioncomm.codebooks.lookalike import lookalike_codebook
    from fg_motioncomm.formats.codebook import save_codebook
    from fg_motioncomm.formats.jsonio import check_output_path

    check_seed(args.seed)
    check_output_path(args.out, "out")
    cb = lookalike_codebook(
        args.family, args.seed, classes=args.classes, waypoints=args.waypoints,
        name=f"lookalike-{args.family}-{args.seed}",
    )  # fmt: skip
    save_codebook(cb, args.out)
    flat = bool(np.all(np.asarray(cb.waypoints)[..., 0] == 0.0))
    planar = (
        "in the plane x = 0 (the physics world can fly it)"
        if flat
        else ("leaving the plane x = 0 (the model world only)")
    )
    print(f"codebook {cb.name}: {cb.M} classes, {cb.n + 1} waypoints each, {planar}; passes fgmc codebook check")
    print(f"wrote {args.out}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Check the codebook; ``show`` then prints the waypoint table and writes the drawing."""
    from fg_motioncomm.codebooks.check import load_checked_codebook

    if args.action == "lookalike":
        return run_lookalike(args)
    if args.action == "analyze":
        return run_analyze(args)
    if args.action == "design":
        return run_design(args)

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
