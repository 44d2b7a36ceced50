"""Smoke tests: every fgmc command on small settings (both worlds where it applies), and every file
it writes checked against its format (fgmc-episode/1, fgmc-trace/1, fgmc-compare/1, fgmc-bench/1,
fgmc-summary/1, fgmc-result/1, PNG, GIF)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fg_motioncomm.cli.main import COMMANDS, main
from fg_motioncomm.formats.episode import episode_from_dict
from fg_motioncomm.formats.results import read_results, validate_summary
from fg_motioncomm.formats.trace import trace_from_dict

PNG = b"\x89PNG\r\n\x1a\n"


def fgmc(*argv: str) -> None:
    """Run one command; it must succeed."""
    assert main(list(argv)) == 0, argv


def episode(path: Path):
    return episode_from_dict(json.loads(path.read_text()))


def is_png(path: Path) -> bool:
    return path.read_bytes()[:8] == PNG


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("smoke")


@pytest.fixture(scope="module")
def logs(work: Path) -> dict[str, Path]:
    """``fgmc simulate`` in both worlds."""
    out = {}
    for world, steps in (("model", "6"), ("physics", "3")):
        out[world] = work / f"sim-{world}.json"
        fgmc(
            "simulate", "--world", world, "--class", "narrow", "--steps", steps, "--seed", "1", "--out", str(out[world])
        )
        log = episode(out[world])
        assert log.K == int(steps) and log.truth_class == "narrow" and log.truth_states.shape == (int(steps) + 1, 9)
    return out


@pytest.mark.parametrize("world", ["model", "physics"])
@pytest.mark.parametrize("estimator", ["ekf", "isam2"])
def test_replay(world: str, estimator: str, logs: dict[str, Path], work: Path) -> None:
    out = work / f"trace-{world}-{estimator}.json"
    fgmc("replay", str(logs[world]), "--estimator", estimator, "--out", str(out), "--quiet")
    trace = trace_from_dict(json.loads(out.read_text()))
    assert trace.estimator == estimator and len(trace.beliefs) == episode(logs[world]).K + 1


def test_compare(logs: dict[str, Path], work: Path, capsys: pytest.CaptureFixture[str]) -> None:
    js, png = work / "compare.json", work / "compare.png"
    fgmc("compare", str(logs["model"]), str(logs["physics"]), "--out", str(js), "--plot", str(png))
    d = json.loads(js.read_text())
    assert d["format"] == "fgmc-compare/1" and d["estimators"] == ["ekf", "isam2"] and len(d["logs"]) == 2
    assert is_png(png) and "ekf" in capsys.readouterr().out


@pytest.mark.parametrize(("world", "policy"), [("model", "mcts"), ("physics", "greedy")])
def test_run(world: str, policy: str, work: Path) -> None:
    out = work / f"run-{world}.json"
    budget = ["--planner", "iterations=16"] if policy == "mcts" else []  # refused for other policies
    fgmc("run", "--world", world, "--policy", policy, "--steps", "2", *budget, "--seed", "2",
         "--out", str(out), "--quiet")  # fmt: skip
    assert episode(out).K == 2


def test_render(logs: dict[str, Path], work: Path) -> None:
    gif, plot = work / "anim.gif", work / "top.png"
    fgmc("render", str(logs["physics"]), "--out", str(gif), "--plot", str(plot))
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a") and is_png(plot)


def test_codebook_show(work: Path) -> None:
    for name in ("paper", "separable"):
        out = work / f"cb-{name}.png"
        fgmc("codebook", "show", name, "--out", str(out))
        assert is_png(out)


def test_bench_json(capsys: pytest.CaptureFixture[str]) -> None:
    fgmc("bench", "--repeats", "1", "--json")
    d = json.loads(capsys.readouterr().out)
    assert d["format"] == "fgmc-bench/1"
    assert set(d["plan_time_s"]) >= {"mcts", "mcts_paper", "mcts_hold", "greedy", "random"}
    assert {"ekf", "isam2", "isam2_late"} <= set(d["estimator_step_ms"]) and d["belief_update_us"] > 0
    assert 0 < d["belief_update_floor_us"]
    assert 0 < d["decoder_step_ms"]["median"] <= d["decoder_step_ms"]["worst"]


def test_demo(work: Path) -> None:
    out = work / "demo"
    fgmc("demo", "--world", "model", "--steps", "2", "--out", str(out))
    assert episode(out / "episode.json").K == 2
    assert len(trace_from_dict(json.loads((out / "trace.json").read_text())).beliefs) == 3
    assert is_png(out / "probabilities.png")


@pytest.fixture(scope="module")
def experiment(work: Path) -> Path:
    """``fgmc experiment`` in both worlds on one run folder (4 arms x 2 episodes x 2 steps)."""
    out = work / "exp"
    fgmc("experiment", "--episodes", "2", "--steps", "2", "--policies", "mcts,stay", "--estimators", "ekf",
         "--worlds", "model,physics", "--planner", "iterations=16", "--workers", "1", "--out", str(out))  # fmt: skip
    return out


def test_experiment_files(experiment: Path) -> None:
    summary = validate_summary(json.loads((experiment / "summary.json").read_text()))
    assert summary["complete"] and {a["world"] for a in summary["arms"]} == {"model", "physics"}
    records = read_results(experiment / "results.jsonl")
    assert len(records) == 8 and all("error" not in r for r in records)
    for r in records:
        log = episode(experiment / r["log"])
        assert log.K == 2 and log.truth_class == r["class"]
    for name in ("fig6_classification.png", "fig7_pose.png", "calibration.png", "plan_time_table.png"):
        assert is_png(experiment / name)
    assert (experiment / "tables.md").read_text().startswith("# Experiment summary")


def test_plot_redraws_from_the_saved_files(experiment: Path, work: Path) -> None:
    out = work / "replot"
    fgmc("plot", str(experiment), "--out", str(out))
    for name in ("fig6_classification.png", "fig7_pose.png", "calibration.png", "plan_time_table.png"):
        assert is_png(out / name)
    assert (out / "tables.md").read_text() == (experiment / "tables.md").read_text()


def test_long_episode_draws_fig8(work: Path) -> None:
    out = work / "long"
    fgmc("experiment", "--episodes", "1", "--steps", "8", "--policies", "mcts", "--estimators", "ekf,isam2",
         "--planner", "iterations=16", "--workers", "1", "--out", str(out))  # fmt: skip
    assert is_png(out / "fig8_long_episode.png")
    (out / "fig8_long_episode.png").unlink()
    fgmc("plot", str(out))
    assert is_png(out / "fig8_long_episode.png")


def test_plot_refuses_a_folder_without_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "summary.json" in err[0]
    assert main(["plot", str(tmp_path / "missing")]) == 2


@pytest.mark.parametrize("world", ["model", "physics"])
def test_export_and_import_rosbag(world: str, logs: dict[str, Path], work: Path) -> None:
    pytest.importorskip("rosbags")
    import numpy as np

    trace = work / f"trace-rosbag-{world}.json"
    fgmc("replay", str(logs[world]), "--estimator", "ekf", "--out", str(trace), "--quiet")
    bag = work / f"bag-{world}"
    fgmc("export", "rosbag", str(logs[world]), "--trace", str(trace), "--start", "100", "--out", str(bag))
    back = work / f"back-{world}.json"
    fgmc("import", "rosbag", str(bag), "--codebook", "paper", "--start", "100", "--tf-frames", "base_link",
         "camera_optical_frame", "--truth-class", "narrow", "--out", str(back))  # fmt: skip
    a, b = episode(back), episode(logs[world])
    np.testing.assert_array_equal(a.R, b.R)  # the physics world's measured R travels in the bag's metadata
    np.testing.assert_allclose(a.controls, b.controls, rtol=0, atol=1e-9)
    assert a.truth_class == "narrow" and a.truth_states is None


def test_every_command_is_smoke_tested() -> None:
    """Every command of the CLI is run by some test of this file."""
    import re

    called = set(re.findall(r'fgmc\(\s*"([a-z]+)"', Path(__file__).read_text()))
    assert set(COMMANDS) <= called, f"commands without a smoke test: {sorted(set(COMMANDS) - called)}"


DESIGNED = Path(__file__).resolve().parents[1] / "examples" / "codebooks" / "designed-C4-N5.json"


@pytest.mark.parametrize("world", ["model", "physics"])
def test_send_and_run_message(world: str, work: Path) -> None:
    out = work / f"send-{world}.json"
    fgmc("send", "A", "--world", world, "--codebook", str(DESIGNED), "--quiet", "--out", str(out))
    log = episode(out)
    assert log.schedule is not None and log.schedule.symbols == 12  # 'A' = 65 = 1 0 0 1 in base 4, 8 parity
    assert log.truth_message is not None and log.truth_message[:4] == ("s1", "s0", "s0", "s1") and log.K == 12 * 4
    out2 = work / f"run-message-{world}.json"
    fgmc("run", "--world", world, "--message", "s2,s3,s1", "--codebook", str(DESIGNED), "--estimator", "ekf",
         "--quiet", "--out", str(out2))  # fmt: skip
    assert episode(out2).K == 3 * 4
    trace = work / f"trace-message-{world}.json"
    fgmc("replay", str(out2), "--estimator", "ekf", "--quiet", "--out", str(trace))
    assert len(trace_from_dict(json.loads(trace.read_text())).beliefs) == 3 * 4 + 1
    if world == "model":
        fgmc("render", str(out2), "--out", str(work / "message.gif"), "--estimator", "ekf")


def test_message_experiment_and_codebook_design(work: Path) -> None:
    run = work / "exp-message"
    fgmc("experiment", "--codebook", str(DESIGNED), "--episodes", "2", "--policies", "stay", "--estimators", "ekf",
         "--message-length", "2", "--workers", "1", "--out", str(run))  # fmt: skip
    summary = validate_summary(json.loads((run / "summary.json").read_text()))
    assert summary["arms"][0]["channel"]["symbols"] == 4
    assert is_png(run / "symbol_steps.png")
    records = read_results(run / "results.jsonl")
    assert all(len(r["symbols"]) == 2 for r in records)
    designed = work / "designed.json"
    fgmc("codebook", "design", "--classes", "3", "--waypoints", "4", "--moves", "10", "--out", str(designed))
    fgmc("codebook", "check", str(designed))
    fgmc("codebook", "analyze", str(designed), "--grid", "2", "--out", str(work / "amap.png"))
    assert is_png(work / "amap.png")


def test_decoder_show_and_check(work: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``fgmc decoder show`` prints a spec that ``fgmc decoder check`` and ``--decoder`` take back."""
    fgmc("decoder", "show", "paper")
    shown = json.loads(capsys.readouterr().out)
    assert shown["format"] == "fgmc-decoder/1" and shown["name"] == "paper" and shown["innovation_dof"] is None
    path = work / "mine.json"
    fgmc("decoder", "show", "default", "--out", str(path))
    capsys.readouterr()
    d = json.loads(path.read_text())
    d.update(name="mine", threshold=0.9)
    path.write_text(json.dumps(d))
    fgmc("decoder", "check", str(path))
    out = capsys.readouterr().out
    assert "valid" in out and "threshold: 0.95 -> 0.9" in out
    log = work / "mine-run.json"
    fgmc("run", "--decoder", str(path), "--estimator", "ekf", "--policy", "stay", "--steps", "2", "--quiet",
         "--out", str(log))  # fmt: skip
    assert episode(log).decoder["name"] == "mine" and episode(log).decoder["threshold"] == 0.9


def test_planner_show(work: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fgmc("planner", "show", "default", "--out", str(work / "planner.json"))
    assert json.loads((work / "planner.json").read_text())["format"] == "fgmc-planner/1"
    fgmc("planner", "check", str(work / "planner.json"))
    assert "same settings as the default preset" in capsys.readouterr().out
