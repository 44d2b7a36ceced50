"""The physics world (``sim/``): sender, receiver, camera, detection, world protocol, pictures.

Tolerances are the documented constants of ``sim.sender`` and ``sim.receiver`` and the issue's
1.5 px detection bound; ``docs/sim.md`` has the measurements behind them.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import Codebook, load_codebook
from fg_motioncomm.formats.episode import load_episode
from fg_motioncomm.geometry import so3_exp, so3_log
from fg_motioncomm.models import observe, paper_camera, waypoint_index
from fg_motioncomm.running.model_world import ModelWorld
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.running.world import WORLDS, default_R, make_world
from fg_motioncomm.scenario import paper_actions
from sim.camera import Background, FrameRenderer, RenderParams, classify
from sim.detect import detect, detect_blob, fit_circle
from sim.receiver import (
    STEP_TOL_DISTURBED,
    STEP_TOL_UNDISTURBED,
    ReceiverParams,
    TopDownReceiver,
    rotvec_from_ypr,
    ypr_from_rotvec,
)
from sim.sender import (
    WAYPOINT_TOL_CALM,
    WAYPOINT_TOL_WIND,
    PiecewiseMinJerk,
    PlanarQuadrotor,
    TrajectoryPlane,
    WindParams,
)
from sim.world import PHYSICS_R, PhysicsWorld, segment_via

ROOT = Path(__file__).resolve().parents[1]
CB = load_codebook("paper")
CAM = paper_camera()


# --------------------------------------------------------------------------------------- sender


def _fly_schedule(w: np.ndarray, wind: WindParams, steps: int, seed: int) -> tuple[list[float], list[float]]:
    """Distances at the step times to the scheduled waypoint, and closest approaches to w[0] via points."""
    quad = PlanarQuadrotor(TrajectoryPlane.from_points(w), wind=wind)
    rng = np.random.default_rng(seed)
    quad.reset(w[0], rng)
    at_step, via_w0 = [], []
    n = w.shape[0] - 1
    for k in range(steps):
        via = segment_via(w, k)
        rec = quad.fly(via, rng)
        at_step.append(float(np.linalg.norm(rec.position - w[waypoint_index(k + 1, n)])))
        if len(via) == 3:
            via_w0.append(float(rec.closest[0]))
        assert not rec.saturated and rec.max_tilt_deg < 35.0
    return at_step, via_w0


@pytest.mark.parametrize("m", range(CB.M))
def test_sender_passes_every_waypoint_without_wind(m: int) -> None:
    at_step, via_w0 = _fly_schedule(CB.waypoints[m], WindParams.calm(), 2 * CB.n + 1, seed=m)
    assert len(via_w0) == 2  # twice from w[n] to w[1] through w[0]
    assert max(at_step) < WAYPOINT_TOL_CALM and max(via_w0) < WAYPOINT_TOL_CALM


@pytest.mark.parametrize("m", range(CB.M))
def test_sender_passes_every_waypoint_in_the_default_wind(m: int) -> None:
    at_step, via_w0 = _fly_schedule(CB.waypoints[m], WindParams(), 2 * CB.n + 1, seed=10 + m)
    assert max(at_step) < WAYPOINT_TOL_WIND and max(via_w0) < WAYPOINT_TOL_WIND
    assert max(at_step) > 1e-4  # the wind does push it: deviations come from the dynamics


def test_trajectory_plane_round_trip_and_check() -> None:
    w = CB.waypoints[2]
    plane = TrajectoryPlane.from_points(w)
    np.testing.assert_allclose(plane.to_world(plane.to_plane(w)), w, atol=1e-12)
    np.testing.assert_allclose(plane.e_h, [0.0, 1.0, 0.0], atol=1e-12)  # the paper's plane x = 0, a along +y
    horizontal = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    with pytest.raises(ValueError, match="vertical plane"):
        TrajectoryPlane.from_points(horizontal)


def test_min_jerk_reference_is_rest_to_rest_and_vectorised() -> None:
    ref = PiecewiseMinJerk([np.zeros(2), np.array([1.0, 0.0]), np.array([1.0, 2.0])], move_time=3.0)
    t = np.linspace(0.0, 4.0, 81)
    pos, vel, acc = ref.sample(t)
    for i, ti in enumerate(t):
        p1, v1, a1 = ref(float(ti))
        np.testing.assert_allclose([pos[i], vel[i], acc[i]], [p1, v1, a1], atol=1e-12)
    np.testing.assert_allclose(pos[[0, -1]], [[0, 0], [1, 2]], atol=1e-12)
    np.testing.assert_allclose(vel[[0, -1]], 0.0, atol=1e-12)
    np.testing.assert_allclose(ref(1.0)[0], [1.0, 0.0], atol=1e-12)  # stops at the via point (1/3 of 3 s)


def test_segment_via_goes_through_w0_only_from_wn_to_w1() -> None:
    w = CB.waypoints[0]
    n = CB.n
    assert [len(segment_via(w, k)) for k in range(2 * n + 1)] == [2] * n + [3] + [2] * (n - 1) + [3]
    np.testing.assert_array_equal(segment_via(w, n)[1], w[0])
    np.testing.assert_array_equal(segment_via(w, 0)[0], w[0])


# ------------------------------------------------------------------------------------- receiver


@pytest.mark.parametrize(
    ("params", "tol"), [(ReceiverParams.undisturbed(), STEP_TOL_UNDISTURBED), (ReceiverParams(), STEP_TOL_DISTURBED)]
)
def test_receiver_executes_every_paper_action_within_tolerance(params: ReceiverParams, tol: tuple) -> None:
    rng = np.random.default_rng(4)
    robot = TopDownReceiver(params)
    robot.reset(np.array([0.0, 0.0, 0.3, -4.0, 0.5, 0.2]), rng)
    for u in paper_actions()[rng.permutation(35)]:
        rec = robot.execute(u, rng)
        np.testing.assert_allclose(rec.commanded, [u[3], u[4], u[2]])
        pos_err = float(np.hypot(*(rec.executed[:2] - rec.commanded[:2])))
        yaw_err = math.degrees(abs(rec.executed[2] - rec.commanded[2]))
        assert pos_err < tol[0] and yaw_err < tol[1], (u, pos_err, yaw_err)


def test_receiver_holds_altitude_and_tilt_and_refuses_what_it_cannot_do() -> None:
    rng = np.random.default_rng(0)
    start = np.concatenate([rotvec_from_ypr(0.4, math.radians(2.0), math.radians(-1.5)), [-4.0, 0.0, 0.2]])
    robot = TopDownReceiver()
    robot.reset(start, rng)
    heights, tilts = [], []
    for _ in range(8):
        robot.execute([0, 0, math.radians(25), 0, 0.5, 0], rng)
        pose = robot.pose()
        _, pitch, roll = ypr_from_rotvec(pose[0:3])
        heights.append(pose[5])
        tilts.append((math.degrees(pitch), math.degrees(roll)))
    assert np.max(np.abs(np.array(heights) - 0.2)) < 5 * ReceiverParams().altitude_sd
    np.testing.assert_allclose(np.array(tilts), [[2.0, -1.5]] * 8, atol=5 * ReceiverParams().tilt_wobble_sd_deg)
    with pytest.raises(ValueError, match="only"):
        robot.execute([0.1, 0, 0, 0, 0, 0], rng)
    with pytest.raises(ValueError, match="only"):
        robot.execute([0, 0, 0, 0, 0, 0.5], rng)


def test_yaw_pitch_roll_round_trip() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        ypr = (rng.uniform(-3, 3), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5))
        np.testing.assert_allclose(ypr_from_rotvec(rotvec_from_ypr(*ypr)), ypr, atol=1e-12)


# ----------------------------------------------------------------------------- camera, detection


@pytest.fixture(scope="module")
def renderer() -> FrameRenderer:
    return FrameRenderer(CAM, Background.generate(np.random.default_rng(7)))


def _state_at_pixel(u: float, v: float, depth: float, yaw: float, pitch: float = 0.0) -> np.ndarray:
    """A joint state whose sender projects to pixel (u, v) at the given camera depth."""
    omega = so3_log(so3_exp([0.0, 0.0, yaw]) @ so3_exp([0.0, pitch, 0.0]))
    t = np.array([0.0, 0.0, 0.2])
    p_cam = np.linalg.inv(CAM.K) @ np.array([u, v, 1.0]) * depth
    x = so3_exp(omega) @ (CAM.R_cb @ p_cam + CAM.t_cb) + t
    return np.concatenate([omega, t, x])


def test_detection_rms_below_1_5_px_on_fully_visible_frames(renderer: FrameRenderer) -> None:
    rng = np.random.default_rng(11)
    errors = []
    while len(errors) < 120:
        s = _state_at_pixel(rng.uniform(0, 640), rng.uniform(0, 480), rng.uniform(1.5, 8.0), rng.uniform(-3, 3))
        frame = renderer.render(s, rng)
        np.testing.assert_allclose(frame.z_true, observe(s, CAM)[0])
        if frame.visibility != "full":
            continue
        z = detect(frame.image)
        assert z is not None, frame.z_true
        errors.append(np.linalg.norm(z - frame.z_true))
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert rms < 1.5
    assert rms < 0.3 and max(errors) < 1.0  # what docs/sim.md reports (0.13 px RMS), with margin


def test_pixel_convention_noise_free_disc_is_found_at_its_centre() -> None:
    params = RenderParams(shading=0.0, noise_sd=0.0, blur_sigma=0.0, gain_range=(1.0, 1.0))
    flat = Background(np.full((64, 128, 3), 120.0, np.float32))
    r = FrameRenderer(CAM, flat, params)
    rng = np.random.default_rng(0)
    for u, v in [(320.0, 240.0), (100.25, 50.75), (600.5, 431.1)]:
        frame = r.render(_state_at_pixel(u, v, 4.0, 0.3), rng)
        z = detect(frame.image)
        assert z is not None
        np.testing.assert_allclose(z, [u, v], atol=0.03)


def test_disc_cut_by_the_border_is_fitted_when_its_centre_is_inside(renderer: FrameRenderer) -> None:
    rng = np.random.default_rng(3)
    for u, v in [(4.0, 240.0), (636.0, 100.0), (320.0, 3.0), (200.0, 477.0)]:
        frame = renderer.render(_state_at_pixel(u, v, 3.0, 1.0), rng)
        assert frame.visibility == "clipped"
        det = detect_blob(frame.image)
        assert det is not None and det.method == "circle"
        assert np.linalg.norm(det.z - [u, v]) < 1.5


def test_out_of_view_and_behind_frames_give_none(renderer: FrameRenderer) -> None:
    rng = np.random.default_rng(5)
    # centre outside the image, part of the disc visible (radius ~ 19 px at 3 m)
    for u, v in [(-3.0, 240.0), (645.0, 200.0), (320.0, -6.0), (100.0, 490.0), (-40.0, -40.0)]:
        frame = renderer.render(_state_at_pixel(u, v, 3.0, -0.5), rng)
        assert frame.visibility == "out"
        assert detect(frame.image) is None, (u, v)
    # behind the camera
    s = _state_at_pixel(320.0, 240.0, 3.0, 0.2)
    s[6:9] = s[3:6] - (s[6:9] - s[3:6])
    frame = renderer.render(s, rng)
    assert frame.visibility == "behind" and detect(frame.image) is None
    # the background alone never looks like the sender
    for yaw in np.linspace(-math.pi, math.pi, 12, endpoint=False):
        s = _state_at_pixel(320.0, 240.0, 3.0, yaw, pitch=rng.uniform(-0.3, 0.3))
        s[6:9] = s[3:6] - 10.0 * (s[6:9] - s[3:6])
        assert detect(renderer.render(s, rng).image) is None


def test_classify_and_circle_fit() -> None:
    assert classify([320, 240], 4.0, 10.0, CAM) == "full"
    assert classify([5, 240], 4.0, 10.0, CAM) == "clipped"
    assert classify([-1, 240], 4.0, 10.0, CAM) == "out"
    assert classify([320, 240], -1.0, 10.0, CAM) == "behind"
    a = np.linspace(0.2, 2.0, 30)
    centre, r = fit_circle(np.stack([3.0 + 7.0 * np.cos(a), -2.0 + 7.0 * np.sin(a)], axis=1))
    np.testing.assert_allclose([*centre, r], [3.0, -2.0, 7.0], atol=1e-9)


# ------------------------------------------------------------------------------------ the world


@pytest.fixture(scope="module")
def physics_log() -> tuple:
    world = PhysicsWorld(CB.waypoints, CB.index("tilted"), keep_frames=True)
    log = simulate_episode(CB, "tilted", 6, np.random.default_rng(2), world=world, Q=world.Q, R=world.R)
    return world, log


def test_physics_world_writes_a_log_with_truth_and_its_R(physics_log: tuple) -> None:
    world, log = physics_log
    assert log.K == 6 and len(log.init_observations) == CB.n + 1
    assert log.truth_states.shape == (7, 9) and log.truth_class == "tilted"
    np.testing.assert_array_equal(log.R, PHYSICS_R)
    # every observation is the detection of the frame rendered from the logged truth
    frames = world.frames[CB.n + 1 :]
    assert len(frames) == log.K
    in_view = 0
    for k, (frame, z) in enumerate(zip(frames, log.observations, strict=True), start=1):
        z_true, depth = observe(log.truth_states[k], CAM)
        np.testing.assert_allclose(frame.z_true, z_true)
        if CAM.inside(z_true, depth):
            in_view += 1
            assert z is not None and np.linalg.norm(z - z_true) < 1.5
    assert in_view == log.K  # the sender stays in view here: the check above ran on every frame
    # the sender is at its scheduled waypoint, the receiver did what it was told
    w = CB.waypoints[CB.index("tilted")]
    for k in range(log.K + 1):
        assert np.linalg.norm(log.truth_states[k, 6:9] - w[waypoint_index(k, CB.n)]) < WAYPOINT_TOL_WIND
    for rec in world.executed:
        assert np.hypot(*(rec.executed[:2] - rec.commanded[:2])) < STEP_TOL_DISTURBED[0]


def test_same_seed_reproduces_a_world_exactly(physics_log: tuple) -> None:
    world, log = physics_log
    world2 = PhysicsWorld(CB.waypoints, CB.index("tilted"), keep_frames=True)
    log2 = simulate_episode(CB, "tilted", 6, np.random.default_rng(2), world=world2, Q=world2.Q, R=world2.R)
    np.testing.assert_array_equal(log.truth_states, log2.truth_states)
    np.testing.assert_array_equal(log.controls, log2.controls)
    for a, b in zip(log.init_observations + log.observations, log2.init_observations + log2.observations, strict=True):
        assert (a is None and b is None) or np.array_equal(a, b)
    for fa, fb in zip(world.frames, world2.frames, strict=True):
        assert np.array_equal(fa.image, fb.image)
    world3 = PhysicsWorld(CB.waypoints, CB.index("tilted"))
    log3 = simulate_episode(CB, "tilted", 6, np.random.default_rng(3), world=world3, Q=world3.Q, R=world3.R)
    assert not np.array_equal(log.truth_states, log3.truth_states)


def test_turning_away_loses_the_sender() -> None:
    world = PhysicsWorld(CB.waypoints, 0)
    rng = np.random.default_rng(8)
    init = world.reset(rng)
    assert all(z is not None for z in init)
    zs = [world.step([0, 0, math.radians(45), 0, 0, 0], rng) for _ in range(4)]  # 180 deg: facing away
    z_true, depth = observe(world.true_state(), CAM)
    assert not CAM.inside(z_true, depth)
    assert zs[-1] is None
    with pytest.raises(ValueError, match="only"):
        world.step([0, 0, 0, 0, 0, 1.0], rng)


# ------------------------------------------------------------------------------- worlds factory


def test_make_world_resolves_names_and_refuses_what_it_cannot_build() -> None:
    assert WORLDS == ("model", "physics")
    model = make_world("model", CB, 1)
    physics = make_world("physics", CB, 1)
    assert isinstance(model, ModelWorld) and isinstance(physics, PhysicsWorld)
    np.testing.assert_array_equal(model.R, default_R("model"))
    np.testing.assert_array_equal(physics.R, PHYSICS_R)
    assert physics.true_class == 1 and physics.camera.width == 640
    with pytest.raises(InputError, match="unknown world"):
        make_world("gazebo", CB, 0)
    with pytest.raises(InputError, match="class index"):
        make_world("physics", CB, 3)
    flat = Codebook(
        "flat", ("a", "b"), [[[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], [[0, 0, 1], [2, 0, 1], [2, 2, 1], [0, 2, 1]]]
    )
    make_world("model", flat, 0)
    with pytest.raises(InputError, match=r"class 'a'.*vertical plane"):
        make_world("physics", flat, 0)


def test_models_estimators_planners_never_import_sim() -> None:
    pattern = re.compile(r"^\s*(from\s+sim(\.|\s)|import\s+sim\b)", re.M)
    for pkg in ("models", "estimators", "planners"):
        for path in (ROOT / "fg_motioncomm" / pkg).rglob("*.py"):
            assert not pattern.search(path.read_text()), path


# ------------------------------------------------------------------------------ CLI and pictures


def test_cli_simulate_physics_then_render(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log_path, gif = tmp_path / "phys.json", tmp_path / "out" / "episode.gif"
    args = ["simulate", "--world", "physics", "--class", "narrow", "--steps", "3", "--seed", "1", "--out"]
    assert main([*args, str(log_path)]) == 0
    assert "world physics" in capsys.readouterr().out
    log = load_episode(log_path)
    assert log.K == 3 and log.truth_states is not None
    np.testing.assert_array_equal(log.R, PHYSICS_R)
    assert main(["render", str(log_path), "--out", str(gif)]) == 0
    out = capsys.readouterr().out
    png = tmp_path / "out" / "episode_topdown.png"
    assert str(gif) in out and str(png) in out
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == log.K + 1 and im.size == (640 + 240, 480)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_render_refuses_bad_output_and_logs_without_truth(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log_path = tmp_path / "model.json"
    assert main(["simulate", "--steps", "2", "--seed", "0", "--out", str(log_path)]) == 0
    capsys.readouterr()
    assert main(["render", str(log_path), "--out", str(tmp_path / "x.avi")]) == 2
    assert "--out" in capsys.readouterr().err and not (tmp_path / "x.avi").exists()
    import json

    d = json.loads(log_path.read_text())
    del d["truth"]
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps(d))
    assert main(["render", str(bare), "--out", str(tmp_path / "y.gif")]) == 2
    assert "truth" in capsys.readouterr().err and not (tmp_path / "y.gif").exists()
