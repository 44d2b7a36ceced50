"""Planner arms on the same episodes: error at the last step, decisions and plan time, paired.

    python examples/planner_arms.py REF ARM [ARM ...] [--labels L1,L2,...] [--json out.json]

Each of ``REF`` and ``ARM`` is ``FOLDER:POLICY``: the rows of policy ``POLICY`` in the
``fgmc experiment`` folder ``FOLDER``. Folders compared must have been run with the same
``--codebook``, ``--episodes`` and ``--seed`` (episode ``e`` then has the same true class,
start and world noise in every arm) and may differ in ``--planner`` or ``--policies``. For each
arm it prints, over the episodes both it and the reference finished:

- ``error@K``: the class error at the last step, ``1 - P(true class)``, its mean, and the
  paired difference *arm minus reference* (positive: the arm ends further from the truth) as
  mean ± standard error;
- ``entropy``: the final class entropy (nats);
- ``decided``: the share of episodes with a first P > 0.95 decision within the episode, and how
  many of those were wrong;
- ``plan ms``: the median planning time per action over every step of every episode.

A last block pools each arm's episodes over several reference/arm groups when ``--group`` is
given several times (one codebook each).

Message runs (``--message-length``) get a second block per group: the right and wrong symbols of
each arm, their paired differences per episode, arm minus reference (mean ± standard error), the
symbols' log loss (the mean of ``-ln P(sent class)`` at each symbol's end), and the median time of
a *planned* action (a held step the receiver did not ask the planner about is left out).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.results import read_results
from fg_motioncomm.metrics import decision_step


def load_arm(spec: str) -> dict[int, dict]:
    """Rows of one arm, ``FOLDER:POLICY``, by episode (rows with an error left out)."""
    folder, _, policy = spec.rpartition(":")
    if not folder or not policy:
        raise SystemExit(f"arm: expected FOLDER:POLICY, got {spec!r}")
    path = Path(folder) / "results.jsonl"
    if not path.is_file():
        raise SystemExit(f"arm: {path} does not exist")
    # read_results: validated rows, and a line a running experiment is still writing left out
    try:
        rows = read_results(path)
    except InputError as err:
        raise SystemExit(f"arm: {err}") from None
    return {r["episode"]: r for r in rows if r["policy"] == policy and "error" not in r}


def episode_figures(r: dict) -> dict[str, float]:
    """The per-episode figures of one row."""
    w = np.array(r["weights"])
    m = r["classes"].index(r["class"])
    d = decision_step(w)
    return {
        "error": float(1.0 - w[-1, m]),
        "entropy": float(r["entropy"][-1]),
        "decided": float(d is not None),
        "wrong": float(d is not None and int(np.argmax(w[d])) != m),
        "plan_ms": [1e3 * t for t in r.get("plan_time_s", []) if t is not None],
    }


def symbol_figures(r: dict) -> dict:
    """Right and wrong symbols, the symbols' mean log loss and the planned steps' times of one message row."""
    right = wrong = 0
    losses = []
    for sym in r["symbols"]:
        if sym["decided"] is not None:
            right += sym["decided"] == sym["class"]
            wrong += sym["decided"] != sym["class"]
        p = sym["posterior"][r["classes"].index(sym["class"])]
        losses.append(-np.log(max(p, 1e-12)))
    planned = [1e3 * t for t in r.get("plan_time_s", []) if t]
    return {
        "right": right,
        "wrong": wrong,
        "symbols": len(r["symbols"]),
        "loss": float(np.mean(losses)),
        "planned": planned,
    }


def compare_symbols(ref: dict[int, dict], arm: dict[int, dict]) -> dict:
    """Paired symbol figures of ``arm`` against ``ref`` over their common episodes."""
    common = sorted(set(ref) & set(arm))
    a = [symbol_figures(arm[e]) for e in common]
    b = [symbol_figures(ref[e]) for e in common]
    n = len(common)

    def paired(key: str) -> tuple[float, float]:
        d = np.array([x[key] - y[key] for x, y in zip(a, b, strict=True)], dtype=float)
        return float(d.mean()), float(d.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")

    planned = [t for x in a for t in x["planned"]]
    return {
        "episodes": n,
        "symbols": int(sum(x["symbols"] for x in a)),
        "right": int(sum(x["right"] for x in a)),
        "wrong": int(sum(x["wrong"] for x in a)),
        "right_diff": paired("right"),
        "wrong_diff": paired("wrong"),
        "loss": float(np.mean([x["loss"] for x in a])),
        "loss_diff": paired("loss"),
        "planned_ms": float(np.median(planned)) if planned else float("nan"),
        "planned_steps": len(planned),
    }


def compare(ref: dict[int, dict], arm: dict[int, dict]) -> dict[str, float]:
    """Paired figures of ``arm`` against ``ref`` over their common episodes."""
    common = sorted(set(ref) & set(arm))
    if not common:
        raise SystemExit("no episode in common: were the arms run with the same --seed and --episodes?")
    a = [episode_figures(arm[e]) for e in common]
    b = [episode_figures(ref[e]) for e in common]
    diff = np.array([x["error"] - y["error"] for x, y in zip(a, b, strict=True)])
    plan = [t for x in a for t in x["plan_ms"]]
    n = len(common)
    return {
        "episodes": n,
        "error": float(np.mean([x["error"] for x in a])),
        "gain": float(diff.mean()),
        "gain_se": float(diff.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan"),
        "entropy": float(np.mean([x["entropy"] for x in a])),
        "decided": float(np.mean([x["decided"] for x in a])),
        "wrong": int(sum(x["wrong"] for x in a)),
        "n_decided": int(sum(x["decided"] for x in a)),
        "plan_ms": float(np.median(plan)) if plan else float("nan"),
        "diffs": diff.tolist(),
    }


def draw(pooled: dict[str, list[float]], title: str, path: Path) -> Path:
    """Each arm's pooled paired difference in error@K with a ± 2 standard error bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(pooled)
    d = [np.asarray(pooled[k]) for k in labels]
    mean = np.array([x.mean() for x in d])
    se = np.array([x.std(ddof=1) / np.sqrt(x.size) for x in d])
    fig, ax = plt.subplots(figsize=(6.4, 0.45 * len(labels) + 1.2), layout="constrained")
    y = np.arange(len(labels))[::-1]
    ax.errorbar(mean, y, xerr=2 * se, fmt="o", color="C0", capsize=3)
    ax.axvline(0.0, color="0.5", lw=1)
    ax.set_yticks(y, labels)
    ax.set_xlabel("error at the last step, arm minus reference\n(mean ± 2 standard errors of the paired difference)")
    ax.set_title(title, fontsize=9)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--group", action="append", nargs="+", metavar="ARM", required=True,
        help="REF ARM [ARM ...] on one codebook (FOLDER:POLICY each); repeat for more codebooks",
    )  # fmt: skip
    ap.add_argument("--labels", help="comma-separated names of the arms, in the order of each group's ARMs")
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--figure", type=Path, help="PNG of each arm's pooled paired difference, ± 2 standard errors")
    ap.add_argument("--title", help="the figure's title (default: what was pooled against what)")
    args = ap.parse_args()
    pooled: dict[str, list[float]] = {}
    out = []
    for group in args.group:
        if len(group) < 2:
            raise SystemExit("--group: expected REF and at least one ARM")
        ref = load_arm(group[0])
        labels = args.labels.split(",") if args.labels else group[1:]
        if len(labels) != len(group) - 1:
            raise SystemExit(f"--labels: {len(labels)} names for {len(group) - 1} arms")
        print(f"reference {group[0]}")
        head = f"  {'arm':28s} {'ep':>4s} {'error@K':>8s} {'arm - ref':>17s}"
        print(head + f" {'entropy':>8s} {'decided':>8s} {'wrong':>9s} {'plan ms':>8s}")
        f = compare(ref, ref)
        print(
            f"  {'(reference)':28s} {f['episodes']:4d} {f['error']:8.3f} {'':17s}"
            f" {f['entropy']:8.3f} {f['decided']:8.2f} {f['wrong']:4d}/{f['n_decided']:<4d} {f['plan_ms']:8.2f}"
        )
        for label, spec in zip(labels, group[1:], strict=True):
            f = compare(ref, load_arm(spec))
            pooled.setdefault(label, []).extend(f["diffs"])
            print(
                f"  {label:28s} {f['episodes']:4d} {f['error']:8.3f} {f['gain']:+8.3f} ± {f['gain_se']:.3f}"
                f" {f['entropy']:8.3f} {f['decided']:8.2f} {f['wrong']:4d}/{f['n_decided']:<4d} {f['plan_ms']:8.2f}"
            )
            out.append(
                {"reference": group[0], "arm": spec, "label": label} | {k: v for k, v in f.items() if k != "diffs"}
            )
        if any("symbols" in r for r in ref.values()):
            print("  symbols (arm - ref per episode)")
            head = f"  {'arm':28s} {'right':>9s} {'right diff':>16s} {'wrong':>7s} {'wrong diff':>16s}"
            print(head + f" {'log loss':>9s} {'planned ms':>11s}")
            for label, spec in zip(["(reference)", *labels], group, strict=True):
                m = compare_symbols(ref, load_arm(spec))
                print(
                    f"  {label:28s} {m['right']:4d}/{m['symbols']:<4d}"
                    f" {m['right_diff'][0]:+7.3f} ± {m['right_diff'][1]:.3f}"
                    f" {m['wrong']:7d} {m['wrong_diff'][0]:+7.3f} ± {m['wrong_diff'][1]:.3f} {m['loss']:9.3f}"
                    f" {m['planned_ms']:11.2f}"
                )
                out.append({"reference": group[0], "arm": spec, "label": label, "symbols": m})
    if len(args.group) > 1:
        print("pooled, arm minus reference")
        for label, d in pooled.items():
            d = np.asarray(d)
            print(f"  {label:28s} {d.size:4d} {d.mean():+8.3f} ± {d.std(ddof=1) / np.sqrt(d.size):.3f}")
    if args.figure:
        n = len(args.group)
        title = args.title or f"pooled over {n} group{'s' if n > 1 else ''}; reference: each group's first arm"
        print(f"wrote {draw(pooled, title, args.figure)}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
