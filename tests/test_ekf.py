"""Multi-hypothesis EKF (Algorithm 1): closed form, batching, backends, long runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF, innovation_loglik, kalman_update
from fg_motioncomm.models import observe, paper_camera

ELLIPSES = np.array(
    [
        [[0, 0, 1.0], [0, 0.8, 0.6], [0, 0.8, -0.2], [0, 0, -0.6], [0, -0.8, -0.2], [0, -0.8, 0.6]],
        [[0, 0, 1.0], [0, 0.5, 0.6], [0, 0.5, -0.2], [0, 0, -0.6], [0, -0.5, -0.2], [0, -0.5, 0.6]],
        [[0, 0, 1.0], [0, 0.9, 0.8], [0, 0.6, -0.1], [0, -0.3, -0.5], [0, -0.9, -0.1], [0, -0.6, 0.7]],
    ]
)


def random_belief(rng: np.random.Generator, M: int = 3) -> GaussianMixtureBelief:
    mean = np.tile([0.05, -0.02, 0.1, -4.2, 0.1, 0.2, 0.0, 0.0, 1.0], (M, 1)) + rng.normal(size=(M, 9)) * 0.05
    A = rng.normal(size=(M, 9, 9)) * 0.1
    cov = A @ np.swapaxes(A, 1, 2) + 0.01 * np.eye(9)
    return GaussianMixtureBelief.from_weights(mean, cov, rng.uniform(0.2, 1.0, M), k=int(rng.integers(0, 12)))


def closed_form_linear(A, b, C, c, Q, R, mu0, P0, Z):
    """Posterior of x_K and log p(z_1..K) from the joint Gaussian of all states and observations."""
    K = len(Z)
    n = mu0.size
    mus = [mu0]
    Ps = [P0]
    for _ in range(K):
        mus.append(A @ mus[-1] + b)
        Ps.append(A @ Ps[-1] @ A.T + Q)

    def cross(i, j):  # Cov(x_i, x_j) for i >= j
        return np.linalg.matrix_power(A, i - j) @ Ps[j]

    p = C.shape[0]
    mz = np.concatenate([C @ mus[k] + c for k in range(1, K + 1)])
    Szz = np.zeros((K * p, K * p))
    SxZ = np.zeros((n, K * p))
    for i in range(1, K + 1):
        for j in range(1, K + 1):
            Cij = cross(i, j) if i >= j else cross(j, i).T
            Szz[(i - 1) * p : i * p, (j - 1) * p : j * p] = C @ Cij @ C.T + (R if i == j else 0)
        SxZ[:, (i - 1) * p : i * p] = cross(K, i) @ C.T
    r = np.concatenate(Z) - mz
    gain = SxZ @ np.linalg.inv(Szz)
    mean = mus[K] + gain @ r
    cov = Ps[K] - gain @ SxZ.T
    _, logdet = np.linalg.slogdet(Szz)
    loglik = -0.5 * (r @ np.linalg.solve(Szz, r) + logdet + K * p * np.log(2 * np.pi))
    return mean, cov, loglik


def test_linear_gaussian_equals_closed_form() -> None:
    """Kalman recursion + log-weight update on a linear-Gaussian bank equals the joint Gaussian."""
    rng = np.random.default_rng(0)
    n, p, K, M = 4, 2, 8, 3
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    C = rng.normal(size=(p, n))
    c = rng.normal(size=p)
    Q = 0.05 * np.eye(n)
    R = np.diag([0.5, 0.3])
    bs = rng.normal(size=(M, n))  # class-dependent drift, like the sender's waypoint displacement
    mu0 = rng.normal(size=n)
    P0 = np.eye(n)
    truth = mu0.copy()
    Z = []
    for _ in range(K):
        truth = A @ truth + bs[1] + rng.multivariate_normal(np.zeros(n), Q)
        Z.append(C @ truth + c + rng.multivariate_normal(np.zeros(p), R))
    mean = np.tile(mu0, (M, 1))
    cov = np.tile(P0, (M, 1, 1))
    log_w = normalize_log_weights(np.log([0.2, 0.3, 0.5]))
    for z in Z:
        mean_bar = mean @ A.T + bs
        cov_bar = A @ cov @ A.T + Q
        z_hat = mean_bar @ C.T + c
        G = np.broadcast_to(C, (M, p, n))
        S = G @ cov_bar @ np.swapaxes(G, 1, 2) + R
        mean, cov, ll, _ = kalman_update(mean_bar, cov_bar, z_hat, G, S, R, z)
        log_w = normalize_log_weights(log_w + ll)
    expected_ll = []
    for m in range(M):
        em, ec, ell = closed_form_linear(A, bs[m], C, c, Q, R, mu0, P0, Z)
        np.testing.assert_allclose(mean[m], em, atol=1e-10)
        np.testing.assert_allclose(cov[m], ec, atol=1e-10)
        expected_ll.append(ell)
    expected_w = normalize_log_weights(np.log([0.2, 0.3, 0.5]) + np.array(expected_ll))
    np.testing.assert_allclose(log_w, expected_w, atol=1e-10)


@pytest.mark.parametrize("seed", range(5))
def test_numba_kernels_equal_numpy_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    fast = MultiHypothesisEKF(ELLIPSES)
    ref = MultiHypothesisEKF(ELLIPSES, backend="numpy")
    b = random_belief(rng)
    if seed == 3:  # one hypothesis whose sender is behind its camera
        mean = b.mean.copy()
        mean[1, 6:9] = mean[1, 3:6] - [2.0, 0.0, 0.0]
        b = GaussianMixtureBelief(mean, b.cov, b.log_weights, b.k)
    if seed == 4:  # an attitude that leaves the principal chart: the wrap must agree too
        mean = b.mean.copy()
        mean[0, 0:3] = [0.0, 0.0, 3.1]
        b = GaussianMixtureBelief(mean, b.cov, b.log_weights, b.k)
    u = np.array([0, 0, 0.4 if seed == 4 else rng.uniform(-0.8, 0.8), 0, rng.uniform(-1, 1), 0])
    z = np.array([300.0, 210.0])
    for zz in (z, None):
        pf, pr = fast.predict(b, u), ref.predict(b, u)
        for name in ("mean", "cov", "z_hat", "depth", "G", "S"):
            # pixel-scale quantities (S ~ 1e5 px^2) agree to machine precision, i.e. 1e-13 relative
            np.testing.assert_allclose(getattr(pf, name), getattr(pr, name), atol=1e-10, rtol=1e-13)
        bf, br = fast.update(b, pf, zz), ref.update(b, pr, zz)
        np.testing.assert_allclose(bf.mean, br.mean, atol=1e-10, rtol=0)
        np.testing.assert_allclose(bf.cov, br.cov, atol=1e-10, rtol=0)
        np.testing.assert_allclose(bf.log_weights, br.log_weights, atol=1e-10, rtol=0)
        assert bf.k == b.k + 1
    if seed == 4:
        assert np.linalg.norm(bf.mean[0, 0:3]) <= np.pi
    if seed == 3:
        assert np.all(bf.mean[1] == pf.mean[1])  # behind the camera: prediction only


STEP_CASES = ["plain", "behind", "wrap", "components", "hold", "off-image", "first-step", "gaussian"]


@pytest.mark.parametrize("case", STEP_CASES)
def test_one_call_step_equals_the_numpy_step(case: str) -> None:
    """``step`` with a detection runs one compiled call; it must equal the numpy twin's predict + update."""
    rng = np.random.default_rng(STEP_CASES.index(case))
    dof = None if case == "gaussian" else 4.0
    fast = MultiHypothesisEKF(ELLIPSES, innovation_dof=dof)
    ref = MultiHypothesisEKF(ELLIPSES, backend="numpy", innovation_dof=dof)
    b = random_belief(rng, M=6 if case == "components" else 3)
    mean = b.mean.copy()
    classes, k = None, b.k
    if case == "behind":
        mean[1, 6:9] = mean[1, 3:6] - [2.0, 0.0, 0.0]
    if case == "wrap":
        mean[0, 0:3] = [0.0, 0.0, 3.1]
    if case == "off-image":  # predicts its sender far beyond the explain margin: prediction only
        mean[2, 6:9] = mean[2, 3:6] + [0.5, 0.0, 30.0]
    if case == "components":
        classes = [0, 2, 1, 1, 2, 0]
    if case == "first-step":
        k = 0
    b = GaussianMixtureBelief(mean, b.cov, b.log_weights, k, classes=classes, n_classes=3 if classes else None)
    u = np.array([0, 0, 0.4 if case == "wrap" else rng.uniform(-0.8, 0.8), 0, rng.uniform(-1, 1), 0])
    noise = np.diag([1e-6] * 3 + [1e-4] * 3) if case == "hold" else None
    for z in (np.array([300.0, 210.0]), np.array([5.0, 470.0])):
        bf = fast.step(b, u, z, receiver_noise=noise)
        br = ref.step(b, u, z, receiver_noise=noise)
        np.testing.assert_allclose(bf.mean, br.mean, atol=1e-10, rtol=0)
        np.testing.assert_allclose(bf.cov, br.cov, atol=1e-10, rtol=0)
        np.testing.assert_allclose(bf.log_weights, br.log_weights, atol=1e-10, rtol=0)
        assert bf.k == b.k + 1 and np.array_equal(bf.classes, b.classes) and bf.n_classes == b.n_classes
        if case == "off-image":
            pred = ref.predict(b, u)
            assert np.array_equal(bf.mean[2], ref.update(b, pred, None).mean[2])
            assert not fast.camera.can_explain(pred.z_hat[2], pred.depth[2])


def test_step_refuses_misshapen_inputs() -> None:
    """The one-call step indexes raw memory: a wrong shape must be refused before it."""
    ekf = MultiHypothesisEKF(ELLIPSES)
    b = random_belief(np.random.default_rng(0))
    with pytest.raises(ValueError, match="shapes"):
        ekf.step(b, np.zeros(6), np.zeros(3))
    with pytest.raises(ValueError, match="shapes"):
        ekf.step(b, np.zeros(5), np.zeros(2))
    four = GaussianMixtureBelief(np.tile(b.mean[:1], (4, 1)), np.tile(b.cov[:1], (4, 1, 1)), np.log(np.full(4, 0.25)))
    with pytest.raises(ValueError, match="4 classes"):
        ekf.step(four, np.zeros(6), np.array([300.0, 200.0]))


@pytest.mark.parametrize("gate", [False, True])
@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_batched_equals_one_hypothesis_at_a_time(backend: str, gate: bool) -> None:
    rng = np.random.default_rng(7)
    cam = paper_camera()
    b = random_belief(rng)
    bank = MultiHypothesisEKF(ELLIPSES, backend=backend, outlier_gate=gate)
    singles = [MultiHypothesisEKF(ELLIPSES[m : m + 1], backend=backend, outlier_gate=gate) for m in range(3)]
    sb = [GaussianMixtureBelief(b.mean[m : m + 1], b.cov[m : m + 1], [0.0], b.k) for m in range(3)]
    total_ll = np.zeros(3)
    for step in range(25):
        u = np.array([0, 0, rng.uniform(-0.3, 0.3), 0, rng.uniform(-1, 1), 0])
        z0, _ = observe(b.mean[0], cam)
        z = None if step % 7 == 3 else z0 + rng.normal(size=2) * 3
        b = bank.step(b, u, z)
        for m in range(3):
            pred = singles[m].predict(sb[m], u)
            if z is not None:
                ll = singles[m].log_likelihood(pred, z)[0]
                # with the gate, a hypothesis that explains z less well than clutter scores the clutter density
                total_ll[m] += max(ll, bank.clutter_loglik) if gate else ll
            sb[m] = singles[m].update(sb[m], pred, z)
    for m in range(3):
        np.testing.assert_allclose(b.mean[m], sb[m].mean[0], atol=1e-12, rtol=0)
        np.testing.assert_allclose(b.cov[m], sb[m].cov[0], atol=1e-12, rtol=0)
    expected = normalize_log_weights(random_belief(np.random.default_rng(7)).log_weights + total_ll)
    np.testing.assert_allclose(b.log_weights, expected, atol=1e-12)


def test_missing_observation_is_prediction_only() -> None:
    rng = np.random.default_rng(3)
    ekf = MultiHypothesisEKF(ELLIPSES)
    b = random_belief(rng)
    u = np.array([0, 0, 0.1, 0, 0.5, 0])
    pred = ekf.predict(b, u)
    nb = ekf.step(b, u, None)
    np.testing.assert_array_equal(nb.log_weights, b.log_weights)
    np.testing.assert_allclose(nb.mean, pred.mean)
    np.testing.assert_allclose(nb.cov, pred.cov)
    assert np.all(np.trace(nb.cov, axis1=1, axis2=2) > np.trace(b.cov, axis1=1, axis2=2))


def test_beliefs_are_immutable() -> None:
    b = random_belief(np.random.default_rng(0))
    nb = MultiHypothesisEKF(ELLIPSES).step(b, np.zeros(6), np.array([320.0, 240.0]))
    for arr in (b.mean, b.cov, b.log_weights, nb.mean, nb.cov, nb.log_weights):
        with pytest.raises(ValueError):
            arr[0] = 0.0


def test_thousand_steps_stay_finite_and_spd() -> None:
    """1000 steps of the model world with a yaw-tracking policy: no NaN, SPD covariances."""
    from fg_motioncomm.running.model_world import ModelWorld

    rng = np.random.default_rng(11)
    world = ModelWorld(ELLIPSES, true_class=0)
    world.reset(rng)
    s0 = world.true_state()
    ekf = MultiHypothesisEKF(ELLIPSES)
    mean = np.tile(s0, (3, 1))
    mean[:, 6:9] = ELLIPSES[:, 0]
    cov = np.tile(np.diag([0.01] * 3 + [0.05] * 3 + [1e-4] * 3), (3, 1, 1))
    b = GaussianMixtureBelief.from_weights(mean, cov, np.ones(3))
    cam = world.camera
    z = None
    seen = 0
    for _ in range(1000):
        yaw = 0.0 if z is None else float(np.clip(-np.arctan2(z[0] - cam.K[0, 2], cam.K[0, 0]), -0.78, 0.78))
        u = np.array([0, 0, yaw, 0, rng.choice([-0.5, 0.0, 0.5]), 0])
        z = world.step(u, rng)
        seen += z is not None
        b = ekf.step(b, u, z)
        assert np.all(np.isfinite(b.mean)) and np.all(np.isfinite(b.cov)) and np.all(np.isfinite(b.log_weights))
        assert np.all(np.linalg.eigvalsh(b.cov) > 0.0)
        np.testing.assert_array_equal(b.cov, np.swapaxes(b.cov, 1, 2))
    assert seen > 500  # the policy kept the sender in view most of the time
    assert b.k == 1000
    assert np.exp(b.log_weights).sum() == pytest.approx(1.0, abs=1e-12)


# --------------------------------------------------------------------------- Student-t weights


def test_innovation_loglik_is_the_2d_student_t_density() -> None:
    """Against the textbook density (its own Gamma normaliser), its integral over the plane, and the Gaussian limit."""
    S = np.array([[9.0, 2.0], [2.0, 4.0]])
    S_inv = np.linalg.inv(S)
    for dof in (1.5, 4.0, 30.0):
        rng = np.random.default_rng(3)
        nu = rng.normal(size=(50, 2)) * 5.0
        maha = np.einsum("mi,ij,mj->m", nu, S_inv, nu)
        gauss = -0.5 * (maha + np.log(np.linalg.det(S))) - np.log(2.0 * np.pi)
        textbook = (
            math.lgamma((dof + 2.0) / 2.0) - math.lgamma(dof / 2.0) - np.log(dof * np.pi)
            - 0.5 * np.log(np.linalg.det(S)) - 0.5 * (dof + 2.0) * np.log1p(maha / dof)
        )  # fmt: skip
        np.testing.assert_allclose(innovation_loglik(gauss, maha, dof), textbook, atol=1e-12)
    # a density: it integrates to 1 (grid over +-400 px, the t's tails beyond hold < 1e-3 at dof = 4)
    x = np.linspace(-400.0, 400.0, 1601)
    X, Y = np.meshgrid(x, x)
    d = np.stack([X.ravel(), Y.ravel()], axis=1)
    maha = np.einsum("mi,ij,mj->m", d, S_inv, d)
    gauss = -0.5 * (maha + np.log(np.linalg.det(S))) - np.log(2.0 * np.pi)
    mass = np.exp(innovation_loglik(gauss, maha, 4.0)).sum() * (x[1] - x[0]) ** 2
    assert abs(mass - 1.0) < 2e-3
    # dof -> inf is eq. 15 (innovations within 25 px); None is eq. 15 exactly
    near = maha < 50.0
    np.testing.assert_allclose(innovation_loglik(gauss[near], maha[near], 1e9), gauss[near], atol=1e-5)
    assert np.array_equal(innovation_loglik(gauss, maha, None), gauss)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_an_outlier_costs_a_hypothesis_logarithmically(backend: str) -> None:
    """A detection 4 sigma off a hypothesis (inside the gate) costs it the t's 3 log(1 + 16 / 4) = 4.8
    nats more than a perfect one at dof = 4, not the Gaussian's 8; the update's weights add exactly
    these log-likelihoods, and the states take the same Kalman update as with eq. 15."""
    b = random_belief(np.random.default_rng(11), M=2)
    u = np.zeros(6)
    ekf_t = MultiHypothesisEKF(ELLIPSES[:2], backend=backend)
    ekf_g = MultiHypothesisEKF(ELLIPSES[:2], backend=backend, innovation_dof=None)
    pred = ekf_t.predict(b, u)
    z = pred.z_hat[0] + np.linalg.cholesky(pred.S[0]) @ np.array([4.0, 0.0])  # Mahalanobis 16 under hypothesis 0
    base = -np.log(2.0 * np.pi) - 0.5 * np.log(np.linalg.det(pred.S[0]))
    ll_t, ll_g = ekf_t.log_likelihood(pred, z), ekf_g.log_likelihood(pred, z)
    assert ll_t[0] == pytest.approx(base - 3.0 * math.log1p(16.0 / 4.0), abs=1e-9)
    assert ll_g[0] == pytest.approx(base - 8.0, abs=1e-9)
    assert ll_g[0] > ekf_g.clutter_loglik  # inside the gate: the state takes the detection
    assert not np.allclose(ekf_t.update(b, pred, z).mean[0], pred.mean[0])
    for ekf, ll in ((ekf_t, ll_t), (ekf_g, ll_g)):
        out = ekf.update(b, pred, z)
        expected = normalize_log_weights(b.log_weights + np.maximum(ll, ekf.clutter_loglik))
        np.testing.assert_allclose(out.log_weights, expected, atol=1e-10)
        np.testing.assert_allclose(out.mean, ekf_g.update(b, pred, z).mean, atol=1e-12)


@pytest.mark.parametrize("bad", [0.0, -2.0, float("nan"), float("inf"), True, "four"])
def test_impossible_innovation_dof_is_refused(bad: object) -> None:
    with pytest.raises(InputError, match="^innovation_dof: expected a positive number or None, got"):
        MultiHypothesisEKF(ELLIPSES, innovation_dof=bad)  # type: ignore[arg-type]
