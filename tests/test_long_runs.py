"""Long runs are workable: the trace is streamed (the same bytes, flat memory), its size is told, progress is
shown once a command takes a while, the table stays short, and output paths are checked before the work."""

from __future__ import annotations

import io
import json
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.cli import replay_cmd
from fg_motioncomm.cli.main import main
from fg_motioncomm.cli.progress import Progress
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.formats.episode import load_episode, save_episode
from fg_motioncomm.formats.jsonio import write_json_atomic
from fg_motioncomm.formats.trace import TraceWriter, estimated_trace_bytes, trace_from_dict
from fg_motioncomm.running.replay import replay
from fg_motioncomm.running.simulate import simulate_episode

CB = paper_codebook()


@pytest.fixture(scope="module")
def log_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("long") / "ep.json"
    save_episode(simulate_episode(CB, "tilted", 12, np.random.default_rng(3)), path)
    return path


@pytest.mark.parametrize("estimator", ["ekf", "isam2"])
def test_the_streamed_trace_is_the_in_memory_trace(estimator: str, log_path: Path, tmp_path: Path) -> None:
    whole = tmp_path / "whole.json"
    write_json_atomic(whole, replay(log_path, estimator).to_trace())
    streamed = tmp_path / "streamed.json"
    assert main(["replay", str(log_path), "--estimator", estimator, "--out", str(streamed), "--quiet"]) == 0
    assert streamed.read_bytes() == whole.read_bytes()
    trace = trace_from_dict(json.loads(streamed.read_text()))
    assert trace.estimator == estimator and len(trace.beliefs) == 13


def test_the_trace_to_stdout_is_the_same(log_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    whole = tmp_path / "whole.json"
    write_json_atomic(whole, replay(log_path).to_trace())
    assert main(["replay", str(log_path), "--out", "-"]) == 0
    captured = capsys.readouterr()
    assert captured.out == whole.read_text() and "final:" in captured.err


def test_a_failed_stream_leaves_no_file(log_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "t.json"
    res = replay(log_path, "ekf")
    with pytest.raises(RuntimeError), TraceWriter(out, "ekf", res.class_names) as w:
        w.write(res.beliefs[0])
        raise RuntimeError("stopped")
    assert list(tmp_path.iterdir()) == []


def test_replay_without_keeping_beliefs(log_path: Path) -> None:
    full = replay(log_path, "ekf")
    seen = []
    lean = replay(log_path, "ekf", on_step=seen.append, keep_beliefs=False)
    assert lean.beliefs == [] and [b.k for b in seen] == list(range(13))
    np.testing.assert_array_equal(lean.log_weights, [b.log_weights for b in full.beliefs])
    np.testing.assert_array_equal(lean.map_means, [b.mean[b.map_index] for b in full.beliefs])
    assert lean.verdict == full.verdict
    with pytest.raises(ValueError, match="keep_beliefs"):
        lean.to_trace()


def test_memory_stays_flat_when_streaming(tmp_path: Path) -> None:
    """The peak memory of a streamed replay hardly grows with the log's length (a kept belief is ~2.5 kB)."""

    def peak(steps: int) -> int:
        log = simulate_episode(CB, "wide", steps, np.random.default_rng(1))
        tracemalloc.start()
        with TraceWriter(tmp_path / f"t{steps}.json", "ekf", CB.class_names) as w:
            replay(log, "ekf", on_step=w.write, keep_beliefs=False)
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return top

    short, long = peak(100), peak(700)
    assert long - short < 600 * 400, (short, long)  # < 400 bytes per extra step (kept beliefs: > 2500)


def test_the_size_is_told_before_and_after(
    log_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(replay_cmd, "ANNOUNCE_TRACE_BYTES", 0)
    out = tmp_path / "t.json"
    assert main(["replay", str(log_path), "--out", str(out), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert f"writing the trace of 13 steps to {out}: about " in captured.err
    assert f"wrote {out} (" in captured.out
    res = replay(log_path)
    estimate = estimated_trace_bytes(res.prior, res.class_names, 12)
    assert abs(estimate - out.stat().st_size) < 0.1 * out.stat().st_size


def test_a_long_log_gets_a_short_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "long.json"
    save_episode(simulate_episode(CB, "wide", 250, np.random.default_rng(2)), path)
    assert main(["replay", str(path), "--estimator", "ekf"]) == 0
    out = capsys.readouterr().out
    ks = [int(line.split()[0]) for line in out.splitlines() if line.split() and line.split()[0].isdigit()]
    assert ks[0] == 0 and ks[-1] == 250 and len(ks) <= 101 and ks == sorted(ks)
    assert f"({len(ks)} of 251 steps shown; the trace has every step" in out


# ----------------------------------------------------------------------------- progress


def _progress_lines(total: int, show_after_s: float) -> list[str]:
    s = io.StringIO()
    p = Progress(s, "steps", show_after_s=show_after_s)
    p.start(total)
    for i in range(1, total + 1):
        p.update(i)
    p.close()
    return s.getvalue().splitlines()


def test_progress_line_has_steps_rate_and_time_left() -> None:
    lines = _progress_lines(1000, show_after_s=0.0)
    assert 2 <= len(lines) <= 12 and all("steps" in x and "/s" in x and "ETA" in x for x in lines)
    assert "1000/1000 steps" in lines[-1]


def test_a_short_run_shows_no_progress() -> None:
    assert _progress_lines(10, show_after_s=60.0) == []


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--steps", "40", "--out", "{tmp}/s.json"],
        ["replay", "{log}", "--estimator", "ekf"],
        ["compare", "{log}"],
        ["run", "--policy", "random", "--steps", "3", "--quiet"],
    ],
    ids=lambda a: a[0],
)
def test_commands_show_progress_when_they_take_a_while(
    argv: list[str], log_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    import fg_motioncomm.cli.progress as progress

    monkeypatch.setattr(progress, "SHOW_AFTER_S", 0.0)  # "a while" = from the start
    args = [a.replace("{tmp}", str(tmp_path)).replace("{log}", str(log_path)) for a in argv]
    assert main(args) == 0
    err = capsys.readouterr().err.splitlines()
    assert err and all("steps" in x and "ETA" in x for x in err if x.startswith("[")), err
    assert any(x.startswith("[") for x in err)


def test_a_short_command_prints_nothing_on_stderr(log_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(log_path), "--estimator", "ekf", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


# ----------------------------------------------------------------------------- output paths first


@pytest.mark.parametrize(
    ("argv", "flag", "heavy"),
    [
        (["replay", "{log}", "--out", "{bad}/t.json"], "--out", "fg_motioncomm.running.replay.replay"),
        (["simulate", "--out", "{bad}/s.json"], "--out", "fg_motioncomm.running.simulate.simulate_episode"),
        (["run", "--steps", "2", "--out", "{bad}/r.json"], "--out", "fg_motioncomm.running.closed_loop.run_episode"),
        (["compare", "{log}", "--out", "{bad}/c.json"], "--out", "fg_motioncomm.running.compare.compare_log"),
        (["compare", "{log}", "--plot", "{bad}/c.png"], "--plot", "fg_motioncomm.running.compare.compare_log"),
        (["render", "{log}", "--out", "{bad}/a.gif"], "--out", "fg_motioncomm.running.replay.replay"),
        (["demo", "--steps", "2", "--out", "{bad}/d"], "--out", "fg_motioncomm.running.closed_loop.run_episode"),
        (["codebook", "show", "paper", "--out", "{bad}/c.png"], "--out", "fg_motioncomm.reporting.plots.plot_codebook"),
    ],
    ids=lambda v: v[0] if isinstance(v, list) else None,
)
def test_output_paths_are_checked_before_the_work(
    argv, flag, heavy, log_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch
) -> None:
    import importlib

    bad = tmp_path / "a-file"
    bad.write_text("not a folder")
    module, name = heavy.rsplit(".", 1)
    monkeypatch.setattr(importlib.import_module(module), name, lambda *a, **k: pytest.fail("work started"))
    args = [a.replace("{bad}", str(bad)).replace("{log}", str(log_path)) for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].split("error: ")[1].startswith(flag) and "is a file, not a folder" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def test_load_episode_of_the_fixture(log_path: Path) -> None:
    assert load_episode(log_path).K == 12
