"""``fgmc run``: one closed-loop episode (initialise, then plan -> act -> observe -> update)."""

from __future__ import annotations

import argparse
import math
import os
import sys

#: The policies of ``fg_motioncomm.planners.POLICIES`` (repeated here so --help stays fast).
POLICIES = ("mcts", "greedy", "random", "stay")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc run``."""
    p.add_argument("--policy", choices=POLICIES, default="mcts", help="receiver policy (default: mcts)")
    p.add_argument("--estimator", default="ekf", help="running estimator (default: ekf)")
    p.add_argument(
        "--world", choices=["model", "physics"], default="model", help="world the episode runs in (default: model)"
    )
    p.add_argument("--codebook", default="paper", help="codebook file or built-in name (paper, separable)")
    p.add_argument("--class", dest="true_class", default=None, help="class the sender flies (default: drawn)")
    p.add_argument("--steps", type=int, default=30, help="steps after initialisation (default: 30)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--iterations", type=int, default=None, help="MCTS iterations per action (default: 400)")
    p.add_argument("--max-time", type=float, default=None, help="MCTS wall-clock budget per action (s)")
    p.add_argument("--out", default=None, help="write the episode as a fgmc-episode/1 log (JSON)")
    p.add_argument("--quiet", action="store_true", help="print only the final summary")


def _check(args: argparse.Namespace) -> None:
    from fg_motioncomm.errors import InputError

    if args.steps < 1:
        raise InputError(f"--steps: must be at least 1, got {args.steps}")
    if args.iterations is not None and args.iterations < 1:
        raise InputError(f"--iterations: must be at least 1, got {args.iterations}")
    if args.max_time is not None and not (math.isfinite(args.max_time) and args.max_time > 0):
        raise InputError(f"--max-time: must be a positive number of seconds, got {args.max_time}")
    if args.out is not None and os.path.isdir(args.out):
        raise InputError(f"--out: {args.out!r} is a folder, not a file name")


def run(args: argparse.Namespace) -> int:
    """Run the episode; prints one table row per step as it is taken, then a summary."""
    from fg_motioncomm.cli.options import check_seed

    check_seed(args.seed)
    _check(args)
    import dataclasses
    import time

    import numpy as np

    from fg_motioncomm.codebook import load_codebook
    from fg_motioncomm.episode import save_episode
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
    from fg_motioncomm.experiment.closed_loop import run_closed_loop, seed_sequence
    from fg_motioncomm.experiment.replay import ESTIMATORS
    from fg_motioncomm.experiment.worlds import make_world
    from fg_motioncomm.planners import BeliefMDP, DPWParams, make_policy

    if args.estimator not in ESTIMATORS:
        raise InputError(f"--estimator: unknown estimator {args.estimator!r} (choose from {', '.join(ESTIMATORS)})")
    codebook = load_codebook(args.codebook)
    true_class = args.true_class
    if true_class is None:
        rng = np.random.default_rng(seed_sequence(args.seed, 2))
        true_class = codebook.class_names[int(rng.integers(codebook.M))]
    try:
        m = codebook.index(true_class)
    except InputError as err:
        raise InputError(f"--class: {err}") from None
    W = np.asarray(codebook.waypoints)
    world = make_world(args.world, codebook, m)
    params = DPWParams()
    if args.iterations is not None:
        params = dataclasses.replace(params, iterations=args.iterations)
    if args.max_time is not None:
        params = dataclasses.replace(params, max_time_s=args.max_time)
    mdp = BeliefMDP(MultiHypothesisEKF(W, camera=world.camera, Q=world.Q, R=world.R))
    policy = make_policy(args.policy, mdp, params=params)
    names = codebook.class_names
    width = max(8, *(len(n) + 5 for n in names))
    head = (
        f"{'k':>3}  {'lat m':>5} {'yaw':>4}  {'z (px)':>13}  "
        + "".join(f"{'P(' + n + ')':>{width}}" for n in names)
        + f"  {'H nats':>6}  {'MAP':<{width - 3}}  {'plan ms':>8}"
    )

    def row(k: int, u, z, b, plan_s: float | None) -> str:
        ctrl = f"{'':>5} {'':>4}" if u is None else f"{u[4]:>+5.1f} {math.degrees(u[2]):>+4.0f}"
        if k == 0:
            obs = f"{'init':>13}"
        else:
            obs = f"{'-':>13}" if z is None else f"{z[0]:>6.1f},{z[1]:>6.1f}"
        mark = "*" if b.map_index == m else " "
        plan = f"{'':>8}" if plan_s is None else f"{plan_s * 1e3:>8.2f}"
        return (
            f"{k:>3}  {ctrl}  {obs}  "
            + "".join(f"{p:>{width}.3f}" for p in b.weights)
            + f"  {b.entropy:>6.3f}  {names[b.map_index] + mark:<{width - 3}}  {plan}"
        )

    out = sys.stdout
    if not args.quiet:
        print(
            f"policy {args.policy}, estimator {args.estimator}, world {args.world}, codebook {codebook.name}, "
            f"true class {true_class}, seed {args.seed}",
            file=out,
        )
        print(head, file=out)
        print("-" * len(head), file=out, flush=True)

    def on_init(b) -> None:
        if not args.quiet:
            print(row(0, None, None, b, None), file=out, flush=True)

    def on_step(rec) -> None:
        if not args.quiet:
            print(row(rec.k, rec.u, rec.z, rec.belief, rec.plan.search_time_s), file=out, flush=True)

    t0 = time.perf_counter()
    result = run_closed_loop(
        codebook, world, policy, steps=args.steps, estimator=args.estimator, seed=args.seed,
        Q=world.Q, R=world.R, true_class=true_class, on_init=on_init, on_step=on_step,
    )  # fmt: skip
    elapsed = time.perf_counter() - t0
    final = result.beliefs[-1]
    K = len(result.steps)
    missing = sum(s.z is None for s in result.steps)
    ok = final.map_index == m
    summary = (
        f"final: P(true class {true_class}) = {final.weights[m]:.3f}, MAP {names[final.map_index]} "
        f"({'decoded' if ok else 'NOT decoded'}), H = {final.entropy:.3f} nats; {missing}/{K} steps without "
        f"observation; planning {1e3 * float(np.median(result.plan_seconds)):.2f} ms per step (median), "
        f"episode {elapsed:.1f} s"
    )
    print(summary, file=out)
    if not args.quiet:
        print("(* = MAP class is the true class)", file=out)
    if args.out:
        save_episode(result.log, args.out)
        print(f"wrote {args.out}", file=out)
    return 0
