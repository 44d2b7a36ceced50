"""A text sent coded against sent uncoded with every symbol repeated: paired seeds (docs/messages.md).

    python examples/coded_text_study.py --world physics --text HI --seeds 20
    python examples/coded_text_study.py --world model --codebook examples/codebooks/hexagon-affine.json

Arm ``coded``: the text coded at ``--code-rate`` (default 1/3), every symbol flown once, the text
decoded block by block from every symbol's class probabilities (``formats.text_code``), as
``fgmc send`` does by default. Arm ``repeated``: the text uncoded (``--code-rate 1``), every
symbol flown ``--repeat`` times (default 3: about the coded arm's airtime), each symbol decided on
its own. Seed ``s`` is ``fgmc send --seed s`` in both arms. Prints one line per seed and arm, then
per arm the texts decoded right and those with a byte decided wrong, and the paired difference
in texts right (mean and standard error).
"""

from __future__ import annotations

import argparse
import math
from concurrent.futures import ProcessPoolExecutor
from fractions import Fraction

import numpy as np

from fg_motioncomm.codebooks.check import load_checked_codebook
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.text_code import (
    bytes_from_symbols,
    decode_text,
    encode_text,
    text_from_symbols,
    text_to_symbols,
)
from fg_motioncomm.running.message import message_episode


def one(job: tuple[str, str, str, float, int, int]) -> tuple[str, int, str, bool, int, str]:
    """``(arm, seed, decoded text or 'FAILED: ...', a byte decided wrong, sender steps, symbol pattern)``."""
    world, codebook_name, text, rate, R, seed = job
    codebook, _ = load_checked_codebook(codebook_name)
    coded = rate < 1.0
    msg = encode_text(text, codebook.M, rate) if coded else text_to_symbols(text, codebook.M)
    arm = "coded" if coded else "repeated"
    try:
        r = message_episode(codebook, msg, world=world, policy="mcts", executions_per_symbol=R, seed=seed)
    except InputError as err:  # a start the initialisation refuses: nothing decoded
        return arm, seed, f"FAILED: {err}", False, 0, ""
    pattern = "".join(
        "_" if s.decoded is None else ("R" if s.decoded == m else "X") for s, m in zip(r.symbols, msg, strict=True)
    )
    if coded:
        decoded, blocks = decode_text(np.array([s.posterior for s in r.symbols]), codebook.M, rate)
        data = [b for blk in blocks for b in blk.data]
    else:
        decoded = text_from_symbols(r.decoded, codebook.M)
        data = bytes_from_symbols(r.decoded, codebook.M)
    wrong = any(b is not None and b != sent for b, sent in zip(data, text.encode("utf-8"), strict=True))
    return arm, seed, decoded, wrong, len(r.steps), pattern


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--world", default="physics", choices=["model", "physics"])
    ap.add_argument("--codebook", default="paper")
    ap.add_argument("--text", default="HI")
    ap.add_argument("--code-rate", type=lambda v: float(Fraction(v)), default=1 / 3, help="e.g. 1/3 or 0.5")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [(args.world, args.codebook, args.text, args.code_rate, 1, s) for s in seeds]
    jobs += [(args.world, args.codebook, args.text, 1.0, args.repeat, s) for s in seeds]
    right: dict[str, dict[int, int]] = {"coded": {}, "repeated": {}}
    wrong = {"coded": 0, "repeated": 0}
    steps: dict[str, list[int]] = {"coded": [], "repeated": []}
    with ProcessPoolExecutor(args.workers) as ex:
        for arm, seed, decoded, bad, k, pattern in ex.map(one, jobs):
            ok = decoded == args.text
            wrong[arm] += int(bad)  # a byte decided (a block or its digits above the threshold) and not the one sent
            right[arm][seed] = int(ok)
            steps[arm].append(k)
            print(f"{arm:8s} seed {seed:3d}: {decoded!r:12s} {k:4d} steps  {pattern}", flush=True)
    d = np.array([right["coded"][s] - right["repeated"][s] for s in seeds], dtype=float)
    for arm in ("coded", "repeated"):
        print(f"{arm}: {sum(right[arm].values())} of {len(seeds)} right, {wrong[arm]} with a byte decided wrong, "
              f"median {np.median(steps[arm]):.0f} sender steps")  # fmt: skip
    se = d.std(ddof=1) / math.sqrt(len(d)) if len(d) > 1 else float("nan")
    print(f"paired, coded - repeated: {d.mean():+.3f} +- {se:.3f} texts right per seed")


if __name__ == "__main__":
    main()
