"""The fgmc CLI: simulate -> replay round trip, and bad input (exit 2, one line, nothing written)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.formats.episode import load_episode
from fg_motioncomm.formats.trace import trace_from_dict


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ep") / "episode.json"
    assert (
        main(
            ["simulate", "--codebook", "paper", "--class", "tilted", "--steps", "12", "--seed", "3", "--out", str(out)]
        )
        == 0
    )
    return out


def test_simulate_writes_a_valid_log(episode: Path) -> None:
    log = load_episode(episode)
    assert log.K == 12 and log.truth_class == "tilted"
    assert log.truth_states.shape == (13, 9)
    assert len(log.init_observations) == 6 and log.prior is None


def test_simulate_is_reproducible(tmp_path: Path, episode: Path) -> None:
    again = tmp_path / "again.json"
    assert (
        main(
            [
                "simulate",
                "--codebook",
                "paper",
                "--class",
                "tilted",
                "--steps",
                "12",
                "--seed",
                "3",
                "--out",
                str(again),
            ]
        )
        == 0
    )
    assert again.read_bytes() == episode.read_bytes()


def test_replay_writes_trace_and_table(tmp_path: Path, episode: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "trace.json"
    assert main(["replay", str(episode), "--estimator", "ekf", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert "P(wide)" in table and "P(tilted)" in table and "final:" in table
    trace = json.loads(out.read_text())
    parsed = trace_from_dict(trace)
    assert trace["format"] == "fgmc-trace/1" and trace["estimator"] == "ekf"
    assert trace["classes"] == ["wide", "narrow", "tilted"]
    assert [s["k"] for s in trace["steps"]] == list(range(13))
    assert len(parsed.beliefs) == 13
    # one table row per belief (k = 0 .. 12)
    rows = [line for line in table.splitlines() if line[:3].strip().isdigit()]
    assert [int(r[:3]) for r in rows] == list(range(13))


def test_replay_to_stdout_is_pure_json(episode: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["replay", str(episode), "--out", "-"]) == 0
    captured = capsys.readouterr()
    trace = json.loads(captured.out)
    assert trace["format"] == "fgmc-trace/1"
    assert "final:" in captured.err  # the table went to stderr


def test_replay_without_out_prints_the_table_not_json(
    episode: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["replay", str(episode)]) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith("decoder default (isam2): ") and "final:" in captured.out
    assert '"fgmc-trace/1"' not in captured.out
    rows = [line for line in captured.out.splitlines() if line[:3].strip().isdigit()]
    assert [int(r[:3]) for r in rows] == list(range(13))
    assert list(tmp_path.iterdir()) == []  # no trace written anywhere


def _bad(tmp_path: Path, episode: Path, edit) -> Path:
    d = json.loads(episode.read_text())
    edit(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    return p


BAD_LOGS = {
    "format": (lambda d: d.update(format="fgmc-episode/2"), "format"),
    "nan_z": (lambda d: d["steps"][2].update(z=[float("nan"), 1.0]), "steps[2].z"),
    "outside_image": (lambda d: d["steps"][1].update(z=[700.0, 10.0]), "steps[1].z"),
    "short_u": (lambda d: d["steps"][0].update(u=[0, 0, 0]), "steps[0].u"),
    "unknown_truth": (lambda d: d["truth"].update({"class": "square"}), "truth.class"),
    "non_spd_R": (lambda d: d["noise"].update(R=[[1.0, 2.0], [2.0, 1.0]]), "noise.R"),
    "unequal_waypoints": (lambda d: d["codebook"]["classes"]["wide"].pop(), "codebook.classes"),
    "first_waypoint": (
        lambda d: d["codebook"]["classes"]["narrow"][0].__setitem__(1, 0.3),
        "codebook.classes.narrow[0]",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_LOGS))
def test_replay_refuses_bad_logs(case: str, tmp_path: Path, episode: Path, capsys: pytest.CaptureFixture[str]) -> None:
    edit, field = BAD_LOGS[case]
    bad = _bad(tmp_path, episode, edit)
    out = tmp_path / "trace.json"
    assert main(["replay", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and field in err and "Traceback" not in err
    assert not out.exists()


def test_replay_refuses_invalid_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "broken.json"
    bad.write_text('{"format": "fgmc-episode/1",')
    assert main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "broken.json" in err and "JSON" in err


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["simulate", "--class", "square"], "square"),
        (["simulate", "--steps", "0"], "--steps"),
        (["simulate", "--codebook", "/nonexistent/cb.json"], "cb.json"),
    ],
)
def test_simulate_refuses_bad_parameters(args, needle, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ep.json"
    assert main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_codebook_show_draws_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cb.png"
    assert main(["codebook", "show", "paper", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "wide" in capsys.readouterr().out


def test_console_script_and_exit_codes(tmp_path: Path) -> None:
    ok = subprocess.run([sys.executable, "-m", "fg_motioncomm.cli.main", "--help"], capture_output=True, text=True)
    assert ok.returncode == 0 and "replay" in ok.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "fg_motioncomm.cli.main", "replay", str(tmp_path / "missing.json")],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "missing.json" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "--seed", "-1", "--steps", "2"], "--seed"),
        (["simulate", "--seed", "-3", "--out", "{tmp}/q.json"], "--seed"),
        (["bench", "--seed", "-1"], "--seed"),
        (["demo", "--policy", "bad", "--out", "{tmp}/d"], "--policy"),
        (["codebook", "show", "paper", "--out", "{tmp}"], "is a folder"),
        (["run", "--out", "{tmp}", "--steps", "2"], "is a folder"),
        (["simulate", "--out", "{tmp}"], "is a folder"),
        (["simulate", "--class", "nope", "--out", "{tmp}/q.json"], "--class"),
        (["replay", "{log}", "--decoder", "{tmp}/nothere.json", "--out", "{tmp}/t.json"], "no such decoder file"),
        (["compare", "{log}", "{log}", "--decoder", "nosuch", "--out", "{tmp}/c.json"], "--decoder: unknown preset"),
        (["replay", "{log}", "--estimator", "ukf", "--out", "{tmp}/t.json"], "--estimator: unknown estimator"),
    ],
)
def test_bad_options_exit_2_and_leave_nothing(
    args, needle, tmp_path: Path, episode: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = set(tmp_path.iterdir())
    args = [str(episode) if a == "{log}" else a for a in args]
    assert _exit_code([a.replace("{tmp}", str(tmp_path)) for a in args]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert needle in err and "Traceback" not in err
    assert set(tmp_path.iterdir()) == before  # no output, no temporary file


def _decoder_file(tmp_path: Path, name: str, obj: dict) -> str:
    """A ``fgmc-decoder/1`` file of these keys (the rest: the default preset's)."""
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(obj))
    return str(path)


@pytest.mark.parametrize(
    "isam2",
    [{"lag": 2}, {"chart": "paper"}, {"relinearize": False}],
    ids=lambda d: next(iter(d)),
)
def test_each_isam2_setting_of_a_decoder_file_reaches_the_estimator(
    isam2: dict, episode: Path, tmp_path: Path
) -> None:
    """Every smoother setting changes the numbers, through ``fgmc replay`` and ``fgmc compare`` alike.

    The class weights are the smoothers' own here (``particles.count`` 0), so that they show the change.
    """
    out = {}
    own = {"particles": {"count": 0}}
    arms = (("default", ["--decoder", _decoder_file(tmp_path, "o", own)]),
            ("changed", ["--decoder", _decoder_file(tmp_path, "d", {**own, "isam2": isam2})]))  # fmt: skip
    for name, options in arms:
        trace = tmp_path / f"{name}.json"
        cmp = tmp_path / f"{name}-compare.json"
        assert main(["replay", str(episode), "--estimator", "isam2", "--quiet", "--out", str(trace), *options]) == 0
        assert main(["compare", str(episode), str(episode), "--out", str(cmp), *options]) == 0
        out[name] = (json.loads(trace.read_text())["steps"], json.loads(cmp.read_text())["logs"][0]["series"]["isam2"])
    assert out["default"][0] != out["changed"][0]
    assert out["default"][1]["true_prob"] != out["changed"][1]["true_prob"]


def test_compare_quiet_prints_only_the_summary_and_json_still_writes(
    episode: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--quiet`` leaves out the row per log; ``--json``, the old name of ``--out``, still writes the file."""
    own = ["--decoder", "default,particles.count=0"]
    assert main(["compare", str(episode), str(episode), *own]) == 0
    loud = capsys.readouterr().out
    out = tmp_path / "c.json"
    assert main(["compare", str(episode), str(episode), "--quiet", "--json", str(out), *own]) == 0
    quiet = capsys.readouterr().out
    assert loud.count(episode.name) == 2 and episode.name not in quiet
    assert "summary over 2 logs" in quiet and quiet.strip().splitlines()[-1] == f"wrote {out}"
    assert json.loads(out.read_text())["format"] == "fgmc-compare/1"


def test_estimator_failure_is_one_line_and_exit_1(
    episode: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from fg_motioncomm.estimators.isam2 import HypothesisSmoother

    def indeterminate(self, factors, values=None, new_step=False):
        raise RuntimeError("\nIndeterminate linear system detected while working near variable x1\n\nmore text")

    monkeypatch.setattr(HypothesisSmoother, "add", indeterminate)
    out = tmp_path / "t.json"
    assert main(["replay", str(episode), "--estimator", "isam2", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "even after restarting its graph" in err[0] and "Traceback" not in err[0]
    assert not out.exists()


def _exit_code(argv: list[str]) -> int:
    """Exit code of ``fgmc argv``: argparse's own refusals exit through SystemExit."""
    try:
        return main(argv)
    except SystemExit as stop:
        return int(stop.code)


def test_the_ekf_twin_preset_is_its_settings_spelt_out(episode: Path, tmp_path: Path) -> None:
    """``--decoder ekf-twin`` replays exactly as a file with the twin's chart, relinearisation, lag and own weights."""
    own = {"count": 0}
    spelt = _decoder_file(tmp_path, "twin", {"isam2": {"chart": "paper", "relinearize": False, "lag": 5},
                                             "particles": own})  # fmt: skip
    other = _decoder_file(tmp_path, "twin3", {"isam2": {"chart": "paper", "relinearize": False, "lag": 3},
                                              "particles": own})  # fmt: skip
    traces = []
    for i, decoder in enumerate(("ekf-twin", spelt, other)):
        trace = tmp_path / f"{i}.json"
        assert main(["replay", str(episode), "--quiet", "--out", str(trace), "--decoder", decoder]) == 0
        traces.append(json.loads(trace.read_text())["steps"])
    assert traces[0] == traces[1]
    assert traces[0] != traces[2]


def test_the_mixture_settings_of_a_decoder_file_reach_the_belief(tmp_path: Path) -> None:
    """start.modes 1, start.split 1 starts from 9 components; mixture.split_above manages them; the trace says so."""
    out = tmp_path / "demo"
    spec = {"start": {"modes": 1, "split": 1}, "mixture": {"split_above": 2, "max_per_class": 4}}
    argv = ["demo", "--world", "model", "--steps", "3", "--seed", "2", "--out", str(out),
            "--decoder", _decoder_file(tmp_path, "mix", spec)]  # fmt: skip
    assert main(argv) == 0
    trace = json.loads((out / "trace.json").read_text())
    assert trace["format"] == "fgmc-trace/2" and trace["decoder"]["start"]["split"] == 1
    counts = [len(s["components"]) for s in trace["steps"]]
    assert counts[0] == 9 and max(counts) <= 12


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"start": {"modes": 0}}, "start.modes: expected a whole number >= 1, got 0"),
        ({"start": {"split": 4}}, "start.split: expected a whole number from 0 to 3"),
        ({"start": {"tilt_deg": -2}}, "start.tilt_deg: expected a positive number of degrees or null, got -2"),
        ({"start": {"sigma_px": "wide"}}, "start.sigma_px: expected a positive number of pixels or 'noise'"),
        ({"mixture": {"max_per_class": 0}}, "mixture.max_per_class: must be a whole number >= 1, got 0"),
        ({"isam2": {"lag": 0}}, "isam2.lag: must be a number of steps >= 1, got 0"),
        ({"isam2": {"chart": "se3"}}, "isam2.chart: expected 'paper' or 'pose3', got 'se3'"),
        ({"threshold": 1.5}, "threshold: expected a probability between 0 and 1 (exclusive), got 1.5"),
        ({"innovation_dof": 0}, "innovation_dof: expected a positive number or null, got 0"),
        ({"estimator": "ukf"}, "estimator: unknown estimator 'ukf'"),
        ({"stat": {}}, "stat: unknown key"),
        ({"format": "fgmc-decoder/2"}, "format: expected 'fgmc-decoder/1'"),
    ],
)
def test_impossible_decoder_files_are_refused_in_one_line(
    spec: dict, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _decoder_file(tmp_path, "bad", spec)
    out = tmp_path / "out"
    for argv in (["run", "--steps", "2", "--out", str(out / "l.json")], ["decoder", "check"]):
        assert main([*argv, "--decoder", path] if argv[0] == "run" else [*argv, path]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0] and path in err[0], err
    assert not out.exists()
