"""``fgmc import rosbag``: a ROS 2 recording becomes a ``fgmc-episode/1`` log (CONVENTIONS, "ROS 2 recordings").

What is read (every topic renamable, both storages):

- the camera from the first ``sensor_msgs/msg/CameraInfo`` (or a calibration file): its ``K`` and
  image size become the log's ideal pinhole camera, and its distortion (``plumb_bob``,
  ``rational_polynomial``) is undone on every detection with OpenCV
  (:func:`~fg_motioncomm.models.distortion.undistort_pixels`), so the log's pixels are the
  pinhole's; a detection that lands outside the image once undistorted is no observation;
- the camera mount ``R_cb, t_cb`` from ``/tf_static`` (the chain of transforms from the body
  frame to the optical camera frame) when the frames are named, else the paper's forward camera;
- the controls from ``nav_msgs/msg/Odometry``: the body pose at each step end, interpolated, and
  ``u_{k-1} = (Log(R_{k-1}^T R_k), R_{k-1}^T (t_k - t_{k-1}))``; the odometry frame's origin does
  not matter (a fixed rigid transform of it gives the same controls);
- the observations from ``geometry_msgs/msg/PointStamped`` detections by the timing rule of
  :class:`~fg_motioncomm.formats.rosbag.Timing`: the latest detection in ``(T - W, T]``.

Readings of points CONVENTIONS leaves open, chosen here (and in ``docs/real-robot.md``):

- Odometry messages bracket a time ``T`` when one is stamped at or before it and one at or after
  it, at most one period apart (a longer gap is not interpolated across). ``T_0`` must be
  bracketed; ``K`` is the number of step ends ``T_1, T_2, ...`` bracketed in a row. A step end that
  is not bracketed with a later one that is (a hole in the odometry) is refused.
- The noise model is the paper's (Table I) unless the bag was written by ``fgmc export rosbag``,
  which records the log's ``Q`` and ``R`` in ``metadata.yaml``'s ``custom_data`` (``fgmc.noise``).
- With frames given, the odometry's ``child_frame_id`` (when not empty) must be the body frame:
  the controls are the motion of the frame the camera mount is given in.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.calibration import MESSAGE_FIELDS, Calibration, calibration_from_values
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.formats.episode import EpisodeLog
from fg_motioncomm.formats.jsonio import check_spd, finite_array, join_list, short_repr
from fg_motioncomm.formats.rosbag import (
    CAMERA_INFO,
    NOISE_KEY,
    ODOMETRY,
    POINT_STAMPED,
    TF_MESSAGE,
    Timing,
    Topics,
    control_between,
    interpolate_pose,
    require_rosbags,
    rotation_from_quaternion,
    seconds_text,
    stamp_ns,
    typestore,
)
from fg_motioncomm.geometry import Array
from fg_motioncomm.models.camera import R_CB_FORWARD
from fg_motioncomm.scenario import paper_Q, paper_R


@dataclass(frozen=True)
class ImportReport:
    """What an import used and left out.

    Attributes
    ----------
    steps : int
        ``K``, the steps the odometry covers.
    used : int
        Detections chosen by the timing rule (views and steps).
    ignored : int
        Detections in no window (outside every ``(T - W, T]``, also those after the last step).
    superseded : int
        Detections in a window with a later one in the same window.
    outside_image : int
        Chosen detections that fell outside the ideal image once undistorted (no observation).
    views_without : int
        Stationary views (of ``n + 1``) with no observation.
    steps_without : int
        Steps (of ``K``) with no observation.
    camera : str
        Where the camera came from, and what it is.
    mount : str
        Where the camera mount came from.
    noise : str
        Where ``Q`` and ``R`` came from.
    """

    steps: int
    used: int
    ignored: int
    superseded: int
    outside_image: int
    views_without: int
    steps_without: int
    camera: str
    mount: str
    noise: str

    def describe(self, views: int) -> str:
        """The summary line of ``fgmc import rosbag``."""
        extra = f", {self.superseded} superseded by a later one in the same window" if self.superseded else ""
        out = f", {self.outside_image} outside the image once undistorted" if self.outside_image else ""
        return (
            f"{self.steps} steps; detections: {self.used} used, {self.ignored} ignored (outside the windows)"
            f"{extra}{out}; "
            f"{self.steps_without} of {self.steps} steps and {self.views_without} of {views} stationary views had none"
        )


@dataclass(frozen=True)
class _Connections:
    topics: dict[str, str]  # topic -> type
    by_topic: dict[str, list[Any]]


def _open(reader_cls: Any, bag: str) -> Any:
    from rosbags.rosbag2 import ReaderError

    path = Path(bag)
    if not path.exists():
        raise InputError(f"{bag}: no such file or folder")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        raise InputError(f"{bag}: not a ROS 2 bag: the folder has no metadata.yaml")
    if path.is_file() and path.suffix not in (".mcap", ".db3"):
        raise InputError(f"{bag}: not a ROS 2 bag: expected a bag folder (with metadata.yaml) or a .mcap / .db3 file")
    try:
        reader = reader_cls(path)
        reader.open()
    except Exception as err:  # noqa: BLE001 - whatever rosbags or its storage libraries raise on a non-bag
        if isinstance(err, ReaderError | OSError | ValueError | KeyError | TypeError | AttributeError):
            where = f"{bag}/metadata.yaml" if path.is_dir() else bag
            raise InputError(f"{where}: not a ROS 2 bag: {_reason(err)}") from None
        raise
    return reader


def _reason(err: BaseException) -> str:
    """Why rosbags could not open a bag, in the importer's words where the cause is known."""
    cause: BaseException | None = err
    while cause is not None:  # rosbags wraps the YAML parser's and the dict lookups' errors
        if isinstance(cause, KeyError) and cause.args:
            return f"the metadata has no key {cause.args[0]!r}"
        if "yaml" in type(cause).__module__.lower() or "YAML" in str(cause)[:40]:
            return "its metadata.yaml does not parse as YAML"
        cause = cause.__cause__ or cause.__context__
    text = _one_line(err)
    if "KeyError(" in text:
        return "the metadata has no key " + text.split("KeyError(", 1)[1].rstrip(")").strip()
    if "magic" in text.lower():
        return "the file does not start as an MCAP file does"
    if "database" in text.lower() or "sqlite" in text.lower():
        return "the file is not an SQLite database"
    return text


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text[:200] or type(err).__name__


def _check_topic(cons: _Connections, topic: str, msgtype: str, option: str, bag: str) -> None:
    if topic not in cons.topics:
        listing = join_list(f"{t} ({m})" for t, m in sorted(cons.topics.items())) or "none"
        raise InputError(f"{option}: {topic} is not a topic of {bag} (its topics: {listing})")
    if cons.topics[topic] != msgtype:
        raise InputError(
            f"{option}: {topic} has type {cons.topics[topic]}, which fgmc does not read (it reads {msgtype})"
        )


def _messages(reader: Any, cons: _Connections, topic: str, store: Any) -> list[Any]:
    """The deserialised messages of ``topic`` in the bag's order (log time)."""
    out = []
    for i, (conn, _, raw) in enumerate(reader.messages(connections=cons.by_topic[topic])):
        try:
            out.append(store.deserialize_cdr(raw, conn.msgtype))
        except Exception as err:  # noqa: BLE001 - a corrupt message, whatever rosbags raises
            raise InputError(f"{topic}: message {i} cannot be read as {conn.msgtype}: {_one_line(err)}") from None
    return out


def read_rosbag(
    bag: str | os.PathLike[str],
    codebook: Codebook,
    *,
    start: Any,
    period: Any = 7,
    window: Any = 1,
    topics: Topics | None = None,
    tf_frames: tuple[str, str] | None = None,
    calibration: Calibration | None = None,
    truth_class: str | None = None,
) -> tuple[EpisodeLog, ImportReport]:
    """Read a ROS 2 recording into an episode log (see the module docstring).

    Parameters
    ----------
    bag : path
        A bag folder (``metadata.yaml`` and its storage), or a ``.mcap`` / ``.db3`` file.
    codebook : Codebook
        The codebook the sender flew (``n + 1`` waypoints per class fix the timing).
    start : float or str
        ``T0``: header-stamp time (s) at which the sender was at waypoint 0 of the stationary
        execution; text is read exactly.
    period : float or str
        ``P``, seconds per step (default 7, the paper's).
    window : float or str
        ``W`` (s): a detection counts for ``T`` when ``T - W < stamp <= T`` (default 1).
    topics : Topics, optional
        Topic names (CONVENTIONS' defaults).
    tf_frames : (str, str), optional
        Body frame and optical camera frame whose ``/tf_static`` transform is the camera mount;
        default: the paper's forward camera at the body origin.
    calibration : Calibration, optional
        The camera, instead of the bag's ``CameraInfo`` (then that topic is not needed).
    truth_class : str, optional
        The class the sender flew, written as ``truth.class``.

    Returns
    -------
    (EpisodeLog, ImportReport)
        A log with ``init_observations`` and no prior.

    Raises
    ------
    InputError
        One line naming the field and the value: not a bag, a missing topic or one of a type not
        read, no camera info, a ``K`` that is not a camera, odometry that does not cover the
        episode, a non-finite detection, an unknown class.
    """
    require_rosbags()
    from rosbags.rosbag2 import Reader

    topics = topics or Topics()
    bag_s = os.fspath(bag)
    timing = Timing.of(start, period, window, codebook.n)
    if truth_class is not None:
        try:
            codebook.index(truth_class)
        except InputError as err:
            raise InputError(f"truth_class: {err}") from None
    store = typestore()
    reader = _open(Reader, bag_s)
    try:
        by_topic: dict[str, list[Any]] = defaultdict(list)
        for c in reader.connections:
            by_topic[c.topic].append(c)
        cons = _Connections({t: cs[0].msgtype for t, cs in by_topic.items()}, dict(by_topic))
        _check_topic(cons, topics.detection, POINT_STAMPED, "detection_topic", bag_s)
        _check_topic(cons, topics.odometry, ODOMETRY, "odometry_topic", bag_s)
        if calibration is None:
            if topics.camera_info not in cons.topics:
                raise InputError(
                    f"camera_info_topic: {topics.camera_info} is not a topic of {bag_s}: no camera info "
                    "(record sensor_msgs/msg/CameraInfo, or give --camera FILE)"
                )
            _check_topic(cons, topics.camera_info, CAMERA_INFO, "camera_info_topic", bag_s)
            infos = _messages(reader, cons, topics.camera_info, store)
            if not infos:
                raise InputError(f"camera_info_topic: {topics.camera_info} has no message: no camera info")
            calibration = _calibration_of(infos[0], topics.camera_info)
        if tf_frames is not None:
            _check_topic(cons, topics.tf_static, TF_MESSAGE, "tf_frames", bag_s)
            R_cb, t_cb = _mount(_messages(reader, cons, topics.tf_static, store), tf_frames, topics.tf_static)
            mount = f"{topics.tf_static} ({tf_frames[0]} -> {tf_frames[1]})"
        else:
            R_cb, t_cb = R_CB_FORWARD.copy(), np.zeros(3)
            mount = "the paper's forward camera at the body origin"
        odom = _messages(reader, cons, topics.odometry, store)
        detections = _messages(reader, cons, topics.detection, store)
        custom = getattr(getattr(reader.storage, "metadata", None), "custom", None) or {}
    finally:
        reader.close()

    camera = calibration.camera(R_cb, t_cb)
    poses = _odometry_poses(odom, timing, topics.odometry, tf_frames)
    controls = np.array([control_between(*poses[k - 1], *poses[k]) for k in range(1, len(poses))])
    K = len(controls)
    stamps, pixels = _detections(detections, topics.detection)
    order = np.argsort(stamps, kind="stable")
    stamps, pixels = stamps[order], pixels[order]
    times = [timing.view_ns(j) for j in range(codebook.n + 1)] + [timing.step_end_ns(k) for k in range(1, K + 1)]
    chosen: list[int | None] = []
    in_some = np.zeros(len(stamps), dtype=bool)
    for T in times:
        sel = np.flatnonzero((stamps > T - timing.window_ns) & (stamps <= T))
        in_some[sel] = True
        chosen.append(int(sel[-1]) if sel.size else None)
    idx = [i for i in chosen if i is not None]
    ideal = calibration.undistort(pixels[idx]) if idx else np.zeros((0, 2))
    ideal_of = dict(zip(idx, ideal, strict=True))
    zs: list[Array | None] = []
    outside = 0
    for i in chosen:
        z = None if i is None else ideal_of[i]
        if z is not None and not (0.0 <= z[0] < camera.width and 0.0 <= z[1] < camera.height):
            z, outside = None, outside + 1
        zs.append(z)
    Q, R, noise = _noise(custom, bag_s)
    views, steps = zs[: codebook.n + 1], zs[codebook.n + 1 :]
    log = EpisodeLog(
        codebook=codebook,
        camera=camera,
        Q=Q,
        R=R,
        prior=None,
        init_observations=tuple(views),
        controls=controls if K else np.zeros((0, 6)),
        observations=tuple(steps),
        truth_class=truth_class,
    )
    report = ImportReport(
        steps=K,
        used=len(idx) - outside,
        ignored=int(np.sum(~in_some)),
        superseded=int(np.sum(in_some)) - len(idx),
        outside_image=outside,
        views_without=sum(z is None for z in views),
        steps_without=sum(z is None for z in steps),
        camera=f"{calibration.source}: {calibration.describe()}",
        mount=mount,
        noise=noise,
    )
    return log, report


def _calibration_of(msg: Any, topic: str) -> Calibration:
    """The calibration of a ``CameraInfo`` message (fields named ``camera_info.k`` and so on)."""
    return calibration_from_values(
        np.asarray(msg.k).tolist(),
        np.asarray(msg.d).tolist(),
        str(msg.distortion_model),
        int(msg.width),
        int(msg.height),
        prefix="camera_info.",
        fields=MESSAGE_FIELDS,
        source=f"{topic} (CameraInfo)",
    )


def _mount(messages: list[Any], frames: tuple[str, str], topic: str) -> tuple[Array, Array]:
    """``R_cb, t_cb`` of the chain of static transforms from ``frames[0]`` (body) to ``frames[1]`` (camera).

    A ``TransformStamped`` from ``header.frame_id`` (parent) to ``child_frame_id`` gives the
    child's pose in the parent: ``p_parent = R p_child + t``; the chain composes them, walking a
    transform backwards (inverted) where the tree needs it.
    """
    edges: dict[str, list[tuple[str, Array, Array]]] = defaultdict(list)
    for msg in messages:
        for tf in msg.transforms:
            parent, child = str(tf.header.frame_id).lstrip("/"), str(tf.child_frame_id).lstrip("/")
            tr, q = tf.transform.translation, tf.transform.rotation
            quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
            t = np.array([tr.x, tr.y, tr.z], dtype=float)
            if not (np.all(np.isfinite(quat)) and np.all(np.isfinite(t)) and np.linalg.norm(quat) > 0.5):
                raise InputError(
                    f"{topic}: the transform {parent} -> {child} is not a rigid transform: {short_repr(quat.tolist())}"
                )
            R = rotation_from_quaternion(quat)
            edges[parent].append((child, R, t))
            edges[child].append((parent, R.T, -R.T @ t))
    base, cam = (f.lstrip("/") for f in frames)
    paths: dict[str, tuple[Array, Array]] = {base: (np.eye(3), np.zeros(3))}
    todo = [base]
    while todo:
        frame = todo.pop(0)
        Rf, tf_ = paths[frame]
        for child, R, t in edges.get(frame, []):
            if child not in paths:
                paths[child] = (Rf @ R, Rf @ t + tf_)
                todo.append(child)
    if cam not in paths:
        known = join_list(sorted(edges)) or "none"
        missing = base if base not in edges else cam
        raise InputError(f"tf_frames: no transform chain from {base!r} to {cam!r} in {topic} ({missing!r} is not "
                         f"connected; its frames: {known})")  # fmt: skip
    return paths[cam]


def _odometry_poses(
    messages: list[Any], timing: Timing, topic: str, frames: tuple[str, str] | None
) -> list[tuple[Array, Array]]:
    """The body poses at ``T_0, T_1, ..., T_K`` (``K`` as in the module docstring)."""
    if not messages:
        raise InputError(f"odometry_topic: {topic} has no message: the odometry does not cover the episode")
    stamps = np.array([stamp_ns(m.header.stamp) for m in messages], dtype=np.int64)
    quat = np.array([[m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
                      m.pose.pose.orientation.w] for m in messages], dtype=float)  # fmt: skip
    pos = np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for m in messages])
    bad = np.flatnonzero(~(np.all(np.isfinite(quat), axis=1) & np.all(np.isfinite(pos), axis=1)))
    if bad.size == 0:
        bad = np.flatnonzero(np.abs(np.linalg.norm(quat, axis=1) - 1.0) > 1e-3)
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{topic}: the message stamped {seconds_text(int(stamps[i]))} s has no valid pose "
            f"(position {short_repr(pos[i].tolist())}, quaternion {short_repr(quat[i].tolist())})"
        )
    if frames is not None:
        children = {str(m.child_frame_id).lstrip("/") for m in messages} - {""}
        if children and children != {frames[0].lstrip("/")}:
            raise InputError(
                f"tf_frames: the body frame {frames[0]!r} is not the odometry's child frame "
                f"({join_list(sorted(children))}): the controls are that frame's motion"
            )
    order = np.argsort(stamps, kind="stable")
    stamps, R, t = stamps[order], rotation_from_quaternion(quat[order]), pos[order]
    span = f"{topic} runs from {seconds_text(int(stamps[0]))} to {seconds_text(int(stamps[-1]))} s"
    gap = timing.period_ns
    T0 = timing.step_end_ns(0)
    first = interpolate_pose(stamps, R, t, T0, gap)
    if first is None:
        raise InputError(
            f"odometry_topic: the odometry does not cover the episode's start T_0 = start + (n + 1) period = "
            f"{seconds_text(T0)} s ({span}; check --start)"
        )
    poses = [first]
    k = 1
    while timing.step_end_ns(k) <= stamps[-1]:
        pose = interpolate_pose(stamps, R, t, timing.step_end_ns(k), gap)
        if pose is None:
            break
        poses.append(pose)
        k += 1
    K = len(poses) - 1
    if K == 0:
        raise InputError(
            f"odometry_topic: the odometry does not cover the episode's first step, ending at T_1 = "
            f"{seconds_text(timing.step_end_ns(1))} s ({span})"
        )
    later = [j for j in range(K + 2, K + 2 + 10_000) if timing.step_end_ns(j) <= stamps[-1]]
    if any(interpolate_pose(stamps, R, t, timing.step_end_ns(j), gap) is not None for j in later):
        raise InputError(
            f"odometry_topic: the odometry has a gap of more than one period around the end of step {K + 1} "
            f"(T_{K + 1} = {seconds_text(timing.step_end_ns(K + 1))} s) and resumes after it"
        )
    return poses


def _detections(messages: list[Any], topic: str) -> tuple[Array, Array]:
    """Stamps (ns, (N,)) and raw pixels ``(point.x, point.y)`` ((N, 2)) of the detections."""
    stamps = np.array([stamp_ns(m.header.stamp) for m in messages], dtype=np.int64)
    px = np.array([[m.point.x, m.point.y] for m in messages], dtype=float).reshape(-1, 2)
    bad = np.flatnonzero(~np.all(np.isfinite(px), axis=1))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{topic}: the detection stamped {seconds_text(int(stamps[i]))} s is not a pixel: "
                         f"{short_repr(px[i].tolist())}")  # fmt: skip
    return stamps, px


def _noise(custom: dict[str, str], bag: str) -> tuple[Array, Array, str]:
    """``Q``, ``R`` and where they came from: the bag's ``fgmc.noise`` custom data, or the paper's."""
    if NOISE_KEY not in custom:
        return paper_Q(), paper_R(), "the paper's Q and R (Table I)"
    field = f"{bag}: metadata custom_data {NOISE_KEY}"
    try:
        d = json.loads(custom[NOISE_KEY])
    except ValueError:
        raise InputError(f"{field}: not JSON: {short_repr(custom[NOISE_KEY])}") from None
    if not isinstance(d, dict) or set(d) != {"Q", "R"}:
        raise InputError(f'{field}: expected {{"Q": [[9 x 9]], "R": [[2 x 2]]}}, got {short_repr(d)}')
    Q = finite_array(d["Q"], f"{field}.Q", (9, 9))
    R = finite_array(d["R"], f"{field}.R", (2, 2))
    check_spd(Q, f"{field}.Q")
    check_spd(R, f"{field}.R")
    return Q, R, f"the bag's {NOISE_KEY} (written by fgmc export rosbag)"
