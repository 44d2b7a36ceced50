"""The physics world (``sim/``): sender, receiver, camera, detection, world protocol, pictures.

Tolerances are the documented constants of ``sim.sender`` and ``sim.receiver`` and the issue's
detection bounds (RMS between 0.5 and 5 px); ``docs/sim.md`` has the measurements behind them.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.cli.main import main
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF, gate_outliers
from fg_motioncomm.formats.codebook import Codebook, load_codebook
from fg_motioncomm.formats.episode import load_episode
from fg_motioncomm.geometry import so3_exp, so3_log
from fg_motioncomm.models import observe, paper_camera, waypoint_index
from fg_motioncomm.running.model_world import ModelWorld
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.running.world import WORLDS, default_R, make_world
from fg_motioncomm.scenario import paper_actions, paper_Q
from sim.camera import Background, FrameRenderer, Motion, RenderParams, Scene, classify, project_ellipsoid
from sim.detect import detect, detect_blob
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
    SenderParams,
    TrajectoryPlane,
    WindParams,
)
from sim.world import PHYSICS_Q, PHYSICS_R, PhysicsWorld, StartParams, ambiguous_start, segment_via

ROOT = Path(__file__).resolve().parents[1]
CB = load_codebook("paper")
CAM = paper_camera()


# --------------------------------------------------------------------------------------- sender


def _fly_schedule(
    w: np.ndarray, wind: WindParams, steps: int, seed: int, params: SenderParams | None = None
) -> tuple[list[float], list[float]]:
    """Distances at the step times to the scheduled waypoint, and closest approaches to w[0] via points."""
    quad = PlanarQuadrotor(TrajectoryPlane.from_points(w), params or SenderParams(), wind=wind)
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
    ideal = SenderParams.ideal_navigation()
    at_step, via_w0 = _fly_schedule(CB.waypoints[m], WindParams.calm(), 2 * CB.n + 1, m, ideal)
    assert len(via_w0) == 2  # twice from w[n] to w[1] through w[0]
    assert max(at_step) < WAYPOINT_TOL_CALM and max(via_w0) < WAYPOINT_TOL_CALM


@pytest.mark.parametrize("m", range(CB.M))
def test_sender_passes_every_waypoint_in_the_default_wind(m: int) -> None:
    at_step, via_w0 = _fly_schedule(CB.waypoints[m], WindParams(), 2 * CB.n + 1, seed=10 + m)
    assert max(at_step) < WAYPOINT_TOL_WIND and max(via_w0) < WAYPOINT_TOL_WIND
    assert max(at_step) > 0.01  # wind and navigation error do push it: a field robot's centimetres


def test_sender_reference_starts_where_the_sender_is_not_at_the_waypoint() -> None:
    """Nothing snaps the sender back to the schedule: a displaced sender starts its segment from there."""
    w = CB.waypoints[0]
    plane = TrajectoryPlane.from_points(w)
    calm, ideal = WindParams.calm(), SenderParams.ideal_navigation()
    rng = np.random.default_rng(0)
    a, b = PlanarQuadrotor(plane, ideal, calm), PlanarQuadrotor(plane, ideal, calm)
    a.reset(w[0], rng)
    b.reset(w[0] + np.array([0.0, 0.3, 0.0]), rng)  # 30 cm off w[0] along the plane
    ra, rb = a.fly([w[0], w[1]], rng), b.fly([w[0], w[1]], rng)
    # a reference from w[0] would start 30 cm from the sender: a 2.4 m/s^2 jump of the command, ~14 deg of tilt;
    # from where it is, the minimum-jerk segment needs about a degree, like the undisplaced one
    assert rb.max_tilt_deg < 4.0 and ra.max_tilt_deg < 4.0, (ra.max_tilt_deg, rb.max_tilt_deg)
    assert np.linalg.norm(rb.position - w[1]) < WAYPOINT_TOL_CALM  # but it does reach the waypoint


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
    # trim tilt plus the tilt of the hover force against wind and drift (a degree or so) plus jitter
    np.testing.assert_allclose(np.array(tilts), [[2.0, -1.5]] * 8, atol=4.5)
    assert np.std(np.array(tilts), axis=0).max() > 0.1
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
    params = RenderParams()
    return FrameRenderer(CAM, Scene.generate(np.random.default_rng(7), params), params)


def _state_at_pixel(u: float, v: float, depth: float, yaw: float, pitch: float = 0.0) -> np.ndarray:
    """A joint state whose sender projects to pixel (u, v) at the given camera depth."""
    omega = so3_log(so3_exp([0.0, 0.0, yaw]) @ so3_exp([0.0, pitch, 0.0]))
    t = np.array([0.0, 0.0, 0.2])
    p_cam = np.linalg.inv(CAM.K) @ np.array([u, v, 1.0]) * depth
    x = so3_exp(omega) @ (CAM.R_cb @ p_cam + CAM.t_cb) + t
    return np.concatenate([omega, t, x])


def _on_sender(z: np.ndarray | None, frame) -> bool:
    """The detection study's rule: within 2 r + 3 px of the true projection."""
    return z is not None and bool(np.hypot(*(z - frame.z_true)) <= 2 * frame.radius_px + 3.0)


def test_projected_ellipsoid_is_the_silhouette_of_its_points() -> None:
    """Two routes: the dual-quadric ellipse against projected points of the ellipsoid's surface."""
    rng = np.random.default_rng(0)
    s = _state_at_pixel(200.0, 300.0, 3.0, 0.4)
    R_wc = so3_exp(s[0:3]) @ CAM.R_cb
    P = CAM.K @ np.hstack([R_wc.T, (-R_wc.T @ s[3:6])[:, None]])
    L = so3_exp([0.3, -0.2, 1.0]) @ np.diag([0.2, 0.08, 0.05])
    m, E = project_ellipsoid(P, s[6:9], L @ L.T)
    d = rng.standard_normal((4000, 3))
    pts = s[6:9] + (L @ (d / np.linalg.norm(d, axis=1, keepdims=True)).T).T
    h = (P @ np.hstack([pts, np.ones((len(pts), 1))]).T).T
    px = h[:, :2] / h[:, 2:]
    q = np.einsum("ni,ij,nj->n", px - m, np.linalg.inv(E), px - m)
    assert q.max() <= 1.0 + 1e-9 and q.max() > 0.99  # all inside, the silhouette's rim reached
    # a sphere on the axis: a circle of radius f r / sqrt(d^2 - r^2)
    s = _state_at_pixel(CAM.K[0, 2], CAM.K[1, 2], 4.0, 0.0)
    R_wc = so3_exp(s[0:3]) @ CAM.R_cb
    P = CAM.K @ np.hstack([R_wc.T, (-R_wc.T @ s[3:6])[:, None]])
    m, E = project_ellipsoid(P, s[6:9], np.eye(3) * 0.1**2)
    np.testing.assert_allclose(m, CAM.K[:2, 2], atol=1e-9)
    np.testing.assert_allclose(np.sqrt(E[0, 0]), CAM.K[0, 0] * 0.1 / math.sqrt(4.0**2 - 0.1**2), rtol=1e-9)


def test_hub_shrinks_with_distance_like_a_pinhole(renderer: FrameRenderer) -> None:
    rng = np.random.default_rng(2)
    areas = {}
    for depth in (2.5, 5.0):
        det = detect_blob(renderer.render(_state_at_pixel(330.0, 200.0, depth, 0.2), rng).image)
        assert det is not None
        areas[depth] = det.area
    assert 3.0 < areas[2.5] / areas[5.0] < 5.5  # area ~ 1 / depth^2 (4), up to the rim and the arms


def test_detection_error_in_cluttered_scenes_is_a_real_detectors(renderer: FrameRenderer) -> None:
    """RMS between 0.4 and 5 px on the sender; false detections and misses occur but are rare."""
    rng = np.random.default_rng(11)
    errors, false, frames = [], 0, 0
    while frames < 150:
        s = _state_at_pixel(rng.uniform(60, 580), rng.uniform(60, 420), rng.uniform(3.0, 6.0), rng.uniform(-3, 3))
        frame = renderer.render(s, rng, Motion(receiver_rate=np.array([0.0, 0.0, rng.normal(0.0, 0.05)])))
        np.testing.assert_allclose(frame.z_true, observe(s, CAM)[0])
        if frame.visibility != "full":
            continue
        frames += 1
        z = detect(frame.image)
        if _on_sender(z, frame):
            errors.append(np.linalg.norm(z - frame.z_true))
        elif z is not None:
            false += 1
    rms = float(np.sqrt(np.mean(np.square(errors))))
    assert 0.4 < rms < 5.0, rms
    assert len(errors) > 0.8 * frames and false < 0.2 * frames


def test_pixel_convention_clean_hub_is_found_at_its_centre() -> None:
    params = RenderParams.clean()
    flat = Background(np.full((64, 128, 3), 120.0, np.float32))
    r = FrameRenderer(CAM, flat, params)
    rng = np.random.default_rng(0)
    for u, v in [(320.0, 240.0), (100.25, 50.75), (600.5, 431.1)]:
        frame = r.render(_state_at_pixel(u, v, 4.0, 0.3), rng)
        z = detect(frame.image)
        assert z is not None
        np.testing.assert_allclose(z, [u, v], atol=1.0)  # the hub's binary centroid, arms and battery in front


def test_hub_cut_by_the_border_gives_the_visible_centroid(renderer: FrameRenderer) -> None:
    rng = np.random.default_rng(3)
    for u, v in [(3.0, 240.0), (637.0, 100.0), (320.0, 2.0), (200.0, 478.0)]:
        frame = renderer.render(_state_at_pixel(u, v, 3.0, 1.0), rng)
        assert frame.visibility == "clipped"
        det = detect_blob(frame.image)
        assert det is not None and det.method == "border"
        assert 0.0 <= det.z[0] < 640 and 0.0 <= det.z[1] < 480
        assert np.linalg.norm(det.z - [u, v]) < frame.radius_px  # biased inwards, by less than the hub


def test_nothing_behind_or_in_a_clean_scene_and_clutter_does_fool_the_detector() -> None:
    rng = np.random.default_rng(5)
    clean = FrameRenderer(CAM, Scene.generate(rng, RenderParams(clutter=False, occluders=(0, 0))))
    s = _state_at_pixel(320.0, 240.0, 3.0, 0.2)
    s[6:9] = s[3:6] - (s[6:9] - s[3:6])  # behind the camera
    frame = clean.render(s, rng)
    assert frame.visibility == "behind" and detect(frame.image) is None
    false = 0
    for seed in range(4):
        cluttered = FrameRenderer(CAM, Scene.generate(np.random.default_rng(100 + seed)))
        for yaw in np.linspace(-math.pi, math.pi, 16, endpoint=False):
            s = _state_at_pixel(320.0, 240.0, 3.0, yaw, pitch=rng.uniform(-0.3, 0.3))
            s[6:9] = s[3:6] - 10.0 * (s[6:9] - s[3:6])  # the sender far behind: only the scene in view
            assert detect(clean.render(s, rng).image) is None
            z = detect(cluttered.render(s, rng).image)
            if z is not None:
                assert 0.0 <= z[0] < 640 and 0.0 <= z[1] < 480
                false += 1
    assert false > 0  # orange clutter is reported as the sender now and then


def test_classify() -> None:
    assert classify([320, 240], 4.0, 10.0, CAM) == "full"
    assert classify([5, 240], 4.0, 10.0, CAM) == "clipped"
    assert classify([-1, 240], 4.0, 10.0, CAM) == "out"
    assert classify([320, 240], -1.0, 10.0, CAM) == "behind"


# --------------------------------------------------------------------------- the outlier gate


SHARP_Q = np.eye(9) * 1e-6


def _two_hypotheses() -> tuple[GaussianMixtureBelief, np.ndarray]:
    """Two sharp hypotheses 0.5 m apart in the sender's position (48 px), 4 m in front of the camera."""
    s = _state_at_pixel(320.0, 240.0, 4.0, 0.0)
    s2 = s.copy()
    s2[7] += 0.5
    cov = np.eye(9) * 1e-6
    b = GaussianMixtureBelief(np.stack([s, s2]), np.stack([cov, cov]), np.log([0.6, 0.4]), 0)
    return b, np.zeros(6)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_ekf_gate_rejects_an_outlier_far_from_every_hypothesis_and_uses_an_inlier(backend: str) -> None:
    b, u = _two_hypotheses()
    w = np.zeros((2, CB.n + 1, 3))
    ekf = MultiHypothesisEKF(w, camera=CAM, Q=SHARP_Q, R=PHYSICS_R, backend=backend)
    pred = ekf.predict(b, u)
    far = np.array([40.0, 60.0])  # clutter hundreds of px from both predictions
    after = ekf.update(b, pred, far)
    np.testing.assert_allclose(after.log_weights, b.log_weights, atol=1e-12)  # weights unchanged
    np.testing.assert_allclose(after.mean, pred.mean, atol=1e-12)  # no update of any hypothesis
    assert not np.any(gate_outliers(ekf.log_likelihood(pred, far), ekf.clutter_loglik))
    near = pred.z_hat[1] + np.array([0.5, -0.3])  # an inlier of hypothesis 1
    after = ekf.update(b, pred, near)
    assert after.log_weights[1] > math.log(0.99)  # it is used: the weights move to hypothesis 1
    assert np.linalg.norm(after.mean[1] - pred.mean[1]) > 1e-4
    np.testing.assert_allclose(after.mean[0], pred.mean[0], atol=1e-12)  # hypothesis 0 gated it out
    ungated = MultiHypothesisEKF(w, camera=CAM, Q=SHARP_Q, R=PHYSICS_R, backend=backend, outlier_gate=False)
    moved = ungated.update(b, pred, far)
    assert np.max(np.abs(moved.log_weights - b.log_weights)) > 0.1  # without the gate the outlier counts


def test_isam2_gate_rejects_an_outlier_far_from_every_hypothesis_and_uses_an_inlier() -> None:
    from fg_motioncomm.estimators.isam2 import ISAM2Estimator

    b, u = _two_hypotheses()
    w = np.zeros((2, CB.n + 1, 3))
    est = ISAM2Estimator(w, b, camera=CAM, Q=SHARP_Q, R=PHYSICS_R)
    ekf_pred = MultiHypothesisEKF(w, camera=CAM, Q=SHARP_Q, R=PHYSICS_R).predict(b, u)
    after = est.step(u, np.array([40.0, 60.0]))
    np.testing.assert_allclose(after.log_weights, b.log_weights, atol=1e-9)
    np.testing.assert_allclose(after.mean, ekf_pred.mean, atol=1e-6)
    est = ISAM2Estimator(w, b, camera=CAM, Q=SHARP_Q, R=PHYSICS_R)
    after = est.step(u, ekf_pred.z_hat[1] + np.array([0.5, -0.3]))
    assert after.log_weights[1] > math.log(0.99)
    assert np.linalg.norm(after.mean[1] - ekf_pred.mean[1]) > 1e-4


# ------------------------------------------------------------------------------------ the world


@pytest.fixture(scope="module")
def physics_log() -> tuple:
    world = PhysicsWorld(CB.waypoints, CB.index("tilted"), keep_frames=True)
    log = simulate_episode(CB, "tilted", 6, np.random.default_rng(2), world=world, Q=world.Q, R=world.R)
    return world, log


def test_physics_world_writes_a_log_with_truth_and_its_noise_model(physics_log: tuple) -> None:
    world, log = physics_log
    assert log.K == 6 and len(log.init_observations) == CB.n + 1
    assert log.truth_states.shape == (7, 9) and log.truth_class == "tilted"
    np.testing.assert_array_equal(log.R, PHYSICS_R)
    np.testing.assert_array_equal(log.Q, PHYSICS_Q)
    # every observation is the detection of the frame rendered from the logged truth, never outside the image
    frames = world.frames[CB.n + 1 :]
    assert len(frames) == log.K
    on = 0
    for k, (frame, z) in enumerate(zip(frames, log.observations, strict=True), start=1):
        z_true, depth = observe(log.truth_states[k], CAM)
        np.testing.assert_allclose(frame.z_true, z_true)
        assert z is None or bool(CAM.inside(z, 1.0))
        on += _on_sender(z, frame) and CAM.inside(z_true, depth)
    assert on >= log.K - 1
    # the sender near its scheduled waypoint, the receiver near what it was told
    w = CB.waypoints[CB.index("tilted")]
    for k in range(log.K + 1):
        assert np.linalg.norm(log.truth_states[k, 6:9] - w[waypoint_index(k, CB.n)]) < WAYPOINT_TOL_WIND
    for rec in world.executed:
        assert np.hypot(*(rec.executed[:2] - rec.commanded[:2])) < STEP_TOL_DISTURBED[0]


def test_receiver_errs_like_a_field_robot() -> None:
    """Drift, overshoot and a heading error of a degree or so; the commanded u is what the log records."""
    world = PhysicsWorld(CB.waypoints, 0)
    rng = np.random.default_rng(9)
    world.reset(rng)
    for u in paper_actions()[rng.permutation(35)[:20]]:
        world.step(u, rng)
    err = np.array([rec.executed - rec.commanded for rec in world.executed])
    pos_rms = float(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1))))
    yaw_rms = math.degrees(float(np.sqrt(np.mean(err[:, 2] ** 2))))
    assert 0.02 < pos_rms < 0.3 and 0.5 < yaw_rms < 5.0, (pos_rms, yaw_rms)
    assert max(rec.overshoot[0] for rec in world.executed) > 0.005


def test_ambiguous_start_covers_the_viewpoints_where_the_paper_classes_look_alike() -> None:
    rng = np.random.default_rng(1)
    c = CB.waypoints.reshape(-1, 3).mean(axis=0)
    bearings = []
    for _ in range(400):
        r = ambiguous_start(CB.waypoints, rng)
        beta = math.degrees(math.atan2(c[1] - r[4], c[0] - r[3]))
        bearings.append(beta)
        yaw = math.degrees(math.atan2(*(so3_exp(r[0:3])[[1, 0], 0])))
        assert abs(math.remainder(yaw - beta, 360.0)) < 25.0  # facing the trajectory
    b = np.abs(bearings)
    lo, hi = StartParams().bearing_deg
    assert b.min() >= lo - 1e-9 and b.max() <= hi + 1e-9 and lo < 53.0 < hi
    assert abs(np.mean(b) - 53.0) < 2.0 and 0.4 < np.mean(np.array(bearings) > 0) < 0.6  # both sides
    world = PhysicsWorld(CB.waypoints, 0)
    world.reset(np.random.default_rng(3))
    s = world.true_state()
    assert lo - 1.0 <= abs(math.degrees(math.atan2(c[1] - s[4], c[0] - s[3]))) <= hi + 1.0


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
    world = PhysicsWorld(CB.waypoints, 0, render=RenderParams(clutter=False, occluders=(0, 0)))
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
    np.testing.assert_array_equal(physics.Q, PHYSICS_Q)
    np.testing.assert_array_equal(model.Q, paper_Q())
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


def test_motion_blur_is_capped_when_the_sender_crosses_the_optical_plane(renderer: FrameRenderer) -> None:
    """Regression: at a depth of millimetres eq. 9's division made a 34 541 px streak and a 4.4 GiB kernel."""
    from sim.camera import MAX_BLUR_PX

    s = _state_at_pixel(330.0, 200.0, 0.004, 0.2)
    R_wc = so3_exp(s[:3]) @ CAM.R_cb
    t_wc = so3_exp(s[:3]) @ CAM.t_cb + s[3:6]
    motion = Motion(receiver_rate=np.array([0.0, 0.0, 1.0]), sender_velocity=np.array([0.0, 0.5, 0.0]))
    blur = renderer._blur_vector(motion, R_wc, t_wc, s[6:9], np.array([330.0, 200.0]), 0.004, 0.02,
                                 np.random.default_rng(0))  # fmt: skip
    assert np.hypot(*blur) == pytest.approx(MAX_BLUR_PX)  # uncapped: tens of thousands of px
    far = renderer._blur_vector(motion, R_wc, t_wc, _state_at_pixel(330.0, 200.0, 4.0, 0.2)[6:9],
                                np.array([330.0, 200.0]), 4.0, 0.02, np.random.default_rng(0))  # fmt: skip
    assert np.hypot(*far) < MAX_BLUR_PX  # an ordinary frame is not touched by the cap
