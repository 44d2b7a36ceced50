"""Does a richer start make decoding more trustworthy? Paired closed-loop episodes over start mixtures.

    python examples/init_modes_study.py [--codebook paper] [--episodes 150] [--arms 1:0,4:0,1:1]
        [--policy mcts] [--estimator ekf] [--seed 7] [--workers 2] [--json out.json]

An arm ``K:S[:T[:C]]`` starts from up to ``K`` local minima of eq. 21 per class (``init_modes``),
conditioned on a level receiver with roll and pitch known to ``T`` degrees (``init_tilt_std``,
``estimators.tilt.condition_on_tilt``; 0 or absent: not at all), each split ``S`` times along its
most informative direction (``init_split``, each split triples the components:
``estimators.mixture.split_informative``); ``C`` manages the components after every step
(``estimators.mixture.manage_mixture``: 0 or absent: never; ``inf``: prune, merge and cap; a
number: also split a component whose curvature ratio exceeds it).

Episode ``e`` has the seed ``seed_sequence(seed, e)`` and the true class ``e % M``, as in
``fgmc experiment`` (so the one-mode arm reproduces that experiment's arm exactly). Every arm
runs the same episodes with ``run_episode(..., decoder=spec)``, the spec's start
``StartSettings(modes=K, split=S)``: ``1:0`` is the paper's prior, one Gaussian per class. The
arms are scored as ``fgmc experiment`` scores an arm (``metrics.arm_metrics``) and set against
the first: paired final log loss and ``P(true class)`` (mean +- standard error), and how many
first 0.95-decisions went from wrong to right and back. Also reported: the components per class at the start.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
from fg_motioncomm.estimators.isam2 import ISAM2Settings
from fg_motioncomm.estimators.mixture import MixtureSettings
from fg_motioncomm.estimators.settings import StartSettings
from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.metrics import arm_metrics, decision_step, log_loss, mean_sem
from fg_motioncomm.running.closed_loop import run_episode, seed_sequence


def one(args: tuple) -> dict:
    spec, e, arm, policy, estimator, seed, steps, isam2 = args
    modes, splits, tilt_deg, manage = arm
    cb = load_codebook(spec)
    mixture = None if manage == 0 else MixtureSettings(split_above=None if math.isinf(manage) else manage)
    start = StartSettings(modes=modes, split=splits, tilt_deg=tilt_deg if tilt_deg > 0 else None)
    decoder = DEFAULT_DECODER.replace(start=start, isam2=isam2 or ISAM2Settings(), mixture=mixture)
    m = e % cb.M
    try:
        res = run_episode(
            cb, cb.class_names[m], policy=policy, decoder=decoder, estimator=estimator, steps=steps,
            seed=seed_sequence(seed, e),
        )  # fmt: skip
    except (RuntimeError, ValueError) as err:  # an initialisation or estimator failure
        return {"episode": e, "modes": arm, "error": str(err).splitlines()[0]}
    prior = res.beliefs[0]
    return {
        "episode": e,
        "modes": arm,
        "true": m,
        "weights": np.array([b.weights for b in res.beliefs]).tolist(),
        "components": int(prior.n_hypotheses),
        "components_final": int(res.beliefs[-1].n_hypotheses),
        "components_max": int(max(b.n_hypotheses for b in res.beliefs)),
        "true_components": int(prior.components_of(m).size),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--codebook", default="paper")
    ap.add_argument("--episodes", type=int, default=150)
    ap.add_argument("--arms", default="1:0,4:0,1:1",
                    help="comma-separated MODES:SPLITS[:TILT_DEG]; the first is the reference")  # fmt: skip
    ap.add_argument("--policy", default="mcts")
    ap.add_argument("--estimator", default="ekf")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    d = ISAM2Settings()  # the default decoder; these options override it
    ap.add_argument("--isam2-chart", default=d.chart, choices=("pose3", "paper"), help="with --estimator isam2")
    ap.add_argument("--isam2-relinearize", default="on", choices=("on", "off"), help="with --estimator isam2")
    ap.add_argument("--isam2-lag", type=float, default=d.lag, help="with --estimator isam2")
    args = ap.parse_args()
    isam2 = ISAM2Settings(chart=args.isam2_chart, relinearize=args.isam2_relinearize == "on", lag=args.isam2_lag)
    arms = [tuple(float(v) if i >= 2 else int(v) for i, v in enumerate((x.split(":") + ["0", "0", "0"])[:4]))
            for x in args.arms.split(",")]  # fmt: skip
    jobs = [(args.codebook, e, k, args.policy, args.estimator, args.seed, args.steps, isam2)
            for e in range(args.episodes) for k in arms]  # fmt: skip
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        out = list(pool.map(one, jobs, chunksize=4))
    failed = {r["episode"] for r in out if "error" in r}
    by = {k: sorted((r for r in out if r["modes"] == k and r["episode"] not in failed), key=lambda r: r["episode"])
          for k in arms}  # fmt: skip
    m = np.array([r["true"] for r in by[arms[0]]])
    W = {k: np.array([r["weights"] for r in by[k]]) for k in arms}
    N, K1, _ = W[arms[0]].shape
    what = (
        args.estimator
        if args.estimator != "isam2"
        else f"isam2 ({isam2.chart}, lag {isam2.lag:g}{', relinearised' if isam2.relinearize else ''})"
    )
    print(f"codebook {args.codebook}, {args.policy} + {what}, {N} paired episodes "
          f"({len(failed)} left out: a failure in some arm), {time.perf_counter() - t0:.0f} s")  # fmt: skip
    report = {"codebook": args.codebook, "episodes": N, "failed": sorted(failed), "arms": {}}
    for k in arms:
        a = arm_metrics(W[k], m, np.zeros((N, K1)), np.zeros((N, K1)), np.zeros((N, K1)), np.zeros((N, 0)),
                        np.zeros((N, 0)))  # fmt: skip
        comps = np.mean([r["components"] for r in by[k]])
        true_c = np.mean([r["true_components"] for r in by[k]])
        final_c = np.mean([r["components_final"] for r in by[k]])
        max_c = np.mean([r["components_max"] for r in by[k]])
        ll = a["log_loss_final"]
        wr = a["wrong_decision_shares"]
        dec = a["decided_shares"]
        row = {"accuracy": a["decoding_accuracy"], "log_loss_final": ll, "ece": a["ece"], "decided_shares": dec,
               "wrong_decision_shares": wr, "components": comps, "true_class_components": true_c,
               "components_final": final_c, "components_max": max_c}  # fmt: skip
        line = (f"modes {k[0]} split {k[1]} tilt {k[2]:g} deg manage {k[3]:g}: components {comps:.2f} at the start "
                f"(true class {true_c:.2f}), {max_c:.2f} at most, {final_c:.2f} at the end; "
                f"accuracy {a['decoding_accuracy']:.3f}, "
                f"log loss@K {ll['mean']:.3f} ± {ll['sem']:.3f}, ECE {a['ece']:.3f}, wrong at 0.9/0.95/0.99 "
                + "/".join("-" if wr[t] is None else f"{wr[t]:.1%}" for t in wr)
                + " of " + "/".join(f"{dec[t]:.0%}" for t in dec) + " decided")  # fmt: skip
        if k != arms[0]:
            ref = W[arms[0]]
            d_ll = [log_loss(W[k][i], m[i])[-1] - log_loss(ref[i], m[i])[-1] for i in range(N)]
            d_p = W[k][np.arange(N), -1, m] - ref[np.arange(N), -1, m]

            def wrong(X: np.ndarray, i: int) -> bool | None:
                s = decision_step(X[i])
                return None if s is None else bool(X[i, s].argmax() != m[i])

            flips = [(wrong(ref, i), wrong(W[k], i)) for i in range(N)]
            w2r = sum(x is True and y is False for x, y in flips)
            r2w = sum(x is False and y is True for x, y in flips)
            (mu, se), (mp, sp) = mean_sem(d_ll), mean_sem(d_p)
            row["paired"] = {"log_loss_final": [float(mu), float(se)], "p_true_final": [float(mp), float(sp)],
                             "wrong_to_right": w2r, "right_to_wrong": r2w}  # fmt: skip
            line += (f"; paired vs {':'.join(f'{v:g}' for v in arms[0])}: log loss {mu:+.3f} ± {se:.3f}, "
                     f"P(true) {mp:+.3f} ± {sp:.3f}, "
                     f"decisions wrong->right {w2r}, right->wrong {r2w}")  # fmt: skip
        report["arms"][":".join(f"{v:g}" for v in k)] = row
        print(line)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
