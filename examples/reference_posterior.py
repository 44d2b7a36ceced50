"""Particle reference for the class posterior of recorded logs, its run-to-run spread, and the estimators against it.

python examples/reference_posterior.py LOG_OR_FOLDER [...] [--particles 10000] [--runs 2] [--seed 0] [--save ref.npz]

A thin script over :func:`fg_motioncomm.estimators.reference.reference_posterior` (the method and
its target: that module's docstring, ``docs/estimators.md``). Run r on log i draws from
``numpy.random.default_rng([seed, i, r])``. With ``--runs`` >= 2 it prints the spread between
runs (MAP agreement over steps 1..K, mean and largest total-variation distance) and the
estimators are compared with the runs' mean. Estimators: the EKF and five iSAM2 configurations;
per estimator the mean over logs of its mean KL(reference || estimator) over steps 1..K, with the
standard error over logs, the same paired with the EKF, and the share of steps whose MAP class
is the reference's. Set ``OPENBLAS_NUM_THREADS=1`` (3 x faster).
"""

from __future__ import annotations

import argparse
import math
import sys
from itertools import combinations
from pathlib import Path

import numpy as np

from fg_motioncomm.errors import EstimatorError, InputError, first_line
from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
from fg_motioncomm.estimators.isam2 import ISAM2Settings
from fg_motioncomm.estimators.reference import (
    DEFAULT_ITERATIONS,
    kl_from_reference,
    map_agreement,
    reference_posterior,
    total_variation,
)
from fg_motioncomm.formats.episode import load_episode
from fg_motioncomm.running.compare import expand_log_paths
from fg_motioncomm.running.replay import replay

#: (label, estimator, iSAM2 settings) of the replayed estimators.
ESTIMATORS = (
    ("ekf", "ekf", None),
    ("isam2 ekf-twin", "isam2", ISAM2Settings.ekf_twin()),
    ("isam2 relinearised", "isam2", ISAM2Settings.ekf_twin(relinearize=True)),
    ("isam2 pose3", "isam2", ISAM2Settings.ekf_twin(chart="pose3")),
    ("isam2 pose3 relin.", "isam2", ISAM2Settings.ekf_twin(chart="pose3", relinearize=True)),
    ("isam2 pose3 relin. lag 15 (default)", "isam2", ISAM2Settings()),
)


def mean_se(x: np.ndarray) -> tuple[float, float]:
    """Mean and standard error of the mean of a 1-d sample (SE NaN for one value)."""
    return float(np.mean(x)), float(np.std(x, ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="+", help="fgmc-episode/1 logs, or folders searched for them")
    ap.add_argument("--particles", type=int, default=10000, help="particles per class (default 10000)")
    ap.add_argument(
        "--iterations",
        type=int,
        default=DEFAULT_ITERATIONS,
        help=f"linearisation points of the proposal, 1 = the EKF's (default {DEFAULT_ITERATIONS})",
    )
    ap.add_argument("--seed", type=int, default=0, help="run r on log i uses default_rng([seed, i, r])")
    ap.add_argument("--runs", type=int, default=2, help="independent reference runs; >= 2 also prints their spread")
    ap.add_argument("--no-estimators", action="store_true", help="only the reference and its spread")
    ap.add_argument("--save", metavar="FILE.npz", help="write every run's log-posteriors (runs, logs, K + 1, M) here")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.seed < 0:
        ap.error("expected --runs >= 1 and --seed >= 0")
    try:
        return run(args)
    except InputError as err:
        print(f"reference_posterior.py: error: {err}", file=sys.stderr)
        return 2
    except EstimatorError as err:
        print(f"reference_posterior.py: error: {first_line(err)}", file=sys.stderr)
        return 1


def run(args: argparse.Namespace) -> int:
    if args.save and not Path(args.save).resolve().parent.is_dir():
        raise InputError(f"--save: folder {Path(args.save).resolve().parent} does not exist")
    paths = expand_log_paths(args.logs)
    logs = [load_episode(p) for p in paths]  # validate every file before the work
    refs = []  # refs[i][r]
    for i, (path, log) in enumerate(zip(paths, logs, strict=True)):
        per_run = [
            reference_posterior(
                log, np.random.default_rng([args.seed, i, r]), particles=args.particles, iterations=args.iterations
            )
            for r in range(args.runs)
        ]
        refs.append(per_run)
        line = f"[{i + 1}/{len(logs)}] {path}: {np.mean([r.seconds for r in per_run]):.1f} s per run"
        line += f", min ESS/N {min(r.min_ess for r in per_run):.2f}"
        line += f", stages/step {np.mean([r.stages[1:].mean() for r in per_run]):.1f}"
        if args.runs >= 2:
            a, b = per_run[0].probabilities[1:], per_run[1].probabilities[1:]
            line += f", MAP agreement {np.mean(map_agreement(a, b)):.1%}, max TV {total_variation(a, b).max():.3f}"
        print(line, file=sys.stderr, flush=True)
    steps = sum(log.K for log in logs)
    print(f"reference: {args.particles} particles per class x {args.runs} run(s); {len(logs)} log(s), {steps} steps")
    print(f"  time per log and run: {np.mean([r.seconds for rs in refs for r in rs]):.1f} s; "
          f"min ESS/N {min(r.min_ess for rs in refs for r in rs):.3f}")  # fmt: skip
    if args.runs >= 2:
        same, tv = [], []
        for rs in refs:
            for a, b in combinations(rs, 2):
                same.append(map_agreement(a.probabilities[1:], b.probabilities[1:]))
                tv.append(total_variation(a.probabilities[1:], b.probabilities[1:]))
        same_all, tv_all = np.concatenate(same), np.concatenate(tv)
        print(f"  run-to-run: MAP agreement {same_all.mean():.1%} of steps ({np.sum(~same_all)} differ), "
              f"TV mean {tv_all.mean():.4f}, max {tv_all.max():.4f}")  # fmt: skip
    mean_ref = [np.mean([r.probabilities for r in rs], axis=0) for rs in refs]
    if args.save:
        out = np.full((args.runs, len(logs), max(lg.K for lg in logs) + 1, max(lg.codebook.M for lg in logs)), np.nan)
        for i, rs in enumerate(refs):
            for r, ref in enumerate(rs):
                out[r, i, : ref.log_posterior.shape[0], : ref.log_posterior.shape[1]] = ref.log_posterior
        with open(args.save, "wb") as fh:  # a file object: numpy would append ".npz" to a name without it
            np.savez(fh, logpost=out, paths=np.array(paths))
        print(f"wrote {args.save}")
    if args.no_estimators:
        return 0
    kl, agree = {}, {}
    for label, name, settings in ESTIMATORS:
        spec = DEFAULT_DECODER.replace(isam2=settings or ISAM2Settings())
        per_log = [replay(log, name, decoder=spec).log_weights for log in logs]  # class weights (K + 1, M)
        kl[label] = np.array([kl_from_reference(p[1:], q[1:]).mean() for p, q in zip(mean_ref, per_log, strict=True)])
        agree[label] = np.concatenate([map_agreement(p[1:], q[1:]) for p, q in zip(mean_ref, per_log, strict=True)])
    print("per estimator: mean over logs of the mean KL(reference || estimator) over steps 1..K, +- SE over logs;")
    print("the same minus the EKF's, paired per log; share of steps with the reference's MAP class")
    print(f"{'estimator':26} {'KL(ref||est)':>16} {'KL - KL(ekf), paired':>22} {'MAP = ref MAP':>14}")
    for label in kl:
        m, se = mean_se(kl[label])
        dm, dse = mean_se(kl[label] - kl["ekf"])
        paired = "-" if label == "ekf" else f"{dm:+.3f} +- {dse:.3f}"
        print(f"{label:26} {m:8.3f} +- {se:5.3f} {paired:>22} {agree[label].mean():14.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
