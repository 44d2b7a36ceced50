"""Plain-text tables for the terminal."""

from __future__ import annotations

import math

import numpy as np

from fg_motioncomm.episode import EpisodeLog
from fg_motioncomm.experiment.metrics import pose_error_series
from fg_motioncomm.experiment.replay import ReplayResult


def replay_table(log: EpisodeLog, result: ReplayResult) -> str:
    """Per-step table: control, observation, class probabilities, entropy, MAP, pose errors.

    Parameters
    ----------
    log : EpisodeLog
    result : ReplayResult
        ``result.beliefs[k]`` is the belief after ``k`` steps of ``log``.
    """
    names = result.class_names
    width = max(8, *(len(n) + 2 for n in names))
    has_truth = log.truth_states is not None
    head = f"{'k':>3}  {'lat m':>5} {'yaw':>4}  {'z (px)':>13}  " + "".join(
        f"{'P(' + n + ')':>{width + 3}}" for n in names
    )
    head += f"  {'H nats':>6}  {'MAP':<{width}}"
    if has_truth:
        head += f"  {'att deg':>7}  {'pos':>5}"
    lines = [
        f"estimator {result.estimator}, codebook {log.codebook.name}"
        + (f", true class {log.truth_class}" if log.truth_class else ""),
        head,
        "-" * len(head),
    ]
    errors = None
    if has_truth:  # attitude (deg) and position / d0 errors of the MAP hypothesis, per step
        errors = pose_error_series(log.truth_states, np.array([b.mean[b.map_index] for b in result.beliefs]))
    for k, b in enumerate(result.beliefs):
        if k == 0:
            ctrl, obs = f"{'':>5} {'':>4}", f"{'prior':>13}"
        else:
            u = log.controls[k - 1]
            z = log.observations[k - 1]
            ctrl = f"{u[4]:>+5.1f} {math.degrees(u[2]):>+4.0f}"
            obs = f"{'-':>13}" if z is None else f"{z[0]:>6.1f},{z[1]:>6.1f}"
        w = b.weights
        row = f"{k:>3}  {ctrl}  {obs}  " + "".join(f"{p:>{width + 3}.3f}" for p in w)
        mark = "" if log.truth_class is None else ("*" if names[b.map_index] == log.truth_class else " ")
        row += f"  {b.entropy:>6.3f}  {names[b.map_index] + mark:<{width}}"
        if has_truth:
            row += f"  {errors[0][k]:>7.2f}  {errors[1][k]:>5.3f}"
        lines.append(row)
    final = result.beliefs[-1]
    summary = f"final: P({names[final.map_index]}) = {final.weights[final.map_index]:.3f}, H = {final.entropy:.3f} nats"
    if log.truth_class is not None:
        ok = names[final.map_index] == log.truth_class
        summary += f", true class {log.truth_class}: {'decoded' if ok else 'NOT decoded'}"
    summary += f"; {1e3 * np.median(result.step_seconds):.3f} ms per step (median)"
    lines.append(summary)
    if log.truth_class is not None:
        lines.append("(* = MAP class is the true class; att/pos: errors of the MAP hypothesis, pos / initial distance)")
    return "\n".join(lines)
