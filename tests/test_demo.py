"""`fgmc demo` (the README's main job) on a short episode: every file it names, in its format."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.formats.episode import episode_from_dict
from fg_motioncomm.formats.trace import trace_from_dict


def test_demo_writes_log_trace_and_pictures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--steps", "4", "--seed", "2"]) == 0
    text = capsys.readouterr().out
    assert "P(wide)" in text and "final:" in text and "(* = MAP class is the true class)" in text
    log = episode_from_dict(json.loads((out / "episode.json").read_text()))
    trace = trace_from_dict(json.loads((out / "trace.json").read_text()))
    assert log.K == 4 and len(trace.beliefs) == 5
    assert json.loads((out / "trace.json").read_text())["estimator"] == "isam2"
    for name in ("probabilities.png", "topdown.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "camera.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")


def test_demo_refuses_a_file_as_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "taken"
    f.write_text("x")
    assert main(["demo", "--out", str(f), "--steps", "2"]) == 2
    assert "--out" in capsys.readouterr().err
