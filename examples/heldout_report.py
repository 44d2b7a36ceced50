"""The decoder on held-out codebooks, judged against the particle reference on the same logs.

    python examples/heldout_report.py RUN_FOLDER [RUN_FOLDER ...] [--reference-logs 30]
        [--particles 10000] [--workers 2] [--arms mcts] [--json out.json] [--figure out.png]
        [--previous earlier.json]

Each ``RUN_FOLDER`` is an ``fgmc experiment`` folder (its ``results.jsonl``, ``summary.json`` and
``logs/``). Per folder and arm it reports the accuracy at the last step, the final log loss, the
ECE, the wrong first P > 0.95 decisions, and from the particle reference
(:func:`fg_motioncomm.estimators.reference.reference_posterior`, 10 000 particles per class, the
log's own start):

- on the first ``--reference-logs`` episodes: the mean KL(reference || decoder) over steps 1..K
  (mean ± standard error over logs), the share of steps where both give the same MAP class, and
  the reference's own wrong first decisions on those logs beside the decoder's;
- for every wrong first decision of the arm: whether the reference decided wrong too
  (information: the views allowed it), decided right, or never decided (approximation).

The reference's stream for a log is ``default_rng(episode)``, so a rerun gives the same numbers.
``--figure`` draws, per decoder (the arms' ``decoder`` with particle class weights or without),
the reliability diagram pooled over every step of every episode of the folders, and per codebook
the wrong first decisions split into information and approximation. ``--previous`` adds the rows
of an earlier ``--json`` (its references are not computed again).
"""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

import numpy as np

from fg_motioncomm.estimators.reference import kl_from_reference, map_agreement, reference_posterior
from fg_motioncomm.formats.results import load_summary, read_results
from fg_motioncomm.metrics import decision_step


def _reference(path: str, episode: int, particles: int) -> dict:
    ref = reference_posterior(path, np.random.default_rng(episode), particles=particles)
    return {"path": path, "probabilities": ref.probabilities.tolist(), "seconds": ref.seconds}


def _first_decision(weights: np.ndarray, true_index: int) -> str | None:
    """``"right"``, ``"wrong"`` or ``None`` (never above 0.95): the first P > 0.95 decision."""
    d = decision_step(weights)
    if d is None:
        return None
    return "right" if int(np.argmax(weights[d])) == true_index else "wrong"


def decoder_label(arm: dict) -> str:
    """``"particle weights"`` or ``"hypotheses' weights"``: how the arm's decoder weighs the classes."""
    count = arm.get("decoder", {}).get("particles", {}).get("count", 0)
    return f"particle weights ({count} per class)" if count else "hypotheses' weights"


def report(folder: Path, reference_logs: int, particles: int, workers: int, arms: set[str] | None = None) -> list[dict]:
    """One row per arm of the run in ``folder`` (module docstring); ``arms``: only these policies."""
    rows = read_results(folder / "results.jsonl")
    summary = load_summary(folder)
    out = []
    for arm in summary["arms"]:
        if arms is not None and arm["policy"] not in arms:
            continue
        key = (arm["policy"], arm["estimator"], arm["world"])
        mine = sorted(
            (r for r in rows if (r["policy"], r["estimator"], r["world"]) == key and "error" not in r),
            key=lambda r: r["episode"],
        )
        decided = {r["episode"]: _first_decision(np.array(r["weights"]), r["classes"].index(r["class"])) for r in mine}
        wrong = [r for r in mine if decided[r["episode"]] == "wrong"]
        sample = mine[:reference_logs]
        todo = {r["episode"]: r for r in sample + wrong}
        with ProcessPoolExecutor(workers) as pool:
            refs = list(pool.map(partial(_reference, particles=particles),
                                 [str(folder / r["log"]) for r in todo.values()], list(todo)))  # fmt: skip
        ref_of = dict(zip(todo, refs, strict=True))
        kls, agree, ref_wrong, dec_wrong = [], [], 0, 0
        for r in sample:
            p = np.array(ref_of[r["episode"]]["probabilities"])
            w = np.array(r["weights"])
            with np.errstate(divide="ignore"):
                kls.append(float(np.mean(kl_from_reference(p[1:], np.log(w[1:])))))
            agree.extend(map_agreement(p[1:], w[1:]).tolist())
            ti = r["classes"].index(r["class"])
            ref_wrong += _first_decision(p, ti) == "wrong"
            dec_wrong += decided[r["episode"]] == "wrong"
        split = {"wrong": 0, "right": 0, "undecided": 0}
        for r in wrong:
            verdict = _first_decision(np.array(ref_of[r["episode"]]["probabilities"]), r["classes"].index(r["class"]))
            split[verdict or "undecided"] += 1
        n_decided = sum(v is not None for v in decided.values())
        kl = np.array(kls)
        pmap = np.concatenate([np.array(r["weights"]).max(axis=1) for r in mine])
        right = np.concatenate([np.array(r["weights"]).argmax(axis=1) == r["classes"].index(r["class"]) for r in mine])
        out.append({
            "run": str(folder), "codebook": summary["codebook"], "policy": arm["policy"], "episodes": len(mine),
            "decoder": decoder_label(arm), "p_map": pmap.tolist(), "map_right": right.tolist(),
            "accuracy": arm["decoding_accuracy"], "log_loss_final": arm["log_loss_final"], "ece": arm["ece"],
            "decided": n_decided, "wrong": len(wrong),
            "reference_logs": len(sample),
            "kl_mean": float(kl.mean()) if kl.size else None,
            "kl_sem": float(kl.std(ddof=1) / np.sqrt(kl.size)) if kl.size > 1 else None,
            "kl_median": float(np.median(kl)) if kl.size else None,
            "map_agreement": float(np.mean(agree)) if agree else None,
            "reference_wrong_on_sample": int(ref_wrong), "decoder_wrong_on_sample": int(dec_wrong),
            "wrong_split": split,
            "reference_seconds_median": float(np.median([x["seconds"] for x in refs])) if refs else None,
        })  # fmt: skip
    return out


def figure(rows: list[dict], path: str) -> None:
    """Reliability diagrams per decoder (pooled) and the wrong decisions' split per codebook (module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fg_motioncomm.metrics import calibration_error_from_table, calibration_table

    decoders = sorted({r["decoder"] for r in rows}, reverse=True)
    codebooks = list(dict.fromkeys(r["codebook"] for r in rows))
    fig, (left, right) = plt.subplots(1, 2, figsize=(13.0, 5.2), layout="constrained")
    left.plot([0, 1], [0, 1], color="k", lw=0.8, ls=":", label="calibrated")
    colours = ["tab:blue", "tab:orange", "tab:green"]
    for i, dec in enumerate(decoders):
        mine = [r for r in rows if r["decoder"] == dec]
        table = calibration_table(np.concatenate([r["p_map"] for r in mine]),
                                  np.concatenate([r["map_right"] for r in mine]))  # fmt: skip
        x = [b["predicted"] for b in table]
        y = [b["observed"] for b in table]
        c = np.array([b["count"] for b in table], dtype=float)
        ece = calibration_error_from_table(table)
        left.plot(x, y, color=colours[i], lw=1.4, label=f"{dec}: ECE {ece:.3f}")
        left.scatter(x, y, s=15 + 185 * c / c.max(), color=colours[i], alpha=0.7, zorder=3)
        for j, cb in enumerate(codebooks):
            r = next((r for r in mine if r["codebook"] == cb), None)
            if r is None:
                continue
            xpos = j + (i - 0.5 * (len(decoders) - 1)) * 0.38
            info, approx = r["wrong_split"]["wrong"], r["wrong_split"]["right"] + r["wrong_split"]["undecided"]
            n = max(r["decided"], 1)
            right.bar(xpos, 100 * info / n, width=0.36, color=colours[i], edgecolor="k",
                      label=f"{dec}: the reference wrong too" if j == 0 else None)  # fmt: skip
            right.bar(xpos, 100 * approx / n, bottom=100 * info / n, width=0.36, color=colours[i], alpha=0.35,
                      hatch="//", edgecolor="k", label=f"{dec}: not the reference" if j == 0 else None)  # fmt: skip
    left.set_xlabel("predicted P(MAP class), every step of every episode")
    left.set_ylabel("observed share right")
    left.set_xlim(0, 1)
    left.set_ylim(0, 1.02)
    left.grid(True, alpha=0.3)
    left.legend(fontsize=8, frameon=False, loc="upper left")
    left.set_title("reliability, pooled over the codebooks", fontsize=10)
    right.axhline(3.0, color="k", lw=0.8, ls=":")
    tops = [100 * r["wrong"] / max(r["decided"], 1) for r in rows]
    right.set_ylim(0.0, 1.45 * max(tops + [3.0]))
    right.set_xticks(range(len(codebooks)), [c.replace("lookalike-", "") for c in codebooks], fontsize=8)
    right.set_ylabel("wrong first P > 0.95 decisions (% of decided)")
    right.set_title("where the wrong decisions come from (solid: information, hatched: approximation)", fontsize=10)
    right.legend(fontsize=7, frameon=False, loc="upper right")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--reference-logs", type=int, default=30)
    ap.add_argument("--particles", type=int, default=10000)
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--arms", default=None, help="comma-separated policies to report (default: all)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--figure", default=None)
    ap.add_argument("--previous", default=None, help="rows of an earlier --json to report with these")
    args = ap.parse_args()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    arms = None if args.arms is None else set(args.arms.split(","))
    rows = json.loads(Path(args.previous).read_text()) if args.previous else []
    rows += [row for f in args.folders for row in report(f, args.reference_logs, args.particles, args.workers, arms)]
    print("| codebook | arm | accuracy | final log loss | ECE | wrong first decisions "
          "| reference: wrong / right / undecided | KL(ref \\|\\| decoder), mean ± se (median) "
          "| MAP agreement | wrong on the KL logs: decoder / reference |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        s = r["wrong_split"]
        kl = "-" if r["kl_mean"] is None else f"{r['kl_mean']:.3f} ± {r['kl_sem'] or 0:.3f} ({r['kl_median']:.4f})"
        agree = "-" if r["map_agreement"] is None else f"{r['map_agreement']:.1%}"
        print(f"| {r['codebook']} | {r['policy']}, {r['decoder']} | {r['accuracy']:.3f} | "
              f"{r['log_loss_final']['mean']:.3f} | "
              f"{r['ece']:.3f} | {r['wrong']} of {r['decided']} ({r['wrong'] / max(r['decided'], 1):.1%}) | "
              f"{s['wrong']} / {s['right']} / {s['undecided']} | {kl} | {agree} | "
              f"{r['decoder_wrong_on_sample']} / {r['reference_wrong_on_sample']} of {r['reference_logs']} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    if args.figure:
        figure(rows, args.figure)


if __name__ == "__main__":
    main()
