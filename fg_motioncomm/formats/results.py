"""Files of an experiment run (``fgmc experiment --out DIR``): results, settings, summary, tables.

``DIR`` holds

``experiment.json`` (``fgmc-experiment/1``)
    The settings of the run (codebook, seed, steps, MCTS iterations, episodes, policies,
    estimators, worlds). A rerun into the same folder must agree on everything that changes a
    result (codebook, seed, steps, iterations); episodes, policies, estimators and worlds may
    grow or shrink (resume, extend).
``results.jsonl``
    One ``fgmc-result/1`` JSON object per line, one line per finished *arm episode*
    ``(episode, policy, estimator, world)``: the per-step series needed for every metric and
    figure (class probabilities, entropy, pose errors, observation flags, planning and
    estimator times). Lines are appended whole (one ``write`` + ``fsync``) by one writer, which
    holds ``DIR/.results.lock``. A reader ignores a truncated last line (a run killed
    mid-write); the writer cuts such a tail off before appending. A resumed run skips every key
    already present.
``logs/<world>-<policy>-<estimator>/episode-NNNN.json``
    The ``fgmc-episode/1`` log of each arm episode (replayable, ``fgmc compare DIR``); written
    before its result line, so a result line implies its log.
``summary.json`` (``fgmc-summary/1``, ``CONVENTIONS.md``)
    Per arm, the metrics of :func:`~fg_motioncomm.metrics.arm_metrics`; written
    atomically from ``results.jsonl`` alone (:func:`build_summary`), also after an interruption.

A failed arm episode (an initialisation that cannot be done) is recorded with an ``error``
field instead of series, so a rerun does not retry it; the summary lists it under ``skipped``.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.jsonio import (
    check_format,
    expect_list,
    expect_object,
    expect_str,
    finite_number,
    json_differences,
    read_json,
    short_repr,
    write_json_atomic,
)

RESULT_FORMAT = "fgmc-result/1"
CONFIG_FORMAT = "fgmc-experiment/1"
SUMMARY_FORMAT = "fgmc-summary/1"
RESULTS_FILE = "results.jsonl"
CONFIG_FILE = "experiment.json"
SUMMARY_FILE = "summary.json"
#: Fields of a result record that are wall-clock measurements (differ between identical runs).
TIMING_FIELDS = ("plan_time_s", "estimator_time_s", "episode_s")
#: Settings of ``experiment.json`` that a resumed run must share with the stored one.
RESULT_SETTINGS = (
    "codebook",
    "seed",
    "steps",
    "iterations",
    "decoder",
    "planner",
    "version",
    "message_length",
    "executions_per_symbol",
    "hold",
    "hold_action",
    "hold_iterations",
)
#: Settings stored only when true (``experiment.json``): absent is false.
FLAG_SETTINGS = ("hold", "hold_action")
#: How to go on with a folder whose flag differs from today's default.
FLAG_HINT = ", or give --planner {key}={value} as the folder has it"
#: Per-step series of a summary arm.
STEP_SERIES = ("class_error", "entropy", "attitude_error_deg", "position_error")
#: Optional per-step scores of a summary arm (added after the first summaries) and the range of
#: their means: log loss in nats, multi-class Brier score (``fg_motioncomm.metrics``).
STEP_SCORES = {"log_loss": (0.0, math.inf), "brier": (0.0, 2.0)}
#: Round-off allowed at the bounds of a computed score (Brier <= 2, ECE <= 1).
SCORE_SLACK = 1e-9

ResultKey = tuple[int, str, str, str]


def result_key(record: dict[str, Any]) -> ResultKey:
    """``(episode, policy, estimator, world)`` of a result record."""
    return (int(record["episode"]), str(record["policy"]), str(record["estimator"]), str(record["world"]))


def log_relpath(key: ResultKey) -> str:
    """Where the episode log of an arm episode goes, relative to the run folder."""
    e, policy, estimator, world = key
    return f"logs/{world}-{policy}-{estimator}/episode-{e:04d}.json"


# ----------------------------------------------------------------------------- results.jsonl


def _complete_prefix(path: Path) -> int:
    """Length in bytes of the file up to and including its last newline."""
    size = path.stat().st_size
    with path.open("rb") as f:
        pos = size
        block = 1 << 16
        while pos > 0:
            start = max(0, pos - block)
            f.seek(start)
            chunk = f.read(pos - start)
            i = chunk.rfind(b"\n")
            if i >= 0:
                return start + i + 1
            pos = start
    return 0


class ResultsWriter:
    """Appends result records to ``results.jsonl``, one complete line each (the only writer).

    Opening takes an exclusive lock on ``DIR/.results.lock`` (POSIX), so a second run into the
    same folder is refused instead of interleaving lines, and cuts off an incomplete last line
    left by a killed run, so that the next line starts on a line of its own. Each
    :meth:`append` writes one line in one ``write`` call (``O_APPEND``) and ``fsync``-s it.

    Parameters
    ----------
    path : str or path-like
        The ``results.jsonl`` file (created with its folder if missing).

    Raises
    ------
    InputError
        The folder is being written by another run, or the file cannot be written.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._lock = -1
        self._fd = -1
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._lock = os.open(self.path.parent / ".results.lock", os.O_WRONLY | os.O_CREAT, 0o644)
            try:
                import fcntl

                fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except ImportError:  # not POSIX: no lock
                pass
            except BlockingIOError:
                os.close(self._lock)
                self._lock = -1
                raise InputError(
                    f"out_dir: {self.path.parent} is being written by another fgmc experiment (wait for it or stop it)"
                ) from None
            if self.path.exists():
                keep = _complete_prefix(self.path)
                if keep != self.path.stat().st_size:
                    os.truncate(self.path, keep)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except OSError as err:
            self.close()
            raise InputError(f"{self.path}: cannot write ({err.strerror or err})") from None

    def append(self, record: dict[str, Any]) -> None:
        """Write ``record`` as one JSON line and make it durable.

        Raises
        ------
        ValueError
            ``record`` holds a non-finite number (nothing is written).
        """
        data = (json.dumps(record, allow_nan=False, ensure_ascii=False, separators=(",", ":")) + "\n").encode()
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        os.fsync(self._fd)

    def close(self) -> None:
        """Close the file and release the lock."""
        for name in ("_fd", "_lock"):
            fd = getattr(self, name)
            if fd >= 0:
                os.close(fd)
                setattr(self, name, -1)

    def __enter__(self) -> ResultsWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_results(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Read ``results.jsonl``: every complete record, first occurrence of each key.

    Text after the last newline is a write cut short (the writer puts the newline in the same
    write as the line) and is ignored; a bad complete line is refused. A missing file reads as no
    results. Of two records with the same key the first counts.

    Returns
    -------
    list of dict
        Validated ``fgmc-result/1`` records, in file order.

    Raises
    ------
    InputError
        ``results.jsonl line 7: ...`` for a corrupt line before the last, or an invalid record.
    """
    p = Path(path)
    if not p.exists():
        return []
    try:
        text = p.read_bytes().decode("utf-8", errors="replace")
    except OSError as err:
        raise InputError(f"{p}: cannot read ({err.strerror or err})") from None
    cut = text.rfind("\n") + 1  # a tail without its newline is a write cut short: ignored
    out: list[dict[str, Any]] = []
    seen: set[ResultKey] = set()
    for i, line in enumerate(text[:cut].split("\n")[:-1]):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as err:
            raise InputError(f"{p} line {i + 1}: not valid JSON ({err.msg})") from None
        rec = validate_record(obj, f"{p.name} line {i + 1}")
        key = result_key(rec)
        if key not in seen:
            seen.add(key)
            out.append(rec)
    return out


def _series(value: Any, field: str, length: int) -> list[float]:
    items = expect_list(value, field, length, "numbers")
    return [finite_number(v, f"{field}[{j}]") for j, v in enumerate(items)]


def validate_record(obj: Any, field: str = "record") -> dict[str, Any]:
    """Check an ``fgmc-result/1`` record (one line of ``results.jsonl``) and return it.

    Raises
    ------
    InputError
        One line naming the field.
    """
    d = expect_object(obj, field)
    check_format(d, field, RESULT_FORMAT)
    for key in ("episode", "steps", "seed"):
        v = d.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise InputError(f"{field}.{key}: expected a non-negative integer, got {short_repr(v)}")
    for key in ("policy", "estimator", "world", "class"):
        expect_str(d.get(key), f"{field}.{key}")
    if "error" in d:
        expect_str(d["error"], f"{field}.error")
        return d
    K = d["steps"]
    classes = expect_list(d.get("classes"), f"{field}.classes", None, "class names")
    if d["class"] not in classes:
        raise InputError(f"{field}.class: {d['class']!r} is not in classes {classes}")
    rows = expect_list(d.get("weights"), f"{field}.weights", K + 1, "rows of class probabilities")
    for k, row in enumerate(rows):
        _series(row, f"{field}.weights[{k}]", len(classes))
    for key in ("entropy", "attitude_error_deg", "position_error"):
        _series(d.get(key), f"{field}.{key}", K + 1)
    for key in ("plan_time_s", "estimator_time_s"):
        _series(d.get(key), f"{field}.{key}", K)
    obs = expect_list(d.get("observed"), f"{field}.observed", K, "booleans")
    if not all(isinstance(v, bool) for v in obs):
        raise InputError(f"{field}.observed: expected {K} booleans, got {short_repr(obs)}")
    return d


# ----------------------------------------------------------------------------- experiment.json


def write_config(out_dir: str | os.PathLike[str], config: dict[str, Any]) -> None:
    """Write ``experiment.json`` (atomically)."""
    write_json_atomic(Path(out_dir) / CONFIG_FILE, {"format": CONFIG_FORMAT, **config})


def read_config(out_dir: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The stored settings of a run folder, or ``None`` if it has none."""
    p = Path(out_dir) / CONFIG_FILE
    if not p.exists():
        return None
    d = expect_object(read_json(p), CONFIG_FILE)
    check_format(d, CONFIG_FILE, CONFIG_FORMAT)
    return d


#: Settings of ``experiment.json`` that are spec objects, compared key by key without their ``name``.
SPEC_SETTINGS = ("decoder", "planner")


def _settings_of(spec: Any) -> Any:
    return {k: v for k, v in spec.items() if k not in ("name", "format")} if isinstance(spec, dict) else spec


def check_resumable(out_dir: str | os.PathLike[str], config: dict[str, Any]) -> None:
    """Refuse to add results to a folder whose stored run has other result-changing settings.

    Raises
    ------
    InputError
        ``out_dir: runs/x holds a run with seed 1, not 0 (use another folder)``.
    """
    stored = read_config(out_dir)
    if stored is None:
        records = read_results(Path(out_dir) / RESULTS_FILE)
        if records and (records[0]["seed"] != config["seed"] or records[0]["steps"] != config["steps"]):
            r = records[0]
            raise InputError(
                f"out_dir: {os.fspath(out_dir)} holds results with seed {r['seed']} and steps {r['steps']}, "
                f"not {config['seed']} / {config['steps']} (use another folder)",
                mentions=("seed", "steps"),
            )
        return
    for key in RESULT_SETTINGS:
        absent = False if key in FLAG_SETTINGS else None
        mine, theirs = stored.get(key, absent), config.get(key, absent)
        if key in SPEC_SETTINGS:  # a spec's name is a label: equal settings decode (and plan) alike
            changed = json_differences(_settings_of(mine), _settings_of(theirs))
            if changed:
                what = "decoded with another decoder" if key == "decoder" else "planned with another planner"
                raise InputError(
                    f"out_dir: {os.fspath(out_dir)} holds a run {what} ({'; '.join(changed)}); use another "
                    f"folder, or give its {key} (the {key} object of its experiment.json as a file)"
                )
            continue
        if mine != theirs:
            shown = mine
            if key == "codebook":
                shown = expect_object(shown, "codebook").get("name", "?")
                want = config["codebook"].get("name", "?")
                raise InputError(
                    f"out_dir: {os.fspath(out_dir)} holds a run of another codebook ({shown!r}, not {want!r} "
                    "or different waypoints); use another folder"
                )
            if key == "version":
                raise InputError(
                    f"out_dir: {os.fspath(out_dir)} holds a run made by fg-motioncomm {short_repr(shown)}, not "
                    f"{config.get(key)!r}: its results may not be those of this code (use another folder)"
                )
            stored_value = "true" if shown else "false"
            hint = FLAG_HINT.format(key=key, value=stored_value) if key in FLAG_SETTINGS else ""
            raise InputError(
                f"out_dir: {os.fspath(out_dir)} holds a run with {key} {short_repr(shown)}, not "
                f"{short_repr(config.get(key, absent))} (use another folder{hint})",
                mentions=(key,),
            )


# ----------------------------------------------------------------------------- summary.json


def _mean_sem_entry(value: Any, field: str) -> None:
    d = expect_object(value, field)
    for key in ("mean", "sem"):
        if key not in d:
            raise InputError(f"{field}: missing key {key!r}")
        finite_number(d[key], f"{field}.{key}")
    if d["sem"] < 0:
        raise InputError(f"{field}.sem: expected a non-negative number, got {short_repr(d['sem'])}")


def _share(value: Any, field: str, nullable: bool = False) -> None:
    if value is None and nullable:
        return
    x = finite_number(value, field)
    if not 0.0 <= x <= 1.0:
        raise InputError(f"{field}: expected a share in [0, 1], got {short_repr(value)}")


def _score(value: Any, field: str, lo: float, hi: float) -> None:
    """A computed score in ``[lo, hi]`` (up to :data:`SCORE_SLACK`)."""
    x = finite_number(value, field)
    if not lo - SCORE_SLACK <= x <= hi + SCORE_SLACK:
        raise InputError(f"{field}: expected a number in [{lo:g}, {hi:g}], got {short_repr(value)}")


def _scored_entry(value: Any, field: str, lo: float, hi: float) -> None:
    """``{mean, sem}`` with the mean in ``[lo, hi]``."""
    _mean_sem_entry(value, field)
    _score(value["mean"], f"{field}.mean", lo, hi)


def _threshold_shares(value: Any, field: str, nullable: bool) -> dict[str, Any]:
    """``{"0.95": share, ...}``: keys are decision thresholds in (0, 1), values shares (or null)."""
    d = expect_object(value, field)
    for key, share in d.items():
        try:
            t = float(key)
        except ValueError:
            t = math.nan
        if not 0.0 < t < 1.0:
            raise InputError(f"{field}: expected decision thresholds in (0, 1) as keys, got {short_repr(key)}")
        _share(share, f'{field}["{key}"]', nullable=nullable)
    return d


def _validate_scores(arm: dict[str, Any], af: str) -> None:
    """The optional keys of the probability scores of an arm, when present (older summaries lack them)."""
    for k, st in enumerate(arm["steps"]):
        for key, (lo, hi) in STEP_SCORES.items():
            if key in st:
                _scored_entry(st[key], f"{af}.steps[{k}].{key}", lo, hi)
    if "ece" in arm:
        _score(arm["ece"], f"{af}.ece", 0.0, 1.0)
    if "log_loss_final" in arm:
        _scored_entry(arm["log_loss_final"], f"{af}.log_loss_final", *STEP_SCORES["log_loss"])
    decided = None
    if "decided_shares" in arm:
        decided = _threshold_shares(arm["decided_shares"], f"{af}.decided_shares", nullable=False)
    if "wrong_decision_shares" in arm:
        wf = f"{af}.wrong_decision_shares"
        wrong = _threshold_shares(arm["wrong_decision_shares"], wf, nullable=True)
        if decided is not None:
            if set(wrong) != set(decided):
                raise InputError(
                    f"{wf}: expected the thresholds of decided_shares {sorted(decided)}, got {sorted(wrong)}"
                )
            for key, share in wrong.items():
                if (share is None) != (decided[key] == 0):
                    raise InputError(
                        f'{wf}["{key}"]: expected null exactly when no episode decided (decided share '
                        f"{decided[key]:g}), got {short_repr(share)}"
                    )


def validate_summary(obj: Any, field: str = "summary") -> dict[str, Any]:
    """Check an ``fgmc-summary/1`` object against ``CONVENTIONS.md`` and return it.

    Every key of the spec must be present with its meaning's type and range (extra keys are
    allowed): per arm, ``steps`` is ``k = 0, 1, ...`` in order, each series ``{mean, sem}`` with
    ``sem >= 0``; shares in [0, 1]; calibration bins inside [0, 1] with a count.

    The keys added with the probability scores are checked when present, so that older
    summaries still validate: ``classes`` (class names, at least 2), per step ``log_loss``
    (mean >= 0) and ``brier`` (mean in [0, 2]), per arm ``ece`` in [0, 1], ``log_loss_final``
    (mean >= 0), ``decided_shares`` and ``wrong_decision_shares`` (thresholds in (0, 1) as keys,
    shares in [0, 1]; a wrong share is null exactly when the decided share is 0). Computed
    bounds allow a round-off of :data:`SCORE_SLACK`.

    Raises
    ------
    InputError
        One line naming the field at fault, e.g. ``summary.arms[1].steps[3].entropy.sem: ...``.
    """
    d = expect_object(obj, field)
    check_format(d, field, SUMMARY_FORMAT)
    for key in ("codebook", "episodes", "seed", "arms"):
        if key not in d:
            raise InputError(f"{field}: missing key {key!r}")
    expect_str(d["codebook"], f"{field}.codebook")
    for key in ("episodes", "seed"):
        if not isinstance(d[key], int) or isinstance(d[key], bool) or d[key] < 0:
            raise InputError(f"{field}.{key}: expected a non-negative integer, got {short_repr(d[key])}")
    if "classes" in d:
        classes = expect_list(d["classes"], f"{field}.classes", None, "class names")
        if len(classes) < 2:
            raise InputError(f"{field}.classes: expected at least 2 class names, got {short_repr(classes)}")
        for i, name in enumerate(classes):
            expect_str(name, f"{field}.classes[{i}]")
    arms = expect_list(d["arms"], f"{field}.arms", None, "arms")
    required = (
        "policy", "estimator", "world", "episodes", "steps", "plan_time_s_median", "no_observation_share",
        "decoding_accuracy", "steps_to_decision_median", "wrong_decision_share", "calibration",
    )  # fmt: skip
    for a, arm_obj in enumerate(arms):
        af = f"{field}.arms[{a}]"
        arm = expect_object(arm_obj, af)
        for key in required:
            if key not in arm:
                raise InputError(f"{af}: missing key {key!r}")
        for key in ("policy", "estimator", "world"):
            expect_str(arm[key], f"{af}.{key}")
        n = arm["episodes"]
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise InputError(f"{af}.episodes: expected a positive integer, got {short_repr(n)}")
        steps = expect_list(arm["steps"], f"{af}.steps", None, "steps")
        if not steps:
            raise InputError(f"{af}.steps: expected at least the step k = 0")
        for k, st_obj in enumerate(steps):
            sf = f"{af}.steps[{k}]"
            st = expect_object(st_obj, sf)
            if st.get("k") != k:
                raise InputError(f"{sf}.k: expected {k}, got {short_repr(st.get('k'))}")
            for key in STEP_SERIES:
                if key not in st:
                    raise InputError(f"{sf}: missing key {key!r}")
                _mean_sem_entry(st[key], f"{sf}.{key}")
        if finite_number(arm["plan_time_s_median"], f"{af}.plan_time_s_median") < 0:
            raise InputError(f"{af}.plan_time_s_median: expected a non-negative time, got {arm['plan_time_s_median']}")
        _share(arm["no_observation_share"], f"{af}.no_observation_share")
        _share(arm["decoding_accuracy"], f"{af}.decoding_accuracy")
        _share(arm["wrong_decision_share"], f"{af}.wrong_decision_share", nullable=True)
        std = arm["steps_to_decision_median"]
        if std is not None and not (0 <= finite_number(std, f"{af}.steps_to_decision_median") <= len(steps) - 1):
            raise InputError(f"{af}.steps_to_decision_median: expected a step in 0..{len(steps) - 1}, got {std}")
        for b, bin_obj in enumerate(expect_list(arm["calibration"], f"{af}.calibration", None, "bins")):
            bf = f"{af}.calibration[{b}]"
            binn = expect_object(bin_obj, bf)
            for key in ("p_low", "p_high", "count", "observed"):
                if key not in binn:
                    raise InputError(f"{bf}: missing key {key!r}")
            lo, hi = finite_number(binn["p_low"], f"{bf}.p_low"), finite_number(binn["p_high"], f"{bf}.p_high")
            if not 0.0 <= lo < hi <= 1.0:
                raise InputError(f"{bf}: expected 0 <= p_low < p_high <= 1, got {lo}, {hi}")
            c = binn["count"]
            if not isinstance(c, int) or isinstance(c, bool) or c < 0:
                raise InputError(f"{bf}.count: expected a non-negative integer, got {short_repr(c)}")
            _share(binn["observed"], f"{bf}.observed", nullable=c == 0)
        _validate_scores(arm, af)
    return d


def write_summary(out_dir: str | os.PathLike[str], summary: dict[str, Any]) -> Path:
    """Validate and write ``summary.json`` atomically; returns its path."""
    validate_summary(summary)
    path = Path(out_dir) / SUMMARY_FILE
    write_json_atomic(path, summary)
    return path


def load_summary(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and validate ``DIR/summary.json``."""
    path = Path(out_dir) / SUMMARY_FILE
    obj = read_json(path)  # its errors name the file
    try:
        return validate_summary(obj)
    except InputError as err:
        raise InputError(f"{path}: {err}") from None
