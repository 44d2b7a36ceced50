"""``fgmc bench``: median timings on the paper's scenario (M = 3), with the machine's CPU."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc bench``."""
    p.add_argument("--json", action="store_true", help="print one fgmc-bench/1 JSON object")
    p.add_argument(
        "--repeats", type=int, default=7, help="repeated runs per figure; the median is reported (default: 7)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the recorded episodes timed (default: 0)")


def run(args: argparse.Namespace) -> int:
    """Measure and print."""
    from fg_motioncomm.cli.options import check_seed

    check_seed(args.seed)
    import json
    import sys

    from fg_motioncomm.cli.progress import announce_compilation
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.running.bench import run_benchmarks

    if args.repeats < 1:
        raise InputError(f"--repeats: must be at least 1, got {args.repeats}")
    announce_compilation(sys.stderr, "ekf", "isam2", "particles", "planner")
    result = run_benchmarks(repeats=args.repeats, seed=args.seed, breakdown=not args.json)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"machine: {result['cpu']}, {result['cores']} cores; median of {args.repeats} runs")
    up, floor = result["belief_update_us"], result["belief_update_floor_us"]
    print(f"  belief update (EKF step, M = 3, numba)   {up:10.1f} us  ({up / floor:.1f} x its compiled floor)")
    print(f"  belief update, compiled floor            {floor:10.1f} us  (the same step inside compiled code)")
    steps = result["estimator_step_ms"]
    print(f"  estimator step ekf (30-step episode)     {steps['ekf'] * 1e3:10.1f} us")
    print(f"  estimator step isam2 (steps 1-100)       {steps['isam2']:10.2f} ms")
    print(f"  estimator step isam2 (steps 900-1000)    {steps['isam2_late']:10.2f} ms")
    dec = result["decoder_step_ms"]
    print(f"  decoder step default (median, 30 steps)  {dec['median']:10.1f} ms  (real time: 7 s)")
    print(f"  decoder step default (slowest step)      {dec['worst']:10.1f} ms")
    plan = result["plan_time_s"]
    from fg_motioncomm.planners.spec import PLANNER_PRESETS

    default, paper = PLANNER_PRESETS["default"], PLANNER_PRESETS["paper"]
    for key, label, it in (
        ("mcts", "mcts default", default.dpw(False).iterations),
        ("mcts_paper", "mcts paper, Table I", paper.dpw(False).iterations),
        ("mcts_hold", "mcts default, may hold", default.dpw(True).iterations),
    ):
        print(f"  plan {label + f' ({it} it.)':36s}{plan[key] * 1e3:10.2f} ms per action")
    print(f"  plan greedy (35 actions x 10 samples)    {plan['greedy'] * 1e3:10.2f} ms per action")
    print(f"  plan random                              {plan['random'] * 1e6:10.2f} us per action")
    parts = result["mcts_breakdown"]
    print(
        f"  mcts breakdown: {parts['generative_calls']:.0f} Algorithm-2 calls x {parts['algorithm2_us']:.2f} us"
        f" = {parts['algorithm2_ms']:.2f} ms ({parts['algorithm2_share']:.0%}), tree + overhead"
        f" {parts['tree_and_overhead_ms']:.2f} ms ({1 - parts['algorithm2_share']:.0%})"
        + (" (Algorithm-2 time capped at the plan time)" if parts["capped"] else "")
    )
    return 0
