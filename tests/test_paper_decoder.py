"""The library's EKF with the paper's settings is Algorithm 1: held against an independent oracle.

``tests/algorithm1_oracle.py`` implements the paper's multi-hypothesis EKF (Algorithm 1, eqs.
1-17) in plain numpy from the paper and ``CONVENTIONS.md`` alone. Here both filters replay the
same ``fgmc-episode/1`` files that carry a ``prior`` (the library through ``load_episode`` and
:class:`~fg_motioncomm.estimators.base.EKFEstimator`, the oracle through ``json.load``):

- ``MultiHypothesisEKF(innovation_dof=None, outlier_gate=False)`` (eq. 15's Gaussian weights, no
  clutter gate) must agree with the oracle at every step: class weights and means to 1e-6,
  covariances to 1e-6 relative (each entry against ``sqrt(P_ii P_jj)``), eq. 15's
  log-likelihoods to 1e-6 nats; on both backends.
- the default EKF (Student-t weights with 4 degrees of freedom, outlier gate) must not: its
  weights differ by more than 1e-3 somewhere, so the comparison does tell eq. 15 from the t.

The logs are paper-scenario episodes (paper codebook, camera, ``Q``, ``R``; model world) with
the Sec. IV prior of one Gaussian per class (eq. 22, sigma = 100 px), some observations removed
(``z = null``), and the same episodes seen from a trajectory frame turned by 180 deg about z,
where the receiver's attitude lies near ``|omega| = pi`` and the angle-axis chart is crossed
(the principal ``Log`` of eq. 5 and the wrap after an update are exercised).
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import algorithm1_oracle as oracle
import numpy as np
import pytest

from fg_motioncomm.estimators.base import EKFEstimator
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.estimators.init import initialise_belief
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.formats.episode import episode_to_dict, load_episode
from fg_motioncomm.running.simulate import simulate_episode

#: Agreement required of the paper EKF with the oracle (weights: probability; means: rad and m;
#: covariances: relative to sqrt(P_ii P_jj); log-likelihoods: nats).
TOL = 1e-6
#: Seeds of the episodes in the paper's trajectory frame.
SEEDS = (0, 1, 2, 3, 4, 5)
#: Seeds of the same episodes seen from a trajectory frame turned by pi about z (|omega| ~ pi).
TURNED_SEEDS = (0, 5, 6, 7)
#: Steps whose observation is removed (``z = null``) in every log, besides those the world missed.
DROPPED = (3, 4, 11, 19, 26)
STEPS = 30
#: eq. 22's sigma of the paper's initialisation (px).
PAPER_SIGMA_PX = 100.0
#: Where the library scores a detection as clutter instead of eq. 15 (``Camera.can_explain``): a
#: sender predicted at depth <= 1 mm, or more than one image size off the image. The paper's
#: Algorithm 1 has no such case, so the comparison is only meaningful while no hypothesis gets there.
MIN_DEPTH_M = 1e-3
EXPLAIN_MARGIN = 1.0


def turn_frame(d: dict, R0: np.ndarray) -> dict:
    """The log ``d`` seen from a trajectory frame turned by ``R0`` (``p_new = R0 p_old``).

    Waypoints and the prior turn with it: ``Exp(omega_new) = R0 Exp(omega)``, ``t_new = R0 t``,
    ``x_new = R0 x``; the covariance follows the first-order Jacobian
    ``diag(J_r(omega_new)^-1 J_r(omega), R0, R0)``. Controls (body axes) and pixels do not change;
    the truth is dropped (optional in a log).

    Parameters
    ----------
    d : dict
        A ``fgmc-episode/1`` object with a prior.
    R0 : ndarray, shape (3, 3)
        Rotation of the new frame.

    Returns
    -------
    dict
        A new ``fgmc-episode/1`` object.
    """
    d = copy.deepcopy(d)
    classes = d["codebook"]["classes"]
    for c in classes:
        classes[c] = (np.array(classes[c]) @ R0.T).tolist()
    prior = d["prior"]
    for c in prior["mean"]:
        mu, P = np.array(prior["mean"][c]), np.array(prior["cov"][c])
        w_new = oracle.log_so3(R0 @ oracle.exp_so3(mu[0:3]))
        J = np.eye(9)
        J[0:3, 0:3] = oracle.right_jacobian_inv(w_new) @ oracle.right_jacobian(mu[0:3])
        J[3:6, 3:6] = R0
        J[6:9, 6:9] = R0
        P = J @ P @ J.T
        prior["mean"][c] = np.concatenate([w_new, R0 @ mu[3:6], R0 @ mu[6:9]]).tolist()
        prior["cov"][c] = (0.5 * (P + P.T)).tolist()
    d.pop("truth", None)
    return d


def paper_log(seed: int) -> dict:
    """A paper-scenario episode with the paper's prior and the :data:`DROPPED` observations removed.

    Returns
    -------
    dict
        ``fgmc-episode/1`` object (JSON types).
    """
    cb = paper_codebook()
    log = simulate_episode(cb, cb.class_names[seed % cb.M], STEPS, np.random.default_rng(seed))
    prior = initialise_belief(
        np.asarray(cb.waypoints), log.init_observations, log.camera, log.R, log.Q,
        sigma=PAPER_SIGMA_PX, class_names=cb.class_names, modes=1,
    )  # fmt: skip
    w = prior.weights
    d = episode_to_dict(log)
    d["prior"] = {
        "mean": {c: prior.mean[m].tolist() for m, c in enumerate(cb.class_names)},
        "cov": {c: prior.cov[m].tolist() for m, c in enumerate(cb.class_names)},
        "weights": {c: float(w[m]) for m, c in enumerate(cb.class_names)},
    }
    for k in DROPPED:
        d["steps"][k]["z"] = None
    return d


@pytest.fixture(scope="module")
def log_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The episode files, by name (``seed3``, ``turned-seed5``, ...)."""
    folder = tmp_path_factory.mktemp("paper_logs")
    turn = oracle.exp_so3(np.array([0.0, 0.0, np.pi]))
    logs = {f"seed{s}": paper_log(s) for s in SEEDS}
    logs.update({f"turned-seed{s}": turn_frame(paper_log(s), turn) for s in TURNED_SEEDS})
    paths = {}
    for name, d in logs.items():
        paths[name] = folder / f"{name}.json"
        paths[name].write_text(json.dumps(d))
    return paths


def run_both(path: Path, ekf_options: dict, backend: str = "numba") -> dict:
    """Replay one log file with the library's EKF and with the oracle.

    Parameters
    ----------
    path : Path
        A ``fgmc-episode/1`` file with a prior.
    ekf_options : dict
        ``innovation_dof`` and ``outlier_gate`` of :class:`MultiHypothesisEKF`.
    backend : {"numba", "numpy"}

    Returns
    -------
    dict
        Per step k = 1..K: ``lib`` (library beliefs), ``ref`` (oracle records), ``lib_loglik``
        (the library's eq. 15 log-likelihoods, shape (M,), or None), ``observed``.
    """
    log = load_episode(path)
    ekf = MultiHypothesisEKF(
        np.asarray(log.codebook.waypoints), camera=log.camera, Q=log.Q, R=log.R, backend=backend, **ekf_options
    )
    estimator = EKFEstimator(ekf, log.prior)
    ref_filter, controls, observations = oracle.from_episode_dict(json.loads(path.read_text()))
    np.testing.assert_array_equal(controls, log.controls)
    lib, lib_loglik = [], []
    for u, z in zip(log.controls, log.observations, strict=True):
        before = estimator.belief
        lib_loglik.append(None if z is None else ekf.log_likelihood(ekf.predict(before, u), z))
        lib.append(estimator.step(u, z))
    ref = ref_filter.run(controls, observations)
    return {
        "prior": log.prior,
        "lib": lib,
        "ref": ref,
        "lib_loglik": lib_loglik,
        "observed": [z is not None for z in log.observations],
        "camera": ref_filter.camera,
    }


def differences(run: dict) -> dict[str, float]:
    """Largest differences between library and oracle over all steps and hypotheses.

    Returns
    -------
    dict
        ``weights`` (probability), ``mean`` (rad, m), ``cov`` (``|dP_ij| / sqrt(P_ii P_jj)``),
        ``loglik`` (nats, eq. 15, observed steps).
    """
    out = {"weights": 0.0, "mean": 0.0, "cov": 0.0, "loglik": 0.0}
    for b, r, ll in zip(run["lib"], run["ref"], run["lib_loglik"], strict=True):
        out["weights"] = max(out["weights"], float(np.abs(b.weights - np.exp(r.log_weights)).max()))
        out["mean"] = max(out["mean"], float(np.abs(b.mean - r.mean).max()))
        sd = np.sqrt(np.einsum("mii->mi", r.cov))
        out["cov"] = max(out["cov"], float((np.abs(b.cov - r.cov) / (sd[:, :, None] * sd[:, None, :])).max()))
        if ll is not None:
            out["loglik"] = max(out["loglik"], float(np.abs(ll - r.loglik).max()))
    return out


def assert_in_paper_domain(run: dict, name: str) -> None:
    """Every hypothesis predicts its sender where the library applies eq. 15 (not its clutter rule)."""
    cam = run["camera"]
    mw, mh = EXPLAIN_MARGIN * cam.width, EXPLAIN_MARGIN * cam.height
    for k, (r, seen) in enumerate(zip(run["ref"], run["observed"], strict=True)):
        if not seen:
            continue
        inside = (
            (r.depth > MIN_DEPTH_M)
            & (r.z_hat[:, 0] >= -mw)
            & (r.z_hat[:, 0] < cam.width + mw)
            & (r.z_hat[:, 1] >= -mh)
            & (r.z_hat[:, 1] < cam.height + mh)
        )
        assert inside.all(), (
            f"{name}, step {k}: hypotheses {np.flatnonzero(~inside).tolist()} predict the sender behind the "
            f"camera or far off the image (depth {r.depth.round(3).tolist()}, pixel {r.z_hat.round(0).tolist()}): "
            "there the library scores clutter where the paper applies eq. 15; the log is no test of Algorithm 1"
        )


# ----------------------------------------------------------------------------------------------
# the oracle itself
# ----------------------------------------------------------------------------------------------


def test_oracle_jacobians_are_the_derivatives_of_its_models(log_files: dict[str, Path]) -> None:
    """The analytic F (eq. 16) and G (eq. 17) of the oracle agree with central differences of g and h."""
    rng = np.random.default_rng(0)
    d = json.loads(log_files["turned-seed5"].read_text())
    ref, controls, _ = oracle.from_episode_dict(d)
    states = [ref.mean[m] for m in range(ref.mean.shape[0])]
    # attitudes across the chart: small, moderate, near pi (turned frame)
    states.append(np.concatenate([[1e-7, -2e-7, 3e-7], ref.mean[0, 3:]]))
    states.append(np.concatenate([[0.3, -0.2, 1.1], ref.mean[0, 3:]]))
    for s in states:
        for u in (controls[0], controls[7], np.array([0.02, -0.03, 0.4, 0.1, -1.0, 0.05])):
            F = oracle.motion_jacobian(s, u)
            w_next = oracle.motion(s, u, ref.waypoints[0], 0)[0:3]
            if np.pi - np.linalg.norm(w_next) < 1e-3:
                continue  # central differences straddle the chart's cut at |omega'| = pi
            F_num = oracle.numerical_jacobian(lambda x, u=u: oracle.motion(x, u, ref.waypoints[0], 0), s)
            np.testing.assert_allclose(F, F_num, atol=1e-7)
        G = ref.camera.jacobian(s)
        G_num = oracle.numerical_jacobian(lambda x: ref.camera.project(x)[0], s, eps=1e-6)
        np.testing.assert_allclose(G, G_num, rtol=1e-6, atol=1e-6 * np.abs(G).max())
    for _ in range(50):  # Log inverts Exp, principal branch, including near pi
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, np.pi) / np.linalg.norm(w)
        np.testing.assert_allclose(oracle.log_so3(oracle.exp_so3(w)), w, atol=1e-12)
        np.testing.assert_allclose(oracle.right_jacobian_inv(w) @ oracle.right_jacobian(w), np.eye(3), atol=1e-12)


# ----------------------------------------------------------------------------------------------
# the library against the oracle
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_paper_ekf_is_algorithm1(log_files: dict[str, Path], backend: str) -> None:
    """innovation_dof=None, outlier_gate=False: weights, means, covariances of Algorithm 1 at every step."""
    worst = {"weights": 0.0, "mean": 0.0, "cov": 0.0, "loglik": 0.0}
    unobserved = 0
    for name, path in log_files.items():
        run = run_both(path, {"innovation_dof": None, "outlier_gate": False}, backend)
        assert_in_paper_domain(run, name)
        diff = differences(run)
        for key, value in diff.items():
            assert value <= TOL, f"{name} ({backend}): largest {key} difference {value:.3g} > {TOL}"
            worst[key] = max(worst[key], value)
        # no observation: prediction only, the weights exactly as they were (Algorithm 1 needs z_{k+1})
        previous = run["prior"]
        for b, seen in zip(run["lib"], run["observed"], strict=True):
            if not seen:
                np.testing.assert_array_equal(b.log_weights, previous.log_weights)
                unobserved += 1
            previous = b
        assert len(run["lib"]) == STEPS
    assert unobserved >= len(DROPPED) * len(log_files)
    print(f"paper EKF ({backend}) vs oracle, largest differences: {worst}")


def test_turned_frame_crosses_the_attitude_chart(log_files: dict[str, Path]) -> None:
    """The turned logs do test the angle-axis handling: attitudes jump between antipodal representatives."""
    jumps = 0
    for name, path in log_files.items():
        if not name.startswith("turned"):
            continue
        ref, controls, observations = oracle.from_episode_dict(json.loads(path.read_text()))
        means = [ref.mean.copy()] + [r.mean for r in ref.run(controls, observations)]
        omega = np.array(means)[:, :, 0:3]
        jumps += int((np.linalg.norm(np.diff(omega, axis=0), axis=2) > np.pi).sum())
    assert jumps > 0


def test_default_ekf_is_not_algorithm1(log_files: dict[str, Path]) -> None:
    """The Student-t weights (4 dof) with the outlier gate differ from eq. 15's by > 1e-3 somewhere."""
    per_log = {
        name: differences(run_both(path, {"innovation_dof": 4.0, "outlier_gate": True}))["weights"]
        for name, path in log_files.items()
    }
    largest = max(per_log.values())
    print(f"default EKF vs oracle, largest weight difference per log: {per_log}")
    assert largest > 1e-3, f"default EKF weights within {largest:.3g} of Algorithm 1 on every log"


def test_the_comparison_sees_a_wrong_attitude_jacobian(log_files: dict[str, Path], monkeypatch) -> None:
    """An oracle with ``d omega'/d omega = Exp(u_rot)^T`` (the J_r factors of eq. 5's composition dropped)
    is told apart from the library at the tolerance used: the means test has power on F (eq. 16)."""
    exact = oracle.motion_jacobian

    def shortcut(s: np.ndarray, u: np.ndarray) -> np.ndarray:
        F = exact(s, u)
        F[0:3, 0:3] = oracle.exp_so3(u[0:3]).T
        return F

    monkeypatch.setattr(oracle, "motion_jacobian", shortcut)
    largest = 0.0
    for path in log_files.values():
        largest = max(largest, differences(run_both(path, {"innovation_dof": None, "outlier_gate": False}))["mean"])
    print(f"oracle with the shortcut F vs library, largest mean difference: {largest:.3g}")
    assert largest > 1e3 * TOL


# ----------------------------------------------------------------------------- the paper preset, from the CLI


def _trace_of(path: Path, tmp: Path, *options: str) -> dict:
    """``fgmc replay LOG --quiet --out TRACE *options``'s trace."""
    from fg_motioncomm.cli.main import main

    trace = tmp / f"{path.stem}-{'-'.join(o.strip('-') for o in options)}.json"
    assert main(["replay", str(path), "--quiet", "--out", str(trace), *options]) == 0
    return json.loads(trace.read_text())


def test_replay_with_the_paper_decoder_and_the_ekf_is_algorithm1(log_files: dict[str, Path], tmp_path: Path) -> None:
    """``fgmc replay LOG --decoder paper --estimator ekf``: weights and means of the oracle to 1e-6 at every step."""
    for name, path in log_files.items():
        ref_filter, controls, observations = oracle.from_episode_dict(json.loads(path.read_text()))
        ref = ref_filter.run(controls, observations)
        trace = _trace_of(path, tmp_path, "--decoder", "paper", "--estimator", "ekf")
        assert trace["decoder"]["name"] == "paper" and trace["decoder"]["innovation_dof"] is None
        classes = trace["classes"]
        for step, r in zip(trace["steps"][1:], ref, strict=True):
            w = np.array([step["weights"][c] for c in classes])
            mean = np.array([step["mean"][c] for c in classes])
            assert np.abs(w - np.exp(r.log_weights)).max() <= TOL, (name, step["k"])
            assert np.abs(mean - r.mean).max() <= TOL, (name, step["k"])


def test_the_default_decoder_is_not_algorithm1_on_the_same_logs(log_files: dict[str, Path], tmp_path: Path) -> None:
    """The comparison above can fail: the default decoder's EKF (Student-t, gate) departs from the oracle."""
    worst = 0.0
    for path in list(log_files.values())[:3]:
        ref_filter, controls, observations = oracle.from_episode_dict(json.loads(path.read_text()))
        ref = ref_filter.run(controls, observations)
        trace = _trace_of(path, tmp_path, "--estimator", "ekf")
        classes = trace["classes"]
        for step, r in zip(trace["steps"][1:], ref, strict=True):
            w = np.array([step["weights"][c] for c in classes])
            worst = max(worst, float(np.abs(w - np.exp(r.log_weights)).max()))
    assert worst > 1e-3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_paper_decoder_with_the_smoother_follows_algorithm1_at_low_noise(seed: int, tmp_path: Path) -> None:
    """``--decoder paper --estimator isam2`` at 0.01 x the paper's noise: the oracle's weights within 0.02.

    The prior (one Gaussian per class) leaves the classes open (eq. 22 with sigma = 100 px), so the
    weights the two end with are the likelihoods' work, not the start's.
    """
    from fg_motioncomm.scenario import paper_Q, paper_R

    cb = paper_codebook()
    scale = 0.01
    log = simulate_episode(cb, cb.class_names[seed % cb.M], STEPS, np.random.default_rng(seed), Q=paper_Q() * scale,
                           R=paper_R() * scale)  # fmt: skip
    prior = initialise_belief(
        np.asarray(cb.waypoints), log.init_observations, log.camera, log.R, log.Q, sigma=PAPER_SIGMA_PX,
        class_names=cb.class_names, modes=1,
    )  # fmt: skip
    assert prior.weights.max() < 0.9
    d = episode_to_dict(log)
    d["prior"] = {
        "mean": {c: prior.mean[m].tolist() for m, c in enumerate(cb.class_names)},
        "cov": {c: prior.cov[m].tolist() for m, c in enumerate(cb.class_names)},
        "weights": {c: float(prior.weights[m]) for m, c in enumerate(cb.class_names)},
    }
    path = tmp_path / "low.json"
    path.write_text(json.dumps(d))
    ref_filter, controls, observations = oracle.from_episode_dict(d)
    ref = ref_filter.run(controls, observations)
    trace = _trace_of(path, tmp_path, "--decoder", "paper", "--estimator", "isam2")
    assert trace["estimator"] == "isam2" and trace["decoder"]["name"] == "paper"
    classes = trace["classes"]
    W = np.array([[s["weights"][c] for c in classes] for s in trace["steps"][1:]])
    W_ref = np.exp(np.array([r.log_weights for r in ref]))
    assert np.abs(W - W_ref).max() <= 0.02
    assert np.abs(W_ref[-1] - prior.weights).max() > 0.5  # the likelihoods decided the classes
