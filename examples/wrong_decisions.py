"""Where do confidently wrong decisions come from? The true class's state at the decision, and the reference.

    python examples/wrong_decisions.py LOG_FOLDER [--json out.json] [--particles 10000] [--workers 2]

Every ``fgmc-episode/1`` log of the folder (with a truth class, e.g. ``fgmc experiment``'s
``logs/model-mcts-isam2/``) is replayed with the default decoder. For each episode that decides
(first step ``d`` with P(MAP) > 0.95) it reports whether the decision was right, and for the true
class's most probable component at ``d`` and at the start: the NEES (9 dof) and the pose block's
(6 dof) of the true state, the attitude error (deg) and position error (m), and the attitude
standard deviation (deg). For the wrong decisions it also runs the particle reference
(:func:`fg_motioncomm.estimators.reference.reference_posterior`, same prior) and reports its
P(true class) at ``d`` and whether it decides, and rightly: a wrong decision that the reference
makes too is the data's (and the prior's), not the decoder's approximation.
"""

from __future__ import annotations

import argparse
import glob
import json
from concurrent.futures import ProcessPoolExecutor
from functools import partial

import numpy as np

from fg_motioncomm.estimators.reference import reference_posterior
from fg_motioncomm.formats.episode import load_episode
from fg_motioncomm.geometry import rotation_angle_between
from fg_motioncomm.metrics import decision_step
from fg_motioncomm.running.replay import replay


def one(path: str, particles: int) -> dict:
    """The row of one log (see the module docstring)."""
    log = load_episode(path)
    r = replay(log)
    W = r.weights
    m = log.codebook.index(log.truth_class)
    d = decision_step(W)
    out: dict = {"path": path, "decision": d}
    if d is None:
        return out
    out["right"] = bool(W[d].argmax() == m)
    for tag, k in (("", d), ("_start", 0)):
        b = r.beliefs[k]
        same = b.components_of(m)
        j = int(same[np.argmax(b.log_weights[same])])
        e = log.truth_states[k] - b.mean[j]
        out["nees" + tag] = float(e @ np.linalg.solve(b.cov[j], e))
        out["nees_pose" + tag] = float(e[:6] @ np.linalg.solve(b.cov[j][:6, :6], e[:6]))
        out["att_err_deg" + tag] = float(np.degrees(rotation_angle_between(log.truth_states[k, :3], b.mean[j, :3])))
        out["pos_err_m" + tag] = float(np.linalg.norm(e[3:6]))
        out["att_std_deg" + tag] = float(np.degrees(np.sqrt(np.trace(b.cov[j][:3, :3]))))
    if not out["right"]:
        P = reference_posterior(log, np.random.default_rng(1), particles=particles).probabilities
        ref_d = decision_step(P)
        out["reference_p_true_at_decision"] = float(P[d, m])
        out["reference_decision_right"] = None if ref_d is None else bool(P[ref_d].argmax() == m)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folder")
    ap.add_argument("--json", default=None)
    ap.add_argument("--particles", type=int, default=10000)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    paths = sorted(glob.glob(f"{args.folder}/*.json"))
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(partial(one, particles=args.particles), paths))
    dec = [r for r in rows if r["decision"] is not None]
    print(f"{len(rows)} logs, {len(dec)} decide, {sum(not r['right'] for r in dec)} of them wrongly")
    for key in ("nees", "nees_pose", "att_err_deg", "pos_err_m", "att_std_deg", "nees_start", "att_err_deg_start"):
        med = {ok: np.median([r[key] for r in dec if r["right"] == ok] or [np.nan]) for ok in (True, False)}
        print(f"  {key:18s} median: right {med[True]:8.2f}   wrong {med[False]:8.2f}")
    wrong = [r for r in dec if not r["right"]]
    print("  reference P(true) at the wrong decisions:", [round(r["reference_p_true_at_decision"], 3) for r in wrong])
    print("  reference decides (right?):", [r["reference_decision_right"] for r in wrong])
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
