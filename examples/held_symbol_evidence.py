"""How much one execution of a later symbol tells the classes apart, moving or holding.

    python examples/held_symbol_evidence.py [--codebook paper] [--codebook FILE ...] [--world model]
        [--ambiguous-starts N]

A later symbol of a message starts every class from one shared pose (``docs/messages.md``). Per
codebook this prints the expected evidence ``E[a, b]`` (nats, ``codebooks.design.symbol_evidence``:
the batched EKF on the noise-free views of class ``a`` flown once from the nominal start, every
class starting from the covariance the initialisation leaves there) against the closest class
``b``, for each class ``a`` sent, twice: with the scenario's process noise ``Q`` in every
prediction (the receiver moving, as today), and with the receiver's block of ``Q`` set to zero
(the receiver holding exactly while the symbol is flown, as it does in the stationary execution;
the sender's noise stays). With ``--world physics`` the noise is that world's declared ``Q`` and
``R``, and a holding receiver keeps the hover's own motion, ``W + 2 J`` per step from
``sim.world.PHYSICS_Q_HOLD`` (the walk and twice the per-capture jitter). A decision at
P > 0.95 among ``M`` classes needs about ``ln(0.95 / 0.05) + ln(M - 1)`` nats against every
other class (2.9 for ``M = 2``, 3.6 for 3). With ``--ambiguous-starts N`` the start is not the
nominal one but ``N`` draws of ``sim.world.ambiguous_start`` (the physics world's start region,
where classes look alike; ``default_rng(0)``), and each row gives the median over them and the
share of (start, class) pairs that reach the decision's evidence.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from fg_motioncomm.codebooks.check import load_checked_codebook
from fg_motioncomm.codebooks.design import init_pose_cov, symbol_evidence
from fg_motioncomm.errors import InputError, first_line
from fg_motioncomm.running.world import WORLDS, default_Q, default_R
from fg_motioncomm.scenario import nominal_start


def closest_evidence(E: np.ndarray) -> np.ndarray:
    """Per class sent, the smallest evidence against another class (M,), nats."""
    off = np.where(np.eye(E.shape[0], dtype=bool), np.inf, E)
    return off.min(axis=1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--codebook", action="append", help="'paper', 'separable' or a fgmc-codebook/1 file (repeatable)")
    ap.add_argument("--world", choices=WORLDS, default="model", help="whose declared noise (default model)")
    ap.add_argument(
        "--ambiguous-starts",
        type=int,
        default=0,
        metavar="N",
        help="median over N starts drawn in the physics world's start region (default 0: the nominal start)",
    )
    args = ap.parse_args(argv)
    if args.ambiguous_starts < 0:
        print(f"error: --ambiguous-starts: expected a number >= 0, got {args.ambiguous_starts}", file=sys.stderr)
        return 2
    Q, R = default_Q(args.world), default_R(args.world)
    held = Q.copy()
    held[:6, :] = 0.0
    held[:, :6] = 0.0
    if args.world == "physics":
        from sim.world import PHYSICS_Q_HOLD

        held[:6, :6] = PHYSICS_Q_HOLD[0] + 2.0 * PHYSICS_Q_HOLD[1]
    try:
        for name in args.codebook or ["paper"]:
            cb, _ = load_checked_codebook(name)
            W = np.asarray(cb.waypoints, dtype=float)
            starts = [nominal_start(W)]
            if args.ambiguous_starts:
                from sim.world import ambiguous_start

                rng = np.random.default_rng(0)
                starts = [ambiguous_start(W, rng) for _ in range(args.ambiguous_starts)]
            covs = [init_pose_cov(W, r0, Q=Q, R=R) for r0 in starts]
            need = math.log(0.95 / 0.05) + math.log(max(cb.M - 1, 1))
            where = f"median over {len(starts)} ambiguous starts" if args.ambiguous_starts else "the nominal start"
            print(f"{cb.name} ({cb.M} classes, {cb.n} steps per execution; {where}; a decision needs ~{need:.1f} nats)")
            hold_label = "holding (hover noise)" if args.world == "physics" else "holding (receiver noise 0)"
            for label, q in (("moving (Q)", Q), (hold_label, held)):
                E = np.array(
                    [
                        closest_evidence(symbol_evidence(W, r0, P0, Q=q, R=R))
                        for r0, P0 in zip(starts, covs, strict=True)
                    ]
                )
                e = np.median(E, axis=0)
                cells = ", ".join(f"{c} {v:.2f}" for c, v in zip(cb.class_names, e, strict=True))
                line = f"  {label:28} evidence against the closest class: {cells}"
                if args.ambiguous_starts:
                    line += f"; reach {need:.1f}: {np.mean(E >= need):.0%}"
                print(line)
    except InputError as err:
        print(f"error: {first_line(err)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
