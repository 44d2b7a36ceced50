"""Measurement study of the belief initialisation (Sec. IV): pose errors, NEES, IPPE, ambiguity.

For every episode ``e`` and every true class ``m`` of the paper's codebook, a model world
(``ModelWorld(waypoints, m)``) is reset with ``numpy.random.default_rng(seed + e)`` (so the
three classes of an episode share the start pose and the noise draws), and

* the true class's pose is fitted with the raw Gauss-Newton covariance
  (``fit_pose(..., cov_inflation=1.0, attitude_std_floor=0.0)``) and compared with the true start
  ``world.state[:6]``: attitude error (angle of ``R_true^T R_est``), position error, and the
  NEES ``e^T Sigma^-1 e`` of the additive error ``e = (omega_true - omega_est, t_true - t_est)``
  (the EKF's state error);
* the prior belief of all classes (``initialise_belief`` with the library defaults) gives the
  maximum prior weight of the episode.

The NEES is then re-evaluated for inflated covariances ``c Sigma_GN + blockdiag(f^2 I, 0)``:

* the scalar ``c = mean(NEES_raw) / 6`` that makes the mean NEES 6 (the library's
  ``DEFAULT_COV_INFLATION`` is this number from ``--episodes 200 --seed 0``, rounded);
* the grid ``(c, f)`` whose 95th percentile is below the chi2(6) 95 % quantile (12.59) with the
  mean NEES closest to 6 (on this scenario the two criteria cannot both be met, see
  ``docs/initialisation.md``).

``--ekf-episodes N`` adds a downstream check: N episodes x 3 classes of 30 steps of random
controls through the multi-hypothesis EKF, from priors with several inflation factors, and
reports the final probability of the true class.

Run: ``python examples/init_study.py --episodes 200 --seed 0``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from fg_motioncomm.estimators.init import (
    ATTITUDE_STD_FLOOR,
    DEFAULT_COV_INFLATION,
    fit_pose,
    inflate_covariance,
    initialise_belief,
)
from fg_motioncomm.geometry import rotation_angle_between
from fg_motioncomm.models import paper_camera
from fg_motioncomm.running.model_world import ModelWorld
from fg_motioncomm.scenario import INIT_SIGMA, paper_Q, paper_R

#: chi2 quantiles with 6 degrees of freedom: median and 95 %.
CHI2_6_MEDIAN = 5.348
CHI2_6_Q95 = 12.592
#: Grid of the inflation search.
GRID_FACTORS = tuple(float(c) for c in range(1, 81))
GRID_FLOORS_DEG = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0)
#: Share of the prior mass that counts as "ambiguous" if no class exceeds it.
AMBIGUOUS_MAX_WEIGHT = 0.8


def _fallback_waypoints() -> tuple[np.ndarray, tuple[str, ...]]:
    """The paper codebook from the spec, if ``fg_motioncomm.formats.codebook`` is not available."""
    ph = np.radians(60.0 * np.arange(6))

    def ellipse(a_y: float, a_z: float) -> np.ndarray:
        return np.column_stack([np.zeros(6), a_y * np.sin(ph), 0.2 + a_z * np.cos(ph)])

    tilt = math.radians(35.0)
    rot = np.array([[math.cos(tilt), -math.sin(tilt)], [math.sin(tilt), math.cos(tilt)]])
    yz = np.column_stack([0.85 * np.sin(ph), 0.6 * np.cos(ph) - 0.6]) @ rot.T
    tilted = np.array([0.0, 0.0, 1.0]) + np.column_stack([np.zeros(6), yz])
    return np.stack([ellipse(0.9238, 0.8), ellipse(0.55, 0.8), tilted]), ("wide", "narrow", "tilted")


def paper_waypoints() -> tuple[np.ndarray, tuple[str, ...], str]:
    """Waypoints (M, n + 1, 3), class names and where they came from."""
    try:
        from fg_motioncomm.formats.codebook import paper_codebook
    except ImportError:
        w, names = _fallback_waypoints()
        return w, names, "spec fallback"
    cb = paper_codebook()
    return np.asarray(cb.waypoints, dtype=float), tuple(cb.class_names), "paper_codebook()"


def _nees(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    return np.einsum("ki,ki->k", err, np.linalg.solve(cov, err[..., None])[..., 0])


def _mirrored(waypoints: np.ndarray, t_true: np.ndarray, t_est: np.ndarray, min_angle_deg: float = 5.0) -> bool:
    """Whether the estimate sits on the mirror side of the planar ambiguity.

    The in-plane components of the viewing direction (receiver minus waypoint centroid) point to
    opposite sides; only counted when the true view is at least ``min_angle_deg`` off the normal.
    """
    c = waypoints.mean(axis=0)
    normal = np.linalg.svd(waypoints - c)[2][2]
    v_true, v_est = t_true - c, t_est - c
    p_true = v_true - (v_true @ normal) * normal
    p_est = v_est - (v_est @ normal) * normal
    off_normal = math.degrees(math.asin(min(1.0, np.linalg.norm(p_true) / np.linalg.norm(v_true))))
    return bool(off_normal >= min_angle_deg and p_true @ p_est < 0.0)


def collect(episodes: int, seed: int, sender_noise: bool = True) -> dict[str, np.ndarray]:
    """Run the episodes; one row per (episode, true class).

    ``sender_noise``: the raw covariance includes the sender's position error ``Q_x`` per view
    (``fit_pose``'s ``sender_cov``, the library default); ``False``: ``R`` alone, the paper's.
    """
    W, _, _ = paper_waypoints()
    camera, R, Q = paper_camera(), paper_R(), paper_Q()
    rows: dict[str, list] = {k: [] for k in ("err", "cov", "att_deg", "pos_m", "alt", "mirror", "max_w", "true_w")}
    rows["map_true"] = []
    rows["max_w_sharp"] = []
    sigma_sharp = math.sqrt(float(R[0, 0]))
    for e in range(episodes):
        for m in range(W.shape[0]):
            rng = np.random.default_rng(seed + e)
            world = ModelWorld(W, m, camera=camera, Q=Q, R=R)
            obs = world.reset(rng)
            truth = world.state[:6]
            fit = fit_pose(W[m], obs, camera, R, cov_inflation=1.0, attitude_std_floor=0.0,
                           sender_cov=Q[6:9, 6:9] if sender_noise else None)  # fmt: skip
            belief = initialise_belief(W, obs, camera, R, Q, sigma=INIT_SIGMA, sender_noise=sender_noise)
            rows["err"].append(truth - fit.pose)
            rows["cov"].append(fit.cov)
            rows["att_deg"].append(math.degrees(float(rotation_angle_between(truth[:3], fit.omega))))
            rows["pos_m"].append(float(np.linalg.norm(truth[3:] - fit.t)))
            rows["alt"].append(fit.method.startswith("ippe-alt"))
            rows["mirror"].append(_mirrored(W[m], truth[3:], fit.t))
            rows["max_w"].append(float(np.max(belief.weights)))
            rows["true_w"].append(float(belief.weights[m]))
            rows["map_true"].append(belief.map_index == m)
            # eq. 22 with sigma at the pixel noise: log-weights scale with 1 / sigma^2
            sharp = belief.log_weights * (INIT_SIGMA / sigma_sharp) ** 2
            rows["max_w_sharp"].append(float(np.exp(np.max(sharp) - np.logaddexp.reduce(sharp))))
    return {k: np.asarray(v) for k, v in rows.items()}


def nees_stats(err: np.ndarray, cov: np.ndarray, factor: float, floor_rad: float) -> dict[str, float]:
    """Mean, median, 95th percentile of the NEES and the share inside the chi2(6) 95 % ellipsoid."""
    n = _nees(err, inflate_covariance(cov, factor, floor_rad))
    return {
        "mean": float(np.mean(n)),
        "median": float(np.median(n)),
        "p95": float(np.percentile(n, 95)),
        "inside95": float(np.mean(n <= CHI2_6_Q95)),
    }


def recommend(err: np.ndarray, cov: np.ndarray) -> tuple[float, float]:
    """``(c, f)`` of the grid (``f`` in rad) with NEES p95 below 12.59 and the mean NEES closest to 6.

    For each floor the smallest feasible ``c`` has the largest mean; the best of those is kept.
    """
    best: tuple[float, float, float] | None = None
    for f_deg in GRID_FLOORS_DEG:
        for c in GRID_FACTORS:
            s = nees_stats(err, cov, c, math.radians(f_deg))
            if s["p95"] < CHI2_6_Q95:
                if best is None or abs(s["mean"] - 6.0) < abs(best[2] - 6.0):
                    best = (c, math.radians(f_deg), s["mean"])
                break
    if best is None:
        return GRID_FACTORS[-1], 0.0
    return best[0], best[1]


def ekf_check(episodes: int, seed: int, factors: tuple[float, ...], steps: int = 30) -> dict[float, dict[str, float]]:
    """Final P(true class) after ``steps`` random controls through the EKF, per inflation factor."""
    from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
    from fg_motioncomm.scenario import paper_actions

    W, _, _ = paper_waypoints()
    camera, R, Q = paper_camera(), paper_R(), paper_Q()
    actions = paper_actions()
    ekf = MultiHypothesisEKF(W, camera, Q, R)
    out: dict[float, list[tuple[float, bool]]] = {c: [] for c in factors}
    for e in range(episodes):
        for m in range(W.shape[0]):
            rng = np.random.default_rng(seed + e)
            world = ModelWorld(W, m, camera=camera, Q=Q, R=R)
            obs = world.reset(rng)
            controls = [actions[rng.integers(len(actions))] for _ in range(steps)]
            zs = [world.step(u, rng) for u in controls]
            for c in factors:
                b = initialise_belief(W, obs, camera, R, Q, cov_inflation=c, attitude_std_floor=0.0)
                for u, z in zip(controls, zs, strict=True):
                    b = ekf.step(b, u, z)
                out[c].append((float(b.weights[m]), b.map_index == m))
    return {
        c: {"p_true_mean": float(np.mean([r[0] for r in v])), "map_correct": float(np.mean([r[1] for r in v]))}
        for c, v in out.items()
    }


def _quantiles(x: np.ndarray) -> dict[str, float]:
    q = np.percentile(x, [50, 90, 99, 100])
    return {"median": float(q[0]), "p90": float(q[1]), "p99": float(q[2]), "max": float(q[3])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=200, help="episodes (each is run once per true class)")
    ap.add_argument("--seed", type=int, default=0, help="episode e uses numpy.random.default_rng(seed + e)")
    ap.add_argument("--json", help="also write the numbers to this JSON file")
    ap.add_argument("--ekf-episodes", type=int, default=0, help="downstream EKF check with this many episodes (0: off)")
    ap.add_argument("--no-sender-noise", action="store_true", help="covariance from R alone (the paper's)")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be >= 1")

    W, names, source = paper_waypoints()
    t0 = time.perf_counter()
    d = collect(args.episodes, args.seed, sender_noise=not args.no_sender_noise)
    elapsed = time.perf_counter() - t0
    n_rows = len(d["att_deg"])
    err, cov = d["err"], d["cov"]

    c_mean = float(np.mean(_nees(err, cov)) / 6.0)  # scalar that makes the mean NEES 6
    c_rec, f_rec = recommend(err, cov)
    configs = [
        ("raw Gauss-Newton", 1.0, 0.0),
        ("scalar, mean NEES = 6", c_mean, 0.0),
        ("grid, p95 < 12.59", c_rec, f_rec),
        ("library default", DEFAULT_COV_INFLATION, ATTITUDE_STD_FLOOR),
    ]

    print(
        f"codebook: {source}, classes {', '.join(names)}; {args.episodes} episodes x {W.shape[0]} true classes "
        f"= {n_rows} fits, seed {args.seed} ({elapsed:.1f} s)"
    )
    print()
    print("pose error of the true class (raw fit)")
    print(f"  {'':24s} {'median':>8s} {'p90':>8s} {'p99':>8s} {'max':>8s}")
    for label, key in (("attitude error (deg)", "att_deg"), ("position error (m)", "pos_m")):
        q = np.percentile(d[key], [50, 90, 99, 100])
        print(f"  {label:24s} " + " ".join(f"{v:8.3f}" for v in q))
    print(f"  IPPE second candidate kept: {np.mean(d['alt']):.1%}; mirror-side solution: {np.mean(d['mirror']):.1%}")
    print()
    print(f"NEES of (omega, t) (ideal: mean 6, median {CHI2_6_MEDIAN}, p95 {CHI2_6_Q95}, 95 % inside)")
    print(f"  {'covariance':28s} {'c':>6s} {'floor':>9s} {'mean':>8s} {'median':>8s} {'p95':>8s} {'inside':>7s}")
    table = []
    for label, c, f in configs:
        s = nees_stats(err, cov, c, f)
        table.append({"covariance": label, "factor": c, "attitude_std_floor_deg": math.degrees(f), **s})
        print(
            f"  {label:28s} {c:6.2f} {math.degrees(f):5.1f} deg {s['mean']:8.2f} {s['median']:8.2f} "
            f"{s['p95']:8.2f} {s['inside95']:7.1%}"
        )
    s_ok = ~d["mirror"].astype(bool)
    s = nees_stats(err[s_ok], cov[s_ok], DEFAULT_COV_INFLATION, ATTITUDE_STD_FLOOR)
    print(
        f"  {'default, mirror cases out':28s} {'':6s} {'':9s} {s['mean']:8.2f} {s['median']:8.2f} {s['p95']:8.2f} "
        f"{s['inside95']:7.1%}"
    )
    print()
    print(f"prior weights (eq. 22, sigma = {INIT_SIGMA:g} px)")
    ambiguous = np.mean(d["max_w"] <= AMBIGUOUS_MAX_WEIGHT)
    print(f"  share of fits with max weight <= {AMBIGUOUS_MAX_WEIGHT}: {ambiguous:.1%}")
    q = np.percentile(d["max_w"], [50, 90, 100])
    print(f"  max weight median / p90 / max: {q[0]:.3f} / {q[1]:.3f} / {q[2]:.3f}")
    print(
        f"  weight of the true class: mean {np.mean(d['true_w']):.3f}; "
        f"true class is the MAP: {np.mean(d['map_true']):.1%}"
    )
    ambiguous_sharp = np.mean(d["max_w_sharp"] <= AMBIGUOUS_MAX_WEIGHT)
    print(
        f"  (for comparison, sigma = sqrt(R_11) = {math.sqrt(paper_R()[0, 0]):.2f} px: share with max weight <= "
        f"{AMBIGUOUS_MAX_WEIGHT}: {ambiguous_sharp:.1%})"
    )

    ekf: dict[float, dict[str, float]] = {}
    if args.ekf_episodes > 0:
        factors = (1.0, 5.0, DEFAULT_COV_INFLATION, round(c_rec))
        t0 = time.perf_counter()
        ekf = ekf_check(args.ekf_episodes, args.seed + 100_000, factors)
        print()
        print(
            f"downstream EKF, {args.ekf_episodes} x {W.shape[0]} episodes of 30 random controls "
            f"(seeds from {args.seed + 100_000}, {time.perf_counter() - t0:.1f} s)"
        )
        print(f"  {'c':>6s} {'P(true) mean':>13s} {'MAP = true':>11s}")
        for c, v in ekf.items():
            print(f"  {c:6.1f} {v['p_true_mean']:13.3f} {v['map_correct']:11.1%}")

    if args.json:
        out = {
            "episodes": args.episodes,
            "seed": args.seed,
            "fits": n_rows,
            "codebook": source,
            "attitude_error_deg": _quantiles(d["att_deg"]),
            "position_error_m": _quantiles(d["pos_m"]),
            "ippe_second_share": float(np.mean(d["alt"])),
            "mirror_share": float(np.mean(d["mirror"])),
            "nees": table,
            "ambiguous_share": float(ambiguous),
            "ambiguous_share_sigma_pixel_noise": float(ambiguous_sharp),
            "true_class_map_share": float(np.mean(d["map_true"])),
            "ekf_check": {str(c): v for c, v in ekf.items()},
        }
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
