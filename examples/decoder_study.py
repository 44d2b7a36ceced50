"""Which decoder can a receiver trust? Replay recorded logs with several decoders and score them.

    python examples/decoder_study.py LOG_OR_FOLDER [...] [--configs ekf,isam2,...] [--json out.json]

Every log (``fgmc-episode/1`` with a truth class, e.g. ``fgmc experiment``'s
``logs/model-mcts-ekf/``) is replayed with each decoder from the same prior; the class
probabilities of every step are scored as ``fgmc experiment`` scores an arm
(:func:`fg_motioncomm.metrics.arm_metrics`): decoding accuracy at the last step, final log loss,
ECE over all steps, and the share of wrong decisions among the episodes whose MAP probability
first exceeded 0.9 / 0.95 / 0.99. Each decoder is then set against the first one on the same
logs: the paired difference of the final log loss and of the final ``P(true class)`` (mean +-
standard error over logs), and the number of logs whose first 0.95-decision went from right to
wrong and back.

Decoders (``--configs``): ``ekf``; ``isam2`` (``ISAM2Settings.ekf_twin()``, the EKF's model and
linearisation as a smoother); ``isam2-relin`` (the same, relinearised); ``pose3`` (the Pose3-tangent
chart, first estimates); ``pose3-relin``; ``pose3-relin-lag15`` (relinearised over 15 steps: the
default ``ISAM2Settings()``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
from fg_motioncomm.estimators.isam2 import ISAM2Settings
from fg_motioncomm.formats.episode import load_episode
from fg_motioncomm.metrics import arm_metrics, decision_step, log_loss, mean_sem
from fg_motioncomm.running.compare import expand_log_paths
from fg_motioncomm.running.replay import replay

#: name -> (estimator, iSAM2 settings)
CONFIGS = {
    "ekf": ("ekf", None),
    "isam2": ("isam2", ISAM2Settings.ekf_twin()),
    "isam2-relin": ("isam2", ISAM2Settings.ekf_twin(relinearize=True)),
    "pose3": ("isam2", ISAM2Settings.ekf_twin(chart="pose3")),
    "pose3-relin": ("isam2", ISAM2Settings.ekf_twin(chart="pose3", relinearize=True)),
    "pose3-relin-lag15": ("isam2", ISAM2Settings()),
}


def decode(paths: list[str], names: list[str]) -> tuple[dict[str, np.ndarray], np.ndarray, list[str]]:
    """Class probabilities ``(N, K + 1, M)`` per decoder, true class indices ``(N,)``, failures."""
    W: dict[str, list[np.ndarray]] = {n: [] for n in names}
    truth, failed = [], []
    t0 = time.perf_counter()
    for i, path in enumerate(paths):
        log = load_episode(path)
        if log.truth_class is None:
            raise SystemExit(f"{path}: the log has no truth class to score against")
        rows = {}
        try:
            for n in names:
                est, settings = CONFIGS[n]
                spec = DEFAULT_DECODER.replace(isam2=settings or ISAM2Settings())
                rows[n] = np.array([b.weights for b in replay(log, est, decoder=spec).beliefs])
        except RuntimeError as err:  # an estimator failure: the log is left out for every decoder
            failed.append(f"{path}: {str(err).splitlines()[0]}")
            continue
        for n in names:
            W[n].append(rows[n])
        truth.append(log.codebook.index(log.truth_class))
        if (i + 1) % 25 == 0 or i + 1 == len(paths):
            rate = (i + 1) / (time.perf_counter() - t0)
            print(f"[{i + 1}/{len(paths)}] {rate:.1f} logs/s", file=sys.stderr, flush=True)
    return {n: np.array(v) for n, v in W.items()}, np.array(truth), failed


def score(W: np.ndarray, m: np.ndarray) -> dict:
    """The trust scores of one decoder over ``N`` logs (see the module docstring)."""
    N, K1, _ = W.shape
    a = arm_metrics(W, m, np.zeros((N, K1)), np.zeros((N, K1)), np.zeros((N, K1)), np.zeros((N, 0)), np.zeros((N, 0)))
    return {
        "accuracy": a["decoding_accuracy"],
        "log_loss_final": a["log_loss_final"],
        "ece": a["ece"],
        "decided_shares": a["decided_shares"],
        "wrong_decision_shares": a["wrong_decision_shares"],
    }


def paired(W: np.ndarray, W_ref: np.ndarray, m: np.ndarray) -> dict:
    """Paired differences to the reference decoder over the same logs."""
    idx = np.arange(len(m))
    ll = [log_loss(W[i], m[i])[-1] - log_loss(W_ref[i], m[i])[-1] for i in idx]
    pt = W[idx, -1, m] - W_ref[idx, -1, m]

    def wrong(X: np.ndarray, i: int) -> bool | None:
        k = decision_step(X[i])
        return None if k is None else bool(X[i, k].argmax() != m[i])

    flips = [(wrong(W_ref, i), wrong(W, i)) for i in idx]
    mu_ll, se_ll = mean_sem(ll)
    mu_p, se_p = mean_sem(pt)
    return {
        "log_loss_final": {"mean": float(mu_ll), "sem": float(se_ll)},
        "p_true_final": {"mean": float(mu_p), "sem": float(se_p)},
        "wrong_to_right": sum(a is True and b is False for a, b in flips),
        "right_to_wrong": sum(a is False and b is True for a, b in flips),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="+", help="fgmc-episode/1 logs or folders of them")
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated from {','.join(CONFIGS)}")
    ap.add_argument("--json", default=None, help="write the scores here")
    args = ap.parse_args()
    names = [c.strip() for c in args.configs.split(",") if c.strip()]
    unknown = [n for n in names if n not in CONFIGS]
    if unknown or not names:
        raise SystemExit(f"--configs: unknown {unknown} (choose from {', '.join(CONFIGS)})")
    paths = expand_log_paths(args.logs)
    W, m, failed = decode(paths, names)
    out = {"logs": len(m), "failed": failed, "decoders": {}}
    ref = names[0]
    print(f"{len(m)} logs ({len(failed)} left out: an estimator failed); paired against {ref}")
    head = f"{'decoder':<18} {'accuracy':>8} {'log loss@K':>15} {'ECE':>6} {'wrong >0.9':>11} {'>0.95':>7} {'>0.99':>7}"
    head += f"  {'paired log loss':>17} {'paired P(true)':>17} {'wrong->right':>12} {'right->wrong':>12}"
    print(head)
    print("-" * len(head))
    for n in names:
        s = score(W[n], m)
        p = paired(W[n], W[ref], m) if n != ref else None
        out["decoders"][n] = {**s, "paired_minus_" + ref: p}
        wr = s["wrong_decision_shares"]
        shares = " ".join(f"{'-' if wr[k] is None else f'{wr[k]:.1%}':>7}" for k in wr)
        ll = s["log_loss_final"]
        row = f"{n:<18} {s['accuracy']:>8.3f} {ll['mean']:>7.3f} ± {ll['sem']:.3f} {s['ece']:>6.3f} {shares:>27}"
        if p is not None:
            row += f"  {p['log_loss_final']['mean']:>+8.3f} ± {p['log_loss_final']['sem']:.3f}"
            row += f"  {p['p_true_final']['mean']:>+8.3f} ± {p['p_true_final']['sem']:.3f}"
            row += f"  {p['wrong_to_right']:>12d} {p['right_to_wrong']:>12d}"
        print(row)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=1)
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
