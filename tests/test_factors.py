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
    params_from_pose3,
    params_from_tangent,
    pose3_from_params,
    projection_custom_factor,
    projection_factor,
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


def test_wrongly_shaped_jacobian_raises_instead_of_crashing() -> None:
    """A bad Jacobian from our callback must surface as a Python error, never a segfault."""
    code = textwrap.dedent(
        """
        import gtsam, numpy as np
        import fg_motioncomm.estimators.factors as f
        from fg_motioncomm.models import paper_camera
        real = f.projection_error_and_jacobians
        def broken(*a):
            e, Hp, Hx = real(*a)
            return e, Hp[:, :5], Hx
        f.projection_error_and_jacobians = broken
        P, X = gtsam.symbol("p", 0), gtsam.symbol("x", 0)
        v = gtsam.Values(); v.insert(P, gtsam.Pose3()); v.insert(X, np.array([4.0, 0.1, 0.2]))
        fac = f.projection_custom_factor([320.0, 240.0], gtsam.noiseModel.Unit.Create(2), P, X, paper_camera())
        try:
            fac.linearize(v)
        except RuntimeError as err:
            print("raised:", "(2, 6)" in str(err))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr  # a segfault would give -11
    assert "raised: True" in out.stdout
