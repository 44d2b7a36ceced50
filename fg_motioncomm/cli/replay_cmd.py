"""``fgmc replay``: run an estimator over a log, write the trace, print a per-step table."""

from __future__ import annotations

import argparse
import sys

from fg_motioncomm.cli.options import add_isam2_options, isam2_settings_from


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc replay``."""
    p.add_argument("log", help="fgmc-episode/1 log (JSON)")
    p.add_argument("--estimator", default="ekf", help="estimator: ekf or isam2 (default: ekf)")
    p.add_argument("--out", default=None, help="write the fgmc-trace/1 trace here (default: stdout)")
    p.add_argument("--quiet", action="store_true", help="do not print the per-step table")
    add_isam2_options(p)


def run(args: argparse.Namespace) -> int:
    """Replay; the table goes to stdout with --out, to stderr when the trace goes to stdout."""
    from fg_motioncomm.formats.episode import load_episode
    from fg_motioncomm.formats.jsonio import dumps_json, write_json_atomic
    from fg_motioncomm.reporting.tables import replay_table
    from fg_motioncomm.running.replay import replay

    settings = isam2_settings_from(args, args.estimator == "isam2")
    log = load_episode(args.log)
    result = replay(log, estimator=args.estimator, isam2_settings=settings)
    trace = result.to_trace()
    table_stream = sys.stdout if args.out else sys.stderr
    if not args.quiet:
        print(replay_table(log, result), file=table_stream)
    if args.out:
        write_json_atomic(args.out, trace)
        print(f"wrote {args.out}", file=table_stream)
    else:
        sys.stdout.write(dumps_json(trace) + "\n")
    return 0
