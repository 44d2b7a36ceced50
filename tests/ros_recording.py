"""A ROS 2 recording of an episode written with ``rosbags`` alone, as a robot would record it (not by our exporter).

The bag has what CONVENTIONS' "ROS 2 recordings" asks for and the mess of a real one: a
distorted camera (the detections are raw pixels, distorted with ``cv2.projectPoints``), the
camera mount as a chain of static transforms among unrelated ones, odometry at 10 Hz in a frame
shifted by a fixed rigid transform and wandering between the step ends, detections that come
late, early (outside every window) and superseded within a window.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from fg_motioncomm.formats.episode import EpisodeLog
from fg_motioncomm.geometry import so3_exp, so3_log

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
NS = 1_000_000_000
#: The fixed rigid transform of the odometry frame w.r.t. the trajectory frame.
SHIFT_R = so3_exp(np.array([0.1, -0.2, 1.3]))
SHIFT_T = np.array([12.0, -40.0, 3.0])
#: A plumb_bob distortion.
DIST = np.array([-0.12, 0.03, 0.0008, -0.0005, 0.002])


@dataclass
class Recording:
    """What the writer put in the bag, to check an import against."""

    path: Path
    start_ns: int
    ignored: int  # detections outside every window
    superseded: int  # earlier detections inside a window


def _time(ns: int):
    return T["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)


def _header(ns: int, frame: str):
    return T["std_msgs/msg/Header"](stamp=_time(ns), frame_id=frame)


def _quat(R: np.ndarray):
    w = so3_log(R)
    th = np.linalg.norm(w)
    v = w / th * np.sin(th / 2) if th > 0 else np.zeros(3)
    return T["geometry_msgs/msg/Quaternion"](x=v[0], y=v[1], z=v[2], w=np.cos(th / 2))


def _vec(t, kind="geometry_msgs/msg/Vector3"):
    return T[kind](x=float(t[0]), y=float(t[1]), z=float(t[2]))


def _transform(parent: str, child: str, R: np.ndarray, t: np.ndarray, ns: int):
    tf = T["geometry_msgs/msg/Transform"](translation=_vec(t), rotation=_quat(R))
    return T["geometry_msgs/msg/TransformStamped"](header=_header(ns, parent), child_frame_id=child, transform=tf)


def camera_info(log: EpisodeLog, ns: int, dist=DIST, k=None, model="plumb_bob"):
    cam = log.camera
    K = cam.K if k is None else np.asarray(k, dtype=float)
    return T["sensor_msgs/msg/CameraInfo"](
        header=_header(ns, "cam_optical"), height=cam.height, width=cam.width, distortion_model=model,
        d=np.asarray(dist, dtype=float), k=K.ravel(), r=np.eye(3).ravel(),
        p=np.hstack([K, np.zeros((3, 1))]).ravel(), binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )  # fmt: skip


def raw_pixel(log: EpisodeLog, z: np.ndarray, dist=DIST) -> np.ndarray:
    """The distorted pixel a real camera would give for the ideal pixel ``z``."""
    K = log.camera.K
    ray = np.linalg.solve(K, np.array([z[0], z[1], 1.0]))
    out, _ = cv2.projectPoints(ray.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K, np.asarray(dist, dtype=float))
    return out.reshape(2)


def body_poses(log: EpisodeLog) -> list[tuple[np.ndarray, np.ndarray]]:
    """The receiver body's poses at T_0..T_K by the controls, in the shifted odometry frame."""
    R, t = np.eye(3), np.zeros(3)
    if log.truth_states is not None:
        R, t = so3_exp(log.truth_states[0, 0:3]), log.truth_states[0, 3:6].copy()
    out = [(SHIFT_R @ R, SHIFT_R @ t + SHIFT_T)]
    for u in log.controls:
        R, t = R @ so3_exp(u[0:3]), t + R @ u[3:6]
        out.append((SHIFT_R @ R, SHIFT_R @ t + SHIFT_T))
    return out


def write_recording(
    path: Path,
    log: EpisodeLog,
    *,
    storage: str = "sqlite3",
    start_s: float = 1_700_000_123.25,
    period_s: float = 7.0,
    dist=DIST,
    camera_info_msg=None,
    detection_type: str = "geometry_msgs/msg/PointStamped",
    odometry_until_step: int | None = None,
    odometry_gap_step: int | None = None,
    with_camera_info: bool = True,
    seed: int = 0,
    rename: dict[str, str] | None = None,
) -> Recording:
    """Write ``log`` as a ROS 2 bag at ``path``, with the recording's usual mess (module docstring).

    ``odometry_until_step`` stops the odometry after that step end; ``odometry_gap_step`` leaves
    out the odometry around that step end (a hole); ``camera_info_msg`` replaces the CameraInfo;
    ``rename`` maps the conventions' topic names to others.
    """
    rng = np.random.default_rng(seed)
    start = int(round(start_s * NS))
    P = int(round(period_s * NS))
    n1 = log.codebook.n + 1
    cam = log.camera
    msgs = []  # (topic, type, receive time ns, message)

    # Camera info, a little after the start of the recording (and again later: the first counts).
    first = start - 3 * NS
    if with_camera_info:
        info = camera_info_msg if camera_info_msg is not None else camera_info(log, first, dist)
        for i in range(3):
            msgs.append(("/camera/camera_info", "sensor_msgs/msg/CameraInfo", first + i * 20 * NS, info))
    # The mount as a chain base_link -> cam_link -> cam_optical, among unrelated transforms.
    tilt = so3_exp(np.array([0.0, 0.15, 0.0]))
    R_link = tilt
    t_link = np.array([0.1, 0.0, 0.05])
    R_opt = R_link.T @ cam.R_cb
    t_opt = R_link.T @ (cam.t_cb - t_link)
    tfs = [
        _transform("map", "odom", np.eye(3), np.array([1.0, 2.0, 0.0]), first),
        _transform("base_link", "cam_link", R_link, t_link, first),
        _transform("cam_link", "cam_optical", R_opt, t_opt, first),
        _transform("base_link", "lidar", so3_exp(np.array([0.0, 0.0, 0.5])), np.array([0.0, 0.0, 0.3]), first),
    ]
    msgs.append(("/tf_static", "tf2_msgs/msg/TFMessage", first, T["tf2_msgs/msg/TFMessage"](transforms=tfs[:2])))
    msgs.append(("/tf_static", "tf2_msgs/msg/TFMessage", first, T["tf2_msgs/msg/TFMessage"](transforms=tfs[2:])))

    # Detections: the true one 0.1 s before T (received 30 ms later), a superseded one 0.6 s
    # before T, and distractors outside every window (2.5 s before T, 0.3 s after it).
    times = [start + j * P for j in range(n1)] + [start + (n1 + k) * P for k in range(1, log.K + 1)]
    zs = list(log.init_observations) + list(log.observations)
    ignored = superseded = 0

    def detection(ns: int, z: np.ndarray):
        if detection_type == "geometry_msgs/msg/PointStamped":
            return T[detection_type](
                header=_header(ns, "cam_optical"), point=_vec([z[0], z[1], 0.0], "geometry_msgs/msg/Point")
            )
        return T[detection_type](header=_header(ns, "cam_optical"), pose=T["geometry_msgs/msg/Pose"](
            position=_vec([z[0], z[1], 0.0], "geometry_msgs/msg/Point"), orientation=_quat(np.eye(3))))  # fmt: skip

    for Tk, z in zip(times, zs, strict=True):
        junk = rng.uniform([0, 0], [cam.width, cam.height], size=(3, 2))
        for ns, zz in ((Tk - int(2.5 * NS), junk[0]), (Tk + int(0.3 * NS), junk[1])):
            msgs.append(("/sender/detection", detection_type, ns + 30_000_000, detection(ns, zz)))
            ignored += 1
        if z is not None:
            early = detection(Tk - int(0.6 * NS), junk[2])
            msgs.append(("/sender/detection", detection_type, Tk - 570_000_000, early))
            superseded += 1
            msgs.append(
                (
                    "/sender/detection",
                    detection_type,
                    Tk - 70_000_000,
                    detection(Tk - NS // 10, raw_pixel(log, z, dist)),
                )
            )
    # the episode's start T_0 is no observation time: a detection there is outside the windows
    msgs.append(("/sender/detection", detection_type, start + n1 * P, detection(start + n1 * P, junk[0])))
    ignored += 1

    # Odometry at 10 Hz: still through the stationary execution and 0.5 s around each step end,
    # wandering (not along the interpolation) in between.
    poses = body_poses(log)
    last = log.K if odometry_until_step is None else odometry_until_step
    end = start + (n1 + last) * P + NS // 2
    ns = start - 2 * NS
    while ns <= end:
        k = (ns - start) / P - n1  # step phase: T_k at integer k >= 0
        if k <= 0:
            R, t = poses[0]
        else:
            k0 = int(np.floor(k))
            f = k - k0
            Ra, ta = poses[k0]
            Rb, tb = poses[min(k0 + 1, len(poses) - 1)]
            g = float(np.clip((f * P - NS / 2) / (P - NS), 0.0, 1.0))  # 0 until T + 0.5 s, 1 from T' - 0.5 s
            bump = np.sin(np.pi * g) ** 2
            R = Ra @ so3_exp(g * so3_log(Ra.T @ Rb) + bump * np.array([0.0, 0.05, 0.2]))
            t = ta + g * (tb - ta) + bump * np.array([0.3, -0.2, 0.1])
        near_gap = odometry_gap_step is not None and abs(ns - (start + (n1 + odometry_gap_step) * P)) < 4 * NS
        if not near_gap:
            odom = T["nav_msgs/msg/Odometry"](
                header=_header(ns, "odom_shifted"), child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](position=_vec(t, "geometry_msgs/msg/Point"), orientation=_quat(R)),
                    covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=_vec([0, 0, 0]), angular=_vec([0, 0, 0])),
                    covariance=np.zeros(36)),
            )  # fmt: skip
            msgs.append(("/receiver/odometry", "nav_msgs/msg/Odometry", ns + 5_000_000, odom))
        ns += NS // 10

    msgs = [((rename or {}).get(topic, topic), msgtype, t_ns, msg) for topic, msgtype, t_ns, msg in msgs]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {}
        for topic, msgtype, _, _ in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=STORE)
        for topic, msgtype, t_ns, msg in sorted(msgs, key=lambda m: m[2]):
            writer.write(conns[topic], t_ns, STORE.serialize_cdr(msg, msgtype))
    return Recording(path, start, ignored, superseded)
