"""What makes the physics world's decisions untrustworthy? The same episodes with one realism removed at a time.

    python examples/physics_ablation.py [--variants base,no-clutter,...] [--episodes 30] [--steps 30] [--workers 2]

Every variant runs the episodes of ``fgmc experiment --worlds physics --policies mcts --seed 0``
(episode ``e``: true class ``e % M``, seed ``seed_sequence(0, e)``; ``base`` reproduces that arm
exactly) with the default decoder, after changing one thing of the ``PhysicsWorld``:

``base``               nothing;
``r4``, ``r16``        the declared ``R`` times 4 or 16;
``no-odometry-error``  the receiver's odometry walk, yaw walk and scale error set to 0;
``calm-sender``        no wind and no navigation error of the sender;
``no-clutter``         no orange clutter and no occluders in the scenes (no false detections on them).

Prints per variant: episodes, accuracy at the last step, first P > 0.95 decisions and how many were
wrong, and the mean final log loss. ``docs/results.md`` (physics world) has the measured table.
"""

from __future__ import annotations

import argparse
import dataclasses
from concurrent.futures import ProcessPoolExecutor
from functools import partial

import numpy as np

from fg_motioncomm.errors import EstimatorError, InputError
from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.metrics import decision_step
from fg_motioncomm.running.closed_loop import run_closed_loop, seed_sequence
from fg_motioncomm.running.world import make_world

VARIANTS = ("base", "r4", "r16", "no-odometry-error", "calm-sender", "no-clutter")


def physics_world(codebook, m: int, variant: str):
    """The physics world of class ``m`` with ``variant`` applied (module docstring)."""
    from sim.sender import WindParams

    w = make_world("physics", codebook, m)
    if variant in ("r4", "r16"):
        w.R = np.asarray(w.R) * (4.0 if variant == "r4" else 16.0)
        return w
    if variant == "no-odometry-error":
        w.receiver = dataclasses.replace(
            w.receiver, odometry_walk=0.0, odometry_yaw_walk_deg=0.0, odometry_scale_sd=0.0
        )
    elif variant == "calm-sender":
        w.sender = dataclasses.replace(w.sender, nav_sd=0.0, nav_cross_sd=0.0)
        w.wind = WindParams.calm()
    elif variant == "no-clutter":
        w.render = dataclasses.replace(w.render, clutter=False, occluders=(0, 0))
    w.__post_init__()  # rebuild the robots and the renderer from the changed parameters
    return w


def one(e: int, variant: str, steps: int, codebook_spec: str) -> tuple[bool, bool | None, float] | None:
    """(right at the end, first decision right or None, final log loss) of episode ``e``; None: it failed."""
    cb = load_codebook(codebook_spec)
    m = e % cb.M
    try:
        world = physics_world(cb, m, variant)
        res = run_closed_loop(cb, world, "mcts", steps=steps, seed=seed_sequence(0, e), true_class=cb.class_names[m])
    except (EstimatorError, InputError):  # an initialisation or graph failure, skipped as fgmc experiment does
        return None
    W = np.array([b.weights for b in res.beliefs])
    d = decision_step(W)
    first = None if d is None else bool(W[d].argmax() == m)
    return bool(W[-1].argmax() == m), first, float(-np.log(max(W[-1, m], 1e-12)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--codebook", default="paper")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    for variant in args.variants.split(","):
        if variant not in VARIANTS:
            ap.error(f"--variants: unknown variant {variant!r}; expected some of {', '.join(VARIANTS)}")
        with ProcessPoolExecutor(args.workers) as pool:
            job = partial(one, variant=variant, steps=args.steps, codebook_spec=args.codebook)
            rows = [r for r in pool.map(job, range(args.episodes)) if r is not None]
        decided = [r[1] for r in rows if r[1] is not None]
        wrong = sum(not r for r in decided)
        share = f"{100 * wrong / len(decided):.0f} %" if decided else "-"
        accuracy, loss = np.mean([r[0] for r in rows]), np.mean([r[2] for r in rows])
        print(f"{variant}: {len(rows)} episodes, accuracy {accuracy:.2f}, {len(decided)} decided, {wrong} wrong "
              f"({share}), log loss {loss:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
