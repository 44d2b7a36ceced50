"""Paired comparison of the planners on the paper scenario (Sec. VI-B, Fig. 6).

Every episode is run once per policy with the same true class, true start and noise (the
episode's seed streams, see ``fg_motioncomm.running.closed_loop``): the differences between
policies are paired. Episode ``e`` uses ``SeedSequence(seed).spawn_key + (e,)`` and the class
``classes[e % M]`` (10 episodes per class for 30 episodes and the paper's 3 classes).

Reported per policy: final classification error ``1 - P(m_true)`` and entropy (mean and
standard error over episodes), their paired differences against MCTS, the share of steps
without an observation, the share of episodes whose final MAP class is the true one, the median
planning time, and the per-step means (the curves of Fig. 6).

Usage::

    python examples/compare_policies.py --episodes 30 --seed 0 --workers 2 [--json results.json]
    python examples/compare_policies.py --policies mcts,greedy --final visits   # an ablation
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import time

import numpy as np

POLICIES = ("mcts", "greedy", "random", "stay")


def run_episode(job: tuple[int, int, int, str, tuple[str, ...], str, dict]) -> dict:
    """All policies on episode ``e``; returns per-policy curves and figures (or the error)."""
    e, seed, steps, codebook_spec, policies, estimator, dpw = job
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
    from fg_motioncomm.formats.codebook import load_codebook
    from fg_motioncomm.planners import BeliefMDP, DPWParams, make_policy
    from fg_motioncomm.running.closed_loop import run_closed_loop, seed_sequence
    from fg_motioncomm.running.model_world import ModelWorld

    cb = load_codebook(codebook_spec)
    W = np.asarray(cb.waypoints)
    m = e % cb.M
    mdp = BeliefMDP(MultiHypothesisEKF(W))
    out: dict = {"episode": e, "class": cb.class_names[m], "policies": {}}
    t0 = time.perf_counter()
    for name in policies:
        policy = make_policy(name, mdp, params=DPWParams(**dpw))
        try:
            res = run_closed_loop(
                cb, ModelWorld(W, m), policy, steps=steps, estimator=estimator,
                seed=seed_sequence(seed, e), true_class=cb.class_names[m],
            )  # fmt: skip
        except InputError as err:
            out["error"] = str(err)
            return out
        p_true = np.array([b.weights[m] for b in res.beliefs])
        out["policies"][name] = {
            "class_error": (1.0 - p_true).tolist(),
            "entropy": [b.entropy for b in res.beliefs],
            "map_correct": bool(res.beliefs[-1].map_index == m),
            "no_observation_share": res.no_observation_share,
            "plan_s": res.plan_seconds.tolist(),
        }
    out["seconds"] = time.perf_counter() - t0
    return out


def mean_sem(x: np.ndarray) -> tuple[float, float]:
    """Mean and standard error of the mean (ddof = 1)."""
    x = np.asarray(x, dtype=float)
    return float(x.mean()), float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else 0.0


def summarise(results: list[dict], policies: tuple[str, ...]) -> dict:
    """Per-policy statistics and paired differences against the first policy (MCTS)."""
    ok = [r for r in results if "error" not in r]
    ref = policies[0]
    summary: dict = {"episodes": len(ok), "skipped": [r["episode"] for r in results if "error" in r], "policies": {}}
    for name in policies:
        err = np.array([r["policies"][name]["class_error"] for r in ok])
        ent = np.array([r["policies"][name]["entropy"] for r in ok])
        d_err = err[:, -1] - np.array([r["policies"][ref]["class_error"][-1] for r in ok])
        d_ent = ent[:, -1] - np.array([r["policies"][ref]["entropy"][-1] for r in ok])
        plan = np.concatenate([r["policies"][name]["plan_s"] for r in ok])
        summary["policies"][name] = {
            "final_class_error": mean_sem(err[:, -1]),
            "final_entropy": mean_sem(ent[:, -1]),
            "diff_class_error_vs_" + ref: mean_sem(d_err),
            "diff_entropy_vs_" + ref: mean_sem(d_ent),
            "no_observation_share": float(np.mean([r["policies"][name]["no_observation_share"] for r in ok])),
            "map_correct_share": float(np.mean([r["policies"][name]["map_correct"] for r in ok])),
            "plan_time_s_median": float(np.median(plan)),
            "class_error_curve": err.mean(axis=0).tolist(),
            "entropy_curve": ent.mean(axis=0).tolist(),
        }
    return summary


def format_summary(summary: dict, policies: tuple[str, ...]) -> str:
    """Markdown tables of :func:`summarise`."""
    ref = policies[0]
    lines = [
        f"{summary['episodes']} paired episodes"
        + (f" (skipped, initialisation failed: {summary['skipped']})" if summary["skipped"] else ""),
        "",
        f"| policy | final error 1-P(m_true) | final entropy (nats) | error - {ref} | entropy - {ref} "
        "| MAP correct | steps without obs. | plan time (median) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name in policies:
        s = summary["policies"][name]
        e, es = s["final_class_error"]
        h, hs = s["final_entropy"]
        de, des = s["diff_class_error_vs_" + ref]
        dh, dhs = s["diff_entropy_vs_" + ref]
        t = s["plan_time_s_median"]
        t_txt = f"{t * 1e3:.2f} ms" if t >= 1e-4 else f"{t * 1e6:.1f} us"
        diff = "—" if name == ref else f"{de:+.3f} ± {des:.3f} | {dh:+.3f} ± {dhs:.3f}"
        if name == ref:
            diff = "— | —"
        lines.append(
            f"| {name} | {e:.3f} ± {es:.3f} | {h:.3f} ± {hs:.3f} | {diff} | {s['map_correct_share']:.2f} "
            f"| {s['no_observation_share']:.3f} | {t_txt} |"
        )
    K = len(summary["policies"][ref]["class_error_curve"]) - 1
    ks = list(range(0, K + 1, 5)) if K >= 5 else list(range(K + 1))
    if ks[-1] != K:
        ks.append(K)
    lines += ["", "Mean class error / entropy after k steps (Fig. 6):", ""]
    lines.append("| policy | " + " | ".join(f"k={k}" for k in ks) + " |")
    lines.append("|---|" + "---|" * len(ks))
    for name in policies:
        s = summary["policies"][name]
        cells = [f"{s['class_error_curve'][k]:.3f} / {s['entropy_curve'][k]:.3f}" for k in ks]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the comparison and print the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--codebook", default="paper")
    ap.add_argument("--estimator", default="ekf")
    ap.add_argument("--policies", default=",".join(POLICIES), help="comma-separated; the first is the reference")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--iterations", type=int, default=400, help="MCTS iterations per action")
    ap.add_argument("--final", choices=["mean", "visits"], default="mean", help="MCTS root choice")
    ap.add_argument("--k-ucb", type=float, default=10.0, help="MCTS exploration constant (eq. 28)")
    ap.add_argument("--json", default=None, help="also write the per-episode results and summary here")
    args = ap.parse_args(argv)
    policies = tuple(p.strip() for p in args.policies.split(",") if p.strip())
    dpw = {"iterations": args.iterations, "final": args.final, "k_ucb": args.k_ucb}
    jobs = [(e, args.seed, args.steps, args.codebook, policies, args.estimator, dpw) for e in range(args.episodes)]
    t0 = time.perf_counter()
    results = []
    ctx = mp.get_context("spawn")  # no inherited state; every worker loads the cached kernels
    with ctx.Pool(args.workers) if args.workers > 1 else _Serial() as pool:
        for r in pool.imap(run_episode, jobs):
            results.append(r)
            if "error" in r:
                line = f"skipped: {r['error']}"
            else:
                line = "  ".join(
                    f"{n} err {r['policies'][n]['class_error'][-1]:.3f} H {r['policies'][n]['entropy'][-1]:.3f}"
                    for n in policies
                )
                line += f"  ({r['seconds']:.1f} s)"
            print(f"episode {r['episode'] + 1:>3}/{args.episodes} class {r['class']:<8} {line}", file=sys.stderr)
    summary = summarise(results, policies)
    print(format_summary(summary, policies))
    print(
        f"\n({time.perf_counter() - t0:.0f} s with {args.workers} worker(s); "
        f"python examples/compare_policies.py --episodes {args.episodes} --steps {args.steps} --seed {args.seed} "
        f"--iterations {args.iterations} --final {args.final} --k-ucb {args.k_ucb:g})"
    )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"args": vars(args), "summary": summary, "episodes": results}, f)
    return 0


class _Serial:
    """Stand-in for a pool with one worker."""

    def __enter__(self) -> _Serial:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    @staticmethod
    def imap(fn, jobs):
        return map(fn, jobs)


if __name__ == "__main__":
    sys.exit(main())
