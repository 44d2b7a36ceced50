"""The particle reference (``estimators/reference.py``): exact where the answer is known, its moves
invariant, reproducible, and refusing bad input in one line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.estimators.reference import (
    kl_from_reference,
    linearised_proposal,
    map_agreement,
    pcn_proposal,
    reference_posterior,
    total_variation,
)
from fg_motioncomm.formats.codebook import paper_codebook, separable_codebook
from fg_motioncomm.models.joint import observe
from fg_motioncomm.running.replay import initial_belief, replay
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.scenario import PAPER_START, paper_Q, paper_R


def _near_linear_episode(seed: int = 2, steps: int = 10):
    """The paper's model at 0.1 x its noise standard deviations, the prior as precise: nearly
    linear-Gaussian over the posterior's spread, so the EKF's evidence is the exact one (an
    independent 20 000-particle filter agrees with it to 0.04 nats at step 10)."""
    scale = 1e-2
    cb = paper_codebook()
    rng = np.random.default_rng(seed)
    log = simulate_episode(cb, "narrow", steps, rng, Q=paper_Q() * scale, R=paper_R() * scale)
    prior = initial_belief(log, *PAPER_START)
    cov = prior.cov * scale
    mean = prior.mean.copy()
    for m in range(cb.M):
        mean[m, :6] = log.truth_states[0, :6] + rng.multivariate_normal(np.zeros(6), cov[m, :6, :6])
    return cb, log, GaussianMixtureBelief(mean, cov, prior.log_weights)


def _ekf_log_evidence(cb, log, prior) -> np.ndarray:
    """Per-class cumulative innovation log-likelihoods of the EKF (eq. 15's Gaussian), shape (K + 1, M)."""
    ekf = MultiHypothesisEKF(cb.waypoints, log.camera, log.Q, log.R, innovation_dof=None)
    b, ev = prior, [np.zeros(cb.M)]
    for u, z in zip(log.controls, log.observations, strict=True):
        pred = ekf.predict(b, u)
        ev.append(ev[-1] + (ekf.log_likelihood(pred, z) if z is not None else 0.0))
        b = ekf.update(b, pred, z)
    return np.array(ev)


@pytest.mark.parametrize("iterations", [1, 3])
def test_evidence_equals_the_linear_gaussian_limit(iterations: int) -> None:
    """True class's log-evidence at every step within 0.05 + 3 / sqrt(N) nats of the EKF's,
    with the EKF-linearised proposal and with the iterated one (a proposal changes the variance,
    not the target).

    0.05: the EKF's own linearisation error here (a 20 000-particle filter agrees with it to
    0.04 at step 10); 3 / sqrt(N): the Monte Carlo error, which falls like 1 / sqrt(N). At
    N = 2000 the tolerance is 0.117 nats; measured 0.04-0.08.
    """
    cb, log, prior = _near_linear_episode()
    m = cb.index(log.truth_class)
    exact = _ekf_log_evidence(cb, log, prior)[:, m]
    n = 2000
    for seed in (0, 1):
        ref = reference_posterior(log, np.random.default_rng(seed), particles=n, prior=prior, iterations=iterations)
        assert np.abs(ref.log_evidence[:, m] - exact).max() < 0.05 + 3.0 / math.sqrt(n)
        assert ref.log_posterior[-1].argmax() == m


def test_decodable_log_matches_the_ekf_and_the_truth() -> None:
    """The separable codebook from a frontal view: the reference is certain of the true class
    within a few steps, and the EKF is close to it (KL < 0.05 nats per step)."""
    cb = separable_codebook()
    log = simulate_episode(cb, cb.class_names[1], 8, np.random.default_rng(1))
    ref = reference_posterior(log, np.random.default_rng(0), particles=1000)
    assert ref.probabilities[-1, 1] > 0.99
    ekf = np.array([b.class_log_weights for b in replay(log, "ekf").beliefs])
    assert kl_from_reference(ref.probabilities[1:], ekf[1:]).mean() < 0.05
    assert map_agreement(ref.probabilities[-3:], ekf[-3:]).all()


def test_iterated_proposal_is_centred_on_the_posterior_mode() -> None:
    """The iterated proposal's mean is the mode of ``N(s; f, Q) N(z; h(s), Rp)`` per particle.

    Predictions scattered around the true state by 3 x the paper's process-noise deviations:
    there one linearisation at ``f`` leaves a gradient of the negative log-density at its mean of
    several percent of the one at ``f``; the Gauss-Newton steps drive it below 1e-6 of it
    (gradient by central finite differences of ``observe``, not of the Jacobian the proposal
    uses) and never end at a higher cost than the first linearisation.
    """
    cb = paper_codebook()
    log = simulate_episode(cb, "narrow", 3, np.random.default_rng(0))
    rng = np.random.default_rng(1)
    truth = log.truth_states[2]
    Q, Rp = paper_Q() * 9.0, paper_R()
    f = truth + rng.multivariate_normal(np.zeros(9), Q, size=200)
    z = observe(truth[None], log.camera)[0][0]
    Qi, Ri = np.linalg.inv(Q), np.linalg.inv(Rp)

    def cost(s: np.ndarray) -> np.ndarray:
        d, e = s - f, z - observe(s, log.camera)[0]
        return 0.5 * np.einsum("ni,ij,nj->n", d, Qi, d) + 0.5 * np.einsum("ni,ij,nj->n", e, Ri, e)

    def grad_norm(s: np.ndarray, h: float = 1e-6) -> np.ndarray:
        g = np.stack([(cost(s + h * np.eye(9)[i]) - cost(s - h * np.eye(9)[i])) / (2 * h) for i in range(9)], axis=1)
        return np.linalg.norm(g, axis=1)

    def mean(iterations: int) -> np.ndarray:
        ok, _, gain, _, innov = linearised_proposal(f, z, log.camera, Q, Rp, iterations)
        assert ok.all()
        return f + np.einsum("nij,nj->ni", gain, innov)

    g0 = grad_norm(f)
    one, many = mean(1), mean(8)
    assert np.median(grad_norm(one) / g0) > 1e-2  # nonlinear enough for the iterations to matter
    assert np.all(grad_norm(many) / g0 < 1e-6)
    assert np.all(cost(many) <= cost(one) + 1e-9)


@pytest.mark.parametrize("anchored", [False, True])
def test_pcn_move_leaves_a_gaussian_target_invariant(anchored: bool) -> None:
    """Particles drawn from a correlated Gaussian target (conditional on an anchor when
    ``anchored``) keep its mean and covariance after 20 MH steps with the split-half pCN
    proposal, within 5 standard errors; the chain did move (acceptance > 0.2)."""
    rng = np.random.default_rng(3)
    n, d = 20000, 4
    A = rng.standard_normal((d, d))
    C = A @ A.T + 0.5 * np.eye(d)
    L = np.linalg.cholesky(C)
    Ci = np.linalg.inv(C)
    B = rng.standard_normal((d, 2))
    anchor = rng.standard_normal((n, 2)) if anchored else np.zeros((n, 2))
    mean = 1.0 + anchor @ B.T  # the target of particle i: N(mean_i, C)
    x = mean + rng.standard_normal((n, d)) @ L.T
    x0 = x.copy()
    half = np.arange(n) % 2 == 0

    def log_pi(y: np.ndarray, rows: np.ndarray) -> np.ndarray:
        e = y - mean[rows]
        return -0.5 * np.einsum("ij,jk,ik->i", e, Ci, e)

    rates = []
    for _ in range(20):
        for move in (half, ~half):
            fit = ~move
            a = (anchor[move], anchor[fit]) if anchored else (None, None)
            prop, corr = pcn_proposal(x[move], x[fit], 0.7, rng, *a)
            rows = np.flatnonzero(move)
            ok = np.log(rng.random(rows.size)) < log_pi(prop, rows) - log_pi(x[move], rows) + corr
            x[rows[ok]] = prop[ok]
            rates.append(ok.mean())
    assert np.mean(rates) > 0.2
    assert np.mean(np.all(x != x0, axis=1)) > 0.9  # nearly every particle moved
    resid = x - mean
    se = np.sqrt(np.diag(C) / n)
    assert np.all(np.abs(resid.mean(axis=0)) < 5 * se)
    cov = resid.T @ resid / n
    se_cov = np.sqrt((np.outer(np.diag(C), np.diag(C)) + C**2) / n)
    assert np.all(np.abs(cov - C) < 5 * se_cov)


def test_same_seed_same_bits() -> None:
    cb = separable_codebook()
    log = simulate_episode(cb, cb.class_names[0], 5, np.random.default_rng(4))
    a = reference_posterior(log, np.random.default_rng(7), particles=300)
    b = reference_posterior(log, np.random.default_rng(7), particles=300)
    c = reference_posterior(log, np.random.default_rng(8), particles=300)
    for field in ("log_posterior", "log_evidence", "ess", "stages", "acceptance"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(a.log_evidence, c.log_evidence)
    assert a.log_posterior.shape == (6, cb.M) and np.allclose(np.exp(a.log_posterior).sum(axis=1), 1.0)
    live = np.isfinite(a.log_evidence[-1])  # a class no pose fits has no sampler (ESS 0, evidence -inf)
    assert live.any() and np.all(a.ess[:, live] > 0) and np.all(a.ess <= 1) and a.stages[0].sum() == 0
    assert np.all(a.ess[:, ~live] == 0) and np.all(np.exp(a.log_posterior[:, ~live]) == 0)


@pytest.mark.parametrize(("kwargs", "needle"), [
    ({"particles": 1}, "particles: must be an integer >= 2, got 1"),
    ({"particles": 2.5}, "particles: must be an integer >= 2"),
    ({"window": 0}, "window: must be an integer >= 1, got 0"),
    ({"moves": -1}, "moves: must be an integer >= 0, got -1"),
    ({"ess_target": 1.0}, "ess_target: must be in (0, 1)"),
    ({"ess_target": "x"}, "ess_target: must be a number"),
    ({"defensive_share": 1.0}, "defensive_share: must be in [0, 1)"),
    ({"defensive_scale": 0.5}, "defensive_scale: must be in [1, inf]"),
    ({"iterations": 0}, "iterations: must be an integer >= 1, got 0"),
    ({"rng": 0}, "rng: expected a numpy.random.Generator, got int"),
])  # fmt: skip
def test_bad_input_is_one_line(kwargs: dict, needle: str) -> None:
    cb = separable_codebook()
    log = simulate_episode(cb, cb.class_names[0], 2, np.random.default_rng(0))
    rng = kwargs.pop("rng", np.random.default_rng(0))
    with pytest.raises(InputError) as err:
        reference_posterior(log, rng, **kwargs)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_comparison_helpers() -> None:
    p = np.array([[0.5, 0.5, 0.0], [0.9, 0.05, 0.05]])
    q = np.log(np.array([[0.25, 0.25, 0.5], [0.9, 0.05, 0.05]]))
    np.testing.assert_allclose(kl_from_reference(p, q), [math.log(2.0), 0.0], atol=1e-12)
    np.testing.assert_allclose(total_variation(p, np.exp(q)), [0.5, 0.0], atol=1e-12)
    assert map_agreement(p, q).tolist() == [False, True]  # 0.5 / 0.5 / 0 against 0.25 / 0.25 / 0.5
    with pytest.raises(InputError, match="log_weights: expected the reference's shape"):
        kl_from_reference(p, q[:1])


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory):
    from fg_motioncomm.cli.main import main

    path = tmp_path_factory.mktemp("ref") / "e.json"
    assert main(["simulate", "--codebook", "separable", "--steps", "5", "--seed", "1", "--out", str(path)]) == 0
    return path


def test_compare_with_reference(small_log, tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from fg_motioncomm.cli.main import main

    out = tmp_path / "c.json"
    args = [
        "compare",
        str(small_log),
        str(small_log),
        "--reference",
        "--reference-particles",
        "300",
        "--json",
        str(out),
    ]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert text.count("reference ") >= 2 and "[2/2]" in text  # a progress line per log
    assert "against the particle reference (300 particles per class" in text
    rows = [line.split() for line in text.splitlines() if line.startswith(("ekf ", "isam2 "))]
    assert [r[0] for r in rows[-2:]] == ["ekf", "isam2"]
    logs = json.loads(out.read_text())["logs"]
    assert set(logs[0]["reference"]["kl"]) == {"ekf", "isam2"} and logs[0]["reference"]["particles"] == 300
    assert all(math.isfinite(v) and v >= -1e-12 for log in logs for v in log["reference"]["kl"].values())
    plain = tmp_path / "p.json"
    assert main(["compare", str(small_log), "--out", str(plain)]) == 0
    assert "reference" not in json.loads(plain.read_text())["logs"][0]  # unchanged without the option


@pytest.mark.parametrize(("extra", "needle"), [
    (["--reference", "--reference-particles", "1"], "--reference-particles: must be an integer >= 2, got 1"),
    (["--reference-particles", "300"], "--reference-particles: applies with --reference"),
    (["--reference", "--reference-seed", "-1"], "--reference-seed: must be a non-negative integer"),
])  # fmt: skip
def test_compare_reference_bad_options(small_log, extra, needle, capsys: pytest.CaptureFixture[str]) -> None:
    from fg_motioncomm.cli.main import main

    assert main(["compare", str(small_log), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_a_class_of_several_components_is_sampled_from_its_mixture() -> None:
    """MixtureDensity: its log-density is the weighted sum of its Gaussians', and its draws have the
    mixture's mean and covariance (within 5 standard errors over 40 000 draws)."""
    from fg_motioncomm.estimators.reference import MixtureDensity

    means = np.array([[0.0, 0.0], [3.0, -1.0]])
    covs = np.array([[[1.0, 0.3], [0.3, 0.5]], [[0.2, 0.0], [0.0, 2.0]]])
    lw = np.log([0.3, 0.7])
    mix = MixtureDensity(means, covs, lw)
    x = np.array([[0.5, 0.1], [2.0, -3.0], [10.0, 10.0]])

    def gauss(x, mu, C):
        e = x - mu
        return -0.5 * (np.einsum("ij,jk,ik->i", e, np.linalg.inv(C), e) + np.log(np.linalg.det(2 * np.pi * C)))

    expected = np.logaddexp(lw[0] + gauss(x, means[0], covs[0]), lw[1] + gauss(x, means[1], covs[1]))
    np.testing.assert_allclose(mix.log_pdf(x), expected, atol=1e-12)
    n = 40_000
    d = mix.draw(n, np.random.default_rng(3))
    mu = 0.3 * means[0] + 0.7 * means[1]
    C = sum(w * (c + np.outer(m - mu, m - mu)) for w, m, c in zip([0.3, 0.7], means, covs, strict=True))
    assert np.all(np.abs(d.mean(axis=0) - mu) < 5 * np.sqrt(np.diag(C) / n))
    assert np.all(np.abs(np.cov(d.T) - C) < 5 * np.sqrt((np.outer(np.diag(C), np.diag(C)) + C**2) / n))


def test_compare_scores_class_probabilities_when_components_are_not_classes() -> None:
    """Regression: with a start whose components are not one per class (here class 1 keeps two
    minima and no pose fits class 2) the comparison's KL is over the classes; it took the
    component weights, misaligned with the classes and silently wrong when the counts agree."""
    from fg_motioncomm.running.compare import compare_log
    from fg_motioncomm.running.replay import initial_belief

    cb = separable_codebook()
    log = simulate_episode(cb, cb.class_names[1], 8, np.random.default_rng(1))
    assert not initial_belief(log).one_per_class
    ref = reference_posterior(log, np.random.default_rng(0), particles=300)
    out = compare_log(log, ("ekf", "isam2"), reference=ref)
    for e in ("ekf", "isam2"):
        q = np.array([b.class_log_weights for b in replay(log, e).beliefs])[1:]
        assert out.reference["kl"][e] == pytest.approx(float(kl_from_reference(ref.probabilities[1:], q).mean()))
        assert math.isfinite(out.reference["kl"][e]) and out.reference["kl"][e] >= -1e-12
