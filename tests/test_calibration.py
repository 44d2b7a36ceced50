"""Camera calibration files (``--camera FILE``) and the undistortion around the model's ideal pinhole."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.formats.calibration import load_calibration
from fg_motioncomm.formats.episode import load_episode
from fg_motioncomm.models.distortion import distort_pixels, undistort_pixels

K = np.array([[500.0, 0.0, 322.5], [0.0, 501.0, 238.0], [0.0, 0.0, 1.0]])
D = np.array([-0.25, 0.08, 0.001, -0.002, -0.01])

ROS_YAML = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [500.0, 0.0, 322.5, 0.0, 501.0, 238.0, 0.0, 0.0, 1.0]
distortion_model: {model}
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.25, 0.08, 0.001, -0.002, -0.01]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [500.0, 0.0, 322.5, 0.0, 0.0, 501.0, 238.0, 0.0, 0.0, 0.0, 1.0, 0.0]
"""


def opencv_file(path: Path, K=K, D=D, width=640, height=480) -> Path:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if width is not None:
        fs.write("image_width", width)
    fs.write("image_height", height)
    fs.write("camera_matrix", np.asarray(K, dtype=float))
    if D is not None:
        fs.write("distortion_coefficients", np.asarray(D, dtype=float).reshape(1, -1))
    fs.release()
    return path


@pytest.mark.parametrize("name", ["calib.yaml", "calib.xml", "ros.yaml"])
def test_the_three_kinds_of_file_read_the_same(name: str, tmp_path: Path) -> None:
    path = tmp_path / name
    if name == "ros.yaml":
        path.write_text(ROS_YAML.format(model="plumb_bob"))
    else:
        opencv_file(path)
    c = load_calibration(path)
    np.testing.assert_array_equal(c.K, K)
    np.testing.assert_array_equal(c.dist, D)
    assert (c.width, c.height) == (640, 480) and c.distorted
    assert c.model == ("plumb_bob" if name == "ros.yaml" else "opencv")
    cam = c.camera()
    np.testing.assert_array_equal(cam.K, K)
    assert (cam.width, cam.height) == (640, 480)


def test_undistortion_inverts_distortion_to_the_corners() -> None:
    """OpenCV's default 5 iterations are 1e-3 px off in the corners of this lens; ours converge."""
    rng = np.random.default_rng(0)
    ideal = np.vstack([rng.uniform([0, 0], [640, 480], size=(200, 2)), [[0, 0], [639, 479], [0, 479], [639, 0]]])
    raw = distort_pixels(ideal, K, D)
    assert np.max(np.linalg.norm(raw - ideal, axis=1)) > 20.0  # a real distortion
    np.testing.assert_allclose(undistort_pixels(raw, K, D), ideal, rtol=0, atol=1e-9)
    default = cv2.undistortPoints(raw.reshape(-1, 1, 2), K, D, P=K).reshape(-1, 2)
    assert np.max(np.abs(default - ideal)) > 1e-6  # the reason for the criteria
    same = np.array([[10.5, 20.25]])
    assert undistort_pixels(same, K, np.zeros(5)).tobytes() == same.tobytes()  # no distortion: untouched


@pytest.mark.parametrize(
    ("write", "needle"),
    [
        (lambda p: p.write_text("a: [1, 2\n"), "not an OpenCV or ROS calibration file: line 1"),
        (lambda p: opencv_file(p, width=None), "image_width: missing"),
        (lambda p: opencv_file(p, K=np.zeros((3, 3))), "camera_matrix: is all zeros: the camera is not calibrated"),
        (lambda p: opencv_file(p, K=[[500, 0, 320], [0, -1, 240], [0, 0, 1]]), "camera_matrix: [[500.0, 0.0, 320.0]"),
        (lambda p: opencv_file(p, K=np.eye(2)), "camera_matrix: expected 9 finite numbers"),
        (lambda p: opencv_file(p, D=[0.1, 0.2, 0.3]), "distortion_coefficients: expected 4, 5, 8, 12, 14"),
        (lambda p: opencv_file(p, width=0), "image_width: expected a positive number of pixels, got 0"),
        (lambda p: p.write_text(ROS_YAML.format(model="equidistant")), "'equidistant' is not a distortion model"),
        (lambda p: None, "no such file"),
    ],
)
def test_bad_calibration_files_are_refused_in_one_line(
    write, needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "cam.yaml"
    write(path)
    before = set(tmp_path.iterdir())
    out = tmp_path / "ep.json"
    assert main(["simulate", "--steps", "2", "--camera", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("fgmc simulate: error: --camera: ") and needle in err[0], err
    assert set(tmp_path.iterdir()) == before


def test_a_camera_file_sets_the_camera_of_simulate_run_and_replay(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cal = opencv_file(tmp_path / "calib.xml")
    log = tmp_path / "ep.json"
    assert main(["simulate", "--steps", "3", "--seed", "2", "--camera", str(cal), "--out", str(log)]) == 0
    assert "has opencv distortion; the world simulates its ideal pinhole" in capsys.readouterr().err
    ep = load_episode(log)
    np.testing.assert_array_equal(ep.camera.K, K)
    run_log = tmp_path / "run.json"
    argv = ["run", "--steps", "2", "--policy", "random", "--estimator", "ekf", "--camera", str(cal), "--quiet",
            "--out", str(run_log)]  # fmt: skip
    assert main(argv) == 0
    np.testing.assert_array_equal(load_episode(run_log).camera.K, K)
    # replay with a camera whose image is smaller than the log's pixels: refused, naming --camera
    small = opencv_file(tmp_path / "small.yaml", width=100, height=80, D=None)
    assert main(["replay", str(log), "--camera", str(small), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "--camera: " in err and "is outside the 100 x 80 image" in err
