"""Closed loop (fgmc run): replay reproduces the run exactly, paired noise across policies,
reproducibility, the CLI table and its bad-input exits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.formats.episode import episode_to_dict, load_episode, save_episode
from fg_motioncomm.models import sender_displacement, transition
from fg_motioncomm.planners import POLICIES, BeliefMDP, DPWParams, make_policy
from fg_motioncomm.running.closed_loop import run_closed_loop, seed_sequence
from fg_motioncomm.running.model_world import ModelWorld
from fg_motioncomm.running.replay import replay

CB = paper_codebook()
W = np.asarray(CB.waypoints)
STEPS = 10


@pytest.fixture(scope="module")
def mdp() -> BeliefMDP:
    return BeliefMDP(MultiHypothesisEKF(W))


@pytest.fixture(scope="module")
def runs(mdp: BeliefMDP) -> dict:
    """One 10-step episode per policy, all on the same seed (class tilted)."""
    return {
        name: run_closed_loop(
            CB, ModelWorld(W, 2), make_policy(name, mdp), steps=STEPS, seed=7, true_class="tilted", estimator="ekf"
        )
        for name in POLICIES
    }


def same_beliefs(a, b) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x.mean, y.mean) and np.array_equal(x.cov, y.cov)
        and np.array_equal(x.log_weights, y.log_weights) and x.k == y.k
        for x, y in zip(a, b, strict=True)
    )  # fmt: skip


@pytest.mark.parametrize("name", POLICIES)
def test_replay_of_the_log_reproduces_the_run(name: str, runs: dict, tmp_path: Path) -> None:
    res = runs[name]
    path = tmp_path / "episode.json"
    save_episode(res.log, path)
    log = load_episode(path)
    assert log.prior is None and len(log.init_observations) == CB.n + 1
    assert log.K == STEPS and log.truth_class == "tilted" and log.truth_states.shape == (STEPS + 1, 9)
    assert same_beliefs(replay(log, "ekf").beliefs, res.beliefs)
    assert [s.k for s in res.steps] == list(range(1, STEPS + 1))
    assert res.policy == name and res.estimator == "ekf"


def test_policies_share_start_class_and_noise(runs: dict) -> None:
    """Same seed -> same initialisation observations and start, and the same process noise at every step."""
    logs = {n: r.log for n, r in runs.items()}
    ref = logs["mcts"]
    for log in logs.values():
        assert [None if z is None else z.tolist() for z in log.init_observations] == [
            None if z is None else z.tolist() for z in ref.init_observations
        ]
        np.testing.assert_array_equal(log.truth_states[0], ref.truth_states[0])

    def noise(log) -> np.ndarray:  # realised (t, x) process noise per step
        S = log.truth_states
        return np.array([
            S[k + 1, 3:9] - transition(S[k], log.controls[k], sender_displacement(W, k)[2])[3:9] for k in range(log.K)
        ])  # fmt: skip

    for log in logs.values():
        np.testing.assert_allclose(noise(log), noise(ref), atol=1e-12)
    assert not np.array_equal(logs["random"].controls, logs["stay"].controls)


def test_same_seed_same_episode(mdp: BeliefMDP, runs: dict) -> None:
    again = run_closed_loop(
        CB, ModelWorld(W, 2), make_policy("mcts", mdp), steps=STEPS, seed=7, true_class="tilted", estimator="ekf"
    )
    assert episode_to_dict(again.log) == episode_to_dict(runs["mcts"].log)
    assert same_beliefs(again.beliefs, runs["mcts"].beliefs)
    other = run_closed_loop(CB, ModelWorld(W, 2), make_policy("mcts", mdp), steps=3, seed=8)
    assert other.log.truth_class is None and other.log.truth_states is None
    assert not np.array_equal(other.log.controls, runs["mcts"].log.controls[:3])


def test_plan_info_per_step(runs: dict) -> None:
    mcts = runs["mcts"]
    assert all(s.plan.iterations == DPWParams().iterations and s.plan.tree_size > 1 for s in mcts.steps)
    assert np.all(mcts.plan_seconds > 0) and 0.0 <= mcts.no_observation_share <= 1.0
    assert all(s.plan.generative_calls == 350 for s in runs["greedy"].steps)
    assert all(np.all(s.u == 0.0) for s in runs["stay"].steps)


def test_callbacks_and_bad_steps(mdp: BeliefMDP) -> None:
    seen: list = []
    run_closed_loop(
        CB, ModelWorld(W, 0), make_policy("random", mdp), steps=2, seed=1,
        on_init=lambda b: seen.append(b.k), on_step=lambda r: seen.append(r.k),
    )  # fmt: skip
    assert seen == [0, 1, 2]
    from fg_motioncomm.errors import InputError

    with pytest.raises(InputError, match="steps: must be at least 1"):
        run_closed_loop(CB, ModelWorld(W, 0), make_policy("stay", mdp), steps=0)


def test_seed_sequence_children_are_stable() -> None:
    a = seed_sequence(5, 0, 3)
    assert a.spawn_key == (0, 3) and seed_sequence(5, 0, 3).generate_state(4).tolist() == a.generate_state(4).tolist()
    parent = np.random.SeedSequence(5, spawn_key=(2,))
    assert seed_sequence(parent, 1).spawn_key == (2, 1)


def test_cli_run_writes_a_replayable_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.json"
    argv = ["run", "--policy", "greedy", "--class", "narrow", "--steps", "4", "--seed", "3", "--out", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    rows = [line for line in text.splitlines() if line[:3].strip().isdigit()]
    assert [int(r[:3]) for r in rows] == list(range(5))
    assert "P(narrow)" in text and "plan ms" in text
    assert f"wrote {out}" in text
    log = load_episode(out)
    assert log.K == 4 and log.truth_class == "narrow"
    # the CLI run and the library run on the same seed are the same episode
    lib = run_closed_loop(
        CB, ModelWorld(W, 1), make_policy("greedy", BeliefMDP(MultiHypothesisEKF(W))), steps=4, seed=3,
        true_class="narrow",
    )  # fmt: skip
    assert episode_to_dict(lib.log) == episode_to_dict(log)
    assert f"final: {lib.verdict.describe()};" in text  # the library's verdict, word for word
    assert "sent: narrow" in lib.verdict.describe()
    assert main(["replay", str(out), "--out", str(tmp_path / "trace.json")]) == 0


def test_cli_run_quiet_and_mcts_budget(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--policy", "mcts", "--steps", "2", "--planner", "iterations=64", "--quiet"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("final:")


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--steps", "0"], "--steps"),
        (["--class", "square"], "--class"),
        (["--estimator", "oracle"], "--estimator"),
        (["--planner", "iterations=0"], "--planner: iterations=0: iterations"),
        (["--planner", "max_time_s=-1"], "max_time_s"),
        (["--codebook", "/nonexistent/codebook.json"], "codebook"),
    ],
)
def test_cli_run_refuses_bad_input(args, needle, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "never.json"
    assert main(["run", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not out.exists()
