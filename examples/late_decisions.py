"""Are the message decoder's decisions as often wrong as they say? On time against late (look-back).

    python examples/late_decisions.py RUN_FOLDER [RUN_FOLDER ...] [--json out.json] [--workers 2]

Every message log (``fgmc-episode/1`` with a ``schedule``) under ``RUN_FOLDER/logs/*/`` (an
``fgmc experiment --message-length L`` run folder) is replayed with the default decoder
(:func:`fg_motioncomm.running.message.replay_message`). For every decided symbol it records
whether the decision was taken at the symbol's end (*on time*) or later by the look-back (*late*),
whether it was right, its probability, and at the symbol's end the smallest pose NEES (6 degrees
of freedom: the receiver's attitude and position, ``mean[:6] - truth[:6]``) over the components
of the class sent and over those of the class decided. It prints, per folder and kind, the
decisions, the wrong ones and the wrong ones their probabilities expect (``sum 1 - P``), and for
the late decisions, right and wrong apart, the median of the sent class's smallest NEES and the
share above the 0.1 % bound of 6 degrees of freedom (22.46): a wrong decision whose sent class has
no component near the true pose is the start's (or the mixture's) failure, not the look-back's
bookkeeping (``docs/messages.md``, "Erasures resolved later").
"""

from __future__ import annotations

import argparse
import glob
import json
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from fg_motioncomm.formats.episode import load_episode
from fg_motioncomm.running.message import replay_message

#: The 0.999 quantile of the chi-square distribution with 6 degrees of freedom.
NEES_BOUND_6DOF = 22.46


def smallest_pose_nees(mean: np.ndarray, cov: np.ndarray, classes: np.ndarray, truth: np.ndarray, m: int) -> float:
    """The smallest 6-dof pose NEES of ``truth`` (9,) over the components of class ``m`` (``inf`` if none).

    ``mean`` (N, 9), ``cov`` (N, 9, 9), ``classes`` (N,) of one belief.
    """
    best = np.inf
    for i in np.flatnonzero(classes == m):
        e = mean[i, :6] - truth[:6]
        best = min(best, float(e @ np.linalg.solve(cov[i, :6, :6], e)))
    return best


def rows_of(path: str) -> list[dict]:
    """One row per decided symbol of the message log at ``path`` (see the module docstring)."""
    log = load_episode(path)
    if log.schedule is None or log.truth_message is None or log.truth_states is None:
        return []
    names = log.codebook.class_names
    symbols, beliefs, *_ = replay_message(log)
    rows = []
    for s in symbols:
        d = s.decision
        if d is None:
            continue
        sent = names.index(log.truth_message[s.index])
        k = s.first_step + s.steps
        b, x = beliefs[k], log.truth_states[k]
        rows.append({
            "path": path, "position": s.index, "late": bool(d.step > s.steps), "right": d.class_index == sent,
            "p": float(d.probability), "step": int(d.step), "steps": int(s.steps),
            "nees_sent": smallest_pose_nees(b.mean, b.cov, np.asarray(b.classes), x, sent),
            "nees_decided": smallest_pose_nees(b.mean, b.cov, np.asarray(b.classes), x, d.class_index),
        })  # fmt: skip
    return rows


def report(name: str, rows: list[dict]) -> None:
    """Print one folder's lines."""
    for kind, late in (("on time", False), ("late", True)):
        sel = [r for r in rows if r["late"] == late]
        wrong = sum(not r["right"] for r in sel)
        expected = sum(1.0 - r["p"] for r in sel)
        print(f"{name}: {kind}: {len(sel)} decisions, {wrong} wrong, {expected:.1f} expected from their P")
    for right in (True, False):
        sel = [r["nees_sent"] for r in rows if r["late"] and r["right"] == right]
        if sel:
            above = np.mean(np.array(sel) > NEES_BOUND_6DOF)
            print(f"  late {'right' if right else 'wrong'} ({len(sel)}): sent class's smallest pose NEES median "
                  f"{np.median(sel):.1f}, {100 * above:.0f} % above {NEES_BOUND_6DOF}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--json", default=None)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    everything = []
    for folder in args.folders:
        paths = sorted(glob.glob(os.path.join(folder, "logs", "*", "*.json")))
        with ProcessPoolExecutor(args.workers) as pool:
            rows = [r for rs in pool.map(rows_of, paths) for r in rs]
        report(os.path.basename(os.path.normpath(folder)), rows)
        everything += rows
    if len(args.folders) > 1:
        report("all", everything)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(everything, f, indent=1)


if __name__ == "__main__":
    main()
