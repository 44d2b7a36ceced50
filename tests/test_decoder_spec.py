"""The decoder spec: a validated value with the ``fgmc-decoder/1`` form, recorded in every log and honoured by replay.

The replay tests change one field of the spec at a time from the ``default`` preset and check
that a plain replay of the run's log (no settings given) reproduces the run's beliefs bit for bit,
for single-class episodes, message episodes (holding and holding by choice) and experiment
episodes alike, and that decoding the same log with the ``default`` preset instead gives other
numbers (so that the log's spec is what made them equal).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.decoder import (
    DEFAULT_DECODER,
    PRESETS,
    DecoderSpec,
    decoder_from_dict,
    load_decoder,
    resolve_decoder,
    save_decoder,
)
from fg_motioncomm.estimators.isam2 import ISAM2Settings
from fg_motioncomm.estimators.mixture import MixtureSettings
from fg_motioncomm.estimators.settings import MessageSettings, ParticleSettings, StartSettings
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.formats.episode import episode_from_dict, episode_to_dict
from fg_motioncomm.running.replay import replay

CB = paper_codebook()

#: The paper preset as ``CONVENTIONS.md`` writes it (typed here from the spec, not from the code).
PAPER_JSON = {
    "format": "fgmc-decoder/1", "name": "paper", "estimator": "ekf", "innovation_dof": None, "outlier_gate": False,
    "start": {"sigma_px": 100, "modes": 1, "split": 0}, "isam2": {"lag": 15, "chart": "pose3", "relinearize": True},
    "threshold": 0.95,
}  # fmt: skip


def test_the_paper_preset_is_the_conventions_object() -> None:
    """Every key CONVENTIONS.md gives the paper preset has that value; read back, it is the preset."""
    d = PRESETS["paper"].to_dict()
    for key, value in PAPER_JSON.items():
        if isinstance(value, dict):
            for k, v in value.items():
                assert d[key][k] == v, (key, k)
        else:
            assert d[key] == value, key
    assert decoder_from_dict(PAPER_JSON) == PRESETS["paper"]


def test_the_default_preset_is_the_library_default() -> None:
    """The defaults every runner used before specs: isam2 with ISAM2Settings(), Student-t 4 dof, gate, 4 modes."""
    d = DEFAULT_DECODER
    assert (d.name, d.estimator, d.innovation_dof, d.outlier_gate, d.threshold) == ("default", "isam2", 4.0, True, 0.95)
    assert d.start == StartSettings(sigma_px="noise", modes=4, split=0, tilt_deg=None)
    assert d.isam2 == ISAM2Settings(lag=15.0, chart="pose3", relinearize=True)
    assert d.mixture is None and d.message == MessageSettings(max_modes=2, lookback=True)
    assert d.particles == ParticleSettings(count=4000, window=2, moves=1, iterations=3, clutter_share=0.01)
    twin = PRESETS["ekf-twin"]
    assert (twin.isam2.chart, twin.isam2.relinearize, twin.isam2.lag) == ("paper", False, 5.0)
    assert not twin.particles.enabled
    assert twin.replace(name="default", isam2=ISAM2Settings(), particles=d.particles) == d


def test_keys_left_out_take_the_named_preset_s_values() -> None:
    """A file naming ``paper`` is the paper's receiver where it is silent; any other name fills from ``default``."""
    assert decoder_from_dict({"name": "paper", "start": {"modes": 2}}) == PRESETS["paper"].replace(
        start=StartSettings(sigma_px=PRESETS["paper"].start.sigma_px, modes=2, split=0)
    )
    mine = decoder_from_dict({"name": "mine", "estimator": "ekf"})
    assert mine.particles == DEFAULT_DECODER.particles and mine.innovation_dof == DEFAULT_DECODER.innovation_dof


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_spec_is_a_value_that_round_trips(name: str, tmp_path: Path) -> None:
    spec = PRESETS[name]
    assert decoder_from_dict(json.loads(json.dumps(spec.to_dict()))) == spec
    path = tmp_path / "d.json"
    save_decoder(spec, path)
    assert load_decoder(path) == spec == resolve_decoder(str(path)) == resolve_decoder(name)
    assert hash(spec) == hash(load_decoder(path))


def test_a_key_left_out_takes_the_default_presets_value() -> None:
    spec = decoder_from_dict({"start": {"modes": 1}, "isam2": {"lag": 3}})
    assert spec.start == StartSettings(modes=1) and spec.isam2 == ISAM2Settings(lag=3.0)
    assert spec.differences(DEFAULT_DECODER) == ["isam2.lag: 3.0 -> 15.0", "start.modes: 1 -> 4"]
    assert decoder_from_dict({}) == DEFAULT_DECODER


@pytest.mark.parametrize(
    ("obj", "message"),
    [
        ([], "expected a fgmc-decoder/1 object, got list"),
        ({"format": "fgmc-decoder/2"}, "format: expected 'fgmc-decoder/1'"),
        ({"gate": True}, "gate: unknown key"),
        ({"start": {"mode": 1}}, "start.mode: unknown key"),
        ({"start": []}, "start: expected an object"),
        ({"start": {"modes": 1.5}}, "start.modes: expected a whole number >= 1, got 1.5"),
        ({"start": {"modes": True}}, "start.modes: expected a whole number >= 1, got True"),
        ({"start": {"sigma_px": -1}}, "start.sigma_px: expected a positive number of pixels or 'noise', got -1"),
        ({"innovation_dof": float("nan")}, "innovation_dof: expected a positive number or null, got nan"),
        ({"outlier_gate": 1}, "outlier_gate: expected true or false, got 1"),
        ({"isam2": {"relinearize": "yes"}}, "isam2.relinearize: expected True or False"),
        ({"mixture": {"prune_below": 2}}, "mixture.prune_below: must be a share in [0, 1), got 2"),
        ({"message": {"max_modes": 0}}, "message.max_modes: expected a whole number >= 1, got 0"),
        ({"threshold": 0}, "threshold: expected a probability between 0 and 1 (exclusive), got 0"),
        ({"name": ""}, "name: expected a non-empty string"),
    ],
)
def test_a_bad_spec_is_refused_with_the_field_and_the_value(obj: object, message: str) -> None:
    with pytest.raises(InputError) as err:
        decoder_from_dict(obj, "my.json")
    text = str(err.value)
    assert text.startswith("my.json: ") and message in text and "\n" not in text


def test_a_file_that_is_not_json_or_not_there_is_refused_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match=r"bad.json: not valid JSON \(line 1"):
        load_decoder(bad)
    with pytest.raises(InputError, match="no such decoder file"):
        resolve_decoder(str(tmp_path / "gone.json"))
    with pytest.raises(InputError, match="unknown preset 'papr'"):
        resolve_decoder("papr")


# ----------------------------------------------------------------------------- replay = run


#: One field changed from the default per entry (the grid of the replay tests).
CHANGES: dict[str, dict] = {
    "estimator": {"estimator": "ekf"},
    "innovation_dof-gaussian": {"innovation_dof": None},
    "innovation_dof-10": {"innovation_dof": 10.0},
    "outlier_gate": {"outlier_gate": False},
    "start.sigma_px": {"start": StartSettings(sigma_px=100.0)},
    "start.modes": {"start": StartSettings(modes=1)},
    "start.split": {"start": StartSettings(modes=1, split=1)},
    "start.tilt_deg": {"start": StartSettings(tilt_deg=2.0)},
    "isam2.lag": {"isam2": ISAM2Settings(lag=4.0)},
    "isam2.chart": {"isam2": ISAM2Settings(chart="paper")},
    "isam2.relinearize": {"isam2": ISAM2Settings(relinearize=False)},
    "mixture": {"mixture": MixtureSettings(max_per_class=3, split_above=1.0)},
    "threshold": {"threshold": 0.6},
    "paper": {},  # the paper preset itself
}


def _spec(change: str) -> DecoderSpec:
    if change == "paper":
        return PRESETS["paper"]
    return DEFAULT_DECODER.replace(name=f"changed-{change}", **CHANGES[change])


def _same_beliefs(a: list, b: list) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.log_weights, y.log_weights)
        np.testing.assert_array_equal(x.mean, y.mean)
        np.testing.assert_array_equal(x.cov, y.cov)


def _through_a_file(log):
    """The log as a replay reads it from disk (JSON and back)."""
    return episode_from_dict(json.loads(json.dumps(episode_to_dict(log))))


@pytest.mark.parametrize("change", sorted(CHANGES))
def test_a_plain_replay_of_a_single_episode_log_reproduces_its_run(change: str) -> None:
    from fg_motioncomm.running.closed_loop import run_episode

    spec = _spec(change)
    res = run_episode(CB, "narrow", policy="random", decoder=spec, steps=6, seed=3)
    assert res.log.decoder == spec.to_dict() and res.log.planner["policy"] == "random"
    log = _through_a_file(res.log)
    again = replay(log)
    assert again.decoder == spec
    _same_beliefs(again.beliefs, res.beliefs)
    assert again.verdict == res.verdict
    if change in ("outlier_gate", "threshold"):
        return  # the model world has no clutter to gate, and a threshold changes the decision, not the beliefs
    other = replay(log, decoder="default")  # the log's spec, not the default, made them equal
    pairs = zip(other.beliefs, res.beliefs, strict=True)
    assert any(a.log_weights.shape != b.log_weights.shape or np.any(a.log_weights != b.log_weights) for a, b in pairs)


MESSAGE_CHANGES: dict[str, dict] = {
    "default": {},
    "estimator": {"estimator": "ekf"},
    "innovation_dof": {"innovation_dof": None},
    "start.modes": {"start": StartSettings(modes=1)},
    "message.max_modes": {"message": MessageSettings(max_modes=1)},
    "message.lookback": {"message": MessageSettings(lookback=False)},
    "threshold": {"threshold": 0.7},
}


@pytest.mark.parametrize(("change", "policy", "hold"), [
    *((c, "random", False) for c in sorted(MESSAGE_CHANGES)),
    ("start.modes", "greedy", False),  # holding by choice: the planner's holds are in schedule.held
    ("estimator", "stay", True),  # holding through the message: schedule.hold
])  # fmt: skip
def test_a_plain_replay_of_a_message_log_reproduces_its_run(change: str, policy: str, hold: bool) -> None:
    from fg_motioncomm.running.message import message_episode

    spec = DEFAULT_DECODER.replace(name=f"changed-{change}", **MESSAGE_CHANGES[change])
    res = message_episode(CB, (1, 0, 2), policy=policy, decoder=spec, seed=4, hold=hold)
    assert res.log.decoder == spec.to_dict()
    assert res.log.planner["hold_action"] == (policy == "greedy")
    log = _through_a_file(res.log)
    again = replay(log)
    assert again.decoder == spec
    assert [b.class_log_weights.tolist() for b in again.beliefs] == [b.class_log_weights.tolist() for b in res.beliefs]
    assert [s.decision for s in again.symbols] == [s.decision for s in res.symbols]
    assert [s.posterior.tolist() for s in again.symbols] == [s.posterior.tolist() for s in res.symbols]


def test_an_experiment_episode_records_its_spec_and_replays_to_its_row() -> None:
    from fg_motioncomm.running.experiment import ExperimentConfig, run_arm_episode

    spec = DEFAULT_DECODER.replace(name="mine", start=StartSettings(modes=1), innovation_dof=None)
    cfg = ExperimentConfig(CB, 1, ("random",), ("ekf", "isam2"), steps=5, seed=2, decoder=spec)
    for job in cfg.jobs():
        out = run_arm_episode(job)
        row = out["record"]
        assert row["decoder"] == spec.with_estimator(job.estimator).to_dict()
        again = replay(episode_from_dict(out["log"]))
        np.testing.assert_array_equal(again.weights, np.array(row["weights"]))


def test_a_message_experiment_honours_its_specs_start() -> None:
    """The start of a message arm is the spec's (it used to be the default start whatever was asked)."""
    from fg_motioncomm.running.experiment import ExperimentConfig, run_arm_episode

    rows = {}
    for modes in (1, 4):
        spec = DEFAULT_DECODER.replace(start=StartSettings(modes=modes))
        cfg = ExperimentConfig(CB, 1, ("random",), ("ekf",), steps=2 * CB.n, seed=5, message_length=2, decoder=spec)
        out = run_arm_episode(cfg.jobs()[0])
        rows[modes] = out
        assert out["record"]["decoder"]["start"]["modes"] == modes
    starts = {m: replay(episode_from_dict(o["log"])).prior for m, o in rows.items()}
    assert starts[1].n_hypotheses == CB.M < starts[4].n_hypotheses  # one Gaussian per class, or several minima
    first = {m: np.array(o["record"]["weights"][0]) for m, o in rows.items()}
    np.testing.assert_array_equal(first[1], starts[1].weights)
    np.testing.assert_array_equal(first[4], starts[4].weights)


def test_the_receiver_records_its_spec_in_the_log_it_gives() -> None:
    import fg_motioncomm
    from fg_motioncomm.models import paper_camera
    from fg_motioncomm.running.simulate import simulate_episode

    log = simulate_episode(CB, "wide", 4, np.random.default_rng(0))
    rx = fg_motioncomm.Receiver(CB, paper_camera(), rng=0, decoder="paper", policy=None)
    for z in log.init_observations:
        rx.observe_stationary(z)
    for u, z in zip(log.controls, log.observations, strict=True):
        rx.step(u, z)
    assert rx.log.decoder == PRESETS["paper"].to_dict()
    again = replay(rx.log)
    np.testing.assert_array_equal(again.final.log_weights, rx.belief.log_weights)


def test_a_log_with_a_malformed_decoder_is_refused_with_the_file(tmp_path: Path) -> None:
    from fg_motioncomm.running.closed_loop import run_episode

    res = run_episode(CB, "wide", policy="stay", estimator="ekf", steps=2, seed=0)
    d = episode_to_dict(res.log)
    d["decoder"] = {**d["decoder"], "start": {"modes": 0}}
    path = tmp_path / "l.json"
    path.write_text(json.dumps(d))
    with pytest.raises(InputError, match=r"l.json: decoder: start.modes: expected a whole number >= 1, got 0"):
        replay(path)
    d["decoder"] = {"format": "nope"}
    path.write_text(json.dumps(d))
    with pytest.raises(InputError, match="decoder.format: expected 'fgmc-decoder/1'"):
        replay(path)


def test_a_log_without_a_decoder_decodes_with_the_default_preset() -> None:
    from fg_motioncomm.running.closed_loop import run_episode

    res = run_episode(CB, "wide", policy="stay", estimator="ekf", steps=3, seed=1)
    blind = dataclasses.replace(res.log, decoder=None)
    again = replay(blind, "ekf")
    assert again.decoder == DEFAULT_DECODER.with_estimator("ekf")
    _same_beliefs(again.beliefs, res.beliefs)
