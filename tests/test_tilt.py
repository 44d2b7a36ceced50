"""Conditioning a belief on the receiver's known tilt (estimators/tilt.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.tilt import condition_on_tilt, tilt, tilt_jacobian
from fg_motioncomm.geometry import so3_exp


def _belief(omegas: list[list[float]], att_std: float, classes=None) -> GaussianMixtureBelief:
    n = len(omegas)
    mean = np.zeros((n, 9))
    mean[:, :3] = omegas
    mean[:, 3:6] = [-4.2, 0.0, 0.2]
    cov = np.tile(np.diag([att_std**2] * 3 + [0.5**2] * 3 + [0.01**2] * 3), (n, 1, 1))
    return GaussianMixtureBelief(mean, cov, np.full(n, -math.log(n)), classes=classes)


def test_tilt_is_the_world_up_direction_in_body_axes() -> None:
    # pitching the nose down by theta about body y tips world-up towards body -x
    theta = math.radians(10.0)
    np.testing.assert_allclose(tilt(np.array([0.0, theta, 0.0])), [-math.sin(theta), 0.0], atol=1e-15)
    np.testing.assert_allclose(tilt(np.array([theta, 0.0, 0.0])), [0.0, math.sin(theta)], atol=1e-15)
    # yaw does not tilt
    np.testing.assert_allclose(tilt(np.array([0.0, 0.0, 1.3])), [0.0, 0.0], atol=1e-15)
    w = np.array([0.3, -0.2, 0.9])
    np.testing.assert_allclose(tilt(w), so3_exp(w)[2, :2], atol=1e-15)


def test_jacobian_matches_central_differences() -> None:
    rng = np.random.default_rng(4)
    for _ in range(5):
        w = rng.normal(size=3) * 0.8
        eps = 1e-6
        numeric = np.stack([(tilt(w + eps * e) - tilt(w - eps * e)) / (2 * eps) for e in np.eye(3)], axis=1)
        np.testing.assert_allclose(tilt_jacobian(w), numeric, atol=1e-8)


def test_a_wide_pitch_is_narrowed_to_the_fused_variance_and_yaw_is_left_alone() -> None:
    """Small-angle closed form: var' = s_p^2 s_t^2 / (s_p^2 + s_t^2) on pitch and roll, yaw and t unchanged."""
    s_p, s_t = math.radians(12.0), math.radians(2.0)
    b = condition_on_tilt(_belief([[0.0, 0.0, 0.0]], s_p), s_t)
    fused = s_p**2 * s_t**2 / (s_p**2 + s_t**2)
    np.testing.assert_allclose(np.diag(b.cov[0])[:2], [fused, fused], rtol=1e-6)
    assert b.cov[0][2, 2] == pytest.approx(s_p**2, rel=1e-9)
    np.testing.assert_allclose(b.cov[0][3:, 3:], _belief([[0.0, 0.0, 0.0]], s_p).cov[0][3:, 3:], atol=1e-15)
    np.testing.assert_allclose(b.mean[0], _belief([[0.0, 0.0, 0.0]], s_p).mean[0], atol=1e-15)
    assert np.all(np.linalg.eigvalsh(b.cov[0]) > 0)


def test_a_pitched_component_is_pulled_level_and_loses_weight_as_the_gaussian_says() -> None:
    """Two classes, one level, one pitched by 8 deg: the pitched one's odds fall by N(8 deg; 0, s_p^2 + s_t^2)."""
    s_p, s_t, theta = math.radians(6.0), math.radians(2.0), math.radians(8.0)
    b = condition_on_tilt(_belief([[0.0, 0.0, 0.0], [0.0, theta, 0.0]], s_p), s_t)
    # small angles: the posterior pitch is the precision-weighted mean of theta and 0
    assert b.mean[1, 1] == pytest.approx(theta * s_t**2 / (s_p**2 + s_t**2), rel=0.02)
    log_odds = b.log_weights[1] - b.log_weights[0]
    assert log_odds == pytest.approx(-0.5 * theta**2 / (s_p**2 + s_t**2), rel=0.02)


def test_components_keep_their_classes_and_class_weights_sum_to_one() -> None:
    b0 = _belief([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.05, 0.0, 0.0]], 0.2, classes=[0, 0, 1])
    b = condition_on_tilt(b0, math.radians(2.0))
    assert b.classes.tolist() == [0, 0, 1] and b.n_classes == 2 and b.k == b0.k
    assert b.weights.sum() == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [0.0, -0.1, float("nan"), float("inf"), "2"])
def test_an_impossible_tilt_std_is_refused(bad: object) -> None:
    with pytest.raises(InputError, match="tilt_std: must be a positive number of radians"):
        condition_on_tilt(_belief([[0.0, 0.0, 0.0]], 0.2), bad)  # type: ignore[arg-type]


def test_the_initial_belief_of_a_log_is_conditioned_when_asked() -> None:
    from fg_motioncomm.formats.codebook import paper_codebook
    from fg_motioncomm.running.replay import initial_belief
    from fg_motioncomm.running.simulate import simulate_episode

    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 2, np.random.default_rng(0))
    log = type(log)(**{**log.__dict__, "prior": None}) if log.init_observations is not None else log
    plain = initial_belief(log)
    level = initial_belief(log, init_tilt_std=math.radians(2.0))
    # roll and pitch become known to about 2 deg; yaw stays what the views say
    assert np.all(np.sqrt(np.diag(level.cov[0])[:2]) < math.radians(2.0))
    assert np.all(np.sqrt(np.diag(plain.cov[0])[:2]) > np.sqrt(np.diag(level.cov[0])[:2]))
