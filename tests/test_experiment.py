"""fgmc experiment: paired design, resume and interruption, metrics on hand-made inputs with known
answers, the fgmc-summary/1 validator, and Dask against local execution."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from edits import assert_refused, delete_at, set_at

from fg_motioncomm import metrics
from fg_motioncomm.belief import entropy_from_log_weights
from fg_motioncomm.cli.main import main
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.formats.episode import load_episode
from fg_motioncomm.formats.results import (
    RESULTS_FILE,
    TIMING_FIELDS,
    ResultsWriter,
    check_resumable,
    load_summary,
    read_config,
    read_results,
    result_key,
    validate_summary,
    write_config,
)
from fg_motioncomm.reporting.summary import build_summary, summarise_run
from fg_motioncomm.running.experiment import ExperimentConfig, run_arm_episode, run_experiment
from fg_motioncomm.running.replay import replay
from fg_motioncomm.scenario import DEFAULT_INIT_MODES

CB = paper_codebook()
CONFIG = ExperimentConfig(
    codebook=CB, episodes=3, policies=("mcts", "random", "stay"), estimators=("ekf", "isam2"),
    steps=4, seed=5, iterations=16, codebook_spec="paper",
)  # fmt: skip
N_JOBS = 3 * 3 * 2


def without_timing(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in TIMING_FIELDS}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("exp") / "run"
    outcome = run_experiment(CONFIG, out, workers=1)
    assert outcome.total == N_JOBS and outcome.finished == N_JOBS and outcome.done_before == 0
    return out


# ----------------------------------------------------------------------------- paired design


def test_every_arm_of_an_episode_shares_class_start_and_noise(run_dir: Path) -> None:
    records = read_results(run_dir / RESULTS_FILE)
    assert len(records) == N_JOBS and len({result_key(r) for r in records}) == N_JOBS
    starts = []
    for e in range(CONFIG.episodes):
        recs = [r for r in records if r["episode"] == e]
        assert len(recs) == 6 and {r["class"] for r in recs} == {CB.class_names[e % CB.M]}
        logs = [load_episode(run_dir / r["log"]) for r in recs]
        ref = logs[0]
        for log in logs:
            assert log.truth_class == CB.class_names[e % CB.M]
            np.testing.assert_array_equal(log.truth_states[0], ref.truth_states[0])  # true start, sender at w0
            assert [None if z is None else z.tolist() for z in log.init_observations] == [
                None if z is None else z.tolist() for z in ref.init_observations
            ]
        # same initialisation -> the same k = 0 belief in every arm
        assert all(r["weights"][0] == recs[0]["weights"][0] for r in recs)
        # the stay arms apply the same (zero) controls, so their worlds are identical step by step
        stay = [log for log, r in zip(logs, recs, strict=True) if r["policy"] == "stay"]
        np.testing.assert_array_equal(stay[0].truth_states, stay[1].truth_states)
        starts.append(ref.truth_states[0])
    assert not np.array_equal(starts[0], starts[1])  # episodes differ


def test_records_are_what_the_saved_logs_replay_to(run_dir: Path) -> None:
    """Two routes: the record's weights and pose errors equal a replay of its log with its estimator."""
    for rec in read_results(run_dir / RESULTS_FILE)[:6]:
        log = load_episode(run_dir / rec["log"])
        res = replay(log, rec["estimator"])
        np.testing.assert_allclose([b.weights for b in res.beliefs], rec["weights"], rtol=0, atol=1e-12)
        att, pos = metrics.pose_error_series(log.truth_states, [b.mean[b.map_index] for b in res.beliefs])
        np.testing.assert_allclose(att, rec["attitude_error_deg"], atol=1e-9)
        np.testing.assert_allclose(pos, rec["position_error"], atol=1e-12)
        d0 = np.linalg.norm(log.truth_states[0, 6:9] - log.truth_states[0, 3:6])
        assert rec["initial_distance_m"] == pytest.approx(d0, abs=1e-12)
        assert rec["observed"] == [z is not None for z in log.observations]


def test_same_job_same_record() -> None:
    job = CONFIG.jobs()[0]
    a, b = run_arm_episode(job), run_arm_episode(job)
    assert without_timing(a["record"]) == without_timing(b["record"]) and a["log"] == b["log"]


# ----------------------------------------------------------------------------- resume, interruption


def test_resume_skips_done_keys_and_ignores_a_truncated_last_line(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    shutil.copytree(run_dir, out)
    path = out / RESULTS_FILE
    lines = path.read_text().splitlines(keepends=True)
    removed = {result_key(json.loads(x)) for x in lines[-3:]}
    path.write_text("".join(lines[:-3]) + lines[-3][: len(lines[-3]) // 2])  # a write cut short
    assert {result_key(r) for r in read_results(path)} == {result_key(json.loads(x)) for x in lines[:-3]}
    ran: list = []
    outcome = run_experiment(CONFIG, out, workers=1, on_result=lambda o, r: ran.append(result_key(r)))
    assert set(ran) == removed and outcome.done_before == N_JOBS - 3
    text = path.read_text()
    assert text.endswith("\n") and all(json.loads(x) for x in text.splitlines())  # the torn tail was cut off
    again = {result_key(r): without_timing(r) for r in read_results(path)}
    first = {result_key(r): without_timing(r) for r in read_results(run_dir / RESULTS_FILE)}
    assert again == first
    nothing: list = []
    assert run_experiment(CONFIG, out, workers=1, on_result=lambda o, r: nothing.append(r)).finished == 0
    assert not nothing


def test_read_results_refuses_a_corrupt_line_before_the_last(tmp_path: Path) -> None:
    path = tmp_path / RESULTS_FILE
    path.write_text('{"format": "fgmc-result/1"\n{}\n')
    with pytest.raises(InputError, match="line 1"):
        read_results(path)
    assert read_results(tmp_path / "missing.jsonl") == []


def test_writer_appends_whole_lines(tmp_path: Path) -> None:
    path = tmp_path / RESULTS_FILE
    path.write_text('{"a": 1}\n{"b": ')
    with ResultsWriter(path) as w:
        w.append({"c": 2})
    assert path.read_text() == '{"a": 1}\n{"c":2}\n'
    with ResultsWriter(path) as w, pytest.raises(ValueError):
        w.append({"x": float("nan")})
    assert path.read_text() == '{"a": 1}\n{"c":2}\n'


def test_a_second_run_into_the_same_folder_is_refused(tmp_path: Path) -> None:
    with ResultsWriter(tmp_path / RESULTS_FILE):
        with pytest.raises(InputError, match="out_dir: .* another fgmc experiment"):
            ResultsWriter(tmp_path / RESULTS_FILE)
        with pytest.raises(InputError, match="another fgmc experiment"):
            run_experiment(CONFIG, tmp_path, workers=1)
    assert not (tmp_path / RESULTS_FILE).read_text()


def test_interrupt_leaves_complete_lines_and_a_summary(tmp_path: Path) -> None:
    out = tmp_path / "run"

    def stop_after_two(outcome, record) -> None:
        if outcome.finished == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_experiment(CONFIG, out, workers=1, on_result=stop_after_two)
    assert len(read_results(out / RESULTS_FILE)) == 2
    summary = summarise_run(out)
    assert not summary["complete"] and sum(a["episodes"] for a in summary["arms"]) == 2
    validate_summary(json.loads((out / "summary.json").read_text()))
    assert run_experiment(CONFIG, out, workers=1).finished == N_JOBS - 2


def test_cli_ctrl_c_exits_130_with_summary(tmp_path: Path, monkeypatch, capsys: pytest.CaptureFixture[str]) -> None:
    import fg_motioncomm.running.experiment as runner

    calls = {"n": 0}
    real = runner.run_arm_episode

    def flaky(job):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(runner, "run_arm_episode", flaky)
    out = tmp_path / "run"
    argv = ["experiment", "--episodes", "2", "--steps", "2", "--policies", "random,stay", "--estimators", "ekf",
            "--workers", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and "resume" in err
    summary = load_summary(out)
    assert sum(a["episodes"] for a in summary["arms"]) == 2 and not summary["complete"]
    monkeypatch.setattr(runner, "run_arm_episode", real)
    assert main(argv) == 0
    assert load_summary(out)["complete"]


def test_sigint_to_a_multiprocess_run(tmp_path: Path) -> None:
    """A real Ctrl-C: workers stopped, complete lines only, summary written, exit 130."""
    out = tmp_path / "run"
    argv = [
        sys.executable,
        "-m",
        "fg_motioncomm.cli.main",
        "experiment",
        "--episodes",
        "400",  # far more than can finish before the signal (40 once finished first on a fast machine)
        "--steps",
        "30",
        "--policies",
        "greedy",
        "--estimators",
        "ekf",
        "--workers",
        "2",
        "--out",
        str(out),
    ]
    # a background job of a non-interactive shell starts with SIGINT ignored, and so would the child:
    # give it the default disposition, as a terminal would
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip
    try:
        # the signal must find the run underway (its first lines written)
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if (out / RESULTS_FILE).exists() and (out / RESULTS_FILE).read_text().count("\n") >= 2:
                break
            time.sleep(0.1)
        assert (out / RESULTS_FILE).exists() and (out / RESULTS_FILE).read_text().count("\n") >= 2, "no run underway"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    text = (out / RESULTS_FILE).read_text()
    assert text.endswith("\n") and 2 <= text.count("\n") < 400
    summary = load_summary(out)
    assert summary["arms"][0]["episodes"] == len(read_results(out / RESULTS_FILE))


# ----------------------------------------------------------------------------- metrics, known answers


def test_decision_step_is_strictly_above_the_threshold() -> None:
    W = np.array([[0.5, 0.5], [0.95, 0.05], [0.96, 0.04], [0.2, 0.8]])
    assert metrics.decision_step(W) == 2
    assert metrics.decision_step(W[:2]) is None
    assert metrics.decision_step(W, threshold=0.7) == 1


@pytest.mark.parametrize(
    ("steps", "expected"),
    [
        ([3, 5, None], 5.0),
        ([3, None, None], None),
        ([2, 4], 3.0),
        ([2, None], 2.0),  # exactly half never: the lower middle value
        ([1, 2, 3, None], 2.5),
        ([1, None, None, None], None),
        ([None], None),
        ([], None),
        ([7], 7.0),
    ],
)
def test_median_steps_to_decision(steps, expected) -> None:
    assert metrics.median_steps_to_decision(steps) == expected


def test_calibration_bins() -> None:
    p = [0.35, 0.36, 0.95, 1.0, 0.5, 0.1]
    ok = [True, False, True, True, False, True]
    table = metrics.calibration_table(p, ok)
    assert [(b["p_low"], b["p_high"], b["count"]) for b in table] == [
        (0.1, 0.2, 1), (0.3, 0.4, 2), (0.5, 0.6, 1), (0.9, 1.0, 2),
    ]  # fmt: skip
    assert [b["observed"] for b in table] == [1.0, 0.5, 0.0, 1.0]
    assert table[1]["predicted"] == pytest.approx(0.355) and table[3]["predicted"] == pytest.approx(0.975)


def test_mean_sem() -> None:
    mean, sem = metrics.mean_sem([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]])
    assert mean.tolist() == [2.5, 0.0]
    assert sem[0] == pytest.approx(math.sqrt(5.0 / 3.0) / 2.0) and sem[1] == 0.0
    assert metrics.mean_sem([[3.0, 1.0]])[1].tolist() == [0.0, 0.0]


def test_class_error_and_the_one_entropy() -> None:
    assert entropy_from_log_weights(np.log([1 / 3] * 3)) == pytest.approx(math.log(3))
    assert entropy_from_log_weights([math.log(0.5), math.log(0.5), -math.inf]) == pytest.approx(math.log(2))
    np.testing.assert_allclose(metrics.class_error([[0.2, 0.8], [0.9, 0.1]], 1), [0.2, 0.9])


def test_pose_error_series_on_hand_made_states() -> None:
    S = np.zeros((2, 9))
    S[:, 6:9] = [4.0, 0.0, 0.0]  # sender 4 m ahead: d0 = 4
    mu = S.copy()
    mu[1, 0:3] = [0.0, 0.0, 0.3]  # 0.3 rad about z
    mu[1, 3:6] = [0.0, 3.0, 4.0]  # 5 m off
    att, pos = metrics.pose_error_series(S, mu)
    np.testing.assert_allclose(att, [0.0, math.degrees(0.3)], atol=1e-9)
    np.testing.assert_allclose(pos, [0.0, 5.0 / 4.0], atol=1e-12)


def test_plan_time_is_the_median_over_the_planned_actions() -> None:
    """Held steps ask no planner and record 0 s: an arm that held most steps still reports its plan time."""
    W = np.full((2, 4, 2), 0.5)
    H = np.full((2, 4), math.log(2.0))
    out = metrics.arm_metrics(
        W, [0, 1], H, np.zeros((2, 4)), np.ones((2, 4)), plan_s=[[0.0, 0.004, 0.0], [0.0, 0.0, 0.002]],
        observed=np.ones((2, 3), dtype=bool),
    )  # fmt: skip
    assert out["plan_time_s_median"] == pytest.approx(0.003) and out["plan_time_s_mean"] == pytest.approx(0.003)
    none = metrics.arm_metrics(W, [0, 1], H, np.zeros((2, 4)), np.ones((2, 4)), plan_s=np.zeros((2, 3)),
                               observed=np.ones((2, 3), dtype=bool))  # fmt: skip
    assert none["plan_time_s_median"] == 0.0


def test_arm_metrics_on_a_hand_made_arm() -> None:
    # episode 0 (true 0): decides at k = 2 rightly; episode 1 (true 1): decides at k = 1 wrongly, ends right
    W = np.array([
        [[0.5, 0.5], [0.7, 0.3], [0.97, 0.03]],
        [[0.5, 0.5], [0.96, 0.04], [0.4, 0.6]],
    ])  # fmt: skip
    H = -(W * np.log(W)).sum(axis=2)  # no zero weights here
    out = metrics.arm_metrics(
        W, [0, 1], H, np.zeros((2, 3)), np.ones((2, 3)), plan_s=[[1.0, 3.0], [2.0, 10.0]],
        observed=[[True, False], [True, True]],
    )  # fmt: skip
    assert out["episodes"] == 2 and [s["k"] for s in out["steps"]] == [0, 1, 2]
    assert out["steps"][2]["class_error"]["mean"] == pytest.approx((0.03 + 0.4) / 2)
    assert out["steps"][0]["class_error"] == {"mean": 0.5, "sem": 0.0}
    assert out["plan_time_s_median"] == 2.5 and out["no_observation_share"] == 0.25
    assert out["decoding_accuracy"] == 1.0
    assert out["steps_to_decision_median"] == 1.5 and out["wrong_decision_share"] == 0.5
    cal = {b["p_low"]: (b["count"], b["observed"]) for b in out["calibration"]}
    # MAP probabilities: 0.5 x 2 (ties: argmax takes class 0; right for episode 0), 0.7, 0.97, 0.96, 0.6
    assert cal == {0.5: (2, 0.5), 0.6: (1, 1.0), 0.7: (1, 1.0), 0.9: (2, 0.5)}


# ----------------------------------------------------------------------------- summary format

SPEC_EXAMPLE = {
    "format": "fgmc-summary/1", "codebook": "paper", "episodes": 30, "seed": 0,
    "arms": [{"policy": "mcts", "estimator": "isam2", "world": "model", "episodes": 30,
              "steps": [{"k": 0, "class_error": {"mean": 0.66, "sem": 0.0}, "entropy": {"mean": 1.09, "sem": 0.0},
                         "attitude_error_deg": {"mean": 12.0, "sem": 1.0},
                         "position_error": {"mean": 0.2, "sem": 0.02}}],
              "plan_time_s_median": 0.02, "no_observation_share": 0.07, "decoding_accuracy": 0.8,
              "steps_to_decision_median": 0, "wrong_decision_share": 0.1,
              "calibration": [{"p_low": 0.9, "p_high": 1.0, "count": 40, "observed": 0.88}]}],
}  # fmt: skip


def test_summary_of_the_run_validates(run_dir: Path) -> None:
    assert ExperimentConfig.from_dict(read_config(run_dir)) == CONFIG
    summary = summarise_run(run_dir)
    validate_summary(json.loads((run_dir / "summary.json").read_text()))
    assert summary["complete"] and summary["codebook"] == "paper" and summary["episodes"] == 3
    arms = [(a["world"], a["estimator"], a["policy"]) for a in summary["arms"]]
    assert arms == [("model", e, p) for e in CONFIG.estimators for p in CONFIG.policies]
    assert all(a["episodes"] == 3 and len(a["steps"]) == CONFIG.steps + 1 for a in summary["arms"])
    # the k = 0 belief is the shared initialisation: identical in every arm
    assert len({json.dumps(a["steps"][0]) for a in summary["arms"]}) == 1
    # against the records directly
    recs = [r for r in read_results(run_dir / RESULTS_FILE) if (r["policy"], r["estimator"]) == ("stay", "ekf")]
    final = [1 - r["weights"][-1][r["classes"].index(r["class"])] for r in recs]
    arm = next(a for a in summary["arms"] if (a["policy"], a["estimator"]) == ("stay", "ekf"))
    assert arm["steps"][-1]["class_error"]["mean"] == pytest.approx(np.mean(final), abs=1e-15)
    assert sum(b["count"] for b in arm["calibration"]) == 3 * (CONFIG.steps + 1)


def test_the_spec_example_validates() -> None:
    validate_summary(SPEC_EXAMPLE)


def _edit(path: str, value):
    d = json.loads(json.dumps(SPEC_EXAMPLE))
    *head, last = path.split(".")
    node = d
    for p in head:
        node = node[int(p)] if p.isdigit() else node[p]
    if value is KeyError:
        del node[last]
    else:
        node[int(last) if last.isdigit() else last] = value
    return d


def test_a_message_folder_is_resumed_only_with_its_own_message_settings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A folder of moving messages (stored without ``hold_action``: false) is not continued by a run
    that holds by choice, nor by another length or ``R``, nor holding; the same settings go on."""
    from fg_motioncomm.planners import HOLD_ITERATIONS

    kwargs = {"codebook": CB, "episodes": 2, "policies": ("mcts",), "estimators": ("ekf",), "steps": 2 * CB.n}
    moving = ExperimentConfig(message_length=2, hold_action=False, **kwargs).to_dict()
    assert "hold_action" not in moving
    write_config(tmp_path, moving)
    check_resumable(tmp_path, moving)
    by_choice = ExperimentConfig(message_length=2, hold_action=True, **kwargs).to_dict()
    with pytest.raises(InputError, match="holds a run with hold_action false, not true"):
        check_resumable(tmp_path, by_choice)
    assert by_choice["hold_iterations"] == HOLD_ITERATIONS  # the budget a folder holding by choice searched
    old = {k: v for k, v in by_choice.items() if k != "hold_iterations"}  # made before the budget: 400
    (tmp_path / "old").mkdir()
    write_config(tmp_path / "old", old)
    with pytest.raises(InputError, match=f"holds a run with hold_iterations null, not {HOLD_ITERATIONS}"):
        check_resumable(tmp_path / "old", by_choice)
    with pytest.raises(InputError, match="holds a run with executions_per_symbol 1, not 2"):
        check_resumable(tmp_path, {**moving, "executions_per_symbol": 2})
    with pytest.raises(InputError, match="holds a run with hold false, not true"):
        check_resumable(tmp_path, {**moving, "hold": True})
    argv = ["experiment", "--episodes", "2", "--policies", "mcts", "--estimators", "ekf", "--message-length", "2"]
    for given in ([], ["--planner", "hold_action=true"]):  # the default holds by choice too
        assert main(argv + given + ["--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert "holds a run with hold_action false, not true (use another folder, or give --planner hold_action=" in err


@pytest.mark.parametrize(
    ("path", "value", "needle"),
    [
        ("format", "fgmc-summary/2", "format"),
        ("arms.0.steps.0.k", 1, "steps[0].k"),
        ("arms.0.steps.0.entropy.sem", -0.1, "entropy.sem"),
        ("arms.0.steps.0.position_error", KeyError, "position_error"),
        ("arms.0.decoding_accuracy", 1.2, "decoding_accuracy"),
        ("arms.0.steps_to_decision_median", 5, "steps_to_decision_median"),
        ("arms.0.calibration.0.p_low", 1.0, "calibration[0]"),
        ("arms.0.calibration.0.count", 2.5, "count"),
        ("arms.0.plan_time_s_median", float("nan"), "plan_time_s_median"),
        ("arms.0.wrong_decision_share", KeyError, "wrong_decision_share"),
        ("seed", -1, "seed"),
    ],
)
def test_summary_validator_refuses(path: str, value, needle: str) -> None:
    with pytest.raises(InputError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        validate_summary(_edit(path, value))


def test_build_summary_leaves_out_arms_and_episodes_outside_the_settings(run_dir: Path) -> None:
    records = read_results(run_dir / RESULTS_FILE)
    small = {**CONFIG.to_dict(), "episodes": 2, "policies": ["stay"], "estimators": ["ekf"]}
    s = build_summary(small, records)
    assert [(a["policy"], a["estimator"], a["episodes"]) for a in s["arms"]] == [("stay", "ekf", 2)]
    assert s["complete"]


# ----------------------------------------------------------------------------- CLI checks


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--episodes", "0"], "--episodes"),
        (["--steps", "0"], "--steps"),
        (["--seed", "-1"], "--seed"),
        (["--planner", "iterations=0"], "--planner"),
        (["--workers", "0"], "--workers"),
        (["--policies", "mcts,oracle"], "--policies"),
        (["--policies", "mcts,mcts"], "--policies"),
        (["--policies", ""], "--policies"),
        (["--estimators", "ukf"], "--estimators"),
        (["--worlds", "moon"], "--worlds"),
        (["--world", "model,moon"], "--worlds"),  # the old singular, kept, takes the list too
        (["--workers", "localhost:8786"], "--workers"),
        (["--codebook", "/nonexistent/cb.json"], "cb.json"),
    ],
)
def test_cli_refuses_bad_options(args, needle, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["experiment", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in err[0]
    assert not out.exists()


def test_cli_refuses_a_file_as_out_and_a_foreign_run(run_dir: Path, tmp_path: Path, capsys) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["experiment", "--out", str(f)]) == 2
    assert "--out" in capsys.readouterr().err
    other = tmp_path / "copy"
    shutil.copytree(run_dir, other)
    before = (other / RESULTS_FILE).read_bytes()
    for args, needle in (
        (["--seed", "6", "--steps", "4", "--planner", "iterations=16"], "--seed"),
        (["--seed", "5", "--steps", "5", "--planner", "iterations=16"], "--steps"),
        (["--seed", "5", "--steps", "4"], "iterations"),
        (["--seed", "5", "--steps", "4", "--planner", "iterations=16", "--codebook", "separable"], "codebook"),
    ):
        assert main(["experiment", *args, "--episodes", "3", "--out", str(other)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0]
    assert (other / RESULTS_FILE).read_bytes() == before


def test_cli_names_match_the_library() -> None:
    from fg_motioncomm.cli import experiment_cmd
    from fg_motioncomm.planners import POLICIES
    from fg_motioncomm.running.replay import ESTIMATORS
    from fg_motioncomm.running.world import WORLDS

    assert experiment_cmd.POLICIES == POLICIES and experiment_cmd.ESTIMATORS == ESTIMATORS
    assert experiment_cmd.WORLDS == WORLDS


def test_progress_bar_off_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    import io

    from fg_motioncomm.cli.experiment_cmd import Progress

    s = io.StringIO()
    p = Progress(s)
    p.start(100, 20)
    for i in range(1, 81):
        p.update(i, f"e{i}")
    p.close()
    lines = s.getvalue().splitlines()
    assert lines[0].startswith("resuming: 20/100") and "100/100" in lines[-1]
    assert len(lines) <= 12 and all("ETA" in x for x in lines[1:])


# ----------------------------------------------------------------------------- Dask


def test_dask_local_cluster_gives_the_same_records(run_dir: Path, tmp_path: Path) -> None:
    distributed = pytest.importorskip("dask.distributed")
    cfg = ExperimentConfig(
        codebook=CB, episodes=2, policies=("mcts", "stay"), estimators=("ekf", "isam2"), steps=4, seed=5,
        iterations=16, codebook_spec="paper",
    )  # fmt: skip
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=1, processes=False, dashboard_address=None) as cluster:
        outcome = run_experiment(cfg, out, scheduler=cluster.scheduler_address)
    assert outcome.finished == 8
    got = {result_key(r): without_timing(r) for r in read_results(out / RESULTS_FILE)}
    local = {
        result_key(r): without_timing(r)
        for r in read_results(run_dir / RESULTS_FILE)
        if r["episode"] < 2 and r["policy"] in cfg.policies
    }
    assert got == local
    for rec in got.values():
        assert (out / rec["log"]).read_bytes() == (run_dir / rec["log"]).read_bytes()


def test_cli_scheduler_without_a_cluster_is_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    pytest.importorskip("dask.distributed")
    import fg_motioncomm.running.experiment as runner

    monkeypatch.setattr(runner, "DASK_CONNECT_TIMEOUT_S", 1.0)
    out = tmp_path / "run"
    argv = ["experiment", "--episodes", "1", "--steps", "1", "--policies", "stay", "--workers", "tcp://127.0.0.1:9",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--workers" in err[0] and "tcp://127.0.0.1:9" in err[0]


@pytest.mark.skipif(os.name != "posix", reason="POSIX signals")
def test_nothing_left_running(run_dir: Path) -> None:
    """The module's runs left no worker processes behind."""
    import multiprocessing

    assert multiprocessing.active_children() == []


# ----------------------------------------------------------------------------- probability scores, known answers


def test_log_loss_and_brier_on_hand_made_beliefs() -> None:
    W = np.array([[1 / 3, 1 / 3, 1 / 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 0.0], [1 + 2e-16, 0.0, 0.0]])
    ll = metrics.log_loss(W, 0)
    np.testing.assert_allclose(ll[:4], [math.log(3), 0.0, -math.log(metrics.LOG_LOSS_FLOOR), math.log(2)], atol=1e-12)
    assert ll[2] == pytest.approx(27.631, abs=1e-3)  # a zero probability: large, finite
    assert ll[4] == 0.0  # round-off above 1 is clipped: never negative
    np.testing.assert_allclose(metrics.brier_score(W, 0)[:4], [2 / 3, 0.0, 2.0, 0.5], atol=1e-12)
    # the uniform belief over M classes: ln M and 1 - 1/M
    for M in (2, 3, 7):
        assert metrics.log_loss(np.full((1, M), 1 / M), M - 1)[0] == pytest.approx(math.log(M))
        assert metrics.brier_score(np.full((1, M), 1 / M), 0)[0] == pytest.approx(1 - 1 / M)


def test_ece_of_a_calibrated_set_is_zero_and_of_an_overconfident_one_is_the_gap() -> None:
    # exactly calibrated: in each bin the share right equals the probability
    p = [0.55] * 20 + [0.85] * 20 + [1.0] * 5
    ok = [True] * 11 + [False] * 9 + [True] * 17 + [False] * 3 + [True] * 5
    assert metrics.expected_calibration_error(p, ok) == pytest.approx(0.0, abs=1e-12)
    # over-confident: predicts 0.9, right 60 % of the time
    assert metrics.expected_calibration_error([0.9] * 10, [True] * 6 + [False] * 4) == pytest.approx(0.3)
    # sampled from its own probabilities: ECE ~ 0; per-bin sampling error ~ 0.004 at 200000 beliefs,
    # so 0.01 is a loose bound, while the same outcomes against probabilities shifted by 0.1 give ~ 0.1
    rng = np.random.default_rng(0)
    q = rng.uniform(0.34, 1.0, 200_000)
    hit = rng.uniform(size=q.size) < q
    assert metrics.expected_calibration_error(q, hit) < 0.01
    assert metrics.expected_calibration_error(np.clip(q - 0.1, 0, 1), hit) == pytest.approx(0.1, abs=0.01)


def test_ece_is_read_off_the_reliability_table() -> None:
    """Two routes: a direct numpy sum over 10 bins and the reliability table give the same ECE."""
    rng = np.random.default_rng(1)
    p = np.concatenate([rng.uniform(0, 1, 500), [0.0, 1.0, 0.3, 0.1 * 9]])  # bin edges included
    ok = rng.uniform(size=p.size) < p**2
    idx = np.minimum((p * 10).astype(int), 9)
    direct = sum(
        (idx == b).mean() * abs(p[idx == b].mean() - ok[idx == b].mean()) for b in range(10) if (idx == b).any()
    )
    table = metrics.calibration_table(p, ok)
    assert metrics.expected_calibration_error(p, ok) == pytest.approx(direct, abs=1e-12)
    assert metrics.calibration_error_from_table(table) == pytest.approx(direct, abs=1e-12)
    with pytest.raises(ValueError):
        metrics.expected_calibration_error([], [])


# 4 episodes, 2 classes; MAP probability per step and the MAP class (hand-counted below)
#   e0 true 0: 0.5, 0.92 (0), 0.97 (0), 0.995 (0)  -> P>0.9: k=1 right, P>0.95: k=2 right, P>0.99: k=3 right
#   e1 true 1: 0.5, 0.93 (0), 0.6 (1), 0.96 (1)    -> P>0.9: k=1 wrong, P>0.95: k=3 right, P>0.99: never
#   e2 true 0: 0.5, 0.8 (1), 0.991 (1), 0.999 (1)  -> wrong at k=2 for all three thresholds
#   e3 true 1: 0.5, 0.6 (1), 0.7 (1), 0.9 (1)      -> never (0.9 is not strictly above 0.9)
DECIDING = np.array([
    [[0.5, 0.5], [0.92, 0.08], [0.97, 0.03], [0.995, 0.005]],
    [[0.5, 0.5], [0.93, 0.07], [0.4, 0.6], [0.04, 0.96]],
    [[0.5, 0.5], [0.2, 0.8], [0.009, 0.991], [0.001, 0.999]],
    [[0.5, 0.5], [0.4, 0.6], [0.3, 0.7], [0.1, 0.9]],
])  # fmt: skip
DECIDING_TRUE = [0, 1, 0, 1]


def _arm(W, m) -> dict:
    W = np.asarray(W, dtype=float)
    N, K1, _ = W.shape
    H = -(W * np.log(np.where(W > 0, W, 1.0))).sum(axis=2)
    return metrics.arm_metrics(W, m, H, np.zeros((N, K1)), np.zeros((N, K1)), np.zeros((N, K1 - 1)),
                               np.ones((N, K1 - 1), dtype=bool))  # fmt: skip


def test_decision_shares_at_three_thresholds_are_the_hand_counted_ones() -> None:
    expected = {0.9: (3 / 4, 2 / 3), 0.95: (3 / 4, 1 / 3), 0.99: (2 / 4, 1 / 2), 0.9999: (0.0, None)}
    for t, (decided, wrong) in expected.items():
        got = metrics.decision_shares(DECIDING, DECIDING_TRUE, t)
        assert got.decided == decided and (got.wrong == pytest.approx(wrong) if wrong else got.wrong is None), t
    out = _arm(DECIDING, DECIDING_TRUE)
    assert out["decided_shares"] == {"0.9": 0.75, "0.95": 0.75, "0.99": 0.5}
    assert out["wrong_decision_shares"] == pytest.approx({"0.9": 2 / 3, "0.95": 1 / 3, "0.99": 0.5})
    # the spec's single share is the one at 0.95
    assert out["wrong_decision_share"] == out["wrong_decision_shares"]["0.95"]
    assert out["decided_share"] == out["decided_shares"]["0.95"]
    # per-step scores against the per-episode functions; the final log loss is the last step's
    final = [-math.log(0.995), -math.log(0.96), -math.log(0.001), -math.log(0.9)]
    assert out["log_loss_final"]["mean"] == pytest.approx(np.mean(final), abs=1e-12)
    assert out["log_loss_final"] == out["steps"][-1]["log_loss"]
    assert out["steps"][0]["log_loss"] == {"mean": pytest.approx(math.log(2)), "sem": 0.0}
    brier_1 = [2 * 0.08**2, 2 * 0.93**2, 2 * 0.8**2, 2 * 0.4**2]
    assert out["steps"][1]["brier"]["mean"] == pytest.approx(np.mean(brier_1), abs=1e-12)
    assert out["ece"] == pytest.approx(
        metrics.expected_calibration_error(DECIDING.max(axis=2), DECIDING.argmax(axis=2) == np.c_[DECIDING_TRUE])
    )


def test_a_confidently_wrong_arm_scores_badly() -> None:
    W = np.array([[[1 / 3, 1 / 3, 1 / 3], [0.0, 1.0, 0.0]], [[1 / 3, 1 / 3, 1 / 3], [0.0, 0.0, 1.0]]])
    out = _arm(W, [0, 0])
    assert out["log_loss_final"] == {"mean": pytest.approx(-math.log(metrics.LOG_LOSS_FLOOR)), "sem": 0.0}
    assert out["steps"][-1]["brier"] == {"mean": 2.0, "sem": 0.0}
    assert out["steps"][0]["log_loss"]["mean"] == pytest.approx(math.log(3))  # uniform: 1.10 for 3 classes
    # k = 0: P(MAP) = 1/3 and right (a tie: argmax takes class 0, the true one) -> off by 2/3;
    # k = 1: P(MAP) = 1 and wrong -> off by 1; half the beliefs each
    assert out["ece"] == pytest.approx(0.5 * 1.0 + 0.5 * (1.0 - 1 / 3))
    assert out["wrong_decision_shares"] == {"0.9": 1.0, "0.95": 1.0, "0.99": 1.0}


def test_a_perfect_arm_scores_zero() -> None:
    W = np.array([[[0.5, 0.5], [1.0, 0.0]], [[0.5, 0.5], [0.0, 1.0]]])
    out = _arm(W, [0, 1])
    assert out["log_loss_final"] == {"mean": 0.0, "sem": 0.0} and out["steps"][-1]["brier"]["mean"] == 0.0
    assert out["wrong_decision_shares"] == {"0.9": 0.0, "0.95": 0.0, "0.99": 0.0}


# ----------------------------------------------------------------------------- probability scores, summary format

SCORED_EXAMPLE = json.loads(json.dumps(SPEC_EXAMPLE))
SCORED_EXAMPLE["classes"] = ["wide", "narrow", "tilted"]
SCORED_EXAMPLE["arms"][0]["steps"][0] |= {"log_loss": {"mean": 1.1, "sem": 0.0}, "brier": {"mean": 0.67, "sem": 0.0}}
SCORED_EXAMPLE["arms"][0] |= {
    "ece": 0.05, "log_loss_final": {"mean": 1.1, "sem": 0.0},
    "decided_shares": {"0.9": 0.5, "0.95": 0.2, "0.99": 0.0},
    "wrong_decision_shares": {"0.9": 0.1, "0.95": 0.0, "0.99": None},
}  # fmt: skip


def test_summaries_with_and_without_the_scores_validate() -> None:
    validate_summary(SCORED_EXAMPLE)
    validate_summary(SPEC_EXAMPLE)  # an older summary
    root = Path(__file__).resolve().parents[1] / "docs" / "results"
    found = sorted(root.glob("*/summary.json"))  # the documented runs, written with and without the scores
    assert found
    for path in found:
        assert load_summary(path.parent)["arms"]  # loading validates


@pytest.mark.parametrize(
    ("path", "value", "fragments"),
    [
        (["arms", 0, "steps", 0, "log_loss", "mean"], -0.1, ["arms[0].steps[0].log_loss.mean", "[0, inf]"]),
        (["arms", 0, "steps", 0, "log_loss", "sem"], -1.0, ["arms[0].steps[0].log_loss.sem"]),
        (["arms", 0, "steps", 0, "log_loss"], 1.1, ["arms[0].steps[0].log_loss", "JSON object"]),
        (["arms", 0, "steps", 0, "brier", "mean"], 2.5, ["arms[0].steps[0].brier.mean", "[0, 2]"]),
        (["arms", 0, "steps", 0, "brier", "mean"], float("nan"), ["arms[0].steps[0].brier.mean", "finite"]),
        (["arms", 0, "ece"], 1.5, ["arms[0].ece", "[0, 1]"]),
        (["arms", 0, "ece"], -0.01, ["arms[0].ece"]),
        (["arms", 0, "ece"], None, ["arms[0].ece", "finite number"]),
        (["arms", 0, "log_loss_final", "mean"], -1.0, ["arms[0].log_loss_final.mean"]),
        (["arms", 0, "log_loss_final"], {"mean": 1.0}, ["arms[0].log_loss_final", "sem"]),
        (["arms", 0, "wrong_decision_shares", "0.95"], 1.2, ['arms[0].wrong_decision_shares["0.95"]', "[0, 1]"]),
        (["arms", 0, "wrong_decision_shares", "0.9"], None, ['arms[0].wrong_decision_shares["0.9"]', "null"]),
        (["arms", 0, "wrong_decision_shares", "0.99"], 0.0, ['arms[0].wrong_decision_shares["0.99"]', "null"]),
        (["arms", 0, "wrong_decision_shares", "high"], 0.1, ["arms[0].wrong_decision_shares", "'high'"]),
        (["arms", 0, "wrong_decision_shares", "1.5"], 0.1, ["arms[0].wrong_decision_shares", "thresholds"]),
        (["arms", 0, "wrong_decision_shares"], [0.1], ["arms[0].wrong_decision_shares", "JSON object"]),
        (["arms", 0, "decided_shares", "0.99"], None, ['arms[0].decided_shares["0.99"]', "finite number"]),
        (["arms", 0, "decided_shares", "0.9"], -0.5, ['arms[0].decided_shares["0.9"]', "[0, 1]"]),
        (["arms", 0, "decided_shares", "0.5"], 0.9, ["arms[0].wrong_decision_shares", "thresholds of decided"]),
        (["classes"], ["wide"], ["summary.classes", "at least 2"]),
        (["classes", 1], 3, ["summary.classes[1]"]),
    ],
)
def test_summary_validator_refuses_bad_scores(path: list, value, fragments: list[str]) -> None:
    d = json.loads(json.dumps(SCORED_EXAMPLE))
    assert_refused(validate_summary, set_at(path, value)(d), fragments, prefix="summary.")


def test_the_scores_are_optional_one_by_one() -> None:
    for path in (["arms", 0, "ece"], ["arms", 0, "decided_shares"], ["arms", 0, "steps", 0, "brier"], ["classes"]):
        validate_summary(delete_at(path)(json.loads(json.dumps(SCORED_EXAMPLE))))


# ----------------------------------------------------------------------------- probability scores, end to end

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_cli_experiment_writes_the_scores_the_log_loss_figure_and_tables(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    shutil.copytree(run_dir, out)
    argv = ["experiment", "--episodes", "3", "--policies", "mcts,random,stay", "--estimators", "ekf,isam2",
            "--steps", "4", "--seed", "5", "--planner", "iterations=16", "--workers", "1",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0  # nothing left to run: summarises and draws
    printed = capsys.readouterr().out
    assert "final log loss" in printed and "ECE" in printed and "wrong decisions" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["classes"] == list(CB.class_names)
    records = read_results(out / RESULTS_FILE)
    for arm in summary["arms"]:
        recs = sorted(
            (r for r in records if (r["policy"], r["estimator"]) == (arm["policy"], arm["estimator"])),
            key=lambda r: r["episode"],
        )
        W = np.array([r["weights"] for r in recs])
        m = np.array([r["classes"].index(r["class"]) for r in recs])
        p_true = W[np.arange(len(recs)), -1, m]
        assert arm["log_loss_final"]["mean"] == pytest.approx(np.mean(-np.log(np.maximum(p_true, 1e-12))), abs=1e-12)
        assert arm["steps"][-1]["brier"]["mean"] == pytest.approx(
            np.mean([((w - np.eye(3)[c]) ** 2).sum() for w, c in zip(W[:, -1], m, strict=True)]), abs=1e-12
        )
        assert all("log_loss" in s and "brier" in s for s in arm["steps"])
        correct = W.argmax(axis=2) == m[:, None]
        assert arm["ece"] == pytest.approx(metrics.expected_calibration_error(W.max(axis=2), correct), abs=1e-15)
        assert set(arm["decided_shares"]) == set(arm["wrong_decision_shares"]) == {"0.9", "0.95", "0.99"}
        assert arm["wrong_decision_shares"]["0.95"] == arm["wrong_decision_share"]
    for name in ("log_loss.png", "calibration.png"):
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    tables = (out / "tables.md").read_text()
    assert "final log loss (nats)" in tables and "P > 0.99: wrong" in tables and "Mean log loss (nats)" in tables


def test_an_older_summary_still_draws_without_the_scores(tmp_path: Path) -> None:
    from fg_motioncomm.formats.jsonio import write_json_atomic
    from fg_motioncomm.reporting.figures import draw_all

    write_json_atomic(tmp_path / "summary.json", SPEC_EXAMPLE)
    names = {p.name for p in draw_all(tmp_path)}
    assert "calibration.png" in names and "log_loss.png" not in names
    tables = (tmp_path / "tables.md").read_text()
    row = next(line for line in tables.splitlines() if line.startswith("| mcts"))
    assert "| - | - |" in row  # no final log loss, no ECE (no "predicted" in its calibration bins)
    assert "P > 0.9: decided" not in tables


def test_the_start_mixture_is_part_of_the_run_and_reaches_every_arm(tmp_path):
    """``--init-modes 4 --init-split 2``: recorded in experiment.json, a folder of the other start is refused,
    and the arm decodes from that start (its weights are a replay's with it, not the paper prior's)."""

    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
    from fg_motioncomm.estimators.settings import StartSettings
    from fg_motioncomm.running.experiment import ExperimentConfig, run_arm_episode, stored_decoder

    spec = DEFAULT_DECODER.replace(start=StartSettings(modes=4, split=2))
    cfg = ExperimentConfig(
        paper_codebook(), 1, ("stay",), ("ekf",), steps=4, seed=3, codebook_spec="paper", decoder=spec
    )
    d = cfg.to_dict()
    assert (d["decoder"]["start"]["modes"], d["decoder"]["start"]["split"]) == (4, 2)
    assert ExperimentConfig.from_dict(d) == cfg
    # a folder from before decoder specs: its init_modes / init_split keys, else the paper's start
    old = {k: v for k, v in d.items() if k != "decoder"}
    assert stored_decoder({**old, "init_modes": 4, "init_split": 2}).start == spec.start
    assert (stored_decoder(old).start.modes, stored_decoder(old).start.split) == (1, 0)
    job = cfg.jobs()[0]
    assert (job.decoder.start.modes, job.decoder.start.split, job.decoder.estimator) == (4, 2, "ekf")
    out = run_arm_episode(job)
    from fg_motioncomm.formats.episode import episode_from_dict
    from fg_motioncomm.running.receiver import Receiver

    log = episode_from_dict(out["log"])

    def decoded(modes: int, split: int) -> np.ndarray:
        rx = Receiver(log.codebook, log.camera, rng=0, Q=log.Q, R=log.R, estimator="ekf", policy=None,
                      decoder=DEFAULT_DECODER.replace(start=StartSettings(modes=modes, split=split)))  # fmt: skip
        for z in log.init_observations:
            rx.observe_stationary(z)
        W = [rx.posterior]
        for u, z in zip(log.controls, log.observations, strict=True):
            rx.step(u, z)
            W.append(rx.posterior)
        return np.array(W)

    np.testing.assert_allclose(out["record"]["weights"], decoded(4, 2), rtol=1e-10, atol=1e-14)
    assert np.abs(np.log(decoded(1, 0)) - np.log(decoded(4, 2))).max() > 1e-3  # the start did change the decoding
    msg = ExperimentConfig(paper_codebook(), 1, ("stay",), ("ekf",), steps=5, message_length=1)
    assert (msg.decoder.start.modes, msg.decoder.start.split) == (4, 0)  # a message run starts from the default start
    run = tmp_path / "run"
    assert main(["experiment", "--episodes", "1", "--policies", "stay", "--estimators", "ekf", "--steps", "2",
                 "--out", str(run)]) == 0  # fmt: skip
    assert main(["experiment", "--episodes", "1", "--policies", "stay", "--estimators", "ekf", "--steps", "2",
                 "--decoder", "paper", "--out", str(run)]) == 2  # fmt: skip
    stored = json.loads((run / "experiment.json").read_text())["decoder"]
    assert stored["start"]["modes"] == DEFAULT_INIT_MODES and stored["name"] == "default"  # the default start


def test_a_message_run_takes_any_start_and_records_it(tmp_path) -> None:
    """A decoder file's start reaches a message run's experiment.json and rows; unset is the default start."""
    base = ["experiment", "--message-length", "1", "--episodes", "1", "--policies", "stay", "--estimators", "ekf"]
    one = tmp_path / "one.json"
    one.write_text('{"name": "one-mode", "start": {"modes": 1}}')
    assert main([*base, "--decoder", str(one), "--out", str(tmp_path / "a")]) == 0
    cfg = json.loads((tmp_path / "a" / "experiment.json").read_text())
    assert cfg["decoder"]["start"]["modes"] == 1 and cfg["message_length"] == 1
    row = json.loads((tmp_path / "a" / "results.jsonl").read_text().splitlines()[0])
    assert row["decoder"]["name"] == "one-mode" and row["decoder"]["estimator"] == "ekf"
    assert main([*base, "--out", str(tmp_path / "b")]) == 0
    cfg = json.loads((tmp_path / "b" / "experiment.json").read_text())
    assert (cfg["decoder"]["start"]["modes"], cfg["decoder"]["start"]["split"]) == (4, 0)


def test_a_folder_is_resumed_only_by_the_same_code_version_and_decoder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """experiment.json records the package version and the decoder; a resume with others is refused, saying which."""
    from fg_motioncomm import __version__
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
    from fg_motioncomm.estimators.settings import StartSettings

    kwargs = {"codebook": CB, "episodes": 1, "policies": ("stay",), "estimators": ("ekf",), "steps": 2}
    made = ExperimentConfig(**kwargs).to_dict()
    assert made["version"] == __version__
    assert made["decoder"] == {k: v for k, v in DEFAULT_DECODER.to_dict().items() if k != "estimator"}
    write_config(tmp_path, made)
    check_resumable(tmp_path, made)
    other = ExperimentConfig(decoder=DEFAULT_DECODER.replace(start=StartSettings(modes=1)), **kwargs).to_dict()
    with pytest.raises(InputError, match=r"holds a run decoded with another decoder \(start.modes: 4 -> 1\)"):
        check_resumable(tmp_path, other)
    (tmp_path / "old").mkdir()
    write_config(tmp_path / "old", {**made, "version": "0.0.1"})
    with pytest.raises(InputError, match=f"holds a run made by fg-motioncomm '0.0.1', not '{__version__}'"):
        check_resumable(tmp_path / "old", made)
    argv = ["experiment", "--episodes", "1", "--policies", "stay", "--steps", "2"]
    assert main([*argv, "--out", str(tmp_path / "run")]) == 0
    assert main([*argv, "--decoder", "paper", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another decoder (innovation_dof: 4.0 -> null; outlier_gate: true -> false" in err[0]
