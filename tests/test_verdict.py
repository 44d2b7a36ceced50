"""Honest verdicts: "decoded" only above the decision threshold, from the posterior; "undecided" says why."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.cli.main import main
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.formats.episode import load_episode, save_episode
from fg_motioncomm.metrics import DECISION_THRESHOLD, Decision, decision_step, final_decision
from fg_motioncomm.running.replay import replay
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.running.verdict import episode_verdict, undecided_reason

CB = paper_codebook()
NAMES = CB.class_names


@pytest.fixture(scope="module")
def log():
    return simulate_episode(CB, "narrow", 8, np.random.default_rng(4))


@pytest.fixture(scope="module")
def null_log(log):
    """The same episode with every observation removed (the sender stays in view in the truth)."""
    return dataclasses.replace(log, observations=(None,) * log.K)


def weights(*rows: list[float]) -> np.ndarray:
    return np.array(rows, dtype=float)


# ----------------------------------------------------------------------------- the decision


def test_decided_only_above_the_threshold_at_the_end() -> None:
    w = weights([0.34, 0.33, 0.33], [0.02, 0.96, 0.02], [0.1, 0.5, 0.4])
    assert final_decision(w, NAMES) is None  # decided at step 1, not at the end: undecided
    assert decision_step(w) == 1  # the summary's first decision is a different question
    d = final_decision(weights([0.3, 0.4, 0.3], [0.02, 0.97, 0.01], [0.01, 0.98, 0.01]), NAMES)
    assert d == Decision("narrow", 1, 0.98, 1)
    assert isinstance(d.probability, float) and isinstance(d.step, int)


def test_the_step_is_where_the_final_decision_started_to_hold() -> None:
    w = weights([0.98, 0.01, 0.01], [0.2, 0.7, 0.1], [0.01, 0.97, 0.02], [0.02, 0.5, 0.48], [0.0, 0.99, 0.01])
    assert final_decision(w, NAMES).step == 4  # not 0 (another class), not 2 (broken at 3)
    assert final_decision(weights([0.99, 0.005, 0.005]), NAMES).step == 0


def test_the_threshold_is_strict_and_settable() -> None:
    w = weights([0.5, 0.25, 0.25], [DECISION_THRESHOLD, 0.03, 0.02])
    assert final_decision(w, NAMES) is None  # "exceeds", as decision_step and the summaries
    assert final_decision(w, NAMES, threshold=0.9).class_name == "wide"


# ----------------------------------------------------------------------------- reasons


def test_an_all_null_log_is_undecided_with_no_observation(null_log) -> None:
    for estimator in ("ekf", "isam2"):
        v = replay(null_log, estimator).verdict
        assert not v.decided and v.decision is None and v.correct is None
        assert v.reason == f"no observation in any of the {null_log.K} steps"
        assert "undecided" in v.describe() and "decoded" not in v.describe()


def test_a_sender_never_in_view_is_named(null_log) -> None:
    S = np.array(null_log.truth_states)
    S[:, 6:9] = S[:, 3:6] - [5.0, 0.0, 0.0]  # behind the receiver, which looks along +x at first
    S[:, 0:3] = 0.0
    hidden = dataclasses.replace(null_log, truth_states=S)
    res = replay(null_log, "ekf")
    assert (
        undecided_reason(hidden, res.prior, res.final)
        == f"the sender was never in the camera's view in {hidden.K} steps"
    )


def test_a_restarted_estimator_is_named(log) -> None:
    res = replay(log, "ekf")
    w = np.full((log.K + 1, 3), 1 / 3)
    v = episode_verdict(log, w, res.prior, res.final, restarts=[(3, 2, "Indeterminate"), (5, 0, "x")])
    name = log.codebook.class_names[res.final.classes[2]]  # hypothesis 2 is a component; its class is named
    assert v.reason == (
        f"the estimator restarted the graph of '{name}' at step 4 and 1 more time(s) after a numerical failure"
    )


def test_a_diverged_estimate_is_named(log) -> None:
    res = replay(log, "ekf")
    cov = np.array(res.final.cov)
    cov[:, 3:6, 3:6] = np.eye(3) * 100.0  # 10 m standard deviation, the robots are about 4 m apart
    n = res.final.n_hypotheses
    wide = GaussianMixtureBelief(res.final.mean, cov, np.full(n, -np.log(n)), res.final.k, res.final.classes, 3)
    reason = undecided_reason(log, res.prior, wide)
    assert reason.startswith("the estimate diverged: the receiver position is uncertain by 10.0 m")
    assert undecided_reason(log, res.prior, res.final) is None  # a normal run: no reason invented


def test_right_and_wrong_come_from_the_truth_only_after_the_posterior(log) -> None:
    res = replay(log, "ekf")
    right = np.tile([0.01, 0.98, 0.01], (log.K + 1, 1))
    v = episode_verdict(log, right, res.prior, res.final)
    assert (
        v.decided
        and v.correct
        and v.describe() == "decoded narrow: P = 0.980 > 0.95 since step 0; right (sent: narrow)"
    )
    wrong = episode_verdict(log, right[:, [1, 0, 2]], res.prior, res.final)
    assert wrong.decided and wrong.correct is False and "WRONG (sent: narrow)" in wrong.describe()
    blind = episode_verdict(dataclasses.replace(log, truth_class=None, truth_states=None), right, res.prior, res.final)
    assert blind.decided and blind.correct is None and "sent" not in blind.describe()


def test_bad_thresholds_are_refused(log) -> None:
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER

    for bad in (0.0, 1.0, 1.5, math.nan, "x"):
        with pytest.raises(InputError, match="threshold"):
            replay(log, "ekf", decoder=DEFAULT_DECODER.replace(threshold=bad))


def test_replay_and_closed_loop_expose_the_decision(log) -> None:
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
    from fg_motioncomm.running.closed_loop import run_episode

    res = replay(log, "ekf", decoder=DEFAULT_DECODER.replace(threshold=0.5))
    assert res.decision == res.verdict.decision
    loop = run_episode(CB, "narrow", policy="stay", estimator="ekf", steps=3, seed=1)
    again = replay(loop.log, "ekf")
    assert loop.verdict == again.verdict and loop.decision == again.decision


# ----------------------------------------------------------------------------- the CLI says the same


def test_cli_replay_of_an_all_null_log_says_undecided_and_why(
    null_log, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "null.json"
    save_episode(null_log, path)
    assert main(["replay", str(path)]) == 0
    out = capsys.readouterr().out
    final = next(line for line in out.splitlines() if line.startswith("final:"))
    assert "undecided: most probable" in final and "no observation in any of the 8 steps" in final
    assert "decoded" not in out
    low = tmp_path / "low.json"
    low.write_text('{"threshold": 0.3}')
    assert main(["replay", str(path), "--decoder", str(low), "--quiet"]) == 0  # settable: 1/3 is above 0.3
    assert capsys.readouterr().out.startswith("final: decoded ")


def test_cli_replay_run_and_library_use_the_same_words(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.json"
    assert main(["run", "--policy", "random", "--steps", "3", "--seed", "2", "--estimator", "ekf", "--quiet",
                 "--out", str(out)]) == 0  # fmt: skip
    run_line = capsys.readouterr().out.splitlines()[0]
    assert main(["replay", str(out), "--estimator", "ekf", "--quiet"]) == 0
    replay_line = capsys.readouterr().out.splitlines()[0]
    verdict = replay(load_episode(out), "ekf").verdict.describe()
    assert run_line.startswith(f"final: {verdict};") and replay_line.startswith(f"final: {verdict};")


def forty_classes() -> dict:
    """A valid 40-class codebook: ellipses through a shared top point, 8 widths x 5 heights."""
    classes = {}
    for i, (a_y, a_z) in enumerate((a, b) for a in np.linspace(0.35, 1.0, 8) for b in np.linspace(0.4, 0.9, 5)):
        pts = [[0.0, 0.0, 1.0]]
        for j in range(1, 6):
            p = math.radians(60 * j)
            pts.append([0.0, round(a_y * math.sin(p), 4), round(1.0 - a_z + a_z * math.cos(p), 4)])
        classes[f"e{i:02d}"] = pts
    return {"format": "fgmc-codebook/1", "name": "forty", "units": "m", "classes": classes}


def test_a_forty_class_run_is_not_called_decoded_at_a_low_probability(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cb = tmp_path / "forty.json"
    cb.write_text(json.dumps(forty_classes()))
    assert main(["run", "--codebook", str(cb), "--policy", "stay", "--steps", "2", "--quiet"]) == 0
    line = capsys.readouterr().out.strip()
    p_map = float(line.split("P = ")[1].split(",")[0])
    assert p_map < 0.95 and line.startswith("final: undecided: most probable ")
