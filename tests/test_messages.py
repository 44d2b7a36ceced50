"""Messages (issue 15): symbol streams, the boundary collapse, text <-> symbols, channel metrics, design."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.cli.main import main
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.decoder import DEFAULT_DECODER
from fg_motioncomm.estimators.settings import MessageSettings
from fg_motioncomm.formats.codebook import Codebook, load_codebook
from fg_motioncomm.formats.episode import Schedule, episode_from_dict, episode_to_dict, load_episode
from fg_motioncomm.formats.text_code import text_from_symbols, text_to_symbols
from fg_motioncomm.metrics import channel_metrics
from fg_motioncomm.models import message_via
from fg_motioncomm.running.boundary import collapse_modes, lookback_prior, next_symbol_prior, symbol_events
from fg_motioncomm.running.message import message_episode, parse_message, replay_message, run_message
from fg_motioncomm.running.world import make_world
from fg_motioncomm.scenario import paper_Q

NO_LOOKBACK = DEFAULT_DECODER.replace(message=MessageSettings(lookback=False))

#: Two classes of 4 waypoints (n = 3), written out so that expected paths need no code under test.
W2 = np.array(
    [
        [[0, 0, 0], [0, 1, 0], [0, 1, 1], [0, 0, 2]],
        [[0, 0, 0], [0, -1, 0], [0, -1, -1], [0, 0, -2]],
    ],
    dtype=float,
)


def test_message_via_crosses_the_shared_waypoint_between_symbols() -> None:
    msg, S = (0, 1), 6  # R = 2 executions of n = 3 steps
    via = [message_via(W2, msg, S, k) for k in range(12)]
    assert [p.tolist() for p in via[0]] == [[0, 0, 0], [0, 1, 0]]
    assert [p.tolist() for p in via[3]] == [[0, 0, 2], [0, 0, 0], [0, 1, 0]]  # repeated execution, through w[0]
    assert [p.tolist() for p in via[6]] == [[0, 0, 2], [0, 0, 0], [0, -1, 0]]  # symbol boundary: class 0 -> class 1
    assert [p.tolist() for p in via[11]] == [[0, -1, -1], [0, 0, -2]]
    with pytest.raises(ValueError, match="outside the message"):
        message_via(W2, msg, S, 12)


def test_a_one_symbol_message_is_the_single_class_episode_bit_for_bit() -> None:
    from fg_motioncomm.running.closed_loop import run_episode

    cb = load_codebook("paper")
    a = message_episode(cb, (1,), estimator="ekf", executions_per_symbol=2, seed=4, hold_action=False)
    b = run_episode(cb, "narrow", estimator="ekf", steps=10, seed=4)  # the default start is a message's too
    assert len(a.beliefs) == len(b.beliefs) == 11
    for x, y in zip(a.beliefs, b.beliefs, strict=True):
        assert np.array_equal(x.mean, y.mean) and np.array_equal(x.log_weights, y.log_weights)
    assert np.array_equal(a.log.controls, b.log.controls)


def _belief(means: list[list[float]], var: float, weights: list[float], classes: list[int]) -> GaussianMixtureBelief:
    mean = np.array(means, dtype=float)
    cov = np.tile(np.eye(9) * var, (len(means), 1, 1))
    return GaussianMixtureBelief(mean, cov, np.log(np.array(weights)), 3, np.array(classes), 2)


def test_collapse_shifts_every_sender_to_the_shared_waypoint_and_moment_matches() -> None:
    # class 0 ends at (0, 0, 2), class 1 at (0, 0, -2); both senders 0.1 m above their class's end
    pose_a = [0.0, 0.0, 0.1, -4.0, 0.0, 0.0]
    pose_b = [0.0, 0.0, 0.1, -4.0, 0.2, 0.0]
    b = _belief([pose_a + [0, 0, 2.1], pose_b + [0, 0, -1.9]], 1.0, [0.25, 0.75], [0, 1])
    mean, cov, lw = collapse_modes(b, W2)
    assert mean.shape == (1, 9)
    # by hand: y of the receiver 0.25 * 0 + 0.75 * 0.2 = 0.15; senders both at (0, 0, 0.1)
    assert mean[0, 4] == pytest.approx(0.15)
    assert mean[0, 6:9] == pytest.approx([0.0, 0.0, 0.1])
    # variance of y: 1 + 0.25 * 0.15^2 + 0.75 * 0.05^2 = 1.0075
    assert cov[0, 4, 4] == pytest.approx(1.0075)
    assert cov[0, 8, 8] == pytest.approx(1.0)
    assert np.exp(lw) == pytest.approx([1.0])


def test_collapse_keeps_poses_that_differ_and_drops_negligible_ones() -> None:
    near = [0.0, 0.0, 0.0, -4.0, 0.0, 0.0]
    far = [0.0, 0.0, 0.0, -4.0, 30.0, 0.0]  # 30 sigma away
    b = _belief([near + [0, 0, 2], far + [0, 0, -2]], 1.0, [0.6, 0.4], [0, 1])
    mean, _, lw = collapse_modes(b, W2, max_modes=2)
    assert mean.shape == (2, 9) and np.exp(lw) == pytest.approx([0.6, 0.4])
    assert collapse_modes(b, W2, max_modes=1)[0].shape == (1, 9)
    tiny = _belief([near + [0, 0, 2], far + [0, 0, -2]], 1.0, [1 - 1e-6, 1e-6], [0, 1])
    assert collapse_modes(tiny, W2, max_modes=2)[0].shape == (1, 9)


def test_the_next_prior_gives_every_mode_every_class_at_k_0() -> None:
    near = [0.0, 0.0, 0.0, -4.0, 0.0, 0.0]
    far = [0.0, 0.0, 0.0, -4.0, 30.0, 0.0]
    b = _belief([near + [0, 0, 2], far + [0, 0, -2]], 1.0, [0.6, 0.4], [0, 1])
    p = next_symbol_prior(b, W2, max_modes=2)
    assert p.k == 0 and p.n_hypotheses == 4
    assert p.classes.tolist() == [0, 1, 0, 1]
    assert np.exp(p.log_weights) == pytest.approx([0.3, 0.3, 0.2, 0.2])
    assert p.weights == pytest.approx([0.5, 0.5])


def test_after_an_erasure_each_class_keeps_its_own_pose_mode_labelled_by_it() -> None:
    pose = [0.0, 0.0, 0.0, -4.0, 0.0, 0.0]
    b = _belief([pose + [0, 0, 2], pose + [0, 0, -2]], 1.0, [0.6, 0.4], [0, 1])  # one pose after the shift
    assert collapse_modes(b, W2)[0].shape == (1, 9)  # the plain boundary merges them ...
    prior, labels, _ = lookback_prior(b, W2, np.zeros((2, 0, 2)), erased=True)
    assert prior.n_hypotheses == 4  # ... an erasure keeps the classes' modes apart
    assert labels.tolist() == [[[1.0, 0.0]], [[0.0, 1.0]]]  # heaviest mode first, labelled by its class
    assert np.exp(prior.log_weights) == pytest.approx([0.3, 0.3, 0.2, 0.2])


def test_modes_merge_only_when_they_agree_on_the_open_symbols_and_average_their_labels() -> None:
    pose = [0.0, 0.0, 0.0, -4.0, 0.0, 0.0]
    b = _belief([pose + [0, 0, 2], pose + [0, 0, -2]], 1.0, [0.6, 0.4], [0, 1])
    agree = np.array([[[0.9, 0.1]], [[0.7, 0.3]]])
    prior, labels, _ = lookback_prior(b, W2, agree, erased=False)
    assert prior.n_hypotheses == 2
    assert labels[0, 0] == pytest.approx([0.6 * 0.9 + 0.4 * 0.7, 0.6 * 0.1 + 0.4 * 0.3])  # 0.82, 0.18
    disagree = np.array([[[0.9, 0.1]], [[0.3, 0.7]]])
    prior, labels, _ = lookback_prior(b, W2, disagree, erased=False)
    assert prior.n_hypotheses == 4 and labels[:, 0].tolist() == disagree[:, 0].tolist()


@pytest.mark.parametrize("msg", [(1, 2, 0), (0, 1, 2), (2, 0, 1)])
def test_an_erased_symbol_is_decided_later_by_the_views_after_it(msg: tuple[int, int, int]) -> None:
    """Symbol 1 is flown unseen (every view lost) from a flat prior: only the later views can name it.

    The stationary execution flew symbol 1's class, so each class's start pose fits it; once the
    views of symbol 2 pin the pose, the class whose pose they confirm is symbol 1's.
    """
    for seed in range(3):
        log, flat = _blind_first_symbol(msg, seed)
        assert flat.weights.max() < 0.8
        plain, *_ = replay_message(log, "ekf", decoder=NO_LOOKBACK, prior=flat)
        assert plain[0].decision is None  # unseen, and an erasure is final
        symbols, *_ = replay_message(log, "ekf", prior=flat)
        first = symbols[0]
        assert first.decision is not None and first.decision.class_index == msg[0]
        assert first.decision.step > first.steps  # decided after its end
        assert np.array_equal(first.posterior, plain[0].posterior)  # its own end is unchanged
        events = symbol_events(symbols)  # reported as an erasure first, then decided
        assert events[0].index == 0 and events[0].decision is None
        assert [e.index for e in events].count(0) == 2


@pytest.mark.parametrize("estimator", ["ekf", "isam2"])
def test_later_symbols_decode_when_the_world_is_nearly_noise_free(estimator: str) -> None:
    """With 1 % of the paper's noise the sent classes are plain; a wrong shift at the boundary would show."""
    cb = load_codebook("paper")
    msg = (0, 2, 1, 1, 0)
    Q = paper_Q() * 0.01
    w = make_world("model", cb, msg[0], Q=Q, message=msg, steps_per_symbol=2 * cb.n)
    r = run_message(cb, w, "stay", msg, executions_per_symbol=2, estimator=estimator, seed=1, Q=Q)
    assert r.decoded[1:] == list(msg[1:])
    assert len(r.log.controls) == 5 * 2 * cb.n


def test_replay_of_a_message_log_reproduces_the_per_symbol_decisions(tmp_path: Path) -> None:
    from fg_motioncomm.formats.episode import save_episode
    from fg_motioncomm.running.replay import replay

    cb = load_codebook("paper")
    r = message_episode(cb, (0, 1, 2), executions_per_symbol=2, seed=2)
    save_episode(r.log, tmp_path / "m.json")
    log = load_episode(tmp_path / "m.json")
    held = tuple(i for i, rec in enumerate(r.steps) if rec.plan.hold)  # holding by choice, the default
    assert log.schedule == Schedule(2, 3, held=held) and log.truth_message == ("wide", "narrow", "tilted")
    rr = replay(log)
    assert [s.decision for s in rr.symbols] == [s.decision for s in r.symbols]
    for a, b in zip(rr.symbols, r.symbols, strict=True):
        assert np.array_equal(a.posterior, b.posterior)


def _log_dict() -> dict:
    cb = load_codebook("paper")
    r = message_episode(cb, (0, 1), estimator="ekf", seed=0, policy="stay")
    return episode_to_dict(r.log)


def test_message_keys_are_optional_and_checked() -> None:
    d = _log_dict()
    assert d["schedule"] == {"executions_per_symbol": 1, "symbols": 2}
    assert d["truth"]["message"] == ["wide", "narrow"]
    old = json.loads(json.dumps(d))
    del old["schedule"], old["truth"]["message"]
    assert episode_from_dict(old).schedule is None  # a log without them is a single-class log
    cases = [
        (lambda x: x.pop("schedule"), "truth.message: given without a schedule"),
        (lambda x: x["truth"].__setitem__("message", ["wide", "square"]), "truth.message[1]: 'square' is not a class"),
        (lambda x: x["truth"].__setitem__("message", ["wide"]), "truth.message: expected 2 classes"),
        (lambda x: x["schedule"].__setitem__("symbols", 1), "steps: 10 steps are more than the schedule's 1 symbols"),
        (lambda x: x["schedule"].__setitem__("symbols", 0), "schedule.symbols: expected a positive integer, got 0"),
        (lambda x: x["schedule"].__setitem__("speed", 1), "schedule"),
        (lambda x: x["truth"].__setitem__("class", "narrow"), "truth.class: 'narrow' is not the message's first"),
    ]
    for change, message in cases:
        bad = json.loads(json.dumps(d))
        change(bad)
        with pytest.raises(InputError, match=re.escape(message)):
            episode_from_dict(bad)


def test_text_goes_out_in_base_C_most_significant_digit_first() -> None:
    # 'H' = 72 = 2 * 27 + 2 * 9, 'I' = 73 = 72 + 1; six base-3 digits per byte (3^5 = 243 < 256 <= 729)
    assert text_to_symbols("HI", 3) == (0, 0, 2, 2, 0, 0, 0, 0, 2, 2, 0, 1)
    assert text_to_symbols("HI", 16) == (4, 8, 4, 9)
    assert text_from_symbols([4, 8, 4, 9], 16) == "HI"
    assert text_from_symbols([4, None, 4, 9], 16) == "\ufffdI"
    assert text_from_symbols(list(text_to_symbols("né", 8)), 8) == "né"
    with pytest.raises(InputError, match="text: expected a non-empty text"):
        text_to_symbols("", 3)


def test_parse_message_names_the_entry_at_fault() -> None:
    cb = load_codebook("paper")
    assert parse_message("wide, tilted,wide", cb) == (0, 2, 0)
    with pytest.raises(InputError, match=r"message: 'square' \(entry 1\) is not a class of codebook"):
        parse_message("wide,square", cb)
    with pytest.raises(InputError, match="message: entry 1 of 'wide,,narrow' is empty"):
        parse_message("wide,,narrow", cb)


def test_channel_metrics_count_by_hand() -> None:
    sent = [[0, 1, 2], [3, 3, 0]]
    decided = [[0, 1, -1], [3, 2, 0]]  # 4 right, 1 wrong, 1 erased
    steps = [[4, 2, np.nan], [1, 3, 2]]
    ch = channel_metrics(sent, decided, steps, sender_steps=30, n_classes=4)
    assert (ch["symbols"], ch["symbols_correct"]) == (6, 4)
    assert ch["symbol_error_rate"] == pytest.approx(1 / 6)
    assert ch["erasure_rate"] == pytest.approx(1 / 6)
    assert ch["bits_per_minute"] == pytest.approx(4 * 2 / (30 * 7 / 60))  # 2.29 bits per minute
    pos = ch["by_position"]
    assert pos[0]["steps_median_decided"] == 2.5 and pos[2]["steps_median_decided"] == 2.0
    assert pos[2]["steps_median"] is None and pos[2]["erasures"] == 1  # half erased: never
    assert pos[1]["wrong"] == 1


def test_a_message_experiment_summary_has_the_channel(tmp_path: Path) -> None:
    from fg_motioncomm.reporting.summary import summarise_run
    from fg_motioncomm.running.experiment import ExperimentConfig, run_experiment

    cb = load_codebook("paper")
    cfg = ExperimentConfig(cb, 3, ("stay",), ("ekf",), steps=2 * cb.n, message_length=2)
    run_experiment(cfg, tmp_path / "e", workers=1)
    s = summarise_run(tmp_path / "e")
    ch = s["arms"][0]["channel"]
    assert ch["symbols"] == 6 and ch["sender_steps"] == 30
    assert len(s["arms"][0]["steps"]) == cb.n + 1  # the per-step metrics are the first symbol's
    records = [json.loads(line) for line in (tmp_path / "e" / "results.jsonl").read_text().splitlines()]
    assert [r["message"][0] for r in sorted(records, key=lambda r: r["episode"])] == ["wide", "narrow", "tilted"]
    with pytest.raises(InputError, match="steps: a message run has L R n = 10 steps"):
        ExperimentConfig(cb, 3, ("stay",), ("ekf",), steps=30, message_length=2)


def _no_start(*args: object, **kwargs: object) -> None:
    raise InputError("init_observations: no class fits")


def test_a_message_episode_that_cannot_start_counts_as_sent_and_erased(tmp_path: Path) -> None:
    from fg_motioncomm.reporting.summary import build_summary
    from fg_motioncomm.running.experiment import ExperimentConfig, run_arm_episode, run_experiment

    cb = load_codebook("paper")
    cfg = ExperimentConfig(cb, 3, ("stay",), ("ekf",), steps=2 * cb.n, message_length=2)
    run_experiment(cfg, tmp_path / "e", workers=1)
    config = json.loads((tmp_path / "e" / "experiment.json").read_text())
    records = [json.loads(line) for line in (tmp_path / "e" / "results.jsonl").read_text().splitlines()]
    kept = [r for r in records if r["episode"] != 2]
    lost = next(r for r in records if r["episode"] == 2)
    job = next(j for j in cfg.jobs() if j.episode == 2)
    with pytest.MonkeyPatch.context() as mp:  # the worker's record of an initialisation that fails
        mp.setattr("fg_motioncomm.running.message.message_episode", _no_start)
        failed = run_arm_episode(job)["record"]
    assert failed["error"] == "init_observations: no class fits" and failed["message"] == lost["message"]
    right_kept = sum(s["decided"] == s["class"] for r in kept for s in r["symbols"])
    erased_kept = sum(s["decided"] is None for r in kept for s in r["symbols"])
    ch = build_summary(config, [*kept, failed])["arms"][0]["channel"]
    # the failed episode's 2 symbols were flown (10 steps) and nothing was decoded
    assert ch["symbols"] == 6 and ch["sender_steps"] == 30 and ch["episodes_failed"] == 1
    assert ch["symbols_correct"] == right_kept
    assert ch["erasure_rate"] == pytest.approx((erased_kept + 2) / 6)
    assert build_summary(config, records)["arms"][0]["channel"]["episodes_failed"] == 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--message", "wide,square"], "--message: 'square' (entry 1) is not a class"),
        (["run", "--message", "wide", "--steps", "5"], "--steps: does not apply with --message"),
        (["run", "--message", "wide", "--class", "wide"], "--class: does not apply with --message"),
        (["run", "--planner", "hold=true"], "--planner: hold: applies to a message (--message of fgmc run"),
        (["experiment", "--planner", "hold=true", "--out", "{tmp}/e"], "hold: applies to a message (--message-"),
        (["run", "--planner", "hold_action=true"], "--planner: hold_action: applies to a message (--message of"),
        (["experiment", "--planner", "hold_action=true", "--out", "{tmp}/e"], "hold_action: applies to a message"),
        (["send", "A", "--planner", "hold=true,hold_action=true", "--out", "{tmp}/x.json"], "the receiver already"),
        (["send", "A", "--policy", "random", "--planner", "hold_action=true", "--out", "{tmp}/x.json"], "only the"),
        (
            ["experiment", "--message-length", "2", "--policies", "stay", "--planner", "hold_action=true", "--out",
             "{tmp}/e"],
            "--planner: hold_action: only the searches (mcts, greedy) choose to hold; the policy is stay",
        ),
        (["send", "", "--out", "{tmp}/x.json"], "text: expected a non-empty text"),
        (["send", "A", "--executions-per-symbol", "0", "--out", "{tmp}/x.json"], "--executions-per-symbol: must be"),
        (["send", "A", "--code-rate", "1/0", "--out", "{tmp}/x.json"], "--code-rate: expected a number in [1/8, 1]"),
        (["send", "A", "--code-rate", "1.5", "--out", "{tmp}/x.json"], "--code-rate: expected a number in [1/8, 1]"),
        (["send", "A", "--code-rate", "nan", "--out", "{tmp}/x.json"], "--code-rate: expected a number in [1/8, 1]"),
        (["send", "A", "--code-rate", "1/", "--out", "{tmp}/x.json"], "--code-rate: expected a number in [1/8, 1]"),
        (["send", "A", "--code-rate", "1/9", "--out", "{tmp}/x.json"], "--code-rate: expected a number in [1/8, 1]"),
        (["experiment", "--message-length", "2", "--steps", "9", "--out", "{tmp}/e"], "--steps: does not apply"),
        (["experiment", "--message-length", "0", "--out", "{tmp}/e"], "--message-length: must be at least 1"),
        (["codebook", "design", "--classes", "1", "--waypoints", "5", "--out", "{tmp}/c.json"], "--classes: must be"),
    ],
)
def test_bad_message_input_is_one_line_and_writes_nothing(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_send_then_replay_prints_the_same_symbols(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "send.json"
    argv = ["send", "A", "--codebook", "separable", "--estimator", "ekf", "--policy", "stay", "--quiet"]
    assert main(argv + ["--out", str(log)]) == 0
    sent = capsys.readouterr().out
    assert "text 'A': 1 bytes (65)" in sent and "decoded text:" in sent
    assert main(["replay", str(log), "--estimator", "ekf"]) == 0  # --quiet would keep only the decoded lists
    replayed = capsys.readouterr().out
    symbol_lines = [line for line in sent.splitlines() if line.startswith(("symbol ", "decoded: "))]
    assert symbol_lines and symbol_lines == [
        line for line in replayed.splitlines() if line.startswith(("symbol ", "decoded: "))
    ]
    # the text is coded by default and the log says so: the replay decodes the same blocks and text
    assert json.loads(log.read_text())["schedule"]["code_rate"] == pytest.approx(1 / 3)
    blocks = [line for line in sent.splitlines() if line.startswith(("block ", "decoded text: "))]
    assert len(blocks) == 2 and blocks == [
        line for line in replayed.splitlines() if line.startswith(("block ", "decoded text: "))
    ]


@pytest.mark.parametrize(
    ("given", "rate"), [(None, 1 / 3), ("1/3", 1 / 3), (" 1 ", 1.0), ("2/3", 2 / 3), ("0.25", 0.25)]
)
def test_code_rate_accepts_numbers_and_fractions(given: str | None, rate: float) -> None:
    import argparse

    from fg_motioncomm.cli.send_cmd import code_rate_from

    assert code_rate_from(argparse.Namespace(code_rate=given)) == pytest.approx(rate, rel=1e-15)


def test_replay_of_a_coded_log_cut_short_decodes_what_it_has(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Symbols the log stops before count as uniform: the block may still be decided from the others."""
    designed = Path(__file__).resolve().parents[1] / "examples" / "codebooks" / "designed-C4-N5.json"
    log = tmp_path / "a.json"
    argv = ["send", "A", "--codebook", str(designed), "--estimator", "ekf", "--policy", "stay", "--quiet"]
    assert main(argv + ["--out", str(log)]) == 0
    capsys.readouterr()
    d = json.loads(log.read_text())
    d["steps"], d["truth"]["states"] = d["steps"][:30], d["truth"]["states"][:31]  # 7 of 12 symbols and 2 steps
    log.write_text(json.dumps(d))
    assert main(["replay", str(log), "--estimator", "ekf"]) == 0
    out = capsys.readouterr().out
    assert "the log stops after 30 of 48 steps: symbols 8-12" in out
    block = re.search(r"^block 1 of 1 \(12 symbols\): (.*)$", out, re.M)
    assert block is not None and ("b'A' (P = " in block.group(1) or "erased" in block.group(1))
    assert "decoded text: 'A' (right;" in out or "decoded text: '\ufffd'" in out


def test_send_holds_by_choice_by_default_with_a_search(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``scenario.MESSAGE_HOLD_ACTION``: mcts may hold (and holds once a symbol is decided); hold_action=false moves."""
    designed = Path(__file__).resolve().parents[1] / "examples" / "codebooks" / "designed-C4-N5.json"
    argv = ["send", "A", "--codebook", str(designed), "--estimator", "ekf", "--quiet"]
    assert main(argv + ["--planner", "iterations=50", "--out", str(tmp_path / "a.json")]) == 0
    assert "policy mcts (holding by choice), decoder default (ekf)" in capsys.readouterr().out
    held = json.loads((tmp_path / "a.json").read_text())["schedule"].get("held", [])
    assert len(held) > 0
    assert main(argv + ["--planner", "iterations=50,hold_action=false", "--out", str(tmp_path / "b.json")]) == 0
    assert "policy mcts, decoder default (ekf)" in capsys.readouterr().out
    assert "held" not in json.loads((tmp_path / "b.json").read_text())["schedule"]
    assert main(argv + ["--policy", "random"]) == 0  # no search: moving, and no complaint about hold_action
    assert "policy random, decoder default (ekf)" in capsys.readouterr().out


def test_run_message_and_experiment_hold_by_choice_by_default_with_a_search(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same default for ``run --message`` and ``experiment --message-length`` (since 2026-12-24)
    and the library: on with mcts or greedy, off with ``--hold``, with random and stay alone, for a
    policy object, and for a single-class experiment."""
    from fg_motioncomm.running.experiment import ExperimentConfig
    from fg_motioncomm.running.receiver import default_hold_action

    designed = Path(__file__).resolve().parents[1] / "examples" / "codebooks" / "designed-C4-N5.json"
    argv = ["run", "--message", "s1,s2", "--codebook", str(designed), "--estimator", "ekf", "--quiet"]
    assert main(argv + ["--planner", "iterations=50", "--out", str(tmp_path / "a.json")]) == 0
    assert "(holding by choice)" in capsys.readouterr().out
    assert len(json.loads((tmp_path / "a.json").read_text())["schedule"].get("held", [])) > 0
    assert main(argv + ["--planner", "hold=true", "--out", str(tmp_path / "b.json")]) == 0  # no clash with the default
    assert json.loads((tmp_path / "b.json").read_text())["schedule"].get("hold") is True
    cb = load_codebook(designed)
    config = {"codebook": cb, "episodes": 1, "estimators": ("ekf",)}
    message = {"message_length": 2, "steps": 2 * cb.n}
    assert ExperimentConfig(policies=("mcts",), **message, **config).hold_action is True
    assert ExperimentConfig(policies=("greedy", "random"), **message, **config).hold_action is True
    assert ExperimentConfig(policies=("random", "stay"), **message, **config).hold_action is False
    assert ExperimentConfig(policies=("mcts",), hold=True, **message, **config).hold_action is False
    assert ExperimentConfig(policies=("mcts",), **config).hold_action is False
    from fg_motioncomm.running.experiment import search_iterations

    jobs = {j.policy: j for j in ExperimentConfig(policies=("mcts", "stay"), **message, **config).jobs()}
    assert jobs["mcts"].hold_action and not jobs["stay"].hold_action  # the baselines only move
    from fg_motioncomm.planners import HOLD_ITERATIONS

    assert search_iterations(jobs["mcts"]) == HOLD_ITERATIONS and search_iterations(jobs["stay"]) is None
    fixed = ExperimentConfig(policies=("mcts",), iterations=50, **message, **config)
    assert search_iterations(fixed.jobs()[0]) == 50 and "hold_iterations" not in fixed.to_dict()
    assert default_hold_action(False, ("mcts",)) and not default_hold_action(True, ("mcts",))
    assert not default_hold_action(False, (object(),)) and not default_hold_action(False, ("stay",))


def test_send_codes_the_text_by_default_and_decodes_it_block_by_block(capsys: pytest.CaptureFixture[str]) -> None:
    """'A' = 65 on 4 classes: 4 data digits (4^4 = 256), 8 parity at rate 1/3; the block decoded from all 12."""
    designed = Path(__file__).resolve().parents[1] / "examples" / "codebooks" / "designed-C4-N5.json"
    argv = ["send", "A", "--codebook", str(designed), "--estimator", "ekf", "--policy", "stay", "--quiet"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "1 block of 1 byte, 4 base-4 data digits + 8 parity (code rate 4/12) -> 12 symbols" in out
    assert re.search(r"^message: s1,s0,s0,s1(,s[0-3]){8}$", out, re.M), out  # 65 = 1 0 0 1 in base 4, then parity
    assert re.search(r"^block 1 of 1 \(12 symbols\): b'A' \(P = 1\.0000\), decided$", out, re.M), out
    assert "decoded text: 'A' (right" in out
    assert main(argv + ["--code-rate", "1"]) == 0
    out = capsys.readouterr().out
    assert "1 bytes (65), 4 base-4 digits per byte, uncoded -> 4 symbols" in out and "block 1" not in out


def test_send_with_erasures_says_how_many_and_what_to_try(capsys: pytest.CaptureFixture[str]) -> None:
    """The paper codebook's later symbols, flown once to a moving receiver, are mostly erased (docs/messages.md)."""
    argv = ["send", "A", "--estimator", "ekf", "--policy", "random", "--quiet", "--seed", "0", "--code-rate", "1"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    summary = re.search(r"(\d+) symbols: (\d+) right, (\d+) wrong, (\d+) erased", out)
    assert summary is not None
    erased = int(summary.group(4))
    assert erased > 0
    assert f"hint: {erased} of 6 symbols erased" in out and "--executions-per-symbol 2 or more" in out
    assert main(argv + ["--executions-per-symbol", "2"]) == 0
    out = capsys.readouterr().out
    summary = re.search(r"(\d+) erased", out)
    assert summary is not None
    assert ("hint:" in out) == (int(summary.group(1)) > 0)


def _blind_first_symbol(msg: tuple[int, ...], seed: int):
    """A 1 %-noise message log whose first symbol is flown unseen, and a flat prior for it."""
    import dataclasses

    from fg_motioncomm.estimators.init import initialise_belief
    from fg_motioncomm.scenario import INIT_SIGMA

    cb = load_codebook("paper")
    Q = paper_Q() * 0.01
    w = make_world("model", cb, msg[0], Q=Q, message=msg, steps_per_symbol=cb.n)
    r = run_message(cb, w, "stay", msg, estimator="ekf", seed=seed, Q=Q)
    blind = tuple(None if k < cb.n else z for k, z in enumerate(r.log.observations))
    log = dataclasses.replace(r.log, observations=blind)
    W = np.asarray(cb.waypoints)
    return log, initialise_belief(W, log.init_observations, log.camera, log.R, log.Q, sigma=INIT_SIGMA)


def test_a_symbol_is_decided_at_its_end_not_at_a_crossing_its_views_overturn() -> None:
    """A prior confidently wrong about symbol 1 crosses the threshold at step 0; its views overturn it.

    Decided at the first crossing, symbol 1 would be the prior's wrong class (P = 0.99 at step 0).
    Decided at its end, it is the class flown, since the first step of its final run above the
    threshold (read off the beliefs step by step), as :attr:`Receiver.decision` decides one class.
    """
    from fg_motioncomm.estimators.init import initialise_belief

    cb = load_codebook("paper")
    msg, wrong = (0, 2), 1  # wide sent, narrow believed (the look-alike pair)
    Q = paper_Q() * 0.01
    for seed in range(4):
        w = make_world("model", cb, msg[0], Q=Q, message=msg, steps_per_symbol=cb.n)
        log = run_message(cb, w, "random", msg, estimator="ekf", seed=seed, Q=Q).log
        b = initialise_belief(np.asarray(cb.waypoints), log.init_observations, log.camera, log.R, log.Q)
        share = np.where(b.classes == wrong, 0.99, 0.01) / np.bincount(b.classes, minlength=cb.M)[b.classes]
        prior = GaussianMixtureBelief(b.mean, b.cov, np.log(share), 0, b.classes, b.n_classes)
        assert prior.weights[wrong] > 0.95  # the prior alone crosses the threshold, for the wrong class
        symbols, beliefs, *_ = replay_message(log, "ekf", decoder=NO_LOOKBACK, prior=prior)
        first = symbols[0]
        assert first.decision is not None and first.decision.class_index == msg[0]
        p_sent = np.array([beliefs[k].weights[msg[0]] for k in range(cb.n + 1)])
        since = first.decision.step
        assert since >= 1 and np.all(p_sent[since:] > 0.95) and not p_sent[since - 1] > 0.95
        assert first.decision.probability == pytest.approx(p_sent[-1])


def test_symbol_events_are_the_order_in_which_the_receiver_reported() -> None:
    """What ``fgmc replay`` prints (``symbol_events``) is what ``fgmc send`` printed step by step."""
    from fg_motioncomm.running.receiver import Receiver

    log, flat = _blind_first_symbol((1, 2, 0, 2), 0)
    rx = Receiver(log.codebook, log.camera, rng=0, symbols=4, policy=None, prior=flat, Q=log.Q, R=log.R,
                         estimator="ekf")  # fmt: skip
    reported = []
    for u, z in zip(log.controls, log.observations, strict=True):  # as run_message reports
        closed, before = len(rx.symbols), [s.decision for s in rx.symbols]
        rx.step(u, z)
        reported += [(j, rx.symbols[j].decision) for j, d in enumerate(before) if rx.symbols[j].decision is not d]
        reported += [(s.index, s.decision) for s in rx.symbols[closed:]]
    assert any(d is not None and d.step > rx.symbols[j].steps for j, d in reported)  # a late decision among them
    assert [(s.index, s.decision) for s in symbol_events(rx.symbols)] == reported


def test_design_is_seeded_valid_and_better_than_its_start() -> None:
    from fg_motioncomm.codebooks.check import check_codebook
    from fg_motioncomm.codebooks.design import design_codebook

    a = design_codebook(4, 4, extent=1.2, seed=3, iterations=40)
    b = design_codebook(4, 4, extent=1.2, seed=3, iterations=40)
    start = design_codebook(4, 4, extent=1.2, seed=3, iterations=0)
    W = np.asarray(a.codebook.waypoints)
    assert np.array_equal(W, np.asarray(b.codebook.waypoints))
    assert isinstance(a.codebook, Codebook) and check_codebook(a.codebook)
    assert np.all(W[:, 0] == 0.0) and np.all(W[..., 0] == 0.0)  # shared first waypoint, one vertical plane
    assert np.max(np.abs(W)) <= 0.6 + 1e-12
    assert a.union_bound < start.union_bound
    make_world("physics", a.codebook, 0, message=(0, 1, 2, 3), steps_per_symbol=3)  # flyable in the physics world


def test_analyze_orders_a_separable_codebook_before_a_look_alike_one() -> None:
    """The proxy must say that the look-alike paper codebook needs more steps than the separable one."""
    from fg_motioncomm.codebooks.design import analyze_codebook

    paper = analyze_codebook(load_codebook("paper"), grid=2)
    separable = analyze_codebook(load_codebook("separable"), grid=2)
    assert separable.nominal_steps < paper.nominal_steps
    assert paper.confusion.sum(axis=1) == pytest.approx(np.ones(3))
    assert math.isfinite(paper.nominal_steps)


def test_a_seed_reproduces_a_message_run_bit_for_bit() -> None:
    cb = load_codebook("paper")
    a, b = (episode_to_dict(message_episode(cb, (2, 0, 1), estimator="ekf", seed=7).log) for _ in range(2))
    assert json.dumps(a) == json.dumps(b)
    c = episode_to_dict(message_episode(cb, (2, 0, 1), estimator="ekf", seed=8).log)
    assert json.dumps(c) != json.dumps(a)


def test_a_log_that_stops_inside_a_symbol_replays_the_partial_symbol() -> None:
    import dataclasses

    from fg_motioncomm.running.replay import replay

    cb = load_codebook("paper")
    r = message_episode(cb, (0, 1, 2), estimator="ekf", seed=3, policy="stay")
    cut = dataclasses.replace(
        r.log, controls=r.log.controls[:7], observations=r.log.observations[:7], truth_states=r.log.truth_states[:8]
    )
    rr = replay(cut, "ekf")
    assert [s.steps for s in rr.symbols] == [5, 2]
    assert rr.symbols[0].decision == r.symbols[0].decision
    assert np.array_equal(rr.symbols[0].posterior, r.symbols[0].posterior)


# ----------------------------------------------------------------------------- holding


def test_the_model_world_holds_the_receiver_exactly_and_moves_the_sender() -> None:
    cb = load_codebook("paper")
    w = make_world("model", cb, 0, message=(0, 1), steps_per_symbol=cb.n)
    rng = np.random.default_rng(0)
    w.reset(rng)
    before = w.true_state()
    w.hold(rng)
    after = w.true_state()
    assert np.array_equal(after[:6], before[:6])  # the receiver's pose, bit for bit
    step = after[6:9] - before[6:9]
    expected = np.asarray(cb.waypoints)[0, 1] - np.asarray(cb.waypoints)[0, 0]
    assert 0.0 < np.linalg.norm(step - expected) < 5 * math.sqrt(np.trace(paper_Q()[6:9, 6:9]))
    assert w.k == 1


def test_step_noise_replaces_only_the_receiver_block() -> None:
    from fg_motioncomm.estimators.ekf import MultiHypothesisEKF, step_noise
    from fg_motioncomm.running.replay import initial_belief
    from fg_motioncomm.running.simulate import simulate_episode

    Q = paper_Q()
    P = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]) * 1e-6
    out = step_noise(Q, P)
    assert np.array_equal(out[:6, :6], P) and np.array_equal(out[6:, 6:], Q[6:, 6:])
    assert np.all(out[:6, 6:] == 0.0) and np.all(out[6:, :6] == 0.0)
    with pytest.raises(InputError, match="receiver_noise: must be positive definite"):
        step_noise(Q, np.zeros((6, 6)))
    cb = load_codebook("paper")
    log = simulate_episode(cb, "narrow", 1, np.random.default_rng(3))
    b = initial_belief(log)
    u = np.array([0.0, 0.0, 0.1, 0.2, 0.0, 0.0])
    for backend in ("numpy", "numba"):
        ekf = MultiHypothesisEKF(cb.waypoints, log.camera, Q, log.R, backend=backend)
        same = ekf.predict(b, u, Q[:6, :6])
        plain = ekf.predict(b, u)
        np.testing.assert_allclose(same.cov, plain.cov, rtol=0, atol=1e-15)
        held = ekf.predict(b, u, P)
        np.testing.assert_allclose(plain.cov - held.cov, np.broadcast_to(Q - out, plain.cov.shape), atol=1e-12)


@pytest.mark.parametrize("estimator", ["ekf", "isam2"])
def test_a_step_with_q_s_own_receiver_block_is_the_plain_step(estimator: str) -> None:
    """``receiver_noise`` equal to ``Q``'s receiver block changes nothing; a smaller one gives a
    tighter pose covariance after the step (both decoders)."""
    from fg_motioncomm.estimators.factory import make_estimator
    from fg_motioncomm.running.replay import initial_belief
    from fg_motioncomm.running.simulate import simulate_episode

    cb = load_codebook("paper")
    log = simulate_episode(cb, "narrow", 2, np.random.default_rng(3))
    prior = initial_belief(log)
    u = np.array([0.0, 0.0, 0.1, 0.2, 0.0, 0.0])
    Q = np.asarray(log.Q)

    def after(noise: np.ndarray | None) -> GaussianMixtureBelief:
        est = make_estimator(DEFAULT_DECODER.with_estimator(estimator), cb, log.camera, Q, log.R, prior)
        return est.step(u, log.observations[0]) if noise is None else est.step(u, log.observations[0], noise)

    plain, same, held = after(None), after(Q[:6, :6]), after(Q[:6, :6] * 1e-3)
    np.testing.assert_allclose(same.mean, plain.mean, atol=1e-9)
    np.testing.assert_allclose(same.cov, plain.cov, atol=1e-9)
    tighter = [np.trace(h[:6, :6]) < np.trace(p[:6, :6]) for h, p in zip(held.cov, plain.cov, strict=True)]
    assert all(tighter)


@pytest.mark.parametrize("estimator", ["ekf", "isam2"])
def test_a_held_step_is_refused_with_a_control_and_its_receiver_keeps_no_log(estimator: str) -> None:
    from fg_motioncomm.running.receiver import Receiver
    from fg_motioncomm.running.simulate import simulate_episode

    cb = load_codebook("paper")
    log = simulate_episode(cb, "narrow", 2, np.random.default_rng(1))
    rx = Receiver(cb, log.camera, rng=0, policy=None, estimator=estimator)
    for z in log.init_observations:
        rx.observe_stationary(z)
    with pytest.raises(InputError, match="u: a held step has no control"):
        rx.step(np.array([0.0, 0.0, 0.0, 0.1, 0.0, 0.0]), log.observations[0], hold=True)
    rx.step(np.zeros(6), log.observations[0], hold=True)
    with pytest.raises(InputError, match="a step was held"):
        rx.log  # noqa: B018


def _later_symbols(hold: bool, episodes: int, hold_action: bool = False) -> tuple[int, int, int]:
    """(right, wrong, erased) over the later symbols of ``episodes`` paper-codebook messages of 4 symbols."""
    cb = load_codebook("paper")
    right = wrong = erased = 0
    for e in range(episodes):
        msg = (e % 3, (e + 1) % 3, (e + 2) % 3, e % 3)
        r = message_episode(cb, msg, hold=hold, seed=100 + e, hold_action=hold_action)
        assert r.log.schedule is not None and r.log.schedule.hold is hold
        for s, c in zip(r.symbols[1:], msg[1:], strict=True):
            right, wrong, erased = (
                right + (s.decoded == c),
                wrong + (s.decoded not in (None, c)),
                erased + (s.decoded is None),
            )
    return right, wrong, erased


def test_holding_decodes_the_paper_codebook_s_later_symbols_that_moving_erases() -> None:
    """The paper's look-alike ellipses in the model world: a later symbol flown once from a shared
    pose carries 0.2-0.9 nats when the receiver moves, 14-24 when it holds
    (``examples/held_symbol_evidence.py``). Here 6 episodes, 18 later symbols: measured 18 right
    holding and none decided moving; the bounds leave room for other seeds."""
    right, wrong, _ = _later_symbols(hold=True, episodes=6)
    assert right >= 14 and wrong <= 1
    right_moving, wrong_moving, _ = _later_symbols(hold=False, episodes=6)
    assert right_moving + wrong_moving <= 2


def test_replay_of_a_held_message_reproduces_it(tmp_path: Path) -> None:
    from fg_motioncomm.formats.episode import save_episode
    from fg_motioncomm.running.replay import replay

    cb = load_codebook("paper")
    r = message_episode(cb, (1, 2, 0), hold=True, seed=5)
    assert np.all(r.log.controls == 0.0)  # every step after the stationary execution held
    save_episode(r.log, tmp_path / "h.json")
    d = json.loads((tmp_path / "h.json").read_text())
    assert d["schedule"] == {"executions_per_symbol": 1, "symbols": 3, "hold": True}
    log = load_episode(tmp_path / "h.json")
    rr = replay(log)
    assert [s.decision for s in rr.symbols] == [s.decision for s in r.symbols]
    for a, b in zip(rr.symbols, r.symbols, strict=True):
        assert np.array_equal(a.posterior, b.posterior)
    bad = json.loads(json.dumps(d))
    bad["schedule"]["hold"] = "yes"
    with pytest.raises(InputError, match="schedule.hold: expected true or false, got 'yes'"):
        episode_from_dict(bad)


# ----------------------------------------------------------------------------- holding by choice


def test_a_planned_hold_is_flown_as_a_hold_recorded_and_replayed(tmp_path: Path) -> None:
    """With the hold action the planner's holds are the world's holds (the model world's receiver
    does not move at them), the log's ``schedule.held`` and the replay's held steps: replaying
    without ``held`` predicts those steps with ``Q`` and gives other posteriors."""
    from fg_motioncomm.formats.episode import save_episode
    from fg_motioncomm.running.replay import replay

    cb = load_codebook("paper")
    n_held = n_moved = 0
    for seed in range(3):  # measured: 20, 15 and 16 of 20 steps held
        r = message_episode(cb, (1, 2, 0, 1), hold_action=True, seed=seed)
        held = r.log.schedule.held
        assert held == tuple(i for i, rec in enumerate(r.steps) if rec.plan.hold)
        moved = [i for i in range(len(r.steps)) if i not in held]
        states = r.log.truth_states
        for i in held:
            assert np.all(r.log.controls[i] == 0.0)
            assert np.array_equal(states[i + 1, :6], states[i, :6])  # the receiver held exactly
        for i in moved:
            assert not np.array_equal(states[i + 1, :6], states[i, :6])  # a move, even the zero one, has Q's noise
        n_held, n_moved = n_held + len(held), n_moved + len(moved)
    assert n_held > 0 and n_moved > 0
    save_episode(r.log, tmp_path / "h.json")
    d = json.loads((tmp_path / "h.json").read_text())
    assert d["schedule"]["held"] == list(held) and "hold" not in d["schedule"]
    rr = replay(load_episode(tmp_path / "h.json"))
    for a, b in zip(rr.symbols, r.symbols, strict=True):
        assert np.array_equal(a.posterior, b.posterior)
    del d["schedule"]["held"]
    blind = replay(episode_from_dict(d))
    assert any(not np.allclose(a.posterior, b.posterior) for a, b in zip(blind.symbols, r.symbols, strict=True))


def test_with_the_hold_action_a_decided_symbol_is_held_to_its_end() -> None:
    """Once the current symbol is decided the receiver holds, unasked: every step from a decision's
    step to its symbol's end is held (the planner's reward ends with the symbol, so a move there
    would only cost the next symbol pose knowledge)."""
    cb = load_codebook("paper")
    checked = 0
    for seed in range(3):
        r = message_episode(cb, (0, 2, 1, 0), hold_action=True, seed=seed)
        held = set(r.log.schedule.held)
        for s in r.symbols:
            d = s.decision
            if d is None or d.step > s.steps:
                continue
            after = range(s.first_step + d.step, s.first_step + s.steps)  # controls applied after it held
            assert set(after) <= held
            assert all(r.steps[i].plan.policy == "hold" for i in after)
            checked += len(after)
    assert checked > 0


def test_a_message_planner_that_may_hold_searches_with_the_larger_budget() -> None:
    """Without given settings, a receiver that may hold plans with ``HOLD_ITERATIONS`` iterations
    (every step the planner was asked), one that only moves with the paper's 400; ``fgmc send``'s
    ``--planner`` lays ``iterations`` and ``max_time_s`` over the same defaults."""
    import argparse

    from fg_motioncomm.cli.live import params_from
    from fg_motioncomm.planners import HOLD_ITERATIONS, DPWParams

    cb = load_codebook("paper")
    for hold_action, want in ((True, HOLD_ITERATIONS), (False, 400)):
        asked = []  # a symbol decided by the stationary execution is held unasked: try seeds until asked
        for seed in range(6):
            r = message_episode(cb, (2,), hold_action=hold_action, seed=seed)
            asked += [rec.plan for rec in r.steps if rec.plan.policy == "mcts"]
            if asked:
                break
        assert asked and all(p.iterations == want for p in asked)
    from dataclasses import replace

    from fg_motioncomm.planners.spec import DEFAULT_PLANNER

    args = argparse.Namespace(planner="max_time_s=2")
    held, moving = DEFAULT_PLANNER.dpw(True), DEFAULT_PLANNER.dpw(False)
    assert held.iterations == HOLD_ITERATIONS and moving.iterations == 400
    assert params_from(args, hold=True) == replace(held, max_time_s=2.0)
    assert params_from(args) == replace(moving, max_time_s=2.0)
    assert params_from(argparse.Namespace(planner="iterations=50"), hold=True) == replace(held, iterations=50)
    assert params_from(argparse.Namespace(planner="paper"), hold=True) == DPWParams()  # Table I: 400, whatever


def test_holding_by_choice_decodes_the_paper_codebook_s_later_symbols_that_moving_erases() -> None:
    """MCTS with the hold action on the paper codebook in the model world: it holds where holding
    shows the shapes (150 episodes: 2.62 bits/minute against 0.61 moving, ``docs/messages.md``).
    Here 6 episodes, 18 later symbols: measured 17 right, 0 wrong, 1 erased with the hold action and
    18 erased without it (the test above); the bounds leave room for other seeds."""
    right, wrong, _ = _later_symbols(hold=False, episodes=6, hold_action=True)
    assert right >= 12 and wrong <= 2


@pytest.mark.parametrize(
    ("schedule", "message"),
    [
        ({"held": [2, 1]}, "schedule.held[1]: 1 does not come after 2"),
        ({"held": [0, "1"]}, "schedule.held: expected a list of step indices"),
        ({"held": [-1]}, "schedule.held: expected a list of step indices"),
        ({"held": [0], "hold": True}, "schedule.held: given with schedule.hold true"),
        ({"held": [9]}, "schedule.held[0]: step 9 is not in the log (steps 0..2)"),
        ({"held": [1]}, "schedule.held[0]: step 1 has a control"),
        ({"code_rate": 1.0}, "schedule.code_rate: expected a number in [1/8, 1), got 1.0"),
        ({"code_rate": None}, "schedule.code_rate: expected a number in [1/8, 1), got null"),
        ({"code_rate": True}, "schedule.code_rate: expected a number in [1/8, 1), got true"),
        ({"code_rate": 0.01}, "schedule.code_rate: expected a number in [1/8, 1), got 0.01"),
        ({"code_rate": 0.5}, "schedule.code_rate: symbols: 1 symbols are no coded text"),
    ],
)
def test_a_bad_held_list_or_code_rate_is_refused_in_one_line(schedule: dict, message: str) -> None:
    from tests.test_formats import valid_episode

    d = valid_episode()
    d["schedule"] = {"executions_per_symbol": 1, "symbols": 1, **schedule}
    d["truth"].pop("message", None)
    d["steps"][0]["u"] = [0.0] * 6
    d["steps"][1]["u"] = [0.0, 0.0, 0.1, 0.0, 0.5, 0.0]
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        episode_from_dict(d)
