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
    Per arm, the metrics of :func:`~fg_motioncomm.experiment.metrics.arm_metrics`; written
    atomically from ``results.jsonl`` alone (:func:`build_summary`), also after an interruption.

A failed arm episode (an initialisation that cannot be done) is recorded with an ``error``
field instead of series, so a rerun does not retry it; the summary lists it under ``skipped``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.experiment.metrics import arm_metrics
from fg_motioncomm.jsonio import (
    check_format,
    expect_list,
    expect_object,
    expect_str,
    finite_number,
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
RESULT_SETTINGS = ("codebook", "seed", "steps", "iterations")
#: Per-step series of a summary arm.
STEP_SERIES = ("class_error", "entropy", "attitude_error_deg", "position_error")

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
                    f"--out: {self.path.parent} is being written by another fgmc experiment (wait for it or stop it)"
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


def check_resumable(out_dir: str | os.PathLike[str], config: dict[str, Any]) -> None:
    """Refuse to add results to a folder whose stored run has other result-changing settings.

    Raises
    ------
    InputError
        ``--out: runs/x holds a run with --seed 1, not 0 (use another --out)``.
    """
    stored = read_config(out_dir)
    if stored is None:
        records = read_results(Path(out_dir) / RESULTS_FILE)
        if records and (records[0]["seed"] != config["seed"] or records[0]["steps"] != config["steps"]):
            r = records[0]
            raise InputError(
                f"--out: {os.fspath(out_dir)} holds results with --seed {r['seed']} --steps {r['steps']}, "
                f"not {config['seed']} / {config['steps']} (use another --out)"
            )
        return
    for key in RESULT_SETTINGS:
        if stored.get(key) != config.get(key):
            shown = stored.get(key)
            if key == "codebook":
                shown = expect_object(shown, "codebook").get("name", "?")
                want = config["codebook"].get("name", "?")
                raise InputError(
                    f"--out: {os.fspath(out_dir)} holds a run of another codebook ({shown!r}, not {want!r} "
                    "or different waypoints); use another --out"
                )
            raise InputError(
                f"--out: {os.fspath(out_dir)} holds a run with --{key} {short_repr(shown)}, not "
                f"{short_repr(config.get(key))} (use another --out)"
            )


# ----------------------------------------------------------------------------- summary.json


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


def summarise_arm(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The ``fgmc-summary/1`` fields of one arm from its records (all with the same ``steps``)."""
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
        "episode_ids": [r["episode"] for r in records],
    }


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
        settings is recorded), ``skipped`` (failed arm episodes with their error).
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
                if recs:
                    arms.append(summarise_arm(recs))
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
        "arms": arms,
    }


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


def validate_summary(obj: Any, field: str = "summary") -> dict[str, Any]:
    """Check an ``fgmc-summary/1`` object against ``CONVENTIONS.md`` and return it.

    Every key of the spec must be present with its meaning's type and range (extra keys are
    allowed): per arm, ``steps`` is ``k = 0, 1, ...`` in order, each series ``{mean, sem}`` with
    ``sem >= 0``; shares in [0, 1]; calibration bins inside [0, 1] with a count.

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


def summarise_run(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Build ``summary.json`` of a run folder from its ``experiment.json`` and ``results.jsonl``, write it."""
    config = read_config(out_dir)
    if config is None:
        raise InputError(f"{os.fspath(out_dir)}: no {CONFIG_FILE} (not an fgmc experiment folder)")
    summary = build_summary(config, read_results(Path(out_dir) / RESULTS_FILE))
    write_summary(out_dir, summary)
    return summary


# ----------------------------------------------------------------------------- tables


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
    """``11 (26/30 decided, 8% wrong)``: median steps to decision, how many decided and were wrong."""
    med = arm["steps_to_decision_median"]
    wrong = arm["wrong_decision_share"]
    med_txt = "never" if med is None else f"{med:g}"
    n = arm["episodes"]
    decided = arm.get("decided_share")
    if decided is None:
        return med_txt if wrong is None else f"{med_txt} ({wrong:.0%} wrong)"
    d = int(round(decided * n))
    return f"{med_txt} ({d}/{n} decided" + ("" if wrong is None else f", {wrong:.0%} wrong") + ")"


def headline_rows(summary: dict[str, Any]) -> list[list[str]]:
    """Header and one row per arm of the headline table (final values at the last step)."""
    rows = [[
        "policy", "estimator", "world", "episodes", "final class error", "final entropy (nats)",
        "decoding accuracy", "steps to decision", "plan time / action", "steps w/o obs.",
    ]]  # fmt: skip
    for arm in summary["arms"]:
        last = arm["steps"][-1]
        ce, h = last["class_error"], last["entropy"]
        rows.append([
            arm["policy"], arm["estimator"], arm["world"], str(arm["episodes"]),
            f"{ce['mean']:.3f} ± {ce['sem']:.3f}", f"{h['mean']:.3f} ± {h['sem']:.3f}",
            f"{arm['decoding_accuracy']:.2f}", _decision(arm), _time(arm["plan_time_s_median"]),
            f"{arm['no_observation_share']:.3f}",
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
        "Final values (last step) per arm, mean ± standard error over episodes:",
        "",
        format_table(headline_rows(summary), markdown=True),
        "",
        "Planning time per action (the paper's times from an Intel Core i7-6700HQ):",
        "",
        format_table(plan_time_rows(summary), markdown=True),
    ]
    if summary["arms"]:
        K = len(summary["arms"][0]["steps"]) - 1
        ks = sorted({*range(0, K + 1, max(1, K // 6)), K})
        for key, label in (
            ("class_error", "class error"),
            ("entropy", "entropy (nats)"),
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
