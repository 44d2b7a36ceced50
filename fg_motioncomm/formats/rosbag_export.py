"""``fgmc export rosbag``: an episode log (and a decoder's trace) as a ROS 2 bag (CONVENTIONS, "ROS 2 recordings").

The bag has the topics ``fgmc import rosbag`` reads, with the timing it reads them by, so that
importing an export gives the log back (controls to 1e-9, pixels exactly):

==============================  ==========================================  =============================
topic                           type                                        when
==============================  ==========================================  =============================
``/camera/camera_info``         ``sensor_msgs/msg/CameraInfo``              once, 1 s before ``T0``
``/tf_static``                  ``tf2_msgs/msg/TFMessage``                  once, 1 s before ``T0``
``/sender/detection``           ``geometry_msgs/msg/PointStamped``          50 ms before each view / step end
``/receiver/odometry``          ``nav_msgs/msg/Odometry``                   0.5 s before and after each
``/fgmc/class_probabilities``   ``std_msgs/msg/Float64MultiArray``          at ``T_0 .. T_K`` (with a trace)
``/fgmc/hypotheses``            ``visualization_msgs/msg/MarkerArray``      at ``T_0 .. T_K`` (with a trace)
``/fgmc/receiver_pose``         ``geometry_msgs/msg/PoseWithCovarianceStamped``  at ``T_0 .. T_K`` (with a trace)
==============================  ==========================================  =============================

Frames: the odometry is ``odom`` -> ``base_link`` (``base_link`` is the receiver's body frame,
x forward, y left, z up), starting at the log's true start pose when it has ``truth.states``
(so ``odom`` is then the trajectory frame) and at the identity otherwise; the camera mount is
``base_link`` -> ``camera_optical_frame`` on ``/tf_static``; the CameraInfo has the log's ``K``
and image size and no distortion (the log's pixels are the ideal pinhole's). The decoder's
output is in ``fgmc_trajectory``, the codebook's trajectory frame, which the receiver does not
know the odometry's relation to (that is what it estimates):

- class probabilities after step ``k`` in the codebook's class order, the class names as a JSON
  list in ``layout.dim[0].label``;
- one sphere per mixture component at its predicted sender position for step ``k``
  (``x + w[j'] - w[j]`` of the belief after ``k - 1`` steps, Algorithm 1 line 3; at ``k = 0`` the
  initial belief's ``x``), ``ns`` its class, coloured by its class's probability after step ``k``
  (viridis: dark = 0, yellow = 1), a ``DELETEALL`` marker first;
- the receiver pose of the most probable component after step ``k``, its covariance in ROS's
  order ``(x, y, z, rot x, rot y, rot z)`` with the rotation part about the fixed frame's axes
  (``J_l(omega)`` applied to the covariance of the rotation vector ``omega``).

The log's noise model is recorded in ``metadata.yaml``'s ``custom_data`` (``fgmc.noise``), which
the import reads back.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.episode import EpisodeLog
from fg_motioncomm.formats.jsonio import check_output_folder
from fg_motioncomm.formats.rosbag import (
    CAMERA_INFO,
    FLOAT64_MULTI_ARRAY,
    MARKER_ARRAY,
    NOISE_KEY,
    ODOMETRY,
    POINT_STAMPED,
    POSE_WITH_COVARIANCE,
    TF_MESSAGE,
    Timing,
    Topics,
    nanoseconds,
    quaternion_from_rotation,
    require_rosbags,
    typestore,
)
from fg_motioncomm.geometry import Array, right_jacobian, so3_exp
from fg_motioncomm.models.sender import sender_displacement

#: Storages ``--storage`` accepts.
STORAGES = ("sqlite3", "mcap")
#: Frame names of the exported bag.
ODOM_FRAME, BODY_FRAME, CAMERA_FRAME, TRAJECTORY_FRAME = "odom", "base_link", "camera_optical_frame", "fgmc_trajectory"
#: A detection is stamped this long before the time it counts for (ns).
DETECTION_LEAD_NS = 50_000_000
#: The odometry holds still this long either side of each view and step end (ns).
HOLD_NS = 500_000_000
#: Radius of a hypothesis' sphere (m).
MARKER_SCALE_M = 0.15
#: The rosbag2 metadata version written (rosbags writes 8 or 9; ROS 2 Jazzy and later, Foxglove read it).
BAG_VERSION = 8


@dataclass(frozen=True)
class ExportReport:
    """What was written: ``topics`` maps each topic to ``(type, message count)``."""

    path: Path
    storage: str
    topics: dict[str, tuple[str, int]]

    def describe(self) -> str:
        """``/sender/detection (geometry_msgs/msg/PointStamped) 34, ...``."""
        return ", ".join(f"{t} ({m}) {n}" for t, (m, n) in self.topics.items())


def check_export_path(path: str | os.PathLike[str], option: str = "path") -> Path:
    """Refuse, before any work, a bag folder that exists or cannot be created."""
    target = Path(path)
    if target.exists():
        raise InputError(f"{option}: {os.fspath(target)!r} exists (a bag is written as a new folder)")
    check_output_folder(target.parent, option, what=os.fspath(target))
    return target


def write_rosbag(
    log: EpisodeLog,
    path: str | os.PathLike[str],
    *,
    start: Any,
    period: Any = 7,
    beliefs: Sequence[GaussianMixtureBelief] | None = None,
    storage: str = "sqlite3",
    topics: Topics | None = None,
) -> ExportReport:
    """Write ``log`` (and the beliefs a decoder held) as a ROS 2 bag folder, atomically.

    Parameters
    ----------
    log : EpisodeLog
        The episode; it needs ``init_observations`` (the stationary execution's views).
    path : path
        The bag folder to create (must not exist). It is written next to it under a temporary
        name and renamed when complete, so a failed export leaves nothing.
    start : float or str
        ``T0`` (s): when the sender is at waypoint 0 of the stationary execution.
    period : float or str
        Seconds per step (default 7); more than 1 s, so that the odometry's holds do not overlap.
    beliefs : sequence of GaussianMixtureBelief, optional
        ``K + 1`` beliefs (after 0 .. K steps, a trace's): adds the decoder's three topics.
    storage : {"sqlite3", "mcap"}
    topics : Topics, optional
        Topic names (CONVENTIONS' defaults).

    Returns
    -------
    ExportReport

    Raises
    ------
    InputError
        A log without ``init_observations``, beliefs that do not fit it, a period of 1 s or less,
        an unknown storage, an output that exists or cannot be written.
    """
    require_rosbags()
    from rosbags.rosbag2 import StoragePlugin, Writer

    if storage not in STORAGES:
        raise InputError(f"storage: unknown storage {storage!r} (choose from {', '.join(STORAGES)})")
    if log.init_observations is None:
        raise InputError(
            "log: has no init_observations (a log with only a prior has no stationary execution to export)"
        )
    period_ns = nanoseconds(period, "period")
    if period_ns <= 2 * HOLD_NS:
        raise InputError(
            f"period: must be more than 1 s (the odometry holds still 0.5 s either side of each step), got {period}"
        )
    timing = Timing(nanoseconds(start, "start"), period_ns, period_ns, log.codebook.n)
    if beliefs is not None:
        beliefs = list(beliefs)
        if len(beliefs) != log.K + 1:
            raise InputError(f"trace: has {len(beliefs)} steps, the log {log.K + 1} (k = 0 .. {log.K})")
    topics = topics or Topics()
    target = check_export_path(path, "path")
    store = typestore()
    messages = _messages(log, timing, beliefs, store, topics)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    counts: dict[str, tuple[str, int]] = {}
    try:
        inner = tmp / target.name
        writer = Writer(inner, version=BAG_VERSION, storage_plugin=plugin)
        writer.set_custom_data(NOISE_KEY, json.dumps({"Q": log.Q.tolist(), "R": log.R.tolist()}))
        writer.open()
        try:
            conns = {}
            for topic, msgtype, _, _ in messages:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
                    counts[topic] = (msgtype, 0)
            for topic, msgtype, t_ns, msg in sorted(messages, key=lambda m: m[2]):
                writer.write(conns[topic], t_ns, store.serialize_cdr(msg, msgtype))
                counts[topic] = (msgtype, counts[topic][1] + 1)
        finally:
            writer.close()
        os.rename(inner, target)
    except OSError as err:
        raise InputError(f"path: cannot write {os.fspath(target)!r}: {err.strerror or err}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return ExportReport(target, storage, counts)


# ----------------------------------------------------------------------------- messages


def _messages(
    log: EpisodeLog, timing: Timing, beliefs: list[GaussianMixtureBelief] | None, store: Any, topics: Topics
) -> list[tuple[str, str, int, Any]]:
    """Every message of the bag as ``(topic, type, time ns, message)``."""
    T = store.types
    out: list[tuple[str, str, int, Any]] = []
    first = timing.view_ns(0) - 2 * HOLD_NS
    cam = log.camera
    P = np.hstack([cam.K, np.zeros((3, 1))])
    info = T[CAMERA_INFO](
        header=_header(T, first, CAMERA_FRAME), height=int(cam.height), width=int(cam.width),
        distortion_model="plumb_bob", d=np.zeros(5), k=cam.K.ravel().copy(), r=np.eye(3).ravel(), p=P.ravel(),
        binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )  # fmt: skip
    out.append((topics.camera_info, CAMERA_INFO, first, info))
    mount = T["geometry_msgs/msg/TransformStamped"](
        header=_header(T, first, BODY_FRAME), child_frame_id=CAMERA_FRAME, transform=_transform(T, cam.R_cb, cam.t_cb)
    )
    out.append((topics.tf_static, TF_MESSAGE, first, T[TF_MESSAGE](transforms=[mount])))

    n1 = log.codebook.n + 1
    times = [timing.view_ns(j) for j in range(n1)]
    for j, z in enumerate(log.init_observations or ()):
        if z is not None:
            out.append((topics.detection, POINT_STAMPED, times[j] - DETECTION_LEAD_NS, _point(T, times[j], z)))
    for k, z in enumerate(log.observations, start=1):
        if z is not None:
            t_k = timing.step_end_ns(k)
            out.append((topics.detection, POINT_STAMPED, t_k - DETECTION_LEAD_NS, _point(T, t_k, z)))

    R, t = _odometry_start(log)
    poses = [(R, t)]
    for u in log.controls:
        R, t = R @ so3_exp(u[0:3]), t + R @ u[3:6]
        poses.append((R, t))
    holds = [(T_j, poses[0]) for T_j in times] + [(timing.step_end_ns(k), poses[k]) for k in range(log.K + 1)]
    for T_k, (R, t) in holds:
        for stamp in (T_k - HOLD_NS, T_k + HOLD_NS):
            out.append((topics.odometry, ODOMETRY, stamp, _odometry(T, stamp, R, t)))

    if beliefs is not None:
        names = list(log.codebook.class_names)
        W = np.asarray(log.codebook.waypoints)
        for k, b in enumerate(beliefs):
            stamp = timing.step_end_ns(k)
            out.append((topics.probabilities, FLOAT64_MULTI_ARRAY, stamp, _probabilities(T, b, names)))
            predicted_from = beliefs[k - 1] if k else b
            x = predicted_from.mean[:, 6:9]
            if k:
                x = x + sender_displacement(W, k - 1)[predicted_from.classes]
            colours = b.weights[predicted_from.classes]
            out.append((topics.hypotheses, MARKER_ARRAY, stamp, _markers(T, stamp, x, colours, predicted_from, names)))
            out.append((topics.receiver_pose, POSE_WITH_COVARIANCE, stamp, _receiver_pose(T, stamp, b)))
    return out


def _odometry_start(log: EpisodeLog) -> tuple[Array, Array]:
    """The odometry's first pose: the true start when the log knows it, else the identity."""
    if log.truth_states is not None:
        s = log.truth_states[0]
        return so3_exp(s[0:3]), np.array(s[3:6], dtype=float)
    return np.eye(3), np.zeros(3)


def _time(T: dict[str, Any], ns: int) -> Any:
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def _header(T: dict[str, Any], ns: int, frame: str) -> Any:
    return T["std_msgs/msg/Header"](stamp=_time(T, ns), frame_id=frame)


def _point(T: dict[str, Any], t_for: int, z: Array) -> Any:
    p = T["geometry_msgs/msg/Point"](x=float(z[0]), y=float(z[1]), z=0.0)
    return T[POINT_STAMPED](header=_header(T, t_for - DETECTION_LEAD_NS, CAMERA_FRAME), point=p)


def _quaternion(T: dict[str, Any], R: Array) -> Any:
    x, y, z, w = quaternion_from_rotation(R)
    return T["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w))


def _pose(T: dict[str, Any], R: Array, t: Array) -> Any:
    position = T["geometry_msgs/msg/Point"](x=float(t[0]), y=float(t[1]), z=float(t[2]))
    return T["geometry_msgs/msg/Pose"](position=position, orientation=_quaternion(T, R))


def _transform(T: dict[str, Any], R: Array, t: Array) -> Any:
    v = T["geometry_msgs/msg/Vector3"](x=float(t[0]), y=float(t[1]), z=float(t[2]))
    return T["geometry_msgs/msg/Transform"](translation=v, rotation=_quaternion(T, R))


def _odometry(T: dict[str, Any], ns: int, R: Array, t: Array) -> Any:
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T[ODOMETRY](
        header=_header(T, ns, ODOM_FRAME),
        child_frame_id=BODY_FRAME,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(T, R, t), covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
        ),
    )


def _probabilities(T: dict[str, Any], b: GaussianMixtureBelief, names: list[str]) -> Any:
    dim = T["std_msgs/msg/MultiArrayDimension"](label=json.dumps(names), size=len(names), stride=len(names))
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0)
    return T[FLOAT64_MULTI_ARRAY](layout=layout, data=np.asarray(b.weights, dtype=float).copy())


def viridis(p: float) -> tuple[float, float, float]:
    """The viridis colour (r, g, b in 0..1) of a probability ``p`` (dark = 0, yellow = 1)."""
    import matplotlib

    r, g, b, _ = matplotlib.colormaps["viridis"](float(p))
    return float(r), float(g), float(b)


def _markers(T: dict[str, Any], ns: int, x: Array, p: Array, b: GaussianMixtureBelief, names: list[str]) -> Any:
    Marker = T["visualization_msgs/msg/Marker"]
    duration = T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)
    empty = dict(points=[], colors=[], texture_resource="", texture=T["sensor_msgs/msg/CompressedImage"](
        header=_header(T, ns, ""), format="", data=np.zeros(0, dtype=np.uint8)), uv_coordinates=[], text="",
        mesh_resource="", mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, dtype=np.uint8)),
        mesh_use_embedded_materials=False, lifetime=duration, frame_locked=False)  # fmt: skip
    zero = _pose(T, np.eye(3), np.zeros(3))
    markers = [Marker(header=_header(T, ns, TRAJECTORY_FRAME), ns="", id=0, type=Marker.SPHERE,
                      action=Marker.DELETEALL, pose=zero, scale=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                      color=T["std_msgs/msg/ColorRGBA"](r=0.0, g=0.0, b=0.0, a=0.0), **empty)]  # fmt: skip
    s = T["geometry_msgs/msg/Vector3"](x=MARKER_SCALE_M, y=MARKER_SCALE_M, z=MARKER_SCALE_M)
    for i in range(x.shape[0]):
        r, g, bl = viridis(float(p[i]))
        markers.append(Marker(
            header=_header(T, ns, TRAJECTORY_FRAME), ns=names[int(b.classes[i])], id=i, type=Marker.SPHERE,
            action=Marker.ADD, pose=_pose(T, np.eye(3), x[i]), scale=s,
            color=T["std_msgs/msg/ColorRGBA"](r=r, g=g, b=bl, a=1.0), **empty,
        ))  # fmt: skip
    return T[MARKER_ARRAY](markers=markers)


def ros_pose_covariance(omega: Array, cov6: Array) -> Array:
    """The ROS covariance (6, 6) of a pose whose ``(omega, t)`` has covariance ``cov6`` (6, 6).

    ROS orders ``(x, y, z, rot x, rot y, rot z)`` and means rotations about the fixed frame's
    axes: ``Exp(omega + d) = Exp(J_l(omega) d) Exp(omega)`` to first order, ``J_l(omega) = J_r(-omega)``.
    """
    A = np.zeros((6, 6))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 0:3] = right_jacobian(-np.asarray(omega, dtype=float))
    return A @ cov6 @ A.T


def _receiver_pose(T: dict[str, Any], ns: int, b: GaussianMixtureBelief) -> Any:
    i = b.map_component
    mu, P = b.mean[i], b.cov[i]
    cov = ros_pose_covariance(mu[0:3], P[0:6, 0:6])
    pose = T["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(T, so3_exp(mu[0:3]), mu[3:6]), covariance=cov.ravel())
    return T[POSE_WITH_COVARIANCE](header=_header(T, ns, TRAJECTORY_FRAME), pose=pose)
