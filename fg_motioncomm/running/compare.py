"""Estimator comparison on recorded logs: the ``fgmc compare`` API.

For each log, every estimator replays it from the same prior; per log we report the largest
class-weight difference to the first estimator, the steps where the MAP classes differ, the MAP
hypothesis' final attitude and normalised position errors (when the log has ``truth``) and the
median time per step. Given a particle reference (:mod:`fg_motioncomm.estimators.reference`), also
each estimator's mean KL(reference || estimator) over steps 1..K and its share of steps with the
reference's MAP class.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.episode import EpisodeLog, load_episode
from fg_motioncomm.metrics import pose_error_series
from fg_motioncomm.running.replay import ReplayResult, replay

if TYPE_CHECKING:
    from fg_motioncomm.estimators.decoder import DecoderSpec
    from fg_motioncomm.estimators.reference import ReferencePosterior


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
    #: against a particle reference, if one was given: "particles", "seconds", "min_ess",
    #: "kl" (per estimator, mean KL(reference || estimator) over k = 1..K, nats) and
    #: "map_agreement" (per estimator, share of k = 1..K with the reference's MAP class)
    reference: dict | None = None

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        extra = {} if self.reference is None else {"reference": self.reference}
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
            **extra,
        }


def compare_log(
    log: EpisodeLog | str | os.PathLike[str],
    estimators: Sequence[str],
    name: str | None = None,
    decoder: DecoderSpec | str | None = None,
    on_step: Callable[[GaussianMixtureBelief], None] | None = None,
    reference: ReferencePosterior | None = None,
) -> LogComparison:
    """Replay one log with every estimator and compare them against the first.

    Parameters
    ----------
    log : EpisodeLog or path
    estimators : sequence of str
        Estimator names, e.g. ``("ekf", "isam2")``; the first is the reference.
    name : str, optional
        Label of the log in the result (default: its path).
    decoder : DecoderSpec or str, optional
        The decoder every estimator runs under (default: the spec the log records, else the
        ``default`` preset), as :func:`~.replay.replay` takes it.
    on_step : callable, optional
        Called with every belief of every replay (progress output), as :func:`~.replay.replay` does.
    reference : ReferencePosterior, optional
        The log's particle reference (:func:`~fg_motioncomm.estimators.reference.reference_posterior`);
        fills :attr:`LogComparison.reference`.
    """
    label = name if name is not None else (str(log) if not isinstance(log, EpisodeLog) else "log")
    if not isinstance(log, EpisodeLog):
        log = load_episode(log)
    results: dict[str, ReplayResult] = {e: replay(log, e, decoder=decoder, on_step=on_step) for e in estimators}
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
            errors = pose_error_series(log.truth_states, np.array([b.mean[b.map_component] for b in r.beliefs]))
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
    against = None
    if reference is not None:
        from fg_motioncomm.estimators.reference import kl_from_reference, map_agreement

        p = reference.probabilities[1:]
        if p.shape != (log.K, log.codebook.M):
            raise InputError(
                f"reference: has shape {reference.probabilities.shape}, the log {(log.K + 1, log.codebook.M)}"
            )
        lw = {e: np.array([b.class_log_weights for b in r.beliefs])[1:] for e, r in results.items()}
        against = {
            "particles": reference.particles,
            "seconds": reference.seconds,
            "min_ess": reference.min_ess,
            "kl": {e: float(kl_from_reference(p, q).mean()) for e, q in lw.items()},
            "map_agreement": {e: float(map_agreement(p, q).mean()) for e, q in lw.items()},
        }
    return LogComparison(label, tuple(estimators), log.K, max_dw, differs, att, pos, ms, ptrue, series, against)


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
    from fg_motioncomm.formats.jsonio import read_json

    found = []
    for p in sorted(Path(path).rglob("*.json")):
        try:
            obj = read_json(p)
        except InputError:
            continue
        if isinstance(obj, dict) and obj.get("format") == "fgmc-episode/1":
            found.append(p)
    return found
