"""Clean outputs: one file mode for every writer, no matplotlib warnings (unicode names, 40 classes), a demo GIF
that is small and readable, plain legends, a sane MCTS breakdown, the compilation announced; the README's code."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.scenario import PAPER_START

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def umask():
    """Run a test under a given umask, restored afterwards."""
    old = os.umask(0o022)
    os.umask(old)

    def use(mask: int) -> None:
        os.umask(mask)

    yield use
    os.umask(old)


@pytest.mark.parametrize(("mask", "mode"), [(0o022, 0o644), (0o027, 0o640)])
def test_every_file_gets_the_same_mode(mask: int, mode: int, umask, tmp_path: Path) -> None:
    umask(mask)
    out = tmp_path / "demo"
    assert main(["demo", "--world", "model", "--policy", "random", "--steps", "2", "--out", str(out)]) == 0
    assert main(["codebook", "show", "paper", "--out", str(tmp_path / "cb.png")]) == 0
    files = sorted(out.iterdir()) + [tmp_path / "cb.png"]
    assert {p.suffix for p in files} == {".json", ".png", ".gif"}
    assert {p.name: p.stat().st_mode & 0o777 for p in files} == {p.name: mode for p in files}


def unicode_forty() -> dict:
    """40 classes with names in several scripts (a CJK one has no glyph in matplotlib's default font)."""
    from tests.test_verdict import forty_classes

    d = forty_classes()
    names = ["中文", "ñandú", "Ωmega", "🚀rocket"] + [f"k{i}" for i in range(36)]
    d["classes"] = dict(zip(names, d["classes"].values(), strict=True))
    d["name"] = "unicode 中"
    return d


def test_no_warnings_on_a_normal_run_with_unicode_names_and_40_classes(tmp_path: Path) -> None:
    cb = tmp_path / "u.json"
    cb.write_text(json.dumps(unicode_forty(), ensure_ascii=False), encoding="utf-8")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["demo", "--world", "model", "--codebook", str(cb), "--class", "中文", "--policy", "stay",
                     "--steps", "3", "--out", str(tmp_path / "demo")]) == 0  # fmt: skip
        assert main(["codebook", "show", str(cb), "--out", str(tmp_path / "cb.png")]) == 0
        log = tmp_path / "demo" / "episode.json"
        assert main(["compare", str(log), str(log), "--plot", str(tmp_path / "cmp.png")]) == 0
    assert [str(w.message) for w in caught] == []


def test_the_demo_gif_is_small(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0  # the README's command: 30 steps, physics world
    size = (out / "camera.gif").stat().st_size
    assert size < 2e6, size


def test_labels_never_overlap() -> None:
    from fg_motioncomm.reporting.pictures import LABEL_GAP, label_rows

    rng = np.random.default_rng(0)
    for n in (1, 2, 5):
        for _ in range(200):
            wanted = rng.uniform(0, 480, n).tolist() if rng.random() < 0.5 else [240.0 + rng.normal()] * n
            rows = label_rows(wanted, 14.0, 474.0, LABEL_GAP)
            gaps = np.diff(np.sort(rows))
            assert np.all(gaps >= LABEL_GAP - 1e-9) and min(rows) >= 14.0 and max(rows) <= 474.0


def test_the_label_column_keeps_clear_of_the_dots_and_the_drone() -> None:
    from fg_motioncomm.reporting.pictures import label_column

    spans = [(300.0, 312.0), (280.0, 360.0)]  # a dot, and the drone around the detection
    x = label_column(spans, 70.0, 640)
    assert x >= 360.0 and x + 70.0 <= 640.0  # right of both
    x = label_column([(500.0, 600.0)], 70.0, 640)
    assert x + 70.0 <= 500.0 and x >= 4  # no room on the right: left of them
    x = label_column([(40.0, 600.0)], 70.0, 640)  # no room either side: inside the image all the same
    assert 4 <= x and x + 70.0 <= 636.0


def test_a_detection_no_hypothesis_takes_is_marked_as_clutter() -> None:
    """Near a hypothesis' prediction: taken; 200 px from every prediction with a 10 px spread: clutter;
    at the prior (no spread to judge by): never marked."""
    from fg_motioncomm.models import paper_camera
    from fg_motioncomm.reporting.pictures import StepPrediction, taken_for_clutter

    cam = paper_camera()
    S = np.tile(np.diag([100.0, 100.0]), (2, 1, 1))
    pred = StepPrediction(np.array([[300.0, 200.0], [340.0, 220.0]]), np.array([4.0, 4.0]), S)
    assert not taken_for_clutter(np.array([305.0, 198.0]), pred, cam)
    assert taken_for_clutter(np.array([100.0, 400.0]), pred, cam)
    behind = StepPrediction(pred.z_hat, np.array([-1.0, -1.0]), S)
    assert taken_for_clutter(np.array([305.0, 198.0]), behind, cam)  # no hypothesis sees its sender
    assert not taken_for_clutter(np.array([100.0, 400.0]), StepPrediction(pred.z_hat, pred.depth, None), cam)


def test_the_side_panel_scales_to_40_classes() -> None:
    from fg_motioncomm.formats.codebook import codebook_from_dict
    from fg_motioncomm.formats.episode import EpisodeLog
    from fg_motioncomm.models import paper_camera
    from fg_motioncomm.reporting.pictures import PANEL_WIDTH, StepPrediction, annotate_frame, panel_classes
    from fg_motioncomm.running.replay import initial_belief
    from fg_motioncomm.scenario import paper_Q, paper_R
    from tests.test_verdict import forty_classes

    w = np.linspace(1.0, 2.0, 40) / np.linspace(1.0, 2.0, 40).sum()
    shown, hidden = panel_classes(w, true_index=3, rows=7)
    assert len(shown) == 6 and hidden == 34 and 3 in shown and 39 in shown
    assert panel_classes(w[:3] / w[:3].sum(), 0, 7) == ([0, 1, 2], 0)  # all fit: the codebook's order

    cb = codebook_from_dict(forty_classes())
    cam = paper_camera()
    from fg_motioncomm.running.model_world import ModelWorld

    views = ModelWorld(np.asarray(cb.waypoints), 3).reset(np.random.default_rng(0))  # class e03 from the start
    log = EpisodeLog(cb, cam, paper_Q(), paper_R(), None, tuple(views), np.zeros((0, 6)), (), truth_class="e03")
    belief = initial_belief(log, *PAPER_START)
    pred = StepPrediction(np.full((40, 2), 320.0), np.full(40, 4.0), None)
    frame = annotate_frame(np.zeros((480, 640, 3), np.uint8), 0, log, pred, belief)
    assert frame.shape == (480, 640 + PANEL_WIDTH, 3)


def test_legends_use_plain_words() -> None:
    from fg_motioncomm.reporting import pictures, plots

    text = " ".join(pictures.LEGEND) + Path(plots.__file__).read_text()
    assert "predicted position" in " ".join(pictures.LEGEND) and "detection" in " ".join(pictures.LEGEND)
    assert "mu_bar" not in " ".join(pictures.LEGEND) and "$w_0$" not in text


@pytest.mark.parametrize(
    ("plan_s", "calls", "one_s", "capped"), [(0.009, 400, 10e-6, False), (0.001, 400, 10e-6, True), (0.0, 0, 0, False)]
)
def test_the_mcts_breakdown_shares_stay_between_0_and_100_percent(plan_s, calls, one_s, capped) -> None:
    from fg_motioncomm.running.bench import mcts_breakdown

    b = mcts_breakdown(plan_s, calls, one_s)
    assert 0.0 <= b["algorithm2_share"] <= 1.0 and b["tree_and_overhead_ms"] >= 0.0 and b["capped"] is capped
    assert b["algorithm2_ms"] + b["tree_and_overhead_ms"] == pytest.approx(plan_s * 1e3)


def test_bench_prints_shares(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import fg_motioncomm.running.bench as bench
    from fg_motioncomm.running.bench import mcts_breakdown

    fake = {"format": "fgmc-bench/1", "cpu": "x", "cores": 2, "belief_update_us": 30.0,
            "belief_update_floor_us": 20.0,
            "plan_time_s": {"mcts": 0.001, "mcts_paper": 0.001, "mcts_hold": 0.002, "greedy": 0.003, "random": 1e-5},
            "estimator_step_ms": {"ekf": 0.05, "isam2": 1.2, "isam2_late": 1.3},
            "decoder_step_ms": {"median": 90.0, "worst": 200.0},
            "mcts_breakdown": mcts_breakdown(0.001, 400, 10e-6)}  # fmt: skip
    monkeypatch.setattr(bench, "run_benchmarks", lambda **k: fake)
    assert main(["bench", "--repeats", "1"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "mcts breakdown" in x)
    shares = [int(s) for s in re.findall(r"\((\d+)%\)", line)]
    assert shares == [100, 0] and "capped" in line and not re.search(r"(?<![A-Za-z])-\d", line)  # no negative number


# ----------------------------------------------------------------------------- the compilation is announced


def test_an_uncompiled_kernel_module_is_found(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fg_motioncomm.running import warmup

    (tmp_path / "fgmc_probe_kernels.py").write_text(
        "import numba\n\n@numba.njit(cache=True)\ndef twice(x):\n    return 2 * x\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(warmup.KERNEL_MODULES, "probe", ("fgmc_probe_kernels",))
    assert warmup.kernels_to_compile("probe") == ["fgmc_probe_kernels"]
    import fgmc_probe_kernels

    assert fgmc_probe_kernels.twice(2) == 4  # compiles and caches it
    assert warmup.kernels_to_compile("probe") == []


def test_the_notice_is_printed_only_when_needed(monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    import io

    from fg_motioncomm.cli.progress import announce_compilation
    from fg_motioncomm.running import warmup

    s = io.StringIO()
    monkeypatch.setattr(warmup, "kernels_to_compile", lambda *parts: list(parts))
    assert announce_compilation(s, "ekf") and s.getvalue() == warmup.COMPILE_NOTICE + "\n"
    monkeypatch.setattr(warmup, "kernels_to_compile", lambda *parts: [])
    assert not announce_compilation(s, "ekf") and s.getvalue().count("compiling") == 1


def test_the_commands_announce_it_before_the_work(tmp_path: Path, monkeypatch, capsys) -> None:
    from fg_motioncomm.running import warmup

    monkeypatch.setattr(warmup, "kernels_to_compile", lambda *parts: ["some.module"])
    log = tmp_path / "e.json"
    assert main(["simulate", "--steps", "2", "--out", str(log)]) == 0
    assert main(["replay", str(log), "--quiet"]) == 0
    assert main(["run", "--steps", "1", "--policy", "stay", "--quiet"]) == 0
    assert capsys.readouterr().err.count("compiling the numba kernels, once") == 2


# ----------------------------------------------------------------------------- the README


def test_the_readme_snippet_decodes_its_example_and_prints_plain_floats(tmp_path: Path) -> None:
    readme = (ROOT / "README.md").read_text()
    code = re.search(r"## Python API\n\n```python\n(.*?)```", readme, re.S).group(1)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env,
                         timeout=600)  # fmt: skip
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("decoded narrow: ") and lines[0].endswith("right (sent: narrow)")
    probs = eval(lines[1], {})  # a plain dict of plain floats
    assert set(probs) == {"wide", "narrow", "tilted"} and all(type(p) is float for p in probs.values())
    assert max(probs, key=probs.get) == "narrow" and "np.float64" not in out.stdout
    assert lines[2].startswith("decoded narrow: ")


def test_the_readme_quick_start_is_as_written() -> None:
    blocks = re.findall(r"```sh\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert blocks[:2] == ["pip install . && fgmc demo\n", 'pip install ".[test]" && python -m pytest\n']
