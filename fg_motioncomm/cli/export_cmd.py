"""``fgmc export rosbag``: an episode log (and a decoder's trace) as a ROS 2 bag for Foxglove and ``ros2 bag play``."""

from __future__ import annotations

import argparse

ROSBAG_HELP = (
    "write an episode log as a ROS 2 bag: camera info, detections, odometry, and with --trace the class "
    "probabilities, hypotheses and estimated receiver pose (docs/real-robot.md)"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc export`` (one sub-command per target: ``rosbag``)."""
    sub = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    r = sub.add_parser("rosbag", help=ROSBAG_HELP, description=ROSBAG_HELP)
    r.add_argument("log", help="fgmc-episode/1 log (JSON) with init_observations")
    r.add_argument(
        "--trace", default=None, help="fgmc-trace/1 or /2 of the log (fgmc replay --out): adds the decoder's topics "
        "(default: none)"
    )  # fmt: skip
    r.add_argument(
        "--start", required=True, metavar="T0", help="stamp time (s) of the first waypoint's view (required)"
    )
    r.add_argument("--period", default="7", help="seconds per step, more than 1 (default: 7)")
    r.add_argument("--out", required=True, metavar="BAG", help="bag folder to create; must not exist (required)")
    r.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3", help="bag storage (default: sqlite3)")


def run(args: argparse.Namespace) -> int:
    """Write the bag; prints its topics with their types and message counts."""
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.episode import load_episode
    from fg_motioncomm.formats.rosbag import require_rosbags
    from fg_motioncomm.formats.rosbag_export import check_export_path, write_rosbag
    from fg_motioncomm.formats.trace import load_trace

    require_rosbags()
    check_export_path(args.out, "out")
    log = load_episode(args.log)
    beliefs = None
    if args.trace is not None:
        trace = load_trace(args.trace)
        names = tuple(log.codebook.class_names)
        if trace.class_names != names:
            raise InputError(
                f"--trace: {args.trace}: classes {list(trace.class_names)} are not the log's {list(names)}"
            )
        if len(trace.beliefs) != log.K + 1:
            raise InputError(f"--trace: {args.trace}: has {len(trace.beliefs)} steps, the log needs {log.K + 1} "
                             f"(k = 0 .. {log.K})")  # fmt: skip
        beliefs = trace.beliefs
    report = write_rosbag(log, args.out, start=args.start, period=args.period, beliefs=beliefs, storage=args.storage)
    print(f"wrote {report.path} ({report.storage}): {report.describe()}")
    return 0
