"""Figures of an experiment run, drawn from its saved files only (``fgmc plot DIR``).

From ``summary.json``: Fig. 6 (classification error and entropy vs step), Fig. 7 (attitude and
normalised position error vs step), the reliability diagram of the class probabilities (with
each arm's expected calibration error), the log loss and Brier score vs step, and the
planning-time table; from ``results.jsonl`` of a single-episode run: the Fig. 8 style plot
(pose errors of one long episode, one panel column per estimator). Every curve of Fig. 6/7 is an
arm's mean over episodes with a band of +- one standard error. Colour = policy, line style =
estimator; one row of panels per world. Files are written to a temporary name and moved into
place, so a reader never sees half a PNG.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fg_motioncomm.formats.jsonio import atomic_output
from fg_motioncomm.formats.results import RESULTS_FILE, load_summary, read_results
from fg_motioncomm.metrics import mean_sem
from fg_motioncomm.reporting.plots import save_figure
from fg_motioncomm.reporting.tables import arm_ece, has_scores, plan_time_rows, tables_markdown
from fg_motioncomm.running.compare import LogComparison

POLICY_COLORS = {"mcts": "C0", "greedy": "C1", "random": "C2", "stay": "C3"}
ESTIMATOR_STYLES = {"ekf": "-", "isam2": "--"}
FIG6_FILE = "fig6_classification.png"
FIG7_FILE = "fig7_pose.png"
CALIBRATION_FILE = "calibration.png"
LOG_LOSS_FILE = "log_loss.png"
PLAN_TIME_FILE = "plan_time_table.png"
FIG8_FILE = "fig8_long_episode.png"
TABLES_FILE = "tables.md"
SYMBOL_STEPS_FILE = "symbol_steps.png"


def _figure(**kwargs: Any):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    return Figure(dpi=110, layout="constrained", **kwargs)


def _save(fig, path: str | os.PathLike[str]) -> Path:
    return save_figure(fig, path)


def _style(arm: dict[str, Any], k: int) -> dict[str, Any]:
    return {
        "color": POLICY_COLORS.get(arm["policy"], f"C{4 + k % 6}"),
        "ls": ESTIMATOR_STYLES.get(arm["estimator"], ":"),
    }


def _label(arm: dict[str, Any], summary: dict[str, Any]) -> str:
    estimators = {a["estimator"] for a in summary["arms"]}
    return arm["policy"] if len(estimators) == 1 else f"{arm['policy']} / {arm['estimator']}"


def _worlds(summary: dict[str, Any]) -> list[str]:
    return list(dict.fromkeys(a["world"] for a in summary["arms"]))


def plot_step_curves(
    summary: dict[str, Any],
    path: str | os.PathLike[str],
    series: Sequence[tuple[str, str]],
    title: str,
    references: Mapping[str, tuple[float, str]] | None = None,
) -> Path:
    """Mean +- sem vs step of some per-step series, one line per arm, one row of panels per world.

    Parameters
    ----------
    summary : dict
        A validated ``fgmc-summary/1`` object.
    path : str or path-like
        PNG to write.
    series : sequence of (key, axis label)
        Keys of ``arms[i].steps[k]`` to draw, one panel each.
    title : str
        Figure title (the world and episode count are added per row).
    references : mapping of key to (value, label), optional
        A dotted horizontal line in the panels of those keys (e.g. the uniform belief's score).
    """
    from matplotlib.ticker import MaxNLocator

    worlds = _worlds(summary)
    fig = _figure(figsize=(5.4 * len(series), 3.9 * max(1, len(worlds))))
    axes = fig.subplots(max(1, len(worlds)), len(series), squeeze=False)
    for row, world in enumerate(worlds):
        arms = [a for a in summary["arms"] if a["world"] == world]
        for col, (key, ylabel) in enumerate(series):
            ax = axes[row, col]
            if references and key in references:
                value, ref_label = references[key]
                ax.axhline(value, color="k", lw=1.0, ls=":", label=ref_label)
            for i, arm in enumerate(arms):
                k = np.array([s["k"] for s in arm["steps"]])
                mean = np.array([s[key]["mean"] for s in arm["steps"]])
                sem = np.array([s[key]["sem"] for s in arm["steps"]])
                st = _style(arm, i)
                ax.plot(k, mean, lw=1.8, label=f"{_label(arm, summary)} (N={arm['episodes']})", **st)
                ax.fill_between(k, mean - sem, mean + sem, color=st["color"], alpha=0.15, lw=0)
            ax.set_xlabel("step k")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set_ylabel(ylabel)
            ax.set_ylim(bottom=0.0)
            ax.grid(True, alpha=0.3)
            ax.set_title(f"{world} world", fontsize=10)
            if col == len(series) - 1 or (references and key in references):
                ax.legend(fontsize=8, frameon=False)
    fig.suptitle(f"{title}: mean ± standard error over episodes (codebook {summary['codebook']}, seed "
                 f"{summary['seed']})", fontsize=11)  # fmt: skip
    return _save(fig, path)


def plot_fig6(summary: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Fig. 6: classification error ``1 - P(m_true)`` (left) and entropy in nats (right) vs step."""
    return plot_step_curves(
        summary, path, [("class_error", "classification error 1 - P(m_true)"), ("entropy", "entropy (nats)")], "Fig. 6"
    )


def plot_fig7(summary: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Fig. 7: attitude error in degrees (left) and normalised position error (right) vs step."""
    return plot_step_curves(
        summary,
        path,
        [("attitude_error_deg", "attitude error (deg)"), ("position_error", "position error / initial distance")],
        "Fig. 7",
    )


def plot_log_loss(summary: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Log loss ``-ln P(m_true)`` (nats, left) and Brier score (right) vs step, one row per world.

    Mean +- standard error over episodes per arm (``fg_motioncomm.metrics``: the true class's
    probability floored at 1e-12, the Brier score summed over classes). The dotted lines are a
    uniform belief's scores over the summary's ``M`` classes, ``ln M`` and ``1 - 1/M`` (left out
    for a summary without ``classes``). Both are 0 for certainty in the true class; a belief
    below the line is better than knowing nothing.
    """
    refs: dict[str, tuple[float, str]] = {}
    if "classes" in summary:
        M = len(summary["classes"])
        refs = {
            "log_loss": (float(np.log(M)), f"uniform belief: ln {M} = {np.log(M):.2f}"),
            "brier": (1.0 - 1.0 / M, f"uniform belief: 1 - 1/{M} = {1 - 1 / M:.2f}"),
        }
    return plot_step_curves(
        summary,
        path,
        [("log_loss", "log loss -ln P(m_true) (nats)"), ("brier", "Brier score sum_m (P(m) - [m = m_true])²")],
        "Log loss and Brier score",
        references=refs,
    )


def plot_calibration(summary: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Reliability diagram: observed frequency of the MAP class being right vs its predicted probability.

    One column per world. Top: one line per arm through its non-empty bins (at the bins' mean
    predicted probability, marker area ~ count); the diagonal is perfect calibration; the legend
    gives each arm's expected calibration error (ECE: the count-weighted mean distance of the
    bins from the diagonal). Bottom: beliefs per bin.
    """
    worlds = _worlds(summary) or ["model"]
    fig = _figure(figsize=(6.0 * len(worlds), 6.4))
    axes = fig.subplots(2, len(worlds), squeeze=False, sharex=True, height_ratios=[3, 1])
    for col, world in enumerate(worlds):
        top, bottom = axes[0, col], axes[1, col]
        top.plot([0, 1], [0, 1], color="k", lw=0.8, ls=":", label="calibrated")
        arms = [a for a in summary["arms"] if a["world"] == world]
        width = 0.1 / (len(arms) + 1)
        for i, arm in enumerate(arms):
            bins = [b for b in arm["calibration"] if b["count"] > 0]
            if not bins:
                continue
            x = np.array([b.get("predicted", 0.5 * (b["p_low"] + b["p_high"])) for b in bins])
            y = np.array([b["observed"] for b in bins])
            c = np.array([b["count"] for b in bins], dtype=float)
            st = _style(arm, i)
            ece = arm_ece(arm)
            score = "" if ece is None else f", ECE {ece:.3f}"
            top.plot(x, y, lw=1.4, label=f"{_label(arm, summary)} (N={arm['episodes']}{score})", **st)
            top.scatter(x, y, s=15 + 185 * c / c.max(), color=st["color"], alpha=0.7, zorder=3)
            lows = np.array([b["p_low"] for b in bins])
            bottom.bar(lows + width * (i + 0.5), c, width=width, color=st["color"], alpha=0.8, align="edge")
        top.set_ylabel("observed P(MAP class is true)")
        top.set_xlim(0.0, 1.0)
        top.set_ylim(0.0, 1.02)
        top.grid(True, alpha=0.3)
        top.legend(fontsize=8, frameon=False, loc="upper left")
        top.set_title(f"{world} world", fontsize=10)
        bottom.set_xlabel("predicted P(MAP class)")
        bottom.set_ylabel("beliefs")
        bottom.grid(True, alpha=0.3)
    fig.suptitle(
        f"Calibration of the class probabilities: all steps of all episodes (seed {summary['seed']})\n"
        "ECE in the legend: sum over the bins of (count / total) |predicted - observed|",
        fontsize=11,
    )
    return _save(fig, path)


def plot_plan_time_table(summary: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """The planning-time table (median and mean time per action, the paper's, estimator step) as a PNG."""
    import textwrap

    rows = plan_time_rows(summary)
    header = ["\n".join(textwrap.wrap(h, 14)) for h in rows[0]]
    fig = _figure(figsize=(9.6, 1.3 + 0.3 * len(rows)))
    ax = fig.add_subplot()
    ax.axis("off")
    table = ax.table(cellText=rows[1:], colLabels=header, loc="center", cellLoc="center")
    table.auto_set_font_size(False)
    table.set_fontsize(9)
    table.scale(1.0, 1.35)
    for (r, _c), cell in table.get_celld().items():
        if r == 0:
            cell.set_text_props(fontweight="bold")
            cell.set_facecolor("#e8e8e8")
            cell.set_height(cell.get_height() * 2.2)
    its = sorted({a.get("iterations") or 400 for a in summary["arms"] if a["policy"] == "mcts"})
    this_run = f"; this run: MCTS {', '.join(map(str, its))} iterations" if its else ""
    ax.set_title(f"planning time per action (paper: MCTS 400 iterations, greedy 350 samples{this_run})", fontsize=10)
    return _save(fig, path)


def plot_long_episode(records: Sequence[dict[str, Any]], path: str | os.PathLike[str]) -> Path:
    """Fig. 8 style: attitude error (top) and position error (bottom) of one episode per estimator.

    Parameters
    ----------
    records : sequence of dict
        ``fgmc-result/1`` records of one episode (any arms); one panel column per estimator,
        one line per policy (line style per world).
    path : str or path-like
    """
    from matplotlib.ticker import MaxNLocator

    recs = [r for r in records if "error" not in r]
    if not recs:
        raise ValueError("plot_long_episode: no successful records")
    estimators = list(dict.fromkeys(r["estimator"] for r in recs))
    worlds = list(dict.fromkeys(r["world"] for r in recs))
    fig = _figure(figsize=(5.2 * len(estimators), 6.4))
    axes = fig.subplots(2, len(estimators), squeeze=False, sharex=True)
    world_ls = ["-", "--", ":"]
    top_max = [0.0, 0.0]
    for col, est in enumerate(estimators):
        for r in (r for r in recs if r["estimator"] == est):
            k = np.arange(len(r["attitude_error_deg"]))
            label = r["policy"] + (f" / {r['world']}" if len(worlds) > 1 else "")
            st = {"color": POLICY_COLORS.get(r["policy"], "C5"), "ls": world_ls[worlds.index(r["world"]) % 3]}
            axes[0, col].plot(k, r["attitude_error_deg"], lw=1.6, label=label, **st)
            axes[1, col].plot(k, r["position_error"], lw=1.6, label=label, **st)
            top_max = [max(top_max[0], max(r["attitude_error_deg"])), max(top_max[1], max(r["position_error"]))]
        axes[0, col].set_title(f"{est}: episode {recs[0]['episode']}, true class {recs[0]['class']}", fontsize=10)
        axes[1, col].set_xlabel("step k")
        axes[1, col].xaxis.set_major_locator(MaxNLocator(integer=True))
    for col in range(len(estimators)):
        for row, ylabel in enumerate(("attitude error (deg)", "position error / initial distance")):
            ax = axes[row, col]
            ax.set_ylim(0.0, 1.05 * top_max[row] if top_max[row] > 0 else 1.0)  # shared scale: side by side
            ax.grid(True, alpha=0.3)
            ax.set_ylabel(ylabel)
        axes[0, col].legend(fontsize=8, frameon=False)
    fig.suptitle("Fig. 8: pose errors over one long episode (MAP hypothesis)", fontsize=11)
    return _save(fig, path)


def draw_all(run_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None) -> list[Path]:
    """Draw every figure of a run folder from its saved files; returns the files written.

    Parameters
    ----------
    run_dir : str or path-like
        Folder of ``fgmc experiment --out``: ``summary.json`` is required; ``results.jsonl`` is
        read for the Fig. 8 plot of a single-episode run.
    out_dir : str or path-like, optional
        Where to write (default: ``run_dir``).

    Returns
    -------
    list of Path
        ``fig6_classification.png``, ``fig7_pose.png``, ``calibration.png``, ``log_loss.png``
        (summaries with the per-step scores), ``plan_time_table.png``, ``tables.md`` and, for a
        run of one episode,
        ``fig8_long_episode.png`` (from the records of the summary's arms).

    Raises
    ------
    InputError
        No or an invalid ``summary.json``.
    """
    src = Path(run_dir)
    dst = src if out_dir is None else Path(out_dir)
    summary = load_summary(src)
    written: list[Path] = []
    if summary["arms"]:
        written.append(plot_fig6(summary, dst / FIG6_FILE))
        written.append(plot_fig7(summary, dst / FIG7_FILE))
        written.append(plot_calibration(summary, dst / CALIBRATION_FILE))
        if has_scores(summary):
            written.append(plot_log_loss(summary, dst / LOG_LOSS_FILE))
        written.append(plot_plan_time_table(summary, dst / PLAN_TIME_FILE))
    tables = dst / TABLES_FILE
    with atomic_output(tables) as tmp:
        tmp.write_text(tables_markdown(summary), encoding="utf-8")
    written.append(tables)
    if summary["episodes"] == 1 and summary["arms"] and (src / RESULTS_FILE).exists():
        arms = {(a["policy"], a["estimator"], a["world"]) for a in summary["arms"]}
        records = [
            r
            for r in read_results(src / RESULTS_FILE)
            if r["episode"] == 0 and "error" not in r and (r["policy"], r["estimator"], r["world"]) in arms
        ]
        if records:
            written.append(plot_long_episode(records, dst / FIG8_FILE))
    if any("channel" in a for a in summary["arms"]):
        written.append(plot_symbol_steps(summary, dst / SYMBOL_STEPS_FILE))
    return written


def plot_symbol_steps(summary: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Per-symbol steps to a decision by position in the message, and the erasure and error shares (message runs).

    Left: the median steps to the decision of the symbols decided at each position (solid) and
    the median with an erasure counted as never (dotted, drawn where at most half are erased).
    Right: the share of the symbols at each position that are erased and that are wrong.
    """
    fig = _figure(figsize=(10, 3.8))
    ax1, ax2 = fig.subplots(1, 2)
    arms = [a for a in summary["arms"] if "channel" in a]
    for k, arm in enumerate(arms):
        rows = arm["channel"]["by_position"]
        x = np.array([r["position"] + 1 for r in rows])
        style = _style(arm, k)
        label = f"{_label(arm, summary)} ({arm['world']})" if len(_worlds(summary)) > 1 else _label(arm, summary)
        med = [np.nan if r["steps_median_decided"] is None else r["steps_median_decided"] for r in rows]
        allm = [np.nan if r["steps_median"] is None else r["steps_median"] for r in rows]
        color = style["color"]
        ax1.plot(x, med, marker="o", color=color, ls="-", label=f"{label}: decided symbols")
        ax1.plot(x, allm, marker="x", color=color, ls=":", alpha=0.7, label=f"{label}: erasure counted as never")
        n = np.array([max(r["symbols"], 1) for r in rows])
        ax2.plot(x, np.array([r["erasures"] for r in rows]) / n, marker="o", color=color, ls="-",
                 label=f"{label}: erased")  # fmt: skip
        ax2.plot(x, np.array([r["wrong"] for r in rows]) / n, marker="s", color=color, ls=":",
                 label=f"{label}: wrong")  # fmt: skip
        ax1.set_xticks(x)
        ax2.set_xticks(x)
    ch = arms[0]["channel"] if arms else {}
    S = summary["steps"] // max(1, ch.get("message_length", 1))
    ax1.set_xlabel("symbol position in the message")
    ax1.set_ylabel("decision step, median (P > 0.95 from it on)")
    ax1.set_ylim(-0.2, S + 0.5)
    ax1.set_title(f"steps to a decision ({S} steps per symbol)")
    ax1.legend(fontsize=7)
    ax2.set_xlabel("symbol position in the message")
    ax2.set_ylabel("share of the symbols")
    ax2.set_ylim(-0.02, 1.02)
    ax2.set_title("erasures and wrong decisions")
    ax2.legend(fontsize=7)
    return _save(fig, path)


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
            mean, sem = mean_sem(D)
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
    out = save_figure(fig, path, dpi=100)
    plt.close(fig)
    return out


__all__ = [
    "draw_all",
    "plot_calibration",
    "plot_fig6",
    "plot_fig7",
    "plot_log_loss",
    "plot_long_episode",
    "plot_paired_differences",
    "plot_plan_time_table",
    "plot_step_curves",
]
