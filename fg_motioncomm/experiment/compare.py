"""Estimator comparison on recorded logs: the ``fgmc compare`` API.

For each log, every estimator replays it from the same prior; per log we report the largest
class-weight difference to the first estimator, the steps where the MAP classes differ, the MAP
hypothesis' final attitude and normalised position errors (when the log has ``truth``) and the
median time per step.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fg_motioncomm.episode import EpisodeLog, load_episode
from fg_motioncomm.errors import InputError
from fg_motioncomm.experiment.metrics import pose_error_series
from fg_motioncomm.experiment.replay import ReplayResult, replay

if TYPE_CHECKING:
    from fg_motioncomm.estimators.isam2 import ISAM2Settings


@dataclass(frozen=True)
class LogComparison:
    """Comparison of several estimators on one log (the first estimator is the reference)."""

    log: str
    estimators: tuple[str, ...]
    steps: int
    max_weight_diff: dict[str, float]
    map_differs_at: dict[str, list[int]]
    final_attitude_error_deg: dict[str, float | None]
    final_position_error: dict[str, float | None]
    step_ms_median: dict[str, float]
    final_true_prob: dict[str, float | None] = field(default_factory=dict)
    #: per estimator, per-step series over k = 0..K: "true_prob", "attitude_error_deg",
    #: "position_error" (the last two only with truth), "step_ms" (k = 1..K)
    series: dict[str, dict[str, list[float]]] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {
            "log": self.log,
            "estimators": list(self.estimators),
            "steps": self.steps,
            "max_weight_diff": self.max_weight_diff,
            "map_differs_at": self.map_differs_at,
            "final_attitude_error_deg": self.final_attitude_error_deg,
            "final_position_error": self.final_position_error,
            "final_true_prob": self.final_true_prob,
            "step_ms_median": self.step_ms_median,
            "series": self.series,
        }


def compare_log(
    log: EpisodeLog | str | os.PathLike[str],
    estimators: Sequence[str],
    name: str | None = None,
    isam2_settings: ISAM2Settings | None = None,
) -> LogComparison:
    """Replay one log with every estimator and compare them against the first.

    Parameters
    ----------
    log : EpisodeLog or path
    estimators : sequence of str
        Estimator names, e.g. ``("ekf", "isam2")``; the first is the reference.
    name : str, optional
        Label of the log in the result (default: its path).
    isam2_settings : ISAM2Settings, optional
        Settings of the ``"isam2"`` estimator (default ``ISAM2Settings()``).
    """
    label = name if name is not None else (str(log) if not isinstance(log, EpisodeLog) else "log")
    if not isinstance(log, EpisodeLog):
        log = load_episode(log)
    results: dict[str, ReplayResult] = {e: replay(log, e, isam2_settings) for e in estimators}
    ref = results[estimators[0]]
    W_ref = np.array([b.weights for b in ref.beliefs])
    map_ref = np.array([b.map_index for b in ref.beliefs])
    max_dw, differs, att, pos, ptrue, ms, series = {}, {}, {}, {}, {}, {}, {}
    for e, r in results.items():
        W = np.array([b.weights for b in r.beliefs])
        max_dw[e] = float(np.abs(W - W_ref).max())
        maps = np.array([b.map_index for b in r.beliefs])
        differs[e] = [int(k) for k in np.flatnonzero(maps != map_ref)]
        errors = None
        if log.truth_states is not None:
            errors = pose_error_series(log.truth_states, np.array([b.mean[b.map_index] for b in r.beliefs]))
        att[e] = float(errors[0][-1]) if errors is not None else None
        pos[e] = float(errors[1][-1]) if errors is not None else None
        ptrue[e] = float(W[-1, log.codebook.index(log.truth_class)]) if log.truth_class else None
        ms[e] = float(np.median(r.step_seconds) * 1e3) if r.step_seconds.size else 0.0
        ser: dict[str, list[float]] = {"step_ms": [float(t * 1e3) for t in r.step_seconds]}
        if log.truth_class:
            ser["true_prob"] = [float(w) for w in W[:, log.codebook.index(log.truth_class)]]
        if errors is not None:
            ser["attitude_error_deg"] = errors[0].tolist()
            ser["position_error"] = errors[1].tolist()
        series[e] = ser
    return LogComparison(label, tuple(estimators), log.K, max_dw, differs, att, pos, ms, ptrue, series)


def expand_log_paths(given: Sequence[str]) -> list[str]:
    """Files as given, folders replaced by the ``fgmc-episode/1`` logs in them (sorted).

    Raises ``InputError`` for a folder without logs.
    """
    paths: list[str] = []
    for g in given:
        if Path(g).is_dir():
            found = episode_logs_in(g)
            if not found:
                raise InputError(f"{g}: no fgmc-episode/1 logs in this folder")
            paths.extend(str(p) for p in found)
        else:
            paths.append(g)
    return paths


def episode_logs_in(path: str | os.PathLike[str]) -> list[Path]:
    """The ``fgmc-episode/1`` files under a folder (recursively), sorted; other JSON files are skipped."""
    from fg_motioncomm.jsonio import read_json

    found = []
    for p in sorted(Path(path).rglob("*.json")):
        try:
            obj = read_json(p)
        except InputError:
            continue
        if isinstance(obj, dict) and obj.get("format") == "fgmc-episode/1":
            found.append(p)
    return found


def plot_paired_differences(results: Sequence[LogComparison], path: str | os.PathLike[str]) -> Path:
    """Per-step paired differences (other - reference) over logs, mean +- sem, and time per step.

    Panels: P(true class), attitude error (deg), normalised position error (those present),
    and the per-step time of each estimator (ms, log scale).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = results[0].estimators
    ref = names[0]
    keys = [k for k in ("true_prob", "attitude_error_deg", "position_error") if k in results[0].series[ref]]
    labels = {
        "true_prob": "P(true class)",
        "attitude_error_deg": "attitude error (deg)",
        "position_error": "position error / d0",
    }
    K = min(r.steps for r in results)
    fig, axes = plt.subplots(1, len(keys) + 1, figsize=(4.2 * (len(keys) + 1), 3.6))
    k = np.arange(K + 1)
    for ax, key in zip(axes, keys, strict=False):
        for e in names[1:]:
            D = np.array([np.array(r.series[e][key][: K + 1]) - np.array(r.series[ref][key][: K + 1]) for r in results])
            mean = D.mean(axis=0)
            sem = D.std(axis=0, ddof=1) / np.sqrt(len(D)) if len(D) > 1 else np.zeros_like(mean)
            ax.plot(k, mean, label=f"{e} - {ref}")
            ax.fill_between(k, mean - sem, mean + sem, alpha=0.25)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_title(f"{labels[key]}: paired difference")
        ax.set_xlabel("step k")
        ax.grid(alpha=0.3)
        ax.legend(frameon=False)
    ax = axes[-1]
    for e in names:
        T = np.array([r.series[e]["step_ms"][:K] for r in results])
        ax.plot(np.arange(1, K + 1), np.median(T, axis=0), label=e)
    ax.set_yscale("log")
    ax.set_title("time per step (median over logs)")
    ax.set_xlabel("step k")
    ax.set_ylabel("ms")
    ax.grid(alpha=0.3, which="both")
    ax.legend(frameon=False)
    fig.suptitle(f"{len(results)} logs, mean +- standard error")
    fig.tight_layout()
    from fg_motioncomm.plots import save_figure

    out = save_figure(fig, path, dpi=100)
    plt.close(fig)
    return out


def _mean_sem(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    sem = float(a.std(ddof=1) / np.sqrt(a.size)) if a.size > 1 else 0.0
    return {"mean": float(a.mean()), "sem": sem}


def comparison_summary(results: Sequence[LogComparison]) -> dict:
    """Aggregate over logs: same-MAP share, mean final errors, paired differences to the reference.

    Returns
    -------
    dict
        ``{"logs", "same_map_share": {est: share}, "max_weight_diff": {est: max},
        "final_attitude_error_deg" / "final_position_error" / "final_true_prob": {est: {mean, sem}},
        "paired_minus_reference": {est: {...: {mean, sem}}}, "step_ms_median": {est: median}}``;
        pose keys are present only when every log has ``truth``.
    """
    names = results[0].estimators
    ref = names[0]
    total = sum(r.steps + 1 for r in results)
    out: dict = {
        "logs": len(results),
        "same_map_share": {e: 1.0 - sum(len(r.map_differs_at[e]) for r in results) / total for e in names},
        "max_weight_diff": {e: max(r.max_weight_diff[e] for r in results) for e in names},
        "step_ms_median": {e: float(np.median([r.step_ms_median[e] for r in results])) for e in names},
    }
    keys = ["final_true_prob"]
    if all(r.final_attitude_error_deg[ref] is not None for r in results):
        keys = ["final_attitude_error_deg", "final_position_error", "final_true_prob"]
    paired: dict = {e: {} for e in names[1:]}
    for key in keys:
        if any(getattr(r, key)[ref] is None for r in results):
            continue
        out[key] = {e: _mean_sem([getattr(r, key)[e] for r in results]) for e in names}
        for e in names[1:]:
            paired[e][key] = _mean_sem([getattr(r, key)[e] - getattr(r, key)[ref] for r in results])
    out["paired_minus_reference"] = paired
    return out


def comparison_table(results: Sequence[LogComparison]) -> str:
    """Terminal table: one row per log and a summary block."""
    names = results[0].estimators
    ref = names[0]
    has_truth = results[0].final_attitude_error_deg[ref] is not None
    head = f"{'log':<28} {'K':>3}"
    for e in names[1:]:
        head += f"  {'max|dw| ' + e:>14}  {'MAP differs':>11}"
    for e in names:
        if has_truth:
            head += f"  {'att ' + e:>10}  {'pos ' + e:>9}  {'P(true) ' + e:>13}"
        head += f"  {'ms ' + e:>9}"
    lines = [head, "-" * len(head)]
    for r in results:
        label = r.log if len(r.log) <= 28 else "..." + r.log[-25:]
        row = f"{label:<28} {r.steps:>3}"
        for e in names[1:]:
            row += f"  {r.max_weight_diff[e]:>14.3f}  {len(r.map_differs_at[e]):>5} steps"
        for e in names:
            if has_truth:
                row += f"  {r.final_attitude_error_deg[e]:>10.2f}  {r.final_position_error[e]:>9.3f}"
                row += f"  {r.final_true_prob[e]:>13.3f}"
            row += f"  {r.step_ms_median[e]:>9.3f}"
        lines.append(row)
    s = comparison_summary(results)
    lines.append("")
    lines.append(f"summary over {s['logs']} logs (reference: {ref})")
    for e in names[1:]:
        lines.append(
            f"  {e}: same MAP class as {ref} on {100 * s['same_map_share'][e]:.1f}% of steps, "
            f"largest weight difference {s['max_weight_diff'][e]:.3f}"
        )
    for key, unit in (("final_attitude_error_deg", "deg"), ("final_position_error", "/ d0"), ("final_true_prob", "")):
        if key not in s:
            continue
        vals = ", ".join(f"{e} {s[key][e]['mean']:.3f} +- {s[key][e]['sem']:.3f}" for e in names)
        diff = s["paired_minus_reference"]
        pairs = ", ".join(f"{e} - {ref} = {diff[e][key]['mean']:+.3f} +- {diff[e][key]['sem']:.3f}" for e in names[1:])
        lines.append(f"  {key} {unit}: {vals}; paired {pairs}")
    lines.append("  median ms per step: " + ", ".join(f"{e} {s['step_ms_median'][e]:.3f}" for e in names))
    return "\n".join(lines)
