"""``fgmc import rosbag``: a ROS 2 recording (camera info, detections, odometry) as a ``fgmc-episode/1`` log."""

from __future__ import annotations

import argparse

from fg_motioncomm.cli.camera_file import add_camera_option

ROSBAG_HELP = "read a ROS 2 bag (sqlite3 or mcap) into a fgmc-episode/1 log with init_observations (docs/real-robot.md)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc import`` (one sub-command per source: ``rosbag``)."""
    sub = p.add_subparsers(dest="source", metavar="SOURCE", required=True)
    r = sub.add_parser("rosbag", help=ROSBAG_HELP, description=ROSBAG_HELP)
    r.add_argument("bag", help="bag folder (metadata.yaml + .db3 or .mcap), or a .mcap / .db3 file")
    r.add_argument("--codebook", required=True, help="codebook file or built-in name the sender flew (required)")
    r.add_argument(
        "--start",
        required=True,
        metavar="T0",
        help="header-stamp time (s) of the stationary execution's first waypoint (required)",
    )
    r.add_argument("--period", default="7", help="seconds per step, waypoint to waypoint (default: 7)")
    r.add_argument(
        "--window", default="1", help="a detection counts for time T when T - window < stamp <= T, s (default: 1)"
    )
    r.add_argument(
        "--detection-topic", default="/sender/detection", help="geometry_msgs/msg/PointStamped pixels (default: "
        "/sender/detection)"
    )  # fmt: skip
    r.add_argument("--odometry-topic", default="/receiver/odometry", help="nav_msgs/msg/Odometry of the receiver "
                   "body (default: /receiver/odometry)")  # fmt: skip
    r.add_argument("--camera-info-topic", default="/camera/camera_info", help="sensor_msgs/msg/CameraInfo; its "
                   "first message is used (default: /camera/camera_info)")  # fmt: skip
    r.add_argument(
        "--tf-frames",
        nargs=2,
        metavar=("BASE", "CAMERA"),
        default=None,
        help="body frame and optical camera frame: the camera mount from /tf_static (default: the paper's forward "
        "camera at the body origin)",
    )
    r.add_argument("--truth-class", default=None, metavar="NAME", help="the class sent, written as truth.class "
                   "(default: none)")  # fmt: skip
    add_camera_option(r, "the bag's CameraInfo")
    r.add_argument("--out", required=True, metavar="LOG", help="the fgmc-episode/1 log to write (JSON) (required)")


def run(args: argparse.Namespace) -> int:
    """Read the bag, write the log; prints the summary (detections used, ignored, steps without one)."""
    from fg_motioncomm.cli.camera_file import calibration_from
    from fg_motioncomm.formats.codebook import load_codebook
    from fg_motioncomm.formats.episode import save_episode
    from fg_motioncomm.formats.jsonio import check_output_path
    from fg_motioncomm.formats.rosbag import Topics, require_rosbags
    from fg_motioncomm.formats.rosbag_import import read_rosbag

    require_rosbags()
    check_output_path(args.out, "out")
    codebook = load_codebook(args.codebook)
    calibration = calibration_from(args)
    topics = Topics(detection=args.detection_topic, odometry=args.odometry_topic, camera_info=args.camera_info_topic)
    log, report = read_rosbag(
        args.bag, codebook, start=args.start, period=args.period, window=args.window, topics=topics,
        tf_frames=tuple(args.tf_frames) if args.tf_frames else None, calibration=calibration,
        truth_class=args.truth_class,
    )  # fmt: skip
    save_episode(log, args.out)
    print(f"imported {args.bag}: {report.describe(codebook.n + 1)}")
    print(f"camera: {report.camera}; mount: {report.mount}; noise: {report.noise}")
    if report.used == 0:
        print("warning: no detection fell in any window: check --start, --period and --window")
    print(f"wrote {args.out}")
    return 0
