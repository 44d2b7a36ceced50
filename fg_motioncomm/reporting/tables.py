"""Tables for the terminal and for ``tables.md``: a replay, an experiment summary, an estimator comparison."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import entropy_from_log_weights
from fg_motioncomm.formats.episode import EpisodeLog
from fg_motioncomm.metrics import calibration_error_from_table, pose_error_series
from fg_motioncomm.reporting.summary import comparison_summary
from fg_motioncomm.running.closed_loop import ClosedLoopResult
from fg_motioncomm.running.compare import LogComparison
from fg_motioncomm.running.replay import ReplayResult
from fg_motioncomm.running.verdict import Verdict

#: ``fgmc replay`` prints every step of a log up to this many; a longer log gets about this many
#: evenly spaced rows (and always the first and the last), the trace keeps every step.
TABLE_MAX_ROWS = 100


def table_steps(K: int, max_rows: int | None = TABLE_MAX_ROWS) -> list[int]:
    """The steps ``0 .. K`` a table shows: all of them, or about ``max_rows`` evenly spaced ones with 0 and K."""
    if max_rows is None or K + 1 <= max_rows:
        return list(range(K + 1))
    stride = -(-K // max(max_rows - 1, 1))
    return sorted({*range(0, K + 1, stride), K})


def replay_table(log: EpisodeLog, result: ReplayResult, max_rows: int | None = TABLE_MAX_ROWS) -> str:
    """Per-step table: control, observation, class probabilities, entropy, MAP, pose errors; then the verdict.

    Parameters
    ----------
    log : EpisodeLog
    result : ReplayResult
        ``result.log_weights[k]`` is the belief after ``k`` steps of ``log``.
    max_rows : int, optional
        A log longer than this shows evenly spaced steps only (:func:`table_steps`); ``None``: all.
    """
    names = result.class_names
    width = max(8, *(len(n) + 2 for n in names))
    has_truth = log.truth_states is not None
    kw = max(3, len(str(log.K)))
    head = f"{'k':>{kw}}  {'lat m':>5} {'yaw':>4}  {'z (px)':>13}  " + "".join(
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
        errors = pose_error_series(log.truth_states, result.map_means)
    shown = table_steps(log.K, max_rows)
    for k in shown:
        if k == 0:
            ctrl, obs = f"{'':>5} {'':>4}", f"{'prior':>13}"
        else:
            u = log.controls[k - 1]
            z = log.observations[k - 1]
            ctrl = f"{u[4]:>+5.1f} {math.degrees(u[2]):>+4.0f}"
            obs = f"{'-':>13}" if z is None else f"{z[0]:>6.1f},{z[1]:>6.1f}"
        lw = result.log_weights[k]
        m = int(np.argmax(lw))
        row = f"{k:>{kw}}  {ctrl}  {obs}  " + "".join(f"{p:>{width + 3}.3f}" for p in np.exp(lw))
        mark = "" if log.truth_class is None else ("*" if names[m] == log.truth_class else " ")
        row += f"  {entropy_from_log_weights(lw):>6.3f}  {names[m] + mark:<{width}}"
        if has_truth:
            row += f"  {errors[0][k]:>7.2f}  {errors[1][k]:>5.3f}"
        lines.append(row)
    lines.append(replay_summary(result))
    notes = []
    if len(shown) < log.K + 1:
        notes.append(f"{len(shown)} of {log.K + 1} steps shown; the trace has every step")
    if log.truth_class is not None:
        notes.append("* = MAP class is the true class; att/pos: errors of the MAP hypothesis, pos / initial distance")
    if notes:
        lines.append("(" + "; ".join(notes) + ")")
    return "\n".join(lines)


def final_line(verdict: Verdict, entropy_nats: float, step_seconds: ArrayLike) -> str:
    """``final: <verdict>; H = ... nats; ... ms per step (median)``: what ``replay`` and a message run end with."""
    seconds = np.asarray(step_seconds, dtype=float)
    ms = 1e3 * float(np.median(seconds)) if seconds.size else 0.0
    return f"final: {verdict.describe()}; H = {entropy_nats:.3f} nats; {ms:.3f} ms per step (median)"


def replay_summary(result: ReplayResult) -> str:
    """The final line of ``fgmc replay``: the verdict, the final entropy and the time per step."""
    return final_line(result.verdict, result.final.entropy, result.step_seconds)


def _time(s: float) -> str:
    """A duration with a sensible unit: ``8.66 ms``, ``11.0 us``, ``1.20 s``, ``0``."""
    if s <= 0:
        return "0"
    if s >= 1.0:
        return f"{s:.2f} s"
    if s >= 1e-3:
        return f"{s * 1e3:.2f} ms"
    return f"{s * 1e6:.1f} us"


def _decision(arm: dict[str, Any]) -> str:
    """``11 (26/30 decided)``: median steps to a decision (P > 0.95) and how many decided."""
    med = arm["steps_to_decision_median"]
    med_txt = "never" if med is None else f"{med:g}"
    n = arm["episodes"]
    decided = arm.get("decided_share")
    if decided is None:
        return med_txt
    return f"{med_txt} ({int(round(decided * n))}/{n} decided)"


def _wrong(wrong: float | None, decided: float | None, n: int) -> str:
    """``8% (2/26)``: a wrong-decision share with its counts (``-`` when no episode decided)."""
    if wrong is None:
        return "-"
    if decided is None:
        return f"{wrong:.0%}"
    d = int(round(decided * n))
    return f"{wrong:.0%} ({int(round(wrong * d))}/{d})"


def _mean_sem(entry: dict[str, float] | None) -> str:
    """``0.412 ± 0.130`` of a ``{mean, sem}`` entry, ``-`` when missing."""
    return "-" if entry is None else f"{entry['mean']:.3f} ± {entry['sem']:.3f}"


def arm_ece(arm: dict[str, Any]) -> float | None:
    """An arm's expected calibration error: its ``ece``, else read off its calibration table.

    Summaries written before ``ece`` was added have the same table (with each bin's
    ``predicted``), so the same number is read off it; ``None`` when the table lacks it.
    """
    if "ece" in arm:
        return float(arm["ece"])
    bins = [b for b in arm["calibration"] if b["count"] > 0]
    if not bins or not all("predicted" in b for b in bins):
        return None
    return calibration_error_from_table(bins)


def has_scores(summary: dict[str, Any]) -> bool:
    """Whether every arm has the per-step log loss and Brier score (summaries since they were added)."""
    arms = summary["arms"]
    return bool(arms) and all("log_loss" in s and "brier" in s for a in arms for s in a["steps"])


def headline_rows(summary: dict[str, Any]) -> list[list[str]]:
    """Header and one row per arm of the headline table (final values at the last step).

    Besides the paper's metrics: the final log loss ``-ln P(m_true)`` (nats), the expected
    calibration error over all steps, and the share of the decisions at P > 0.95 that were
    wrong (``-`` where a summary predates them or no episode decided).
    """
    rows = [[
        "policy", "estimator", "world", "episodes", "final class error", "final entropy (nats)",
        "final log loss (nats)", "ECE", "decoding accuracy", "steps to decision", "wrong decisions",
        "plan time / action", "share of steps w/o obs.",
    ]]  # fmt: skip
    for arm in summary["arms"]:
        last = arm["steps"][-1]
        ece = arm_ece(arm)
        rows.append([
            arm["policy"], arm["estimator"], arm["world"], str(arm["episodes"]),
            _mean_sem(last["class_error"]), _mean_sem(last["entropy"]), _mean_sem(arm.get("log_loss_final")),
            "-" if ece is None else f"{ece:.3f}", f"{arm['decoding_accuracy']:.2f}", _decision(arm),
            _wrong(arm["wrong_decision_share"], arm.get("decided_share"), arm["episodes"]),
            _time(arm["plan_time_s_median"]), f"{arm['no_observation_share']:.3f}",
        ])  # fmt: skip
    return rows


def decision_rows(summary: dict[str, Any]) -> list[list[str]] | None:
    """Header and one row per arm: decided and wrong at each threshold of ``decided_shares``.

    ``None`` when an arm lacks ``decided_shares`` / ``wrong_decision_shares`` (older summaries).
    """
    arms = summary["arms"]
    if not arms or not all("decided_shares" in a and "wrong_decision_shares" in a for a in arms):
        return None
    keys = sorted({k for a in arms for k in a["decided_shares"]}, key=float)
    rows = [["policy", "estimator", "world", *(f"P > {k}: decided" for k in keys), *(f"P > {k}: wrong" for k in keys)]]
    for a in arms:
        n = a["episodes"]
        decided = [a["decided_shares"].get(k) for k in keys]
        rows.append([
            a["policy"], a["estimator"], a["world"],
            *("-" if d is None else f"{int(round(d * n))}/{n}" for d in decided),
            *(_wrong(a["wrong_decision_shares"].get(k), d, n) for k, d in zip(keys, decided, strict=True)),
        ])  # fmt: skip
    return rows


def format_table(rows: list[list[str]], markdown: bool = False) -> str:
    """Aligned plain-text table (or a markdown table) of a header row and data rows."""
    if markdown:
        out = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
        out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
        return "\n".join(out)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True)))
             for r in rows]  # fmt: skip
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(line.rstrip() for line in lines)


#: The paper's planning times per action (Sec. VI-B; Intel Core i7-6700HQ), for the timing table.
PAPER_PLAN_TIME_S = {"mcts": 4.0, "greedy": 1.6, "random": 0.0024}


def plan_time_rows(summary: dict[str, Any]) -> list[list[str]]:
    """Header and one row per arm of the planning-time table."""
    rows = [[
        "policy", "estimator", "world", "plan time / action (median)", "plan time / action (mean)",
        "paper (i7-6700HQ)", "estimator step (median)",
    ]]  # fmt: skip
    for arm in summary["arms"]:
        paper = PAPER_PLAN_TIME_S.get(arm["policy"])
        rows.append([
            arm["policy"], arm["estimator"], arm["world"], _time(arm["plan_time_s_median"]),
            _time(arm.get("plan_time_s_mean", math.nan)) if "plan_time_s_mean" in arm else "-",
            "-" if paper is None else _time(paper),
            _time(arm["estimator_time_s_median"]) if "estimator_time_s_median" in arm else "-",
        ])  # fmt: skip
    return rows


def tables_markdown(summary: dict[str, Any]) -> str:
    """``tables.md`` of a run: the headline table, the planning-time table and the curves at a few steps."""
    lines = [
        f"# Experiment summary: codebook {summary['codebook']}, seed {summary['seed']}, "
        f"{summary['episodes']} episodes" + ("" if summary.get("complete", True) else " (incomplete run)"),
        "",
        "Final values (last step) per arm, mean ± standard error over episodes. Log loss: -ln P(true class) "
        "(nats; a uniform belief scores ln M, 1.10 for 3 classes). ECE: expected calibration error of "
        "P(MAP) over all steps, in the 10 bins of the reliability diagram. A decision is the first step "
        "with P(MAP) > 0.95; wrong decisions: the share (count) of those whose MAP class was not the "
        "true class. Class error: 1 - P(true class). Entropy: of the class posterior (eq. 26). Decoding "
        "accuracy: share of episodes whose MAP class at the last step is the true class. Steps to "
        "decision: median over the deciding episodes (how many decide). Plan time: median per planned "
        "action. Share of steps w/o obs.: steps whose view had no detection, over all steps and episodes.",
        "",
        format_table(headline_rows(summary), markdown=True),
        "",
    ]
    decisions = decision_rows(summary)
    if decisions is not None:
        lines += [
            "Decisions at several thresholds (first step with P(MAP) above it): episodes that decide, "
            "and the share (count) of those decisions that were wrong:",
            "",
            format_table(decisions, markdown=True),
            "",
        ]
    channels = [a for a in summary["arms"] if "channel" in a]
    if channels:
        lines += [
            "Message channel (`docs/messages.md`): the rows above describe the first symbol; per arm, symbol "
            "error rate = wrong decisions / symbols, erasures = undecided symbols, goodput = symbols_correct "
            "x log2(C) / (sender steps x 7 s / 60), and the median steps to a decision of the decided symbols "
            "by position in the message:",
            "",
            *[f"- {channel_line(a)}" for a in channels],
            "",
        ]
    lines += [
        "Planning time per action (the paper's times from an Intel Core i7-6700HQ):",
        "",
        format_table(plan_time_rows(summary), markdown=True),
    ]
    if summary["arms"]:
        K = len(summary["arms"][0]["steps"]) - 1
        ks = sorted({*range(0, K + 1, max(1, K // 6)), K})
        scores = (("log_loss", "log loss (nats)"), ("brier", "Brier score")) if has_scores(summary) else ()
        for key, label in (
            ("class_error", "class error"),
            ("entropy", "entropy (nats)"),
            *scores,
            ("attitude_error_deg", "attitude error (deg)"),
            ("position_error", "position error / d0"),
        ):
            rows = [["policy", "estimator", "world", *(f"k={k}" for k in ks)]]
            for arm in summary["arms"]:
                st = arm["steps"]
                rows.append(
                    [
                        arm["policy"],
                        arm["estimator"],
                        arm["world"],
                        *(f"{st[k][key]['mean']:.3f}" if k < len(st) else "-" for k in ks),
                    ]
                )
            lines += ["", f"Mean {label} after k steps:", "", format_table(rows, markdown=True)]
    if summary.get("skipped"):
        lines += ["", "Skipped arm episodes:", ""]
        lines += [f"- episode {s['episode']} {s['policy']}/{s['estimator']}/{s['world']}: {s['error']}"
                  for s in summary["skipped"]]  # fmt: skip
    return "\n".join(lines) + "\n"


def comparison_table(results: Sequence[LogComparison], rows: bool = True) -> str:
    """Terminal table: one row per log (``rows``) and a summary block."""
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
    lines = [head, "-" * len(head)] if rows else []
    for r in results if rows else ():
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
    if rows:
        lines.append("")
    lines.append(f"summary over {s['logs']} logs (reference: {ref})")
    for e in names[1:]:
        lines.append(
            f"  {e}: same MAP class as {ref} on {100 * s['same_map_share'][e]:.1f}% of steps, "
            f"largest weight difference {s['max_weight_diff'][e]:.3f}"
        )
    labels = (
        ("final_attitude_error_deg", "final attitude error (deg)"),
        ("final_position_error", "final position error (/ d0)"),
        ("final_true_prob", "final P(true class)"),
    )
    for key, label in labels:
        if key not in s:
            continue
        vals = ", ".join(f"{e} {s[key][e]['mean']:.3f} +- {s[key][e]['sem']:.3f}" for e in names)
        diff = s["paired_minus_reference"]
        pairs = ", ".join(f"{e} - {ref} = {diff[e][key]['mean']:+.3f} +- {diff[e][key]['sem']:.3f}" for e in names[1:])
        lines.append(f"  {label}: {vals}; paired {pairs}")
    lines.append("  median ms per step: " + ", ".join(f"{e} {s['step_ms_median'][e]:.3f}" for e in names))
    return "\n".join(lines)


class StepTable:
    """The per-step table that ``fgmc run`` and ``fgmc demo`` print while an episode runs.

    One row per belief: step, control (lateral m, yaw deg), observation (px) or ``-``, class
    probabilities, entropy (nats), MAP class (``*`` when it is the true class) and planning
    time (ms).

    Parameters
    ----------
    class_names : tuple of str
    true_index : int
        Index of the true class (for the ``*`` mark).
    """

    def __init__(self, class_names: Sequence[str], true_index: int) -> None:
        self.names = tuple(class_names)
        self.true_index = int(true_index)
        self.width = max(8, *(len(n) + 5 for n in self.names))

    def header(self) -> str:
        """The column titles."""
        w = self.width
        return (
            f"{'k':>3}  {'lat m':>5} {'yaw':>4}  {'z (px)':>13}  "
            + "".join(f"{'P(' + n + ')':>{w}}" for n in self.names)
            + f"  {'H nats':>6}  {'MAP':<{w - 3}}  {'plan ms':>8}"
        )

    def row(self, k: int, u: Any, z: Any, belief: Any, plan_s: float | None) -> str:
        """Row of the belief after ``k`` steps; ``u`` is ``None`` at ``k = 0`` (the initialisation)."""
        w = self.width
        ctrl = f"{'':>5} {'':>4}" if u is None else f"{u[4]:>+5.1f} {math.degrees(u[2]):>+4.0f}"
        if k == 0:
            obs = f"{'init':>13}"
        else:
            obs = f"{'-':>13}" if z is None else f"{z[0]:>6.1f},{z[1]:>6.1f}"
        mark = "*" if belief.map_index == self.true_index else " "
        plan = f"{'':>8}" if plan_s is None else f"{plan_s * 1e3:>8.2f}"
        return (
            f"{k:>3}  {ctrl}  {obs}  "
            + "".join(f"{p:>{w}.3f}" for p in belief.weights)
            + f"  {belief.entropy:>6.3f}  {self.names[belief.map_index] + mark:<{w - 3}}  {plan}"
        )


def closed_loop_summary(result: ClosedLoopResult, elapsed_s: float) -> str:
    """The final line of ``fgmc run`` and ``fgmc demo``: the verdict and where the time went."""
    final = result.beliefs[-1]
    K = len(result.steps)
    missing = sum(s.z is None for s in result.steps)
    return (
        f"final: {result.verdict.describe()}; H = {final.entropy:.3f} nats; {missing}/{K} steps without "
        f"observation; planning {1e3 * float(np.median(result.plan_seconds)):.2f} ms per step (median), "
        f"episode {elapsed_s:.1f} s"
    )


def channel_line(arm: dict[str, Any]) -> str:
    """One line of a message arm's channel: errors, erasures, goodput and steps to a decision by position."""
    ch = arm["channel"]
    pos = ", ".join(
        "-" if r["steps_median_decided"] is None else f"{r['steps_median_decided']:g}" for r in ch["by_position"]
    )
    return (
        f"channel {arm['policy']}/{arm['estimator']}/{arm['world']}: {ch['symbols']} symbols, "
        f"{ch['symbols_correct']} right, symbol error rate {100 * ch['symbol_error_rate']:.1f} %, erasures "
        f"{100 * ch['erasure_rate']:.1f} %, {ch['bits_per_minute']:.2f} bits/minute over {ch['sender_steps']} steps; "
        f"median steps to a decision by position: {pos}"
    )
