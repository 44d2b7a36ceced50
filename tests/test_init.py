"""Belief initialisation (Sec. IV): PnP + LM on eq. 21, frames, eq. 22 weights, covariance, ambiguity."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators import init as init_mod
from fg_motioncomm.estimators.init import (
    DEFAULT_COV_INFLATION,
    PoseFit,
    body_pose_from_camera_pose,
    camera_pose_from_body_pose,
    fit_pose,
    inflate_covariance,
    initialise_belief,
    noise_sigma,
)
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.geometry import rotation_angle_between, so3_exp, so3_log
from fg_motioncomm.models import Camera, observe, paper_camera
from fg_motioncomm.models.camera import R_CB_FORWARD
from fg_motioncomm.running.model_world import ModelWorld
from fg_motioncomm.scenario import INIT_SIGMA, paper_Q, paper_R, perturbed_start

PAPER = np.asarray(paper_codebook().waypoints, dtype=float)
CAMERA = paper_camera()
R = paper_R()
Q = paper_Q()


def mounted_camera() -> Camera:
    """A camera tilted and offset on the body, so that R_cb and t_cb both matter."""
    tilt = so3_exp([0.03, -0.12, 0.05])
    return Camera(K=CAMERA.K, R_cb=tilt @ R_CB_FORWARD, t_cb=np.array([0.12, -0.04, 0.25]))


def noiseless(waypoints: np.ndarray, r0: np.ndarray, camera: Camera = CAMERA) -> list[np.ndarray]:
    s = np.column_stack([np.tile(r0, (len(waypoints), 1)), waypoints])
    z, depth = observe(s, camera)
    assert np.all(depth > 0.5) and np.all(camera.inside(z, depth))
    return list(z)


def oblique_start(bearing_deg: float = 30.0, distance: float = 4.2) -> np.ndarray:
    """Receiver on the circle about the codebook's centroid at ``bearing_deg`` from -x, facing it."""
    c = PAPER.reshape(-1, 3).mean(axis=0)
    b = math.radians(bearing_deg)
    t = c + np.array([-distance * math.cos(b), -distance * math.sin(b), 0.0])
    return np.concatenate([[0.0, 0.0, b], t])


# --------------------------------------------------------------------------- (a) noiseless recovery


@pytest.mark.parametrize("m", range(PAPER.shape[0]))
@pytest.mark.parametrize("camera", [CAMERA, mounted_camera()], ids=["forward", "mounted"])
def test_noiseless_recovery_paper_codebook(m: int, camera: Camera) -> None:
    rng = np.random.default_rng(100 + m)
    for _ in range(5):
        r0 = perturbed_start(PAPER, rng)
        fit = fit_pose(PAPER[m], noiseless(PAPER[m], r0, camera), camera, R)
        assert fit.method in ("ippe+lm", "ippe-alt+lm")
        assert fit.n_used == 6
        assert np.max(np.abs(fit.omega - r0[:3])) < 1e-6
        assert rotation_angle_between(r0[:3], fit.omega) < 1e-6
        assert np.max(np.abs(fit.t - r0[3:])) < 1e-6
        assert fit.residual_sq < 1e-12


def test_noiseless_recovery_with_missing_observations() -> None:
    rng = np.random.default_rng(7)
    r0 = perturbed_start(PAPER, rng)
    obs: list[np.ndarray | None] = list(noiseless(PAPER[0], r0))
    obs[1] = obs[4] = None
    fit = fit_pose(PAPER[0], obs, CAMERA, R)
    assert fit.n_used == 4
    assert np.max(np.abs(fit.pose - r0)) < 1e-6


# --------------------------------------------------------------------------- (b) frames


@pytest.mark.parametrize("camera", [CAMERA, mounted_camera()], ids=["forward", "mounted"])
def test_opencv_conversion_agrees_with_observe(camera: Camera) -> None:
    """The fitted body pose, converted to OpenCV extrinsics, projects exactly as observe does."""
    rng = np.random.default_rng(3)
    start = perturbed_start(PAPER, rng)
    world = ModelWorld(PAPER, 2, camera=camera, start=start)
    fit = fit_pose(PAPER[2], world.reset(rng), camera, R)
    rvec, tvec = camera_pose_from_body_pose(fit.omega, fit.t, camera)
    img, _ = cv2.projectPoints(PAPER[2].reshape(-1, 1, 3), rvec, tvec, camera.K, np.zeros(5))
    z, _ = observe(np.column_stack([np.tile(fit.pose, (6, 1)), PAPER[2]]), camera)
    assert np.max(np.abs(img.reshape(-1, 2) - z)) < 1e-9
    omega, t = body_pose_from_camera_pose(rvec, tvec, camera)
    assert np.max(np.abs(omega - fit.omega)) < 1e-12
    assert np.max(np.abs(t - fit.t)) < 1e-12


def test_conversion_formulas() -> None:
    """R_cw = R_cb^T Exp(omega)^T and t_cw = -R_cb^T (Exp(omega)^T t + t_cb), round trip at any angle."""
    camera = mounted_camera()
    rng = np.random.default_rng(11)
    for _ in range(20):
        axis = rng.normal(size=3)
        omega = axis / np.linalg.norm(axis) * rng.uniform(0.0, math.pi)
        t = rng.normal(size=3) * 3.0
        rvec, tvec = camera_pose_from_body_pose(omega, t, camera)
        R_cw = so3_exp(rvec)
        assert np.allclose(R_cw, camera.R_cb.T @ so3_exp(omega).T, atol=1e-12)
        p = rng.normal(size=3)
        p_cam = camera.R_cb.T @ (so3_exp(omega).T @ (p - t)) - camera.R_cb.T @ camera.t_cb
        assert np.allclose(R_cw @ p + tvec, p_cam, atol=1e-12)
        omega2, t2 = body_pose_from_camera_pose(rvec, tvec, camera)
        assert rotation_angle_between(omega, omega2) < 1e-10
        assert np.allclose(t2, t, atol=1e-10)


def test_opencv_solution_converted_recovers_the_body_pose() -> None:
    """An independent cv2.solvePnP on noiseless pixels, converted, is the true body pose."""
    camera = mounted_camera()
    r0 = perturbed_start(PAPER, np.random.default_rng(5))
    z = np.array(noiseless(PAPER[0], r0, camera))
    ok, rvec, tvec = cv2.solvePnP(
        PAPER[0].reshape(-1, 1, 3), z.reshape(-1, 1, 2), camera.K, None, flags=cv2.SOLVEPNP_SQPNP
    )
    assert ok
    omega, t = body_pose_from_camera_pose(rvec, tvec, camera)
    assert rotation_angle_between(r0[:3], omega) < 1e-6
    assert np.max(np.abs(t - r0[3:])) < 1e-6


# --------------------------------------------------------------------------- (c) too few observations


def test_three_usable_observations_is_an_input_error() -> None:
    obs: list[np.ndarray | None] = list(noiseless(PAPER[0], oblique_start(0.0)))
    obs[0] = obs[2] = obs[5] = None
    with pytest.raises(InputError, match=r"^init_observations: 3 usable observations, at least 4 are needed") as info:
        fit_pose(PAPER[0], obs, CAMERA, R)
    assert "\n" not in str(info.value)
    with pytest.raises(InputError, match=r"^init_observations: 3 usable observations"):
        initialise_belief(PAPER, obs, CAMERA, R, Q)


def test_four_usable_observations_work() -> None:
    r0 = oblique_start(20.0)
    obs: list[np.ndarray | None] = list(noiseless(PAPER[1], r0))
    obs[0] = obs[3] = None
    fit = fit_pose(PAPER[1], obs, CAMERA, R)
    assert fit.n_used == 4
    assert np.max(np.abs(fit.pose - r0)) < 1e-6
    belief = initialise_belief(PAPER, obs, CAMERA, R, Q)
    assert belief.n_hypotheses == 3


@pytest.mark.parametrize(
    ("obs", "match"),
    [
        ([None] * 6, "0 usable observations"),
        ([np.array([1.0, 2.0])] * 5, "5 entries for 6 waypoints"),
        ([np.array([1.0, np.nan])] + [np.array([1.0, 2.0])] * 5, r"init_observations\[0\]"),
        ([np.array([1.0, 2.0, 3.0])] * 6, r"init_observations\[0\]"),
    ],
)
def test_bad_observations_are_input_errors(obs, match) -> None:
    with pytest.raises(InputError, match=match):
        fit_pose(PAPER[0], obs, CAMERA, R)


def test_degenerate_waypoints_and_cv2_failures_are_input_errors(monkeypatch) -> None:
    line = np.column_stack([np.zeros(6), np.linspace(-1, 1, 6), np.zeros(6)])
    obs = [np.array([320.0 + 10 * i, 240.0]) for i in range(6)]
    with pytest.raises(InputError, match="collinear"):
        fit_pose(line, obs, CAMERA, R)

    def broken(*args, **kwargs):
        raise cv2.error("simulated OpenCV failure")

    monkeypatch.setattr(init_mod.cv2, "solvePnPGeneric", broken)
    good = noiseless(PAPER[0], oblique_start(10.0))
    with pytest.raises(InputError, match="no pose explains the observations"):
        fit_pose(PAPER[0], good, CAMERA, R)


def test_bad_parameters_are_input_errors() -> None:
    obs = noiseless(PAPER[0], oblique_start(10.0))
    with pytest.raises(InputError, match="^R:"):
        fit_pose(PAPER[0], obs, CAMERA, -R)
    with pytest.raises(InputError, match="^cov_inflation:"):
        fit_pose(PAPER[0], obs, CAMERA, R, cov_inflation=0.0)
    with pytest.raises(InputError, match="^waypoints:"):
        fit_pose(PAPER[0, :, :2], obs, CAMERA, R)
    with pytest.raises(InputError, match="^sigma:"):
        initialise_belief(PAPER, obs, CAMERA, R, Q, sigma=0.0)
    with pytest.raises(InputError, match="^Q:"):
        initialise_belief(PAPER, obs, CAMERA, R, Q[:6, :6])


# --------------------------------------------------------------------------- (d) eq. 22 weights and the prior


def test_weights_follow_eq22_and_prior_layout() -> None:
    rng = np.random.default_rng(21)
    world = ModelWorld(PAPER, 1, start=oblique_start(-15.0))
    obs = world.reset(rng)
    fits = [fit_pose(PAPER[m], obs, CAMERA, R, sender_cov=Q[6:9, 6:9]) for m in range(3)]
    for sigma in (7.0, INIT_SIGMA):
        belief = initialise_belief(PAPER, obs, CAMERA, R, Q, sigma=sigma)
        assert belief.k == 0
        assert abs(np.logaddexp.reduce(belief.log_weights)) < 1e-12
        for a in range(3):
            for b in range(3):
                expected = -(fits[a].residual_sq - fits[b].residual_sq) / (2.0 * sigma**2)
                assert abs((belief.log_weights[a] - belief.log_weights[b]) - expected) < 1e-12
    # sigma = 7 px makes the residual differences visible: the fits differ in quality
    assert np.ptp([f.residual_sq for f in fits]) > 10.0
    for m, fit in enumerate(fits):
        assert np.array_equal(belief.mean[m], np.concatenate([fit.omega, fit.t, PAPER[m, 0]]))
        assert np.allclose(belief.cov[m, :6, :6], fit.cov)
        assert np.array_equal(belief.cov[m, 6:, 6:], Q[6:, 6:])
        assert not np.any(belief.cov[m, :6, 6:])


# --------------------------------------------------------------------------- (e) non-planar codebooks


def test_non_planar_codebook_noiseless_recovery() -> None:
    rng = np.random.default_rng(31)
    w0 = np.array([0.0, 0.0, 1.0])
    W = np.concatenate([np.tile(w0, (3, 1, 1)), rng.uniform(-0.8, 0.8, size=(3, 6, 3))], axis=1)
    for m in range(3):
        r0 = perturbed_start(W, rng)
        fit = fit_pose(W[m], noiseless(W[m], r0), CAMERA, R)
        assert fit.method == "sqpnp+lm"
        assert fit.n_used == 7
        assert np.max(np.abs(fit.omega - r0[:3])) < 1e-6
        assert np.max(np.abs(fit.t - r0[3:])) < 1e-6
    belief = initialise_belief(W, noiseless(W[0], r0 := perturbed_start(W, rng)), CAMERA, R, Q)
    assert np.max(np.abs(belief.mean[0, :6] - r0)) < 1e-6
    assert belief.map_index == 0


# --------------------------------------------------------------------------- (f) covariance


def _numeric_jacobian(pose: np.ndarray, waypoints: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    def h(p):
        return observe(np.column_stack([np.tile(p, (len(waypoints), 1)), waypoints]), CAMERA)[0].reshape(-1)

    J = np.empty((2 * len(waypoints), 6))
    for i in range(6):
        d = np.zeros(6)
        d[i] = eps
        J[:, i] = (h(pose + d) - h(pose - d)) / (2 * eps)
    return J


def test_covariance_spd_symmetric_and_gauss_newton() -> None:
    rng = np.random.default_rng(41)
    for m in range(3):
        world = ModelWorld(PAPER, m)
        obs = world.reset(rng)
        raw = fit_pose(PAPER[m], obs, CAMERA, R, cov_inflation=1.0, attitude_std_floor=0.0)
        J = _numeric_jacobian(raw.pose, PAPER[m])
        gn = np.linalg.inv(J.T @ np.kron(np.eye(6), np.linalg.inv(R)) @ J)
        assert np.allclose(raw.cov, gn, rtol=1e-5, atol=0.0)
        fit = fit_pose(PAPER[m], obs, CAMERA, R)
        assert np.allclose(fit.cov, DEFAULT_COV_INFLATION * raw.cov, rtol=1e-12, atol=0.0)
        for cov in (raw.cov, fit.cov):
            assert np.array_equal(cov, cov.T)
            assert np.linalg.eigvalsh(cov)[0] > 0.0
        belief = initialise_belief(PAPER, obs, CAMERA, R, Q)
        for C in belief.cov:
            assert np.array_equal(C, C.T)
            np.linalg.cholesky(C)


def test_attitude_floor_and_inflation() -> None:
    rng = np.random.default_rng(43)
    A = rng.normal(size=(6, 6))
    cov = A @ A.T * 1e-4
    out = inflate_covariance(cov, 4.0, 0.05)
    assert np.allclose(out[3:, 3:], 4.0 * cov[3:, 3:])
    assert np.allclose(out[:3, 3:], 4.0 * cov[:3, 3:])
    # every attitude direction has at least the floor: the conditional attitude cov >= f^2 I
    cond = out[:3, :3] - out[:3, 3:] @ np.linalg.solve(out[3:, 3:], out[3:, :3])
    assert np.linalg.eigvalsh(cond)[0] >= 0.05**2 * (1 - 1e-9)
    with pytest.raises(InputError, match="attitude_std_floor"):
        inflate_covariance(cov, 1.0, -1.0)


def test_posefit_is_read_only() -> None:
    fit = fit_pose(PAPER[0], noiseless(PAPER[0], oblique_start(5.0)), CAMERA, R)
    assert isinstance(fit, PoseFit)
    with pytest.raises(ValueError, match="read-only"):
        fit.omega[0] = 1.0


# --------------------------------------------------------------------------- IPPE's two candidates


def test_ippe_mirror_candidate_is_refined_and_the_lower_residual_kept(monkeypatch) -> None:
    """If IPPE listed the mirror pose first, the refinement of both would still pick the truth.

    At 45 deg off the normal the mirror pose is a separate local minimum of eq. 21 (residual ~600
    px^2 for noiseless pixels), so refining only the first candidate would return it.
    """
    r0 = oblique_start(45.0)
    obs = noiseless(PAPER[0], r0)
    original = init_mod.cv2.solvePnPGeneric

    def swapped(*args, **kwargs):
        n, rvecs, tvecs, err = original(*args, **kwargs)
        return n, rvecs[::-1], tvecs[::-1], err[::-1]

    name, candidates = init_mod._linear_candidates(PAPER[0], np.array(obs), CAMERA)
    mirror = init_mod._levenberg_marquardt(
        *body_pose_from_camera_pose(*candidates[1], CAMERA), PAPER[0], np.array(obs), CAMERA
    )
    assert name == "ippe" and mirror[2] > 100.0  # the second candidate alone ends in the mirror minimum
    monkeypatch.setattr(init_mod.cv2, "solvePnPGeneric", swapped)
    fit = fit_pose(PAPER[0], obs, CAMERA, R)
    assert fit.method == "ippe-alt+lm"
    assert np.max(np.abs(fit.pose - r0)) < 1e-6


# --------------------------------------------------------------------------- (g) ambiguity of the paper codebook


def test_oblique_view_gives_an_ambiguous_paper_prior() -> None:
    """With the paper's sigma = 100 px, from 30 deg off the plane's normal no paper class gets more than 0.8."""
    start = oblique_start(30.0)
    for m in range(3):
        world = ModelWorld(PAPER, m, start=start)
        obs = world.reset(np.random.default_rng(2024 + m))
        belief = initialise_belief(PAPER, obs, CAMERA, R, Q, sigma=INIT_SIGMA)
        assert np.max(belief.weights) <= 0.8, (m, belief.weights)


def test_ambiguity_of_the_paper_prior_holds_for_most_seeded_starts() -> None:
    ambiguous = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        world = ModelWorld(PAPER, seed % 3)
        belief = initialise_belief(PAPER, world.reset(rng), CAMERA, R, Q, sigma=INIT_SIGMA)
        ambiguous += bool(np.max(belief.weights) <= 0.8)
    assert ambiguous > 10


def test_a_small_sigma_is_decisive_where_the_papers_is_not() -> None:
    """Control for the ambiguity tests: they can fail. With sigma of the order of the pixel noise, eq. 22
    separates the classes from a frontal view; with sigma = 100 px the same data stay ambiguous."""
    world = ModelWorld(PAPER, 0, start=oblique_start(0.0))
    obs = world.reset(np.random.default_rng(8))
    sharp = initialise_belief(PAPER, obs, CAMERA, R, Q, sigma=math.sqrt(R[0, 0]))
    flat = initialise_belief(PAPER, obs, CAMERA, R, Q, sigma=INIT_SIGMA)
    assert np.max(sharp.weights) > 0.8
    assert np.max(flat.weights) <= 0.8


def test_noise_sigma_is_the_pixel_noise_without_sender_or_hold_errors() -> None:
    """tr((I - P) r I) = r (2N - 6): with R = r I alone, eq. 22's sigma^2 is r, whatever the pose."""
    rng = np.random.default_rng(5)
    for r in (4.0, 10.0):
        world = ModelWorld(PAPER, 1)
        obs = world.reset(rng)
        fits = [fit_pose(PAPER[m], obs, CAMERA, r * np.eye(2)) for m in range(3)]
        for f in fits:
            assert abs(f.residual_expected - r * (2 * f.n_used - 6)) < 1e-9 * r
        assert abs(noise_sigma(fits) - math.sqrt(r)) < 1e-9


def test_noise_sigma_prior_is_calibrated_and_the_papers_is_not() -> None:
    """Over seeded starts of the model world (sender noise included), the true class's residual is
    what ``residual_expected`` predicts (median ratio near 1; without the sender's error it would be
    about 1.8), and the prior's P(MAP) matches how often its MAP class is right to within 0.12 with
    the default sigma, while the paper's sigma = 100 px puts P(MAP) near 1/3 for a MAP right far more
    often."""
    rng = np.random.default_rng(2026)
    ratio, right, p_map, p_map_paper = [], [], [], []
    for e in range(120):
        m = e % 3
        world = ModelWorld(PAPER, m)
        obs = world.reset(rng)
        fit = fit_pose(PAPER[m], obs, CAMERA, R, sender_cov=Q[6:9, 6:9])
        ratio.append(fit.residual_sq / fit.residual_expected)
        belief = initialise_belief(PAPER, obs, CAMERA, R, Q)
        right.append(belief.map_index == m)
        p_map.append(np.max(belief.weights))
        p_map_paper.append(np.max(initialise_belief(PAPER, obs, CAMERA, R, Q, sigma=INIT_SIGMA).weights))
    assert 0.8 < np.median(ratio) < 1.3
    assert abs(np.mean(p_map) - np.mean(right)) < 0.12
    assert np.mean(right) - np.mean(p_map_paper) > 0.3


def test_noisy_fit_is_close_to_the_truth() -> None:
    """A sanity bound on the noisy fit from a frontal view (median errors are in docs/initialisation.md)."""
    rng = np.random.default_rng(12)
    errs = []
    for _ in range(10):
        start = oblique_start(0.0)
        world = ModelWorld(PAPER, 0, start=start)
        fit = fit_pose(PAPER[0], world.reset(rng), CAMERA, R)
        errs.append(np.linalg.norm(so3_log(so3_exp(start[:3]).T @ so3_exp(fit.omega))))
    assert np.median(errs) < math.radians(25.0)


def test_the_pose_covariance_counts_the_senders_error_at_its_waypoints() -> None:
    """Monte Carlo at a near-linear noise level: with ``sender_cov`` the first-order covariance matches
    the spread of the fits over repeated stationary executions; with ``R`` alone it is far too small."""
    rng = np.random.default_rng(5)
    r0 = oblique_start(-20.0)
    Rs, Sx = np.diag([0.1, 0.1]), np.diag([1e-5, 4e-5, 4e-5])  # 0.3 px; 3-6 mm of sender error
    w = PAPER[2]
    poses = []
    for _ in range(300):
        obs = []
        for j in range(w.shape[0]):
            x = w[j] + rng.multivariate_normal(np.zeros(3), Sx)
            z, _ = observe(np.concatenate([r0, x]), CAMERA)
            obs.append(z + rng.multivariate_normal(np.zeros(2), Rs))
        fit = fit_pose(w, obs, CAMERA, Rs, cov_inflation=1.0)
        poses.append(fit.pose)
    empirical = np.cov(np.array(poses).T)
    clean = [observe(np.concatenate([r0, x]), CAMERA)[0] for x in w]
    with_sender = fit_pose(w, clean, CAMERA, Rs, cov_inflation=1.0, sender_cov=Sx).cov
    without = fit_pose(w, clean, CAMERA, Rs, cov_inflation=1.0).cov
    # the NEES-like ratio tr(P^-1 C) / 6 is 1 for a covariance that matches the spread
    ratio = np.trace(np.linalg.solve(with_sender, empirical)) / 6.0
    assert 0.8 < ratio < 1.25, ratio
    assert np.trace(np.linalg.solve(without, empirical)) / 6.0 > 2.0


def test_a_bad_sender_covariance_is_refused() -> None:
    obs = ModelWorld(PAPER, 0, start=oblique_start(-15.0)).reset(np.random.default_rng(0))
    with pytest.raises(InputError, match="^sender_cov: expected a finite positive semi-definite 3x3"):
        fit_pose(PAPER[0], obs, CAMERA, R, sender_cov=-np.eye(3))


def _hovering_views(rng: np.random.Generator, walk: np.ndarray, jitter: np.ndarray, R: np.ndarray):
    """One stationary execution of class 0 seen by a receiver that drifts and jitters while it holds.

    Returns the true pose at k = 0 (6,) and the n + 1 pixels: view j is n + 1 - j periods of the
    walk before k = 0, and every capture (the views' and k = 0's) has its own jitter.
    """
    cb = paper_codebook()
    W = np.asarray(cb.waypoints)[0]
    n1 = W.shape[0]
    base = np.array([0.0, 0.0, 0.3, -3.6, -1.5, 0.2])
    steps = rng.multivariate_normal(np.zeros(6), walk, size=n1)  # the periods after each view
    jit = rng.multivariate_normal(np.zeros(6), jitter, size=n1 + 1)  # views 0..n, then k = 0
    p0 = base + jit[n1]
    views = []
    for j in range(n1):
        p = base + jit[j] - steps[j:].sum(axis=0)
        z, _ = observe(np.concatenate([p, W[j]]), paper_camera())
        views.append(z + rng.multivariate_normal(np.zeros(2), R))
    return cb, p0, views


def test_the_hold_noise_makes_the_pose_covariance_consistent_with_a_hovering_receiver() -> None:
    """NEES of the eq. 21 fit against the pose at k = 0, over 300 hovering stationary executions.

    The receiver walks (yaw 0.44 deg, 1.3 cm a period) and jitters (roll and pitch 0.4 deg,
    height 1 cm a capture) while it holds, against 0.7 px of pixel noise. With ``hold_cov =
    (walk, jitter)`` the raw Gauss-Newton covariance (no inflation) must be consistent (median
    NEES near chi2(6)'s 5.35); without it, the paper's stationary assumption, it is far too
    confident. The sandwich is first order: at the physics world's 10 x larger drift the fit
    itself is biased (the planar shape's depth valley) and the NEES median is 10 (docs/sim.md).
    """
    rng = np.random.default_rng(11)
    walk = np.diag([0.0, 0.0, 6e-5, 1.6e-4, 1.6e-4, 0.0])
    jitter = np.diag([5e-5, 5e-5, 0.0, 0.0, 0.0, 9e-5])
    R = np.diag([0.5, 0.5])
    with_hold, without = [], []
    for _ in range(300):
        cb, p0, views = _hovering_views(rng, walk, jitter, R)
        W = np.asarray(cb.waypoints)[0]
        for store, hold in ((with_hold, np.stack([walk, jitter])), (without, None)):
            fit = fit_pose(W, views, paper_camera(), R, cov_inflation=1.0, attitude_std_floor=0.0, hold_cov=hold)
            e = np.concatenate([fit.omega - p0[:3], fit.t - p0[3:]])  # small angles: additive as in Q
            store.append(float(e @ np.linalg.solve(fit.cov, e)))
    assert 4.3 < np.median(with_hold) < 6.5, np.median(with_hold)  # chi2(6): 5.35
    assert np.median(without) > 20.0, np.median(without)


def test_a_walk_alone_is_one_matrix_and_a_bad_hold_noise_is_refused() -> None:
    cb = paper_codebook()
    rng = np.random.default_rng(3)
    walk = np.diag([0.0, 0.0, 6e-4, 1.6e-3, 1.6e-3, 0.0])
    _, _, views = _hovering_views(rng, walk, np.zeros((6, 6)), np.eye(2))
    W = np.asarray(cb.waypoints)[0]
    one = fit_pose(W, views, paper_camera(), np.eye(2), hold_cov=walk)
    two = fit_pose(W, views, paper_camera(), np.eye(2), hold_cov=np.stack([walk, np.zeros((6, 6))]))
    np.testing.assert_array_equal(one.cov, two.cov)
    bigger = fit_pose(W, views, paper_camera(), np.eye(2), hold_cov=2.0 * walk)
    assert np.all(np.linalg.eigvalsh(bigger.cov - one.cov) > -1e-12)  # more drift, never more confidence
    with pytest.raises(InputError, match="hold_cov.jitter: must be positive semi-definite"):
        fit_pose(W, views, paper_camera(), np.eye(2), hold_cov=np.stack([walk, -np.eye(6)]))
    with pytest.raises(InputError, match=r"hold_cov: expected \(walk, jitter\)"):
        fit_pose(W, views, paper_camera(), np.eye(2), hold_cov=np.zeros((3, 3)))


def test_chi2_quantile_of_the_false_detection_gate_is_exact_for_even_dof() -> None:
    # table values of the chi-square quantiles
    assert init_mod._chi2_quantile(0.999, 6) == pytest.approx(22.458, abs=1e-3)
    assert init_mod._chi2_quantile(0.95, 2) == pytest.approx(5.991, abs=1e-3)
    assert init_mod._chi2_quantile(0.999, 10) == pytest.approx(29.588, abs=1e-3)


@pytest.mark.parametrize("codebook", ["paper", "separable"])
def test_a_false_detection_in_the_stationary_execution_is_found_and_left_out(codebook: str) -> None:
    """A view far from where any class's sender could be is clutter; a view one class explains is not."""
    from fg_motioncomm.estimators.init import find_false_detection
    from fg_motioncomm.formats.codebook import load_codebook

    cb = load_codebook(codebook)
    W = np.asarray(cb.waypoints)
    Q, R, cam = paper_Q(), paper_R(), paper_camera()
    for e in range(8):
        world = ModelWorld(W, e % cb.M)
        obs = world.reset(np.random.default_rng(100 + e))
        assert find_false_detection(W, obs, cam, R, Q[6:9, 6:9]) is None  # clean: every view is evidence
        j = 1 + e % (len(obs) - 1)
        bad = list(obs)
        bad[j] = np.array([cam.width - 1.0, cam.height - 1.0]) - np.asarray(obs[j]) * 0.5  # far off, still in the image
        assert find_false_detection(W, bad, cam, R, Q[6:9, 6:9]) == j
        without = [None if i == j else z for i, z in enumerate(bad)]
        kept = initialise_belief(W, bad, cam, R, Q, modes=1)
        dropped = initialise_belief(W, without, cam, R, Q, modes=1)
        np.testing.assert_allclose(kept.weights, dropped.weights, atol=1e-12)  # as if the view were missing
        # several modes: a mixture over which views are false, holding the start without this one
        kept = initialise_belief(W, bad, cam, R, Q, modes=4)
        dropped = initialise_belief(W, without, cam, R, Q, modes=4)
        assert np.min(np.abs(kept.mean - dropped.mean[dropped.map_component]).max(axis=1)) < 1e-9
        raw = initialise_belief(W, bad, cam, R, Q, modes=4, reject_false_detection=False)
        same = raw.n_hypotheses == kept.n_hypotheses and np.allclose(raw.mean, kept.mean, atol=1e-3)
        assert not same  # the false detection would have bent the poses


def test_views_that_stay_at_one_place_are_refused_and_a_true_execution_is_not() -> None:
    """A detector following a static thing of the scene gives views that a far pose 'explains'.

    Eq. 21 fits six detections drifting within ~30 px by putting the receiver 20-40 m away, and the
    prior is then confidently wrong (the physics world's episodes that start so). Such views are
    refused by their span; the stationary executions of the scenario's start region are not.
    """
    cb = paper_codebook()
    W = np.asarray(cb.waypoints)
    Q, R, cam = paper_Q(), paper_R(), paper_camera()
    rng = np.random.default_rng(7)
    static = [np.array([60.0, 280.0]) + rng.normal(0.0, 6.0, 2) for _ in range(W.shape[1])]
    with pytest.raises(InputError, match=r"init_observations: the 6 observed views stay within \d+ px of one another"):
        initialise_belief(W, static, cam, R, Q, modes=2)
    far = initialise_belief(W, static, cam, R, Q, modes=2, min_span_px=0.0)  # what the rule prevents
    assert np.min(np.linalg.norm(far.mean[:, 3:6] - far.mean[:, 6:9], axis=1)) > 12.0
    for e in range(6):
        obs = ModelWorld(W, e % cb.M).reset(np.random.default_rng(200 + e))
        b = initialise_belief(W, obs, cam, R, Q, modes=2)
        assert b.n_hypotheses >= cb.M
    with pytest.raises(InputError, match="min_span_px: expected a number >= 0"):
        initialise_belief(W, static, cam, R, Q, min_span_px=float("nan"))


@pytest.mark.parametrize("codebook", ["paper", "separable"])
def test_two_false_detections_leave_a_prior_that_holds_the_truth(codebook: str) -> None:
    """Two views replaced by clutter anywhere in the image: the start is a mixture over which views
    are false (up to MAX_FALSE_DETECTIONS), and a component of the true class holds the true pose.

    Without it (one view left out at most) these starts fail to initialise or put the truth
    thousands of NEES units away from every component, often with the wrong class certain.
    """
    from fg_motioncomm.formats.codebook import load_codebook

    cb = load_codebook(codebook)
    W = np.asarray(cb.waypoints)
    Q, R, cam = paper_Q(), paper_R(), paper_camera()
    nees_true = []
    for e in range(12):
        world = ModelWorld(W, e % cb.M)
        obs = world.reset(np.random.default_rng(300 + e))
        x = world.true_state()
        rng = np.random.default_rng(e)
        bad = list(obs)
        for j in rng.choice(np.arange(1, len(obs)), 2, replace=False):
            bad[j] = np.array([rng.uniform(0, cam.width), rng.uniform(0, cam.height)])
        b = initialise_belief(W, bad, cam, R, Q, modes=4)
        own = [i for i in range(b.n_hypotheses) if b.classes[i] == e % cb.M]
        nees_true.append(min(float((x[:6] - b.mean[i, :6]) @ np.linalg.solve(b.cov[i, :6, :6], x[:6] - b.mean[i, :6]))
                             for i in own))  # fmt: skip
        try:
            raw = initialise_belief(W, bad, cam, R, Q, modes=4, reject_false_detection=False)
        except InputError:
            continue  # no class fits all six views
        assert min(float((x[:6] - mu[:6]) @ np.linalg.solve(P[:6, :6], x[:6] - mu[:6]))
                   for mu, P in zip(raw.mean, raw.cov, strict=True)) > 1000.0  # fmt: skip
    assert np.median(nees_true) < 16.8 and max(nees_true) < 100.0  # chi2(6) 99 %: 16.8


def test_more_false_detections_than_can_be_left_out_are_refused() -> None:
    """Three of six views on one object in a corner: no pose explains the views even leaving out
    two of them, and a prior from bent fits would be a confident wrong one; the views are refused."""
    cb = paper_codebook()
    W = np.asarray(cb.waypoints)
    Q, R, cam = paper_Q(), paper_R(), paper_camera()
    for e in range(6):
        obs = ModelWorld(W, e % cb.M).reset(np.random.default_rng(400 + e))
        rng = np.random.default_rng(e)
        bad = list(obs)
        for j in (1, 3, 5):
            bad[j] = np.array([12.0, 465.0]) + rng.normal(0.0, 3.0, 2)
        with pytest.raises(InputError, match="no pose explains them under the declared noise, even with 2 of them"):
            initialise_belief(W, bad, cam, R, Q, modes=4)
        initialise_belief(W, obs, cam, R, Q, modes=4)  # the same start without the object
