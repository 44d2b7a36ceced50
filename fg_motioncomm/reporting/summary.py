"""Summaries of results: the ``fgmc-summary/1`` object of an experiment run, and the aggregate of an
estimator comparison. Pure functions of saved records and comparisons (the metrics are
:mod:`fg_motioncomm.metrics`); the file formats are :mod:`fg_motioncomm.formats.results`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.results import (
    CONFIG_FILE,
    RESULTS_FILE,
    SUMMARY_FORMAT,
    read_config,
    read_results,
    write_summary,
)
from fg_motioncomm.metrics import arm_metrics, channel_metrics, mean_sem

if TYPE_CHECKING:
    from fg_motioncomm.running.compare import LogComparison


def arm_records(
    records: Iterable[dict[str, Any]], policy: str, estimator: str, world: str, episodes: int | None = None
) -> list[dict[str, Any]]:
    """Successful records of one arm, by episode (only ``episode < episodes`` when given)."""
    out = [
        r
        for r in records
        if "error" not in r
        and (r["policy"], r["estimator"], r["world"]) == (policy, estimator, world)
        and (episodes is None or r["episode"] < episodes)
    ]
    return sorted(out, key=lambda r: r["episode"])


def summarise_arm(records: Sequence[dict[str, Any]], failed: Sequence[dict[str, Any]] = ()) -> dict[str, Any]:
    """The ``fgmc-summary/1`` fields of one arm from its records (all with the same ``steps``).

    Records of a message run (with ``message``) add ``channel`` (:func:`channel_summary`, which
    also counts the arm's ``failed`` message episodes, those whose initialisation could not be
    done, as sent and erased); their per-step metrics describe the first symbol (its ``S + 1``
    beliefs, whose true class is the record's ``class``), so that they keep their meaning.
    """
    if "message" in records[0]:
        channel = channel_summary(records, failed)
        S = records[0]["steps"] // len(records[0]["message"])
        return {**summarise_arm([first_symbol(r, S) for r in records]), "channel": channel}
    r0 = records[0]
    m = [r["classes"].index(r["class"]) for r in records]
    metrics = arm_metrics(
        weights=np.array([r["weights"] for r in records]),
        true_index=np.array(m),
        entropy_nats=np.array([r["entropy"] for r in records]),
        attitude_deg=np.array([r["attitude_error_deg"] for r in records]),
        position=np.array([r["position_error"] for r in records]),
        plan_s=np.array([r["plan_time_s"] for r in records]),
        observed=np.array([r["observed"] for r in records]),
    )
    est = np.concatenate([r["estimator_time_s"] for r in records]) if r0["steps"] else np.zeros(0)
    return {
        "policy": r0["policy"],
        "estimator": r0["estimator"],
        "world": r0["world"],
        **metrics,
        "estimator_time_s_median": float(np.median(est)) if est.size else 0.0,
        "iterations": r0.get("iterations"),
        **({"decoder": r0["decoder"]} if "decoder" in r0 else {}),
        "episode_ids": [r["episode"] for r in records],
    }


def first_symbol(record: dict[str, Any], S: int) -> dict[str, Any]:
    """A message record cut to its first symbol (``S`` steps): a single-class record."""
    out = {k: v for k, v in record.items() if k not in ("message", "symbols", "executions_per_symbol")}
    out["steps"] = S
    for key in ("weights", "entropy", "attitude_error_deg", "position_error"):
        out[key] = record[key][: S + 1]
    for key in ("observed", "plan_time_s", "estimator_time_s"):
        out[key] = record[key][:S]
    return out


def channel_summary(records: Sequence[dict[str, Any]], failed: Sequence[dict[str, Any]] = ()) -> dict[str, Any]:
    """The ``channel`` block of a message arm (:func:`~fg_motioncomm.metrics.channel_metrics`).

    ``failed`` are the arm's error records of message episodes (an initialisation that could not
    be done): the sender flew their message (``steps`` steps) and the receiver decoded nothing,
    so every symbol counts as an erasure; ``episodes_failed`` says how many there were.
    """
    names = records[0]["classes"]
    failed = [r for r in failed if "message" in r]
    sent = [[names.index(c) for c in r["message"]] for r in [*records, *failed]]
    decided = [[-1 if s["decided"] is None else names.index(s["decided"]) for s in r["symbols"]] for r in records]
    decided += [[-1] * len(r["message"]) for r in failed]
    steps = [[np.nan if s["step"] is None else s["step"] for s in r["symbols"]] for r in records]
    steps += [[np.nan] * len(r["message"]) for r in failed]
    flown = sum(s["steps"] for r in records for s in r["symbols"]) + sum(int(r["steps"]) for r in failed)
    out = channel_metrics(sent, decided, steps, flown, len(names))
    out["episodes_failed"] = len(failed)
    out["executions_per_symbol"] = records[0]["executions_per_symbol"]
    out["message_length"] = len(records[0]["message"])
    return out


def build_summary(config: dict[str, Any], records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The ``fgmc-summary/1`` object of a run from its settings and records.

    Parameters
    ----------
    config : dict
        Settings as in ``experiment.json``: ``codebook`` (object), ``codebook_spec``, ``episodes``,
        ``seed``, ``steps``, ``iterations``, ``policies``, ``estimators``, ``worlds``.
    records : sequence of dict
        Records of ``results.jsonl``; those outside the settings (other arms, later episodes)
        are left out.

    Returns
    -------
    dict
        Arms in the order world, estimator, policy of the settings; arms without a finished
        episode are left out. Extra keys: ``steps``, ``complete`` (every arm episode of the
        settings is recorded), ``skipped`` (failed arm episodes with their error), ``classes``
        (the codebook's class names, in the records' order: ``M`` for the uniform log loss
        ``ln M`` of the figures).
    """
    arms = []
    expected = len(config["worlds"]) * len(config["estimators"]) * len(config["policies"]) * config["episodes"]
    inside = [
        r
        for r in records
        if r["episode"] < config["episodes"]
        and r["policy"] in config["policies"]
        and r["estimator"] in config["estimators"]
        and r["world"] in config["worlds"]
    ]
    for world in config["worlds"]:
        for estimator in config["estimators"]:
            for policy in config["policies"]:
                recs = arm_records(inside, policy, estimator, world, config["episodes"])
                arm = (policy, estimator, world)
                failed = [r for r in inside if "error" in r and (r["policy"], r["estimator"], r["world"]) == arm]
                if recs:
                    arms.append(summarise_arm(recs, failed))
    skipped = [
        {"episode": r["episode"], "policy": r["policy"], "estimator": r["estimator"], "world": r["world"],
         "error": r["error"]}
        for r in inside
        if "error" in r
    ]  # fmt: skip
    return {
        "format": SUMMARY_FORMAT,
        "codebook": config.get("codebook_spec") or config["codebook"]["name"],
        "episodes": config["episodes"],
        "seed": config["seed"],
        "steps": config["steps"],
        "complete": len(inside) == expected,
        "skipped": skipped,
        "classes": list(config["codebook"]["classes"]),
        **(
            {"message_length": config["message_length"], "executions_per_symbol": config["executions_per_symbol"]}
            if config.get("message_length") is not None
            else {}
        ),
        "arms": arms,
    }


def summarise_run(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Build ``summary.json`` of a run folder from its ``experiment.json`` and ``results.jsonl``, write it."""
    config = read_config(out_dir)
    if config is None:
        raise InputError(f"{os.fspath(out_dir)}: no {CONFIG_FILE} (not an fgmc experiment folder)")
    summary = build_summary(config, read_results(Path(out_dir) / RESULTS_FILE))
    write_summary(out_dir, summary)
    return summary


def _mean_sem_entry(values: Sequence[float]) -> dict[str, float]:
    """``{"mean", "sem"}`` of values over logs (:func:`~fg_motioncomm.metrics.mean_sem`)."""
    mean, sem = mean_sem(values)
    return {"mean": float(mean), "sem": float(sem)}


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
        out[key] = {e: _mean_sem_entry([getattr(r, key)[e] for r in results]) for e in names}
        for e in names[1:]:
            paired[e][key] = _mean_sem_entry([getattr(r, key)[e] - getattr(r, key)[ref] for r in results])
    out["paired_minus_reference"] = paired
    return out
