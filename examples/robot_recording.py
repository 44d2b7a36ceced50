"""From a robot's ROS 2 recording to a decoded message and back to a bag for Foxglove.

    python examples/robot_recording.py [BAG --start T0 [--tf-frames BASE CAMERA]] [--out DIR]

The four steps of ``docs/real-robot.md``, each one ``fgmc`` command:

1. **recording** -- without ``BAG`` the script first makes one, as a robot would record it: it
   simulates an episode (model world, a distorted camera) and writes its camera info, the raw
   (distorted) detections among late and early ones, and 10 Hz odometry in an arbitrary frame
   with ``rosbags`` directly, not with our exporter;
2. **log** -- ``fgmc import rosbag`` turns the bag into a ``fgmc-episode/1`` log (undistorted
   pixels, controls from the odometry, the detections chosen by the timing rule);
3. **decoded trace** -- ``fgmc replay --out`` decodes it and writes the ``fgmc-trace/1`` trace;
4. **exported bag** -- ``fgmc export rosbag --trace`` writes the log and the decoder's output
   (class probabilities, hypotheses, estimated receiver pose) as an mcap bag that opens in
   Foxglove.

Needs ``pip install "fg-motioncomm[ros]"``. About 5 s (the first run compiles the kernels).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from fg_motioncomm.cli.main import main as fgmc
from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.formats.episode import EpisodeLog
from fg_motioncomm.geometry import so3_exp, so3_log
from fg_motioncomm.models import Camera
from fg_motioncomm.running.simulate import simulate_episode

NS = 1_000_000_000
START = 1_700_000_000.0
DIST = np.array([-0.15, 0.04, 0.001, -0.001, 0.0])


def record(path: Path, log: EpisodeLog, start_s: float = START, period_s: float = 7.0) -> None:
    """Write ``log`` as a robot's recording with ``rosbags`` (raw pixels, odometry in a shifted frame)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    rng = np.random.default_rng(0)

    def stamp(ns: int):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS),
                                        frame_id="camera")  # fmt: skip

    def point(x, y, z=0.0):
        return T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z))

    K = log.camera.K
    start, P, n1 = int(start_s * NS), int(period_s * NS), log.codebook.n + 1
    msgs = [("/camera/camera_info", "sensor_msgs/msg/CameraInfo", start - NS, T["sensor_msgs/msg/CameraInfo"](
        header=stamp(start - NS), height=log.camera.height, width=log.camera.width, distortion_model="plumb_bob",
        d=DIST, k=K.ravel(), r=np.eye(3).ravel(), p=np.hstack([K, np.zeros((3, 1))]).ravel(), binning_x=0,
        binning_y=0, roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                do_rectify=False)))]  # fmt: skip
    times = [start + j * P for j in range(n1)] + [start + (n1 + k) * P for k in range(1, log.K + 1)]
    for t_ns, z in zip(times, list(log.init_observations) + list(log.observations), strict=True):
        junk = rng.uniform([0, 0], [640, 480])  # a false detection 3 s early: outside every window
        msgs.append(("/sender/detection", "geometry_msgs/msg/PointStamped", t_ns - 3 * NS,
                     T["geometry_msgs/msg/PointStamped"](header=stamp(t_ns - 3 * NS), point=point(*junk))))  # fmt: skip
        if z is not None:
            ray = np.linalg.solve(K, [z[0], z[1], 1.0])
            raw, _ = cv2.projectPoints(ray.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K, DIST)
            seen = T["geometry_msgs/msg/PointStamped"](header=stamp(t_ns - NS // 10), point=point(*raw.ravel()))
            msgs.append(("/sender/detection", "geometry_msgs/msg/PointStamped", t_ns - NS // 10, seen))
    # odometry: the body pose by the controls, in a frame turned and moved away from the trajectory frame
    G_R, G_t = so3_exp([0.0, 0.0, 2.0]), np.array([5.0, 1.0, 0.0])
    R, t = np.eye(3), np.zeros(3)
    poses = [(R, t)]
    for u in log.controls:
        R, t = R @ so3_exp(u[0:3]), t + R @ u[3:6]
        poses.append((R, t))
    for ns in range(start - NS, start + (n1 + log.K) * P + NS, NS // 10):
        f = max(0.0, (ns - start) / P - n1)
        k = min(int(f), log.K)
        Rk, tk = poses[k]
        Rn, tn = poses[min(k + 1, log.K)]
        g = float(np.clip(((f - k) * P - NS / 2) / (P - NS), 0, 1))  # still 0.5 s around each step end
        Rb, tb = G_R @ Rk @ so3_exp(g * so3_log(Rk.T @ Rn)), G_R @ (tk + g * (tn - tk)) + G_t
        w = so3_log(Rb)
        th = np.linalg.norm(w)
        v = w / th * np.sin(th / 2) if th else np.zeros(3)
        pose = T["geometry_msgs/msg/Pose"](position=point(*tb), orientation=T["geometry_msgs/msg/Quaternion"](
            x=v[0], y=v[1], z=v[2], w=np.cos(th / 2)))  # fmt: skip
        zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        msgs.append(("/receiver/odometry", "nav_msgs/msg/Odometry", ns, T["nav_msgs/msg/Odometry"](
            header=stamp(ns), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](
                linear=zero, angular=zero), covariance=np.zeros(36)))))  # fmt: skip
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conns = {}
        for topic, msgtype, _, _ in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for topic, msgtype, ns, msg in sorted(msgs, key=lambda m: m[2]):
            writer.write(conns[topic], ns, store.serialize_cdr(msg, msgtype))


def run(*argv: str) -> None:
    """One ``fgmc`` command, printed before it runs; stop on a refusal."""
    print("$ fgmc " + " ".join(argv), flush=True)
    code = fgmc(list(argv))
    if code:
        sys.exit(code)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("bag", nargs="?", default=None, help="a recording (default: make one in --out)")
    p.add_argument("--start", default=None, help="T0 of the recording (s) (default: the made one's)")
    p.add_argument("--tf-frames", nargs=2, default=None, metavar=("BASE", "CAMERA"))
    p.add_argument("--codebook", default="paper")
    p.add_argument("--out", default="robot-recording", help="folder for the files (default: robot-recording)")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bag = args.bag
    if bag is None:
        bag = str(out / "recording")
        if Path(bag).exists():
            sys.exit(f"{bag} exists; remove it or give --out another folder")
        cb = load_codebook(args.codebook)
        K = np.array([[400.0, 0.0, 322.0], [0.0, 401.0, 236.0], [0.0, 0.0, 1.0]])
        log = simulate_episode(cb, "tilted", 18, np.random.default_rng(7), camera=Camera(K=K))
        record(Path(bag), log)
        print(f"1. recorded {bag}: {log.K} steps of class tilted, raw pixels of a plumb_bob camera")
        args.start = str(START)
    elif args.start is None:
        sys.exit("--start is needed with a recording of your own")
    frames = ["--tf-frames", *args.tf_frames] if args.tf_frames else []
    if args.bag is None:
        frames += ["--truth-class", "tilted"]
    for name in ("episode.json", "trace.json", "exported"):
        if (out / name).exists():
            sys.exit(f"{out / name} exists; remove it or give --out another folder")
    run("import", "rosbag", bag, "--codebook", args.codebook, "--start", args.start, *frames, "--out",
        str(out / "episode.json"))  # fmt: skip
    run("replay", str(out / "episode.json"), "--quiet", "--out", str(out / "trace.json"))
    run("export", "rosbag", str(out / "episode.json"), "--trace", str(out / "trace.json"), "--start", args.start,
        "--storage", "mcap", "--out", str(out / "exported"))  # fmt: skip
    print(f"open {out / 'exported'} in Foxglove (or: ros2 bag play {out / 'exported'})")


if __name__ == "__main__":
    main()
