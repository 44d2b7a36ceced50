"""ROS 2 recordings in and out: ``fgmc import rosbag`` and ``fgmc export rosbag`` (CONVENTIONS, "ROS 2 recordings").

The import is checked against recordings written by ``rosbags`` itself (``tests/ros_recording.py``,
not our exporter), with a distorted camera, distractor detections, odometry in a shifted frame,
in both storages: they must import to the episode they were written from and decode to the same
class weights. The export is checked by importing it back and by reading it with ``rosbags`` and
with the ``mcap`` package.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from ros_recording import DIST, camera_info, write_recording  # noqa: E402

from fg_motioncomm.cli.main import main  # noqa: E402
from fg_motioncomm.formats.codebook import load_codebook  # noqa: E402
from fg_motioncomm.formats.episode import EpisodeLog, load_episode, save_episode  # noqa: E402
from fg_motioncomm.formats.rosbag import (  # noqa: E402
    Timing,
    control_between,
    interpolate_pose,
    quaternion_from_rotation,
    rotation_from_quaternion,
)
from fg_motioncomm.formats.rosbag_import import read_rosbag  # noqa: E402
from fg_motioncomm.geometry import so3_exp, so3_log  # noqa: E402
from fg_motioncomm.models.camera import R_CB_FORWARD, Camera  # noqa: E402
from fg_motioncomm.running.replay import replay  # noqa: E402
from fg_motioncomm.running.simulate import simulate_episode  # noqa: E402

CB = load_codebook("paper")
START = "1700000123.25"
FRAMES = ["--tf-frames", "base_link", "cam_optical"]


def episode(steps: int = 10, seed: int = 3) -> EpisodeLog:
    """A model-world episode seen by a camera that is not the paper's: other K, tilted and offset mount."""
    K = np.array([[420.0, 0.0, 318.0], [0.0, 421.5, 243.0], [0.0, 0.0, 1.0]])
    R_cb = so3_exp(np.array([0.0, 0.0, 0.08])) @ R_CB_FORWARD
    cam = Camera(K=K, R_cb=R_cb, t_cb=np.array([0.12, -0.03, 0.07]))
    log = simulate_episode(CB, "narrow", steps, np.random.default_rng(seed), camera=cam)
    zs = list(log.observations)
    zs[min(4, steps - 1)] = None  # the detector missed the sender once
    return dataclasses.replace(log, observations=tuple(zs))


@pytest.fixture(scope="module")
def source() -> EpisodeLog:
    return episode()


def assert_same_episode(got: EpisodeLog, want: EpisodeLog, pixels: float = 1e-6) -> None:
    """The conventions' tolerances: controls 1e-9, pixels ``pixels``, the same missing observations."""
    assert got.codebook.to_dict() == want.codebook.to_dict()
    np.testing.assert_allclose(got.camera.K, want.camera.K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.camera.R_cb, want.camera.R_cb, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.camera.t_cb, want.camera.t_cb, rtol=0, atol=1e-12)
    assert (got.camera.width, got.camera.height) == (want.camera.width, want.camera.height)
    np.testing.assert_array_equal(got.Q, want.Q)
    np.testing.assert_array_equal(got.R, want.R)
    assert got.prior is None and got.truth_class == want.truth_class
    assert got.K == want.K
    np.testing.assert_allclose(got.controls, want.controls, rtol=0, atol=1e-9)
    for field, a, b in (("init", got.init_observations, want.init_observations),
                        ("steps", got.observations, want.observations)):  # fmt: skip
        assert len(a) == len(b), field
        for j, (za, zb) in enumerate(zip(a, b, strict=True)):
            assert (za is None) == (zb is None), (field, j)
            if za is not None:
                np.testing.assert_allclose(za, zb, rtol=0, atol=pixels, err_msg=f"{field}[{j}]")


# ----------------------------------------------------------------------------- import of a foreign recording


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_a_foreign_recording_imports_to_its_episode_and_decodes_alike(
    storage: str, source: EpisodeLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert sum(z is None for z in source.observations) >= 1  # the episode loses the sender at least once
    rec = write_recording(tmp_path / "bag", source, storage=storage)
    out = tmp_path / "ep.json"
    argv = ["import", "rosbag", str(rec.path), "--codebook", "paper", "--start", START, *FRAMES,
            "--truth-class", "narrow", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    got = load_episode(out)
    want = dataclasses.replace(source, truth_states=None)  # a recording knows the class sent, not the states
    assert_same_episode(got, want)
    seen = sum(z is not None for z in list(source.init_observations) + list(source.observations))
    missing = sum(z is None for z in source.observations)
    assert f"detections: {seen} used, {rec.ignored} ignored (outside the windows), {rec.superseded} superseded" in text
    assert f"{missing} of {source.K} steps" in text and "plumb_bob distortion" in text
    for estimator in ("ekf", "isam2"):
        a, b = replay(got, estimator), replay(source, estimator)
        np.testing.assert_allclose(a.weights, b.weights, rtol=0, atol=1e-6)


def test_without_frames_the_mount_is_the_papers_and_the_rest_is_the_same(source: EpisodeLog, tmp_path: Path) -> None:
    rec = write_recording(tmp_path / "bag", source)
    got, report = read_rosbag(rec.path, CB, start=START)
    np.testing.assert_array_equal(got.camera.R_cb, R_CB_FORWARD)
    np.testing.assert_array_equal(got.camera.t_cb, np.zeros(3))
    assert report.mount.startswith("the paper's")
    np.testing.assert_allclose(got.controls, source.controls, rtol=0, atol=1e-9)


def test_the_window_decides_which_detections_count(source: EpisodeLog, tmp_path: Path) -> None:
    """With a window of 0.05 s the true detections (0.1 s before T) fall out: nothing is observed."""
    rec = write_recording(tmp_path / "bag", source)
    got, report = read_rosbag(rec.path, CB, start=START, window="0.05")
    assert all(z is None for z in got.observations) and all(z is None for z in got.init_observations)
    assert report.used == 0 and report.superseded == 0
    # a window of 3 s takes in the distractors 2.5 s before T: the latest detection still wins where
    # the sender was seen, and where it was not the distractor is all there is
    wide, report = read_rosbag(rec.path, CB, start=START, window=3, tf_frames=("base_link", "cam_optical"))
    for za, zb in zip(wide.observations, source.observations, strict=True):
        assert za is not None
        if zb is not None:
            np.testing.assert_allclose(za, zb, rtol=0, atol=1e-6)
    assert report.ignored < rec.ignored and report.superseded > rec.superseded


def test_any_topic_names(source: EpisodeLog, tmp_path: Path) -> None:
    names = {"/sender/detection": "/drone2/tracker/center", "/receiver/odometry": "/drone1/odom",
             "/camera/camera_info": "/drone1/cam/info"}  # fmt: skip
    rec = write_recording(tmp_path / "bag", source, storage="mcap", rename=names)
    out = tmp_path / "ep.json"
    argv = ["import", "rosbag", str(rec.path), "--codebook", "paper", "--start", START, *FRAMES,
            "--detection-topic", "/drone2/tracker/center", "--odometry-topic", "/drone1/odom",
            "--camera-info-topic", "/drone1/cam/info", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert_same_episode(load_episode(out), dataclasses.replace(source, truth_class=None, truth_states=None))


def test_odometry_that_stops_gives_fewer_steps(source: EpisodeLog, tmp_path: Path) -> None:
    rec = write_recording(tmp_path / "bag", source, odometry_until_step=4)
    got, report = read_rosbag(rec.path, CB, start=START, tf_frames=("base_link", "cam_optical"))
    assert got.K == report.steps == 4
    np.testing.assert_allclose(got.controls, source.controls[:4], rtol=0, atol=1e-9)


def test_the_camera_file_replaces_the_camera_info(source: EpisodeLog, tmp_path: Path) -> None:
    import cv2

    rec = write_recording(tmp_path / "bag", source, with_camera_info=False)
    calib = tmp_path / "calib.yaml"
    fs = cv2.FileStorage(str(calib), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", source.camera.K)
    fs.write("distortion_coefficients", DIST.reshape(1, 5))
    fs.release()
    out = tmp_path / "ep.json"
    argv = ["import", "rosbag", str(rec.path), "--codebook", "paper", "--start", START, *FRAMES, "--camera",
            str(calib), "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert_same_episode(load_episode(out), dataclasses.replace(source, truth_class=None, truth_states=None))


# ----------------------------------------------------------------------------- export, and back


def _export(log: EpisodeLog, tmp_path: Path, storage: str, trace: bool = True) -> Path:
    src = tmp_path / "log.json"
    save_episode(log, src)
    argv = ["export", "rosbag", str(src), "--start", START, "--out", str(tmp_path / f"bag-{storage}"),
            "--storage", storage]  # fmt: skip
    if trace:
        tr = tmp_path / "trace.json"
        assert main(["replay", str(src), "--estimator", "ekf", "--quiet", "--out", str(tr)]) == 0
        argv += ["--trace", str(tr)]
    assert main(argv) == 0
    return tmp_path / f"bag-{storage}"


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_export_then_import_gives_the_log_back(storage: str, source: EpisodeLog, tmp_path: Path) -> None:
    log = dataclasses.replace(source, R=np.diag([2.0, 3.0]), truth_states=None)  # noise travels in the metadata
    bag = _export(log, tmp_path, storage)
    out = tmp_path / "back.json"
    argv = ["import", "rosbag", str(bag), "--codebook", "paper", "--start", START, "--tf-frames", "base_link",
            "camera_optical_frame", "--truth-class", "narrow", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    back = load_episode(out)
    assert_same_episode(back, log)
    assert max(np.max(np.abs(a - b)) for a, b in zip(back.observations, log.observations, strict=True)
               if a is not None) == 0.0  # fmt: skip  # no distortion to undo: the pixels come back exactly


EXPORTED = {
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/tf_static": "tf2_msgs/msg/TFMessage",
    "/sender/detection": "geometry_msgs/msg/PointStamped",
    "/receiver/odometry": "nav_msgs/msg/Odometry",
    "/fgmc/class_probabilities": "std_msgs/msg/Float64MultiArray",
    "/fgmc/hypotheses": "visualization_msgs/msg/MarkerArray",
    "/fgmc/receiver_pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
}


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_an_exported_bag_lists_its_topics_with_their_types(storage: str, source: EpisodeLog, tmp_path: Path) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bag = _export(source, tmp_path, storage)
    store = get_typestore(Stores.ROS2_HUMBLE)
    trace = replay(source, "ekf")
    with Reader(bag) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == EXPORTED
        seen = sum(z is not None for z in list(source.init_observations) + list(source.observations))
        counts = {t: i.msgcount for t, i in reader.topics.items()}
        assert counts["/sender/detection"] == seen and counts["/fgmc/class_probabilities"] == source.K + 1
        probs, poses, markers = [], [], []
        for conn, _, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "/fgmc/class_probabilities":
                assert json.loads(msg.layout.dim[0].label) == list(CB.class_names)
                probs.append(msg.data)
            elif conn.topic == "/fgmc/receiver_pose":
                poses.append([msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z])
            elif conn.topic == "/fgmc/hypotheses":
                markers.append(msg.markers)
    np.testing.assert_allclose(np.array(probs), trace.weights, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array(poses), trace.map_means[:, 3:6], rtol=0, atol=1e-12)
    assert all(m[0].action == 3 for m in markers)  # DELETEALL, then one sphere per component
    # step 1's spheres: each component's sender predicted from the initial belief, x + w[1] - w[0] of its class
    b0 = trace.beliefs[0]
    assert len(markers[1]) == b0.n_hypotheses + 1
    W = np.asarray(CB.waypoints)
    x0 = b0.mean[:, 6:9] + (W[:, 1] - W[:, 0])[b0.classes]
    np.testing.assert_allclose([[s.pose.position.x, s.pose.position.y, s.pose.position.z] for s in markers[1][1:]],
                               x0, rtol=0, atol=1e-12)  # fmt: skip
    if storage == "mcap":
        from mcap.reader import make_reader

        (path,) = bag.glob("*.mcap")
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        types = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        assert types == EXPORTED


def test_export_without_a_trace_writes_the_recording_only(source: EpisodeLog, tmp_path: Path) -> None:
    from rosbags.rosbag2 import Reader

    bag = _export(source, tmp_path, "sqlite3", trace=False)
    with Reader(bag) as reader:
        assert {c.topic for c in reader.connections} == set(list(EXPORTED)[:4])


# ----------------------------------------------------------------------------- refusals


def _refused(argv: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    before = set(tmp_path.rglob("*"))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert set(tmp_path.rglob("*")) == before  # nothing written


def _import(bag: Path, tmp_path: Path, *extra: str) -> list[str]:
    return ["import", "rosbag", str(bag), "--codebook", "paper", "--start", START, *extra, "--out",
            str(tmp_path / "out.json")]  # fmt: skip


@pytest.mark.parametrize(
    ("kind", "needle"),
    [
        ("no_camera_info", "--camera-info-topic: /camera/camera_info is not a topic"),
        ("k_zero", "camera_info.k: is all zeros: the camera is not calibrated"),
        ("k_not_camera", "camera_info.k: [[420.0, 0.0, 318.0], [5.0, 421.5, 243.0], [0.0, 0.0, 2.0]] is not a camera"),
        ("fisheye", "camera_info.distortion_model: 'equidistant' is not a distortion model fgmc undoes"),
        ("odometry_short", "--odometry-topic: the odometry does not cover the episode's first step"),
        ("odometry_gap", "the odometry has a gap of more than one period around the end of step 3"),
        ("start_late", "--odometry-topic: the odometry does not cover the episode's start T_0"),
        ("detection_type", "--detection-topic: /sender/detection has type geometry_msgs/msg/PoseStamped, which fgmc "
                           "does not read (it reads geometry_msgs/msg/PointStamped)"),
        ("frames", "--tf-frames: no transform chain from 'base_link' to 'camera'"),
        ("odometry_child", "--tf-frames: the body frame 'lidar' is not the odometry's child frame (base_link)"),
    ],
)  # fmt: skip
def test_bad_recordings_are_refused_in_one_line(
    kind: str, needle: str, source: EpisodeLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "bag"
    k = source.camera.K.copy()
    extra: list[str] = []
    if kind == "no_camera_info":
        write_recording(bag, source, with_camera_info=False)
    elif kind in ("k_zero", "k_not_camera"):
        if kind == "k_not_camera":
            k[1, 0], k[2, 2] = 5.0, 2.0
        write_recording(
            bag, source, camera_info_msg=camera_info(source, 0, k=np.zeros((3, 3)) if kind == "k_zero" else k)
        )
    elif kind == "fisheye":
        write_recording(
            bag, source, camera_info_msg=camera_info(source, 0, dist=[0.1, 0.01, 0, 0], model="equidistant")
        )
    elif kind == "odometry_short":
        write_recording(bag, source, odometry_until_step=0)
    elif kind == "odometry_gap":
        write_recording(bag, source, odometry_gap_step=3)
    elif kind == "start_late":
        write_recording(bag, source)
        extra = ["--period", "7", "--start", "1700000200"]
    elif kind == "detection_type":
        write_recording(bag, source, detection_type="geometry_msgs/msg/PoseStamped")
    elif kind == "frames":
        write_recording(bag, source)
        extra = ["--tf-frames", "base_link", "camera"]
    elif kind == "odometry_child":
        write_recording(bag, source)
        extra = ["--tf-frames", "lidar", "cam_optical"]
    _refused(_import(bag, tmp_path, *extra), needle, tmp_path, capsys)


def test_what_is_not_a_bag_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Each in the importer's own words (which file, what is wrong with it), never rosbags' sentence."""
    (tmp_path / "notes.txt").write_text("hello\n")
    (tmp_path / "folder").mkdir()
    for name, text in (
        ("broken", "rosbag2_bagfile_information: [1, 2\n"),
        ("keyless", "rosbag2_bagfile_information:\n  a: 5\n"),
    ):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metadata.yaml").write_text(text)
    (tmp_path / "fake.mcap").write_text("not mcap\n")
    for bag, needle in (
        ("notes.txt", "notes.txt: not a ROS 2 bag: expected a bag folder (with metadata.yaml) or a .mcap / .db3 file"),
        ("folder", "folder: not a ROS 2 bag: the folder has no metadata.yaml"),
        ("broken", "broken/metadata.yaml: not a ROS 2 bag: its metadata.yaml does not parse as YAML"),
        ("keyless", "keyless/metadata.yaml: not a ROS 2 bag: the metadata has no key"),
        ("fake.mcap", "fake.mcap: not a ROS 2 bag: the file does not start as an MCAP file does"),
        ("absent", "absent: no such file or folder"),
    ):
        _refused(_import(tmp_path / bag, tmp_path), needle, tmp_path, capsys)


def test_bad_options_are_refused(source: EpisodeLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / "bag"
    write_recording(bag, source)
    _refused(_import(bag, tmp_path, "--window", "8"), "--window: must be more than 0 and at most the period",
             tmp_path, capsys)  # fmt: skip
    _refused(_import(bag, tmp_path, "--start", "soon"), "--start: expected a number of seconds, got 'soon'",
             tmp_path, capsys)  # fmt: skip
    _refused(_import(bag, tmp_path, "--truth-class", "square"), "--truth-class: ", tmp_path, capsys)
    _refused(_import(bag, tmp_path, "--odometry-topic", "/odom"), "--odometry-topic: /odom is not a topic of",
             tmp_path, capsys)  # fmt: skip


def test_bad_exports_are_refused(source: EpisodeLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "log.json"
    save_episode(source, log)
    other = tmp_path / "other.json"
    save_episode(episode(steps=4), other)
    tr = tmp_path / "tr.json"
    tr.write_text(json.dumps(replay(other, "ekf").to_trace()))
    (tmp_path / "taken").mkdir()
    base = ["export", "rosbag", str(log), "--start", START]
    _refused(base + ["--out", str(tmp_path / "taken")], "--out: ", tmp_path, capsys)
    _refused(
        base + ["--period", "1", "--out", str(tmp_path / "b")], "--period: must be more than 1 s", tmp_path, capsys
    )
    _refused(
        base + ["--trace", str(tr), "--out", str(tmp_path / "b")], "has 5 steps, the log needs 11", tmp_path, capsys
    )


def test_without_rosbags_the_commands_say_how_to_install_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import sys

    for name in [m for m in sys.modules if m == "rosbags" or m.startswith("rosbags.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "rosbags", None)
    needle = 'needs the rosbags package: pip install "fg-motioncomm[ros]"'
    _refused(_import(tmp_path / "bag", tmp_path), needle, tmp_path, capsys)
    _refused(["export", "rosbag", "x.json", "--start", "0", "--out", str(tmp_path / "b")], needle, tmp_path, capsys)


# ----------------------------------------------------------------------------- the pieces


def test_quaternions_round_trip_against_the_rotation_vector() -> None:
    rng = np.random.default_rng(0)
    for w in rng.normal(size=(50, 3)):
        R = so3_exp(w)
        q = quaternion_from_rotation(R)
        assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15
        np.testing.assert_allclose(rotation_from_quaternion(q), R, rtol=0, atol=1e-14)
        np.testing.assert_allclose(rotation_from_quaternion(-q), R, rtol=0, atol=1e-14)


def test_interpolation_is_geodesic_and_needs_a_bracket() -> None:
    Ra, Rb = so3_exp([0.1, 0.2, 0.3]), so3_exp([-0.4, 0.5, 1.0])
    stamps = np.array([0, 4_000_000_000])
    R, t = np.stack([Ra, Rb]), np.array([[0.0, 0.0, 0.0], [4.0, -2.0, 1.0]])
    Rm, tm = interpolate_pose(stamps, R, t, 1_000_000_000, 7_000_000_000)
    np.testing.assert_allclose(tm, [1.0, -0.5, 0.25], atol=1e-15)
    # a quarter of the way along the geodesic: the same rotation angle from Ra as Log(Ra^T Rb) / 4
    np.testing.assert_allclose(so3_log(Ra.T @ Rm), so3_log(Ra.T @ Rb) / 4, atol=1e-14)
    assert interpolate_pose(stamps, R, t, 5_000_000_000, 7_000_000_000) is None  # after the last message
    assert interpolate_pose(stamps, R, t, 1_000_000_000, 3_000_000_000) is None  # a gap too long
    u = control_between(Ra, t[0], Rb, t[1])
    np.testing.assert_allclose(Ra @ so3_exp(u[0:3]), Rb, atol=1e-14)  # Exp(omega') = Exp(omega) Exp(u_rot)
    np.testing.assert_allclose(t[0] + Ra @ u[3:6], t[1], atol=1e-14)  # t' = t + Exp(omega) u_trans


def test_the_timing_rule() -> None:
    tm = Timing.of("1700000000.000000001", 7, "0.5", 5)
    assert tm.start_ns == 1_700_000_000_000_000_001  # read exactly, not through a float
    assert tm.step_end_ns(0) == tm.view_ns(6) and tm.step_end_ns(2) - tm.step_end_ns(1) == 7_000_000_000
    T = tm.view_ns(1)
    assert tm.in_window(T, T) and not tm.in_window(T - 500_000_000, T) and tm.in_window(T - 499_999_999, T)
