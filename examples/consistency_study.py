"""Consistency study: are the physics world's declared Q and R what its robots and detector do?

Runs ``--episodes`` physics-world episodes of the paper's scenario (the classes in turn, seeds
``seed + e``, ``fgmc simulate``'s keep-in-view policy, ``--steps`` steps) and measures, under
the world's declared noise model (``sim.world.PHYSICS_Q`` and ``PHYSICS_R`` unless ``--paper-q``):

``process``
    the process error of every step, ``e_k = s_{k+1} - g(s_k, u_k, m_true)`` (eqs. 2, 5 and the
    true class's waypoint displacement; the attitude part in the model's additive rotation
    vector), with ``u_k`` the *commanded* control the estimator gets: per-component mean and
    standard deviation (the **effective Q** is their mean square), and the normalised process
    error ``e^T Q^-1 e`` of the receiver (6 dof) and the sender (3 dof) blocks;
``detection``
    ``e^T R^-1 e`` of every detection on the sender (``e = z - h(s)``, 2 dof);
``innovation``
    the filter's normalised innovation squared ``nu^T H^-1 nu`` (2 dof) of the true class's
    hypothesis, replaying each log with the batched EKF (Algorithm 1) from its own
    initialisation: for detections on the sender (all, and after step 10, when the prior's
    inconsistency has worn off), and for false detections;
``prior``
    the NEES ``(s_0 - mu_0)^T Sigma_0^-1 (s_0 - mu_0)`` (9 dof) of the true class's component of
    the initialisation's prior (Sec. IV) at the true start, and per block (episodes whose
initialisation fails, e.g. on a false detection in the stationary execution, are counted and
left out of the filter's numbers).

A consistent model has a mean normalised error near its degrees of freedom. ``effective_Q``
proposes the declared ``Q``: the measured mean squares, each rounded up to 2 significant digits,
the receiver-sender cross block zero (the iSAM2 estimator needs it).

Run: ``nice -n 10 python examples/consistency_study.py --episodes 30 --seed 0``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.models import observe, sender_displacement, transition
from fg_motioncomm.running.replay import initial_belief
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.scenario import PAPER_START, paper_Q
from sim.world import PhysicsWorld

NAMES = ("omega_x", "omega_y", "omega_z", "t_x", "t_y", "t_z", "x_x", "x_y", "x_z")


def rotvec_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a - b`` of two rotation vectors (3,), taken on the branch of ``b`` (no 2 pi jumps)."""
    d = a - b
    th = np.linalg.norm(a)
    if th > 1e-9 and np.linalg.norm(d) > 1.0:  # the other branch of the same rotation
        alt = a - 2 * math.pi * a / th
        d = alt - b if np.linalg.norm(alt - b) < np.linalg.norm(d) else d
    return d


def round_up(v: float) -> float:
    """Round ``v > 0`` up to two significant digits."""
    e = math.floor(math.log10(v)) - 1
    return math.ceil(v / 10**e - 1e-9) * 10**e


def run(episodes: int, steps: int, seed: int, Q: np.ndarray | None) -> dict:
    """Measure (module docstring); ``Q`` overrides the world's declared Q."""
    cb = load_codebook("paper")
    proc, det_nis, inn_on, inn_false, nees, nees_r, nees_x = [], [], [], [], [], [], []
    nees_best_mode: list[float] = []  # the true class's closest component of the default start
    init_failures: list[int] = []
    inn_late: list[float] = []
    for e in range(episodes):
        m = e % cb.M
        world = PhysicsWorld(cb.waypoints, m, keep_frames=True, **({} if Q is None else {"Q": Q}))
        log = simulate_episode(cb, cb.class_names[m], steps, np.random.default_rng(seed + e), world=world,
                               Q=world.Q, R=world.R)  # fmt: skip
        S = log.truth_states
        R_inv = np.linalg.inv(log.R)
        for k in range(log.K):
            u = log.controls[k]
            s_model = transition(S[k], u, sender_displacement(cb.waypoints, k)[m])
            d = S[k + 1] - s_model
            d[0:3] = rotvec_diff(S[k + 1, 0:3], s_model[0:3])
            proc.append(d)
        frames = world.frames[cb.n + 1 :]
        ekf = MultiHypothesisEKF(cb.waypoints, camera=log.camera, Q=log.Q, R=log.R)
        try:
            # the paper's layout (component m is class m) for the per-class prior and the NIS ...
            b = initial_belief(log, *PAPER_START)
            start = initial_belief(log)  # ... and the default start's components of the true class
        except InputError:  # a false detection in the stationary execution: no pose fits
            init_failures.append(e)
            continue
        mu, cov = b.mean[m], b.cov[m]
        err = S[0] - mu
        err[0:3] = rotvec_diff(S[0, 0:3], mu[0:3])
        nees.append(float(err @ np.linalg.solve(cov, err)))
        per_mode = []
        for i in start.components_of(m):
            e_i = S[0] - start.mean[i]
            e_i[0:3] = rotvec_diff(S[0, 0:3], start.mean[i, 0:3])
            per_mode.append(float(e_i @ np.linalg.solve(start.cov[i], e_i)))
        nees_best_mode.append(min(per_mode))
        nees_r.append(float(err[:6] @ np.linalg.solve(cov[:6, :6], err[:6])))
        nees_x.append(float(err[6:] @ np.linalg.solve(cov[6:, 6:], err[6:])))
        for k, (u, z, frame) in enumerate(zip(log.controls, log.observations, frames, strict=True)):
            pred = ekf.predict(b, u)
            if z is not None and pred.depth[m] > log.camera.min_depth:
                nu = z - pred.z_hat[m]
                nis = float(nu @ np.linalg.solve(pred.S[m], nu))
                z_true, _ = observe(S[k + 1], log.camera)
                on = frame.observable and np.hypot(*(z - z_true)) <= 2 * frame.radius_px + 3.0
                (inn_on if on else inn_false).append(nis)
                if on and k >= 10:
                    inn_late.append(nis)
                if on:
                    det_nis.append(float((z - z_true) @ R_inv @ (z - z_true)))
            b = ekf.update(b, pred, z)
    P = np.array(proc)
    Qd = np.asarray(log.Q)
    ms = np.mean(P**2, axis=0)
    nr = np.einsum("ki,ij,kj->k", P[:, :6], np.linalg.inv(Qd[:6, :6]), P[:, :6])
    nx = np.einsum("ki,ij,kj->k", P[:, 6:], np.linalg.inv(Qd[6:, 6:]), P[:, 6:])
    eff = np.diag([round_up(float(v)) for v in ms])

    def stats(v: list[float]) -> dict:
        a = np.array(v)
        if a.size == 0:
            return {"count": 0}
        return {"count": int(a.size), "mean": round(float(a.mean()), 3), "median": round(float(np.median(a)), 3),
                "p95": round(float(np.percentile(a, 95)), 2), "share_over_chi2_99": None}  # fmt: skip

    det_out = stats(det_nis)
    det_out["share_over_chi2_99"] = round(float(np.mean(np.array(det_nis) > 9.21)), 4) if det_nis else None
    out_inn = stats(inn_on)
    out_inn["share_over_chi2_99"] = round(float(np.mean(np.array(inn_on) > 9.21)), 4) if inn_on else None
    return {
        "declared_Q_diag": np.diag(Qd).tolist(),
        "declared_R_diag": np.diag(log.R).tolist(),
        "process": {
            "steps": int(P.shape[0]),
            "mean": dict(zip(NAMES, P.mean(axis=0).round(5).tolist(), strict=True)),
            "sd": dict(zip(NAMES, P.std(axis=0).round(5).tolist(), strict=True)),
            "mean_square": dict(zip(NAMES, [float(f"{v:.3g}") for v in ms], strict=True)),
            "receiver_nees_mean_6dof": round(float(nr.mean()), 3),
            "sender_nees_mean_3dof": round(float(nx.mean()), 3),
        },
        "effective_Q_diag": np.diag(eff).tolist(),
        "paper_Q_diag": np.diag(paper_Q()).tolist(),
        "detection_nis_2dof": det_out,
        "innovation_nis_2dof_on_sender": out_inn,
        "innovation_nis_2dof_on_sender_after_step_10": stats(inn_late),
        "innovation_nis_2dof_false_detections": stats(inn_false),
        "init_failures": init_failures,
        "prior_nees": {
            "episodes": len(nees),
            "mean_9dof": round(float(np.mean(nees)), 2),
            "median_9dof": round(float(np.median(nees)), 2),
            "receiver_mean_6dof": round(float(np.mean(nees_r)), 2),
            "sender_mean_3dof": round(float(np.mean(nees_x)), 2),
            "default_start_best_mode_median_9dof": round(float(np.median(nees_best_mode)), 2),
            "default_start_best_mode_mean_9dof": round(float(np.mean(nees_best_mode)), 2),
        },  # fmt: skip
    }


def main(argv: list[str] | None = None) -> int:
    """Run the study and print a JSON report (also to ``--out``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=30, help="physics-world episodes (default: 30)")
    ap.add_argument("--steps", type=int, default=30, help="steps per episode (default: 30)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--paper-q", action="store_true", help="declare the paper's Q instead of PHYSICS_Q")
    ap.add_argument("--out", default=None, help="also write the JSON report here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    report = run(args.episodes, args.steps, args.seed, paper_Q() if args.paper_q else None)
    report = {"command": "python examples/consistency_study.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "seconds": round(time.perf_counter() - t0, 1), **report}  # fmt: skip
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
