"""GTSAM factors and chart maps: custom vs built-in projection, tangent mappings, Jacobian guard."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import gtsam
import numpy as np
import pytest

from fg_motioncomm.estimators.factors import (
    motion_noise_covariance,
    paper_motion_factor,
    paper_motion_linear_factor,
    paper_prior_factor,
    params_from_pose3,
    params_from_tangent,
    pose3_from_params,
    projection_custom_factor,
    projection_factor,
    rotvec_near,
    tangent_from_params,
)
from fg_motioncomm.geometry import right_jacobian, right_jacobian_inv, so3_exp
from fg_motioncomm.models import Camera, observe, paper_camera
from fg_motioncomm.models.receiver import receiver_step
from fg_motioncomm.scenario import paper_Q

P, X = gtsam.symbol("p", 0), gtsam.symbol("x", 0)


def random_visible(rng: np.random.Generator, camera: Camera) -> tuple[np.ndarray, gtsam.Values]:
    omega = rng.normal(size=3) * 0.6
    t = rng.normal(size=3)
    R = so3_exp(omega)
    x = t + R[:, 0] * rng.uniform(2, 6) + R[:, 1] * rng.uniform(-0.5, 0.5) + R[:, 2] * rng.uniform(-0.4, 0.4)
    values = gtsam.Values()
    values.insert(P, pose3_from_params(omega, t))
    values.insert(X, x)
    return np.concatenate([omega, t, x]), values


@pytest.mark.parametrize("seed", range(10))
def test_custom_projection_factor_equals_builtin(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cam = Camera(
        K=np.array([[381.0, 0.3 * (seed % 2), 322.0], [0.0, 379.0, 238.0], [0.0, 0.0, 1.0]]),
        R_cb=so3_exp(rng.normal(size=3) * 0.05) @ paper_camera().R_cb,
        t_cb=rng.normal(size=3) * 0.05,
    )
    s, values = random_visible(rng, cam)
    z = observe(s, cam)[0] + rng.normal(size=2) * 3
    unit = gtsam.noiseModel.Unit.Create(2)
    builtin = projection_factor(z, unit, P, X, cam)
    custom = projection_custom_factor(z, unit, P, X, cam)
    e_b, e_c = builtin.unwhitenedError(values), custom.unwhitenedError(values)
    np.testing.assert_allclose(e_c, e_b, atol=1e-9, rtol=0)
    np.testing.assert_allclose(e_c, observe(s, cam)[0] - z, atol=1e-9)  # error = h(s) - z, eqs. 6-10
    A_b, b_b = builtin.linearize(values).jacobian()
    A_c, b_c = custom.linearize(values).jacobian()
    np.testing.assert_allclose(A_c, A_b, atol=1e-9, rtol=0)
    np.testing.assert_allclose(b_c, b_b, atol=1e-9, rtol=0)


def test_chart_maps() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        w = rng.normal(size=3)
        np.testing.assert_allclose(gtsam.Rot3.ExpmapDerivative(w), right_jacobian(w), atol=1e-12)
        np.testing.assert_allclose(gtsam.Rot3.LogmapDerivative(w), right_jacobian_inv(w), atol=1e-10)
        np.testing.assert_allclose(tangent_from_params(w) @ params_from_tangent(w), np.eye(9), atol=1e-10)
        t = rng.normal(size=3)
        om, tt = params_from_pose3(pose3_from_params(w / np.linalg.norm(w) * 2.0, t))
        np.testing.assert_allclose(so3_exp(om), so3_exp(w / np.linalg.norm(w) * 2.0), atol=1e-12)
        np.testing.assert_allclose(tt, t)
        # first-order: perturbing (omega, t) by d gives the Pose3 tangent T d
        d = rng.normal(size=6) * 1e-6
        xi = pose3_from_params(w, t).localCoordinates(pose3_from_params(w + d[:3], t + d[3:]))
        np.testing.assert_allclose(xi, tangent_from_params(w)[:6, :6] @ d, atol=1e-11)


def test_motion_noise_mapping_by_sampling() -> None:
    """Additive (omega, t) noise after a control step, seen in the BetweenFactorPose3 error."""
    rng = np.random.default_rng(2)
    Q = paper_Q() * 0.01  # small enough for the first-order mapping to be exact to ~1 %
    omega, t = np.array([0.1, -0.2, 0.7]), np.array([-4.0, 0.3, 0.2])
    u = np.array([0.0, 0.0, 0.4, 0.0, 0.8, 0.0])
    w1, t1 = receiver_step(omega, t, u)
    nominal = pose3_from_params(w1, t1)
    n = rng.multivariate_normal(np.zeros(6), Q[:6, :6], size=20000)
    xi = np.array([nominal.localCoordinates(pose3_from_params(w1 + e[:3], t1 + e[3:])) for e in n])
    C = motion_noise_covariance(Q, w1)
    emp = np.cov(xi.T)
    scale = np.sqrt(np.outer(np.diag(C), np.diag(C)))
    assert np.abs(emp - C).max() / scale.max() < 0.05
    np.testing.assert_allclose(np.diag(emp), np.diag(C), rtol=0.05)


def test_custom_factor_refuses_bad_measurement() -> None:
    with pytest.raises(ValueError, match="z"):
        projection_custom_factor([1.0, float("nan")], gtsam.noiseModel.Unit.Create(2), P, X, paper_camera())


def _numeric_jacobians(factor: gtsam.CustomFactor, values: gtsam.Values, h: float = 1e-6) -> list[np.ndarray]:
    """Central differences of the unwhitened error along each key's tangent (retract)."""
    blocks = []
    for key in factor.keys():
        is_pose = gtsam.Symbol(key).chr() == ord("p")
        dim = 6 if is_pose else 3
        cols = []
        for i in range(dim):
            e = np.zeros(dim)
            e[i] = h
            errs = []
            for sign in (1.0, -1.0):
                v = gtsam.Values(values)
                if is_pose:
                    v.update(key, values.atPose3(key).retract(sign * e))
                else:
                    v.update(key, values.atPoint3(key) + sign * e)
                errs.append(factor.unwhitenedError(v))
            cols.append((errs[0] - errs[1]) / (2 * h))
        blocks.append(np.array(cols).T)
    return blocks


def _analytic_jacobians(factor: gtsam.CustomFactor, values: gtsam.Values, cov: np.ndarray) -> list[np.ndarray]:
    """Unwhitened Jacobian blocks of a factor with Gaussian noise ``cov`` (undo GTSAM's whitening)."""
    A, _ = factor.linearize(values).jacobian()
    H = np.linalg.solve(gtsam.noiseModel.Gaussian.Covariance(cov).R(), A)  # GTSAM whitens: A = R H
    dims = [6 if gtsam.Symbol(k).chr() == ord("p") else 3 for k in factor.keys()]
    return np.split(H, np.cumsum(dims)[:-1], axis=1)


def test_paper_prior_factor_is_the_papers_gaussian() -> None:
    rng = np.random.default_rng(5)
    mean = np.concatenate([[0.2, -0.1, 0.9], rng.normal(size=3), rng.normal(size=3) + [4, 0, 0]])
    X = rng.normal(size=(9, 9))
    cov = X @ X.T * 0.05 + 0.01 * np.eye(9)
    f = paper_prior_factor(mean, cov, P, X0 := gtsam.symbol("x", 0))
    s = mean + rng.normal(size=9) * 0.2
    v = gtsam.Values()
    v.insert(P, pose3_from_params(s[0:3], s[3:6]))
    v.insert(X0, s[6:9])
    np.testing.assert_allclose(f.unwhitenedError(v), s - mean, atol=1e-12)  # additive (omega, t, x)
    for Hn, Ha in zip(_numeric_jacobians(f, v), _analytic_jacobians(f, v, cov), strict=True):
        np.testing.assert_allclose(Ha, Hn, atol=1e-6)
    # linearised at its mean it is the tangent prior T Sigma T^T (what joint_prior_factor builds)
    v0 = gtsam.Values()
    v0.insert(P, pose3_from_params(mean[0:3], mean[3:6]))
    v0.insert(X0, mean[6:9])
    A, _ = f.linearize(v0).jacobian()
    T = tangent_from_params(mean[0:3])
    np.testing.assert_allclose(np.linalg.inv(A.T @ A), T @ cov @ T.T, rtol=1e-9, atol=1e-12)


def test_paper_motion_factor_is_eqs_2_and_5_with_additive_noise() -> None:
    rng = np.random.default_rng(6)
    Q6 = paper_Q()[0:6, 0:6]
    noise = gtsam.noiseModel.Gaussian.Covariance(Q6)
    P1 = gtsam.symbol("p", 1)
    for omega in (np.array([0.1, -0.3, 0.8]), np.array([0.0, 0.05, 3.1])):  # the second wraps past pi
        t = rng.normal(size=3)
        u = np.array([0.0, 0.0, 0.3, 0.0, 0.7, 0.05])
        f = paper_motion_factor(u, noise, P, P1)
        w1, t1 = receiver_step(omega, t, u)
        v = gtsam.Values()
        v.insert(P, pose3_from_params(omega, t))
        v.insert(P1, pose3_from_params(w1, t1))
        np.testing.assert_allclose(f.unwhitenedError(v), np.zeros(6), atol=1e-12)  # noise-free step
        n = rng.normal(size=6) * np.array([0.03, 0.03, 0.1, 0.2, 0.2, 0.03])
        v.update(P1, pose3_from_params(w1 + n[0:3], t1 + n[3:6]))
        np.testing.assert_allclose(f.unwhitenedError(v), n, atol=1e-10)  # the paper's additive noise
        for Hn, Ha in zip(_numeric_jacobians(f, v), _analytic_jacobians(f, v, Q6), strict=True):
            np.testing.assert_allclose(Ha, Hn, atol=1e-5)
        # the compiled, linearised-once form is the same linear factor at its linearisation point
        W = np.linalg.inv(np.linalg.cholesky(Q6))
        lin = paper_motion_linear_factor(u, v.atPose3(P), v.atPose3(P1), W, P, P1)
        A_c, b_c = f.linearize(v).jacobian()
        A_l, b_l = lin.linearize(v).jacobian()
        np.testing.assert_allclose(A_l.T @ A_l, A_c.T @ A_c, atol=1e-9)
        np.testing.assert_allclose(A_l.T @ b_l, A_c.T @ b_c, atol=1e-9)


def test_rotvec_near_picks_the_continuous_representative() -> None:
    w = np.array([0.0, 0.0, np.pi - 0.01])
    ref = np.array([0.0, 0.0, -(np.pi - 0.02)])  # the same axis, just across the wrap
    alt = rotvec_near(w, ref)
    np.testing.assert_allclose(so3_exp(alt), so3_exp(w), atol=1e-12)
    assert np.linalg.norm(alt - ref) < 0.05
    np.testing.assert_array_equal(rotvec_near(w, w), w)


_BREAK = {
    "projection": (
        "projection_error_and_jacobians",
        "lambda *a: (lambda e, Hp, Hx: (e, Hp[:, :5], Hx))(*real(*a))",
        "f.projection_custom_factor([320.0, 240.0], gtsam.noiseModel.Unit.Create(2), P, X, paper_camera())",
        "((2, 5), (2, 3))",
    ),
    "motion": (
        "paper_motion_error_and_jacobians",
        "lambda *a: (lambda e, H0, H1: (e, H0, H1[:, :5]))(*real(*a))",
        "f.paper_motion_factor(np.zeros(6), gtsam.noiseModel.Unit.Create(6), P, P1)",
        "((6, 6), (6, 5))",
    ),
    "prior": (
        "paper_prior_error_and_jacobians",
        "lambda *a: (lambda e, Hp, Hx: (e, Hp, Hx.T))(*real(*a))",
        "f.paper_prior_factor(np.zeros(9), np.eye(9), P, X)",
        "((9, 6), (3, 9))",
    ),
}


@pytest.mark.parametrize("which", sorted(_BREAK))
def test_wrongly_shaped_jacobian_raises_instead_of_crashing(which: str) -> None:
    """A bad Jacobian from any of our callbacks surfaces as a Python error, never a segfault."""
    name, broken, make, shape = _BREAK[which]
    code = textwrap.dedent(
        f"""
        import gtsam, numpy as np
        import fg_motioncomm.estimators.factors as f
        from fg_motioncomm.models import paper_camera
        real = f.{name}
        f.{name} = {broken}
        P, P1, X = gtsam.symbol("p", 0), gtsam.symbol("p", 1), gtsam.symbol("x", 0)
        v = gtsam.Values(); v.insert(P, gtsam.Pose3()); v.insert(P1, gtsam.Pose3())
        v.insert(X, np.array([4.0, 0.1, 0.2]))
        fac = {make}
        try:
            fac.linearize(v)
        except RuntimeError as err:
            print("raised:", "have shapes {shape}" in str(err))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr  # a segfault would give -11
    assert "raised: True" in out.stdout
