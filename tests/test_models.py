"""Models (eqs. 1-10) against OpenCV, GTSAM and central differences."""

from __future__ import annotations

import cv2
import gtsam
import numpy as np
import pytest

from fg_motioncomm.geometry import (
    right_jacobian,
    right_jacobian_inv,
    rotation_angle_between,
    rotvec_compose,
    so3_exp,
    so3_log,
    wrap_rotvec,
)
from fg_motioncomm.models import (
    Camera,
    observe,
    observe_jacobian,
    paper_camera,
    receiver_step,
    sender_displacement,
    transition,
    transition_jacobian,
    waypoint_index,
)


def random_rotvecs(rng: np.random.Generator, n: int, max_angle: float = np.pi) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis * rng.uniform(0.0, max_angle, size=(n, 1))


def visible_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """Joint states whose sender is 2-6 m in front of the paper camera."""
    s = np.zeros((n, 9))
    s[:, 0:3] = random_rotvecs(rng, n, 2.5)
    s[:, 3:6] = rng.normal(size=(n, 3))
    R = so3_exp(s[:, 0:3])
    forward = R[:, :, 0]  # body x = optical axis of the forward camera
    lateral = R[:, :, 1] * rng.uniform(-0.5, 0.5, size=(n, 1)) + R[:, :, 2] * rng.uniform(-0.4, 0.4, size=(n, 1))
    s[:, 6:9] = s[:, 3:6] + forward * rng.uniform(2.0, 6.0, size=(n, 1)) + lateral
    return s


def test_paper_camera_field_of_view() -> None:
    cam = paper_camera()
    h, v = cam.fov_deg
    assert h == pytest.approx(80.1, abs=1e-9) and v == pytest.approx(64.5, abs=1e-9)
    assert cam.K[0, 2] == 320 and cam.K[1, 2] == 240
    # CONVENTIONS.md quotes fx ~ 380.9, fy ~ 380.4; the FoV itself gives 380.69, 380.38.
    assert cam.K[0, 0] == pytest.approx(380.9, abs=0.3) and cam.K[1, 1] == pytest.approx(380.4, abs=0.1)


def test_exp_log_match_gtsam_and_opencv() -> None:
    rng = np.random.default_rng(0)
    W = np.vstack([random_rotvecs(rng, 200), [[0, 0, 0], [1e-9, 0, 0], [0, np.pi - 1e-7, 0], [0, 0, np.pi]]])
    R = so3_exp(W)
    for w, Rw in zip(W, R, strict=True):
        np.testing.assert_allclose(Rw, gtsam.Rot3.Expmap(w).matrix(), atol=1e-12)
        np.testing.assert_allclose(Rw, cv2.Rodrigues(w)[0], atol=1e-12)
    back = so3_log(R)
    # The log is unique for angles < pi; at exactly pi both signs are the same rotation.
    np.testing.assert_allclose(so3_exp(back), R, atol=1e-12)
    inner = np.linalg.norm(W, axis=1) < np.pi - 1e-6
    np.testing.assert_allclose(back[inner], W[inner], atol=1e-9)
    for Rw, w in zip(R[inner], back[inner], strict=True):
        np.testing.assert_allclose(w, gtsam.Rot3.Logmap(gtsam.Rot3(Rw)), atol=1e-9)
        np.testing.assert_allclose(w, cv2.Rodrigues(Rw)[0].ravel(), atol=1e-7)


def test_compose_and_wrap() -> None:
    rng = np.random.default_rng(1)
    a, b = random_rotvecs(rng, 100), random_rotvecs(rng, 100)
    c = rotvec_compose(a, b)
    np.testing.assert_allclose(so3_exp(c), so3_exp(a) @ so3_exp(b), atol=1e-12)
    assert np.all(np.linalg.norm(c, axis=1) <= np.pi + 1e-12)
    big = random_rotvecs(rng, 50, 1.0) * 0 + random_rotvecs(rng, 50, 1.0) / 1.0
    big = big / np.linalg.norm(big, axis=1, keepdims=True) * rng.uniform(np.pi + 0.1, 2 * np.pi - 0.1, (50, 1))
    wrapped, J = wrap_rotvec(big)
    np.testing.assert_allclose(so3_exp(wrapped), so3_exp(big), atol=1e-12)
    assert np.all(np.linalg.norm(wrapped, axis=1) <= np.pi)
    eps = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = eps
        num = (wrap_rotvec(big + e)[0] - wrap_rotvec(big - e)[0]) / (2 * eps)
        np.testing.assert_allclose(J[:, :, i], num, atol=1e-6)
    assert rotation_angle_between(a, a) == pytest.approx(np.zeros(100), abs=1e-7)


def test_right_jacobians() -> None:
    rng = np.random.default_rng(2)
    W = np.vstack([random_rotvecs(rng, 50, 3.0), [[1e-6, 0, 0], [0, 0, 0]]])
    eps = 1e-6
    for w in W:
        Jr = right_jacobian(w)
        np.testing.assert_allclose(Jr @ right_jacobian_inv(w), np.eye(3), atol=1e-10)
        for i in range(3):
            e = np.zeros(3)
            e[i] = eps
            # Exp(w + d) = Exp(w) Exp(J_r d)  =>  J_r[:, i] = d/d e_i Log(Exp(w)^T Exp(w + e_i))
            num = (so3_log(so3_exp(w).T @ so3_exp(w + e)) - so3_log(so3_exp(w).T @ so3_exp(w - e))) / (2 * eps)
            np.testing.assert_allclose(Jr[:, i], num, atol=1e-6)


@pytest.mark.parametrize("skew", [0.0, 0.5])
def test_projection_matches_opencv_and_gtsam(skew: float) -> None:
    rng = np.random.default_rng(3)
    cam = Camera(
        K=np.array([[380.0, skew, 321.0], [0.0, 378.0, 239.0], [0.0, 0.0, 1.0]]),
        R_cb=so3_exp([0.1, -0.05, 0.02]) @ paper_camera().R_cb,
        t_cb=np.array([0.1, -0.02, 0.05]),
    )
    S = visible_states(rng, 100)
    z, depth = observe(S, cam)
    assert np.all(depth > 0)
    body_P_cam = gtsam.Pose3(gtsam.Rot3(cam.R_cb), cam.t_cb)
    k = cam.K
    cal = gtsam.Cal3_S2(k[0, 0], k[1, 1], k[0, 1], k[0, 2], k[1, 2])
    for s, zi in zip(S, z, strict=True):
        R = so3_exp(s[0:3])
        # OpenCV: p_cam = R_cw p + t_cw
        R_cw = cam.R_cb.T @ R.T
        t_cw = -cam.R_cb.T @ R.T @ s[3:6] - cam.R_cb.T @ cam.t_cb
        if skew == 0.0:  # OpenCV's camera matrix has no skew term
            uv, _ = cv2.projectPoints(s[6:9].reshape(1, 3), cv2.Rodrigues(R_cw)[0], t_cw, k, np.zeros(5))
            np.testing.assert_allclose(zi, uv.ravel(), atol=1e-9)
        world_P_cam = gtsam.Pose3(gtsam.Rot3(R), s[3:6]).compose(body_P_cam)
        g = gtsam.PinholeCameraCal3_S2(world_P_cam, cal).project(s[6:9])
        np.testing.assert_allclose(zi, g, atol=1e-9)


def central_difference(f, s: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(s.shape[-1]):
        e = np.zeros(s.shape[-1])
        e[i] = eps
        cols.append((f(s + e) - f(s - e)) / (2 * eps))
    return np.stack(cols, axis=-1)


def test_transition_jacobian_central_differences() -> None:
    rng = np.random.default_rng(4)
    S = visible_states(rng, 40)
    for s in S:
        u = np.concatenate([random_rotvecs(rng, 1, 1.0)[0], rng.normal(size=3)])
        d = rng.normal(size=3)
        F = transition_jacobian(s, u)
        num = central_difference(lambda x, u=u, d=d: transition(x, u, d), s)
        np.testing.assert_allclose(F, num, atol=1e-6)


def test_observation_jacobian_central_differences() -> None:
    rng = np.random.default_rng(5)
    cam = Camera(K=paper_camera().K, t_cb=np.array([0.05, 0.0, -0.03]))
    S = visible_states(rng, 40)
    for s in S:
        G = observe_jacobian(s, cam)
        num = central_difference(lambda x: observe(x, cam)[0], s)
        scale = max(1.0, np.abs(G).max())
        np.testing.assert_allclose(G / scale, num / scale, atol=1e-6)


def test_receiver_step_is_body_frame_motion() -> None:
    # Looking along +x (omega = 0), a unit step left (body +y) moves +y in the trajectory frame.
    omega, t = receiver_step(np.zeros(3), np.zeros(3), [0, 0, np.pi / 2, 0, 1, 0])
    np.testing.assert_allclose(t, [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(omega, [0, 0, np.pi / 2], atol=1e-15)
    # After the yaw, the same lateral step goes along -x.
    _, t2 = receiver_step(omega, t, [0, 0, 0, 0, 1, 0])
    np.testing.assert_allclose(t2, [-1, 1, 0], atol=1e-12)


def test_waypoint_schedule() -> None:
    assert [waypoint_index(k, 5) for k in range(12)] == [0, 1, 2, 3, 4, 5, 1, 2, 3, 4, 5, 1]
    w = np.arange(2 * 6 * 3, dtype=float).reshape(2, 6, 3) ** 1.5
    np.testing.assert_allclose(sender_displacement(w, 0), w[:, 1] - w[:, 0])
    np.testing.assert_allclose(sender_displacement(w, 5), w[:, 1] - w[:, 5])  # n -> 1 "through 0"
    np.testing.assert_allclose(sender_displacement(w, 6), w[:, 2] - w[:, 1])
    with pytest.raises(ValueError):
        waypoint_index(-1, 5)


def test_visibility_and_cheirality() -> None:
    cam = paper_camera()
    s = np.zeros((3, 9))
    s[0, 6:9] = [4, 0, 0]  # straight ahead
    s[1, 6:9] = [-4, 0, 0]  # behind
    s[2, 6:9] = [1, 3, 0]  # far left, outside the 80 deg FoV
    z, depth = observe(s, cam)
    np.testing.assert_allclose(z[0], [320, 240])
    assert list(cam.inside(z, depth)) == [True, False, False]
    assert depth[1] < 0
