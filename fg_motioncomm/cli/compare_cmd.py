"""``fgmc compare``: replay logs with several estimators and tabulate how they differ."""

from __future__ import annotations

import argparse

from fg_motioncomm.cli.options import add_decoder_options, decoder_from


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc compare``."""
    p.add_argument("logs", nargs="+", help="fgmc-episode/1 logs, or folders searched for them (e.g. an experiment run)")
    p.add_argument(
        "--estimators", default="ekf,isam2", help="comma-separated, the first is the reference (default: ekf,isam2)"
    )
    p.add_argument(
        "--out",
        dest="json_out",
        metavar="FILE",
        default=None,
        help="also write the comparison (fgmc-compare/1 JSON) here (default: no)",
    )
    p.add_argument("--json", dest="json_out", help=argparse.SUPPRESS)  # the old name of --out, kept for scripts
    p.add_argument("--quiet", action="store_true", help="print only the summary, not a row per log (default: off)")
    p.add_argument("--plot", default=None, help="PNG of the per-step paired differences and times (default: no)")
    g = p.add_argument_group("particle reference (docs/estimators.md)")
    g.add_argument(
        "--reference",
        action="store_true",
        help="also compute the particle reference per log and each estimator's KL and MAP agreement with it",
    )
    g.add_argument(
        "--reference-particles",
        dest="particles",
        type=int,
        default=None,
        help="particles per class of the reference (default: 10000; about 10 s per 30-step log)",
    )
    g.add_argument("--reference-seed", type=int, default=0, help="log i draws from default_rng([seed, i]) (default 0)")
    add_decoder_options(p, recorded=True, estimator=False)


def run(args: argparse.Namespace) -> int:
    """Compare and print one row per log plus a summary (progress on stderr when it takes a while)."""
    import sys

    from fg_motioncomm.cli.live import kernel_parts
    from fg_motioncomm.cli.options import check_seed
    from fg_motioncomm.cli.progress import SHOW_AFTER_S, Progress, announce_compilation
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.jsonio import check_output_path, write_json_atomic
    from fg_motioncomm.running.compare import compare_log, expand_log_paths
    from fg_motioncomm.running.replay import ESTIMATORS

    names = [e.strip() for e in args.estimators.split(",") if e.strip()]
    unknown = [e for e in names if e not in ESTIMATORS]
    if len(names) < 2 or unknown or len(set(names)) != len(names):
        raise InputError(
            f"--estimators: expected two or more distinct names from {', '.join(ESTIMATORS)}, got {args.estimators!r}"
        )
    decoder = decoder_from(args) if args.decoder is not None else None  # None: each log's own
    for option, path in (("json_out", args.json_out), ("plot", args.plot)):
        if path is not None:
            check_output_path(path, option)
    from fg_motioncomm.formats.episode import load_episode
    from fg_motioncomm.reporting.figures import plot_paired_differences
    from fg_motioncomm.reporting.summary import comparison_summary
    from fg_motioncomm.reporting.tables import comparison_table

    if args.particles is not None and not args.reference:
        raise InputError("--reference-particles: applies with --reference")
    check_seed(args.reference_seed, "--reference-seed")
    paths = expand_log_paths(args.logs)
    logs = [load_episode(path) for path in paths]  # validate every file before the work
    if decoder is not None:
        print(f"{decoder.describe()}: given, for every log", flush=True)
    else:
        print("decoder: each log's own (default where a log records none)", flush=True)
    announce_compilation(sys.stderr, *kernel_parts(None, tuple(names), decoder is None or decoder.particles.enabled))
    progress = Progress(sys.stderr, "steps", show_after_s=SHOW_AFTER_S)
    progress.start(sum(log.K + 1 for log in logs) * len(names))
    done = 0

    def on_step(_belief) -> None:
        nonlocal done
        done += 1
        progress.update(done)

    results = []
    try:
        for i, (path, log) in enumerate(zip(paths, logs, strict=True)):
            ref = None
            if args.reference:
                import numpy as np

                from fg_motioncomm.estimators.reference import DEFAULT_PARTICLES, reference_posterior

                particles = DEFAULT_PARTICLES if args.particles is None else args.particles
                from fg_motioncomm.estimators.decoder import decoder_for
                from fg_motioncomm.estimators.factory import start_belief

                spec = decoder_for(log, decoder)  # the start the estimators decode from
                rng = np.random.default_rng([args.reference_seed, i])
                ref = reference_posterior(log, rng, particles=particles, prior=start_belief(log, spec.start))
            results.append(compare_log(log, names, name=path, decoder=decoder, on_step=on_step, reference=ref))
            if ref is not None and not args.quiet:
                print(
                    f"[{i + 1}/{len(logs)}] {path}: reference {ref.seconds:.1f} s, min ESS/N {ref.min_ess:.2f}",
                    flush=True,
                )
    finally:
        progress.close()
    print(comparison_table(results, rows=not args.quiet))
    if args.reference:
        from fg_motioncomm.reporting.reference import reference_table

        print(reference_table(results))
    summary = comparison_summary(results)
    if args.json_out:
        write_json_atomic(
            args.json_out,
            {
                "format": "fgmc-compare/1",
                "estimators": names,
                "logs": [r.to_dict() for r in results],
                "summary": summary,
            },
        )
        print(f"wrote {args.json_out}")
    if args.plot:
        print(f"wrote {plot_paired_differences(results, args.plot)}")
    return 0
