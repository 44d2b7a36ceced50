"""Paired differences of two decoders' arms on the same episodes (same seeds), mean ± standard error.

    python examples/paired_arms.py RUN_A RUN_B [RUN_A2 RUN_B2 ...] [--policy mcts]

Each pair is two ``fgmc experiment`` folders run with the same ``--codebook``, ``--episodes`` and
``--seed`` (so episode ``e`` has the same true class, start and noise in both) and different
``--decoder``. For each pair it prints, B minus A over the episodes both finished: the final
log loss (nats), the class error at the last step (1 - P(true class)), whether the last step's
MAP class is right, whether the episode's first P > 0.95 decision was wrong (0 when right or
undecided), and the wrong first decisions of each; a last row pools every pair's episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from fg_motioncomm.formats.results import read_results
from fg_motioncomm.metrics import decision_step, log_loss


def _rows(folder: Path, policy: str) -> dict[int, dict]:
    rows = read_results(folder / "results.jsonl")
    return {r["episode"]: r for r in rows if r["policy"] == policy and "error" not in r}


def _per_episode(r: dict) -> tuple[float, float, float, int | None]:
    w = np.array(r["weights"])
    m = r["classes"].index(r["class"])
    d = decision_step(w)
    wrong = None if d is None else int(np.argmax(w[d]) != m)
    return float(log_loss(w[-1:], m)[0]), float(1.0 - w[-1, m]), float(np.argmax(w[-1]) == m), wrong


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--policy", default="mcts")
    args = ap.parse_args()
    if len(args.folders) % 2:
        ap.error("give the folders in pairs: RUN_A RUN_B")
    print("| codebook | episodes | final log loss, B - A | class error at the end, B - A | right at the end, B - A "
          "| wrong first decision, B - A | wrong first decisions A / B |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    pooled: tuple[list, list] = ([], [])

    def line(name: str, A: list, B: list) -> None:
        cells = []
        for i in range(4):
            d = np.array([(y[i] or 0) - (x[i] or 0) for x, y in zip(A, B, strict=True)], dtype=float)
            cells.append(f"{d.mean():+.3f} ± {d.std(ddof=1) / np.sqrt(d.size):.3f}")
        wa = [x[3] for x in A if x[3] is not None]
        wb = [y[3] for y in B if y[3] is not None]
        print(f"| {name} | {len(A)} | {' | '.join(cells)} | {sum(wa)} of {len(wa)} / {sum(wb)} of {len(wb)} |")

    for fa, fb in zip(args.folders[::2], args.folders[1::2], strict=True):
        a, b = _rows(fa, args.policy), _rows(fb, args.policy)
        common = sorted(set(a) & set(b))
        A = [_per_episode(a[e]) for e in common]
        B = [_per_episode(b[e]) for e in common]
        pooled[0].extend(A)
        pooled[1].extend(B)
        line(json.loads((fa / "summary.json").read_text())["codebook"], A, B)
    if len(args.folders) > 2:
        line("pooled", *pooled)


if __name__ == "__main__":
    main()
