"""JSON I/O, episode logs and traces: round trips and every refusal, one case each."""

from __future__ import annotations

import copy
import json
import math
import os

import numpy as np
import pytest
from edits import assert_refused, delete_at, set_at

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.formats.episode import (
    EPISODE_FORMAT,
    EpisodeLog,
    episode_from_dict,
    episode_to_dict,
    load_episode,
    save_episode,
)
from fg_motioncomm.formats.jsonio import (
    check_spd,
    dumps_json,
    finite_array,
    positive_int,
    read_json,
    short_repr,
    write_json_atomic,
)
from fg_motioncomm.formats.trace import TRACE_FORMAT, Trace, load_trace, save_trace, trace_from_dict, trace_to_dict
from fg_motioncomm.models.camera import paper_camera

NAN, INF = float("nan"), float("inf")
CLASSES = ("wide", "narrow", "tilted")
Q_DIAG = [1e-3, 1e-3, 1e-2, 5e-2, 5e-2, 1e-3, 1e-4, 1e-3, 1e-3]


def diag(values) -> list[list[float]]:
    return np.diag(np.asarray(values, dtype=float)).tolist()


def valid_episode() -> dict:
    """A hand-made K = 3 log on the paper codebook: every optional part present."""
    cov = diag([0.01, 0.01, 0.01, 0.1, 0.1, 0.1, 0.01, 0.01, 0.01])
    return {
        "format": "fgmc-episode/1",
        "codebook": paper_codebook().to_dict(),
        "camera": paper_camera().to_dict(),
        "noise": {"Q": diag(Q_DIAG), "R": [[10.0, 0.0], [0.0, 10.0]]},
        "prior": {
            "mean": {
                "wide": [0.0, 0.0, 0.0, -4.2, 0.0, 0.2, 0.0, 0.0, 1.0],
                "narrow": [0.0, 0.0, 0.9, -2.5, -3.4, 0.2, 0.0, 0.0, 1.0],
                "tilted": [0.0, 0.0, 0.1, -4.1, -0.5, 0.2, 0.0, 0.0, 1.0],
            },
            "cov": {"wide": cov, "narrow": cov, "tilted": cov},
            "weights": {"wide": 0.5, "narrow": 0.25, "tilted": 0.25},
        },
        "init_observations": [[320.0, 150.0], [392.5, 186.0], None, [320.0, 294.0], [247.5, 258.0], [247.5, 186.0]],
        "steps": [
            {"u": [0.0, 0.0, 0.1745, 0.0, 0.5, 0.0], "z": [330.5, 190.25]},
            {"u": [0.0, 0.0, 0.0, 0.0, -1.0, 0.0], "z": None},
            {"u": [0.0, 0.0, -0.4363, 0.0, 0.0, 0.0], "z": [0.0, 479.5]},
        ],
        "truth": {
            "class": "wide",
            "states": [
                [0.0, 0.0, 0.0, -4.2, 0.0, 0.2, 0.0, 0.0, 1.0],
                [0.0, 0.0, 0.1745, -4.2, 0.5, 0.2, 0.0, 0.8, 0.6],
                [0.0, 0.0, 0.1745, -4.0, -0.5, 0.2, 0.0, 0.8, -0.2],
                [0.0, 0.0, -0.2618, -4.0, -0.5, 0.2, 0.0, 0.0, -0.6],
            ],
        },
    }


# ----------------------------------------------------------------------------- jsonio


def test_read_json_missing_file(tmp_path):
    with pytest.raises(InputError, match=r"log\.json: no such file$"):
        read_json(tmp_path / "log.json")


def test_read_json_invalid_names_line_and_column(tmp_path):
    path = tmp_path / "log.json"
    path.write_text('{\n  "a": 1,\n  "b": 2\n  "c": 3\n}')
    with pytest.raises(InputError) as err:
        read_json(path)
    assert str(err.value) == f"{path}: not valid JSON (line 4, column 3: Expecting ',' delimiter)"


def test_read_json_directory(tmp_path):
    with pytest.raises(InputError, match="is a directory"):
        read_json(tmp_path)


BAD_JSON_FILES = [
    ("not-utf8", "latin1.json", b'{"name": "\xe9"}', "latin1.json: not valid JSON.*UTF-8"),
    ("duplicate-key", "dup.json", b'{"a": 1, "b": {"c": 1, "c": 2}}', "dup.json: duplicate key 'c'"),
    ("empty", "empty.json", b"", r"empty.json: not valid JSON \(line 1, column 1"),
]


@pytest.mark.parametrize("name, content, match", [c[1:] for c in BAD_JSON_FILES], ids=[c[0] for c in BAD_JSON_FILES])
def test_read_json_refuses_a_bad_file(tmp_path, name, content, match):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputError, match=match):
        read_json(path)


def test_write_json_atomic_round_trip_and_parent_dir(tmp_path):
    path = tmp_path / "a" / "b" / "x.json"
    obj = {"m": np.eye(2), "n": np.int64(3), "f": np.float32(0.5), "b": np.bool_(True), "t": (1, 2), "z": None}
    write_json_atomic(path, obj)
    assert read_json(path) == {"m": [[1.0, 0.0], [0.0, 1.0]], "n": 3, "f": 0.5, "b": True, "t": [1, 2], "z": None}
    assert os.listdir(path.parent) == ["x.json"]
    assert (path.stat().st_mode & 0o777) == 0o644


@pytest.mark.parametrize("bad", [NAN, INF, -INF, np.array([1.0, np.nan])])
def test_write_json_atomic_refuses_non_finite_and_keeps_the_old_file(tmp_path, bad):
    path = tmp_path / "x.json"
    write_json_atomic(path, {"v": 1})
    with pytest.raises(ValueError, match="x.json"):
        write_json_atomic(path, {"v": [0.0, bad]})
    assert read_json(path) == {"v": 1}
    assert os.listdir(tmp_path) == ["x.json"]  # no temporary file left behind


def test_write_json_atomic_unwritable_target_is_an_input_error(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="cannot write"):
        write_json_atomic(tmp_path / "file" / "x.json", {"v": 1})


def test_dumps_json_keeps_short_rows_on_one_line():
    text = dumps_json({"Q": np.eye(9), "u": [0.0, 1.0]})
    lines = text.splitlines()
    assert '  "u": [0.0, 1.0]' in lines
    assert "    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]," in lines
    assert json.loads(text) == {"Q": np.eye(9).tolist(), "u": [0.0, 1.0]}


def _dumps_by_definition(value, indent=0, lead=0):
    """The layout rule of dumps_json spelled out with json.dumps at every level (slow, obviously right)."""
    flat = json.dumps(value, allow_nan=False, ensure_ascii=False)
    if indent + lead + len(flat) <= 100 or not isinstance(value, dict | list) or not value:
        return flat
    pad, inner = " " * indent, " " * (indent + 2)
    if isinstance(value, dict):
        items = []
        for k, v in value.items():
            key = json.dumps(k, ensure_ascii=False) + ": "
            items.append(inner + key + _dumps_by_definition(v, indent + 2, len(key)))
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    return "[\n" + ",\n".join(inner + _dumps_by_definition(v, indent + 2) for v in value) + "\n" + pad + "]"


def test_dumps_json_renders_each_value_once_with_the_same_text():
    rng = np.random.default_rng(0)

    def random_value(depth):
        kind = rng.integers(0, 9 if depth < 4 else 6)
        if kind == 0:
            return float(rng.normal() * 10.0 ** rng.integers(-300, 300))
        if kind == 1:
            return int(rng.integers(-(10**9), 10**9)) * int(rng.integers(1, 10**9))
        if kind == 2:
            return [True, False, None, -0.0, 0.1][int(rng.integers(5))]
        if kind in (3, 4, 5):
            return "".join(rng.choice(list('ab"\\é中 \n'), size=int(rng.integers(0, 12))))
        if kind in (6, 7):
            return [random_value(depth + 1) for _ in range(int(rng.integers(0, 12)))]
        return {f"k{i}é": random_value(depth + 1) for i in range(int(rng.integers(0, 8)))}

    for _ in range(300):
        v = random_value(0)
        for indent, lead in ((0, 0), (4, 0), (2, 11)):
            assert dumps_json(v, indent, lead) == _dumps_by_definition(v, indent, lead)
    with pytest.raises(ValueError):
        dumps_json({"a": [1.0, float("nan")]})


def test_short_repr_abbreviates_long_values():
    text = short_repr(list(range(100)))
    assert len(text) < 90 and text.endswith("... (100 entries)")
    assert short_repr([0, NAN, 1.5, None, True, "a"]) == "[0, NaN, 1.5, null, true, 'a']"


@pytest.mark.parametrize(
    "value, shape, fragment",
    [
        ([1, 2], (3,), "x: expected 3 finite numbers, got [1, 2]"),
        ([1, NAN, 3], (3,), "NaN"),
        ([1, True, 3], (3,), "true"),
        ([1, "2", 3], (3,), "'2'"),
        ("abc", (3,), "'abc'"),
        ({"a": 1}, (1,), "{'a': 1}"),
        ([[1, 2], [3, INF]], (2, 2), "x[1]: expected 2 finite numbers, got [3, Infinity]"),
        ([[1, 2], [3]], (2, 2), "x[1]: expected 2 finite numbers, got [3]"),
        ([[1, 2]], (2, 2), "x: expected a 2 x 2 array"),
        (np.array([1.0, np.nan]), (2,), "x: expected 2 finite numbers, got [1.0, NaN]"),
        (np.eye(3), (2, 2), "x: expected a 2 x 2 array"),
    ],
)
def test_finite_array_refusals(value, shape, fragment):
    with pytest.raises(InputError) as err:
        finite_array(value, "x", shape)
    assert fragment in str(err.value)


def test_finite_array_accepts_and_converts():
    a = finite_array([[1, 2.5], [3, -4]], "x", (None, 2))
    assert a.dtype == float and a.shape == (2, 2) and a[1, 1] == -4.0
    assert finite_array([], "x", (None, 6)).shape == (0, 6)


@pytest.mark.parametrize("value", [0, -1, 640.0, "640", True, None])
def test_positive_int_refusals(value):
    with pytest.raises(InputError, match="^w: expected a positive integer"):
        positive_int(value, "w")


def test_check_spd_messages():
    with pytest.raises(InputError, match=r"^A: not symmetric positive definite \(smallest eigenvalue -0\.3\)$"):
        check_spd(np.diag([1.0, -0.3]), "A")
    with pytest.raises(InputError, match=r"^A: not symmetric \(\[0\]\[1\] = 0\.1 but \[1\]\[0\] = 0\.2\)$"):
        check_spd(np.array([[1.0, 0.1], [0.2, 1.0]]), "A")
    check_spd(np.array([[2.0, 1.0], [1.0, 2.0]]), "A")


# ----------------------------------------------------------------------------- episodes: valid logs


def test_valid_episode_loads():
    log = episode_from_dict(valid_episode())
    assert isinstance(log, EpisodeLog)
    assert log.K == 3 and log.controls.shape == (3, 6)
    assert log.codebook == paper_codebook()
    np.testing.assert_array_equal(log.camera.K, paper_camera().K)
    assert log.Q.shape == (9, 9) and log.Q[2, 2] == 1e-2
    assert log.prior is not None and log.prior.n_hypotheses == 3 and log.prior.k == 0
    np.testing.assert_allclose(log.prior.weights, [0.5, 0.25, 0.25], rtol=1e-12)
    np.testing.assert_array_equal(log.prior.mean[1, 2:5], [0.9, -2.5, -3.4])  # keyed by class name
    assert log.init_observations is not None and log.init_observations[2] is None
    np.testing.assert_array_equal(log.init_observations[1], [392.5, 186.0])
    assert log.observations[1] is None
    np.testing.assert_array_equal(log.observations[2], [0.0, 479.5])
    assert log.truth_class == "wide"
    assert log.truth_states is not None and log.truth_states.shape == (4, 9)


def test_episode_arrays_are_read_only():
    log = episode_from_dict(valid_episode())
    for a in (log.Q, log.R, log.controls, log.truth_states, log.observations[0], log.init_observations[0]):
        with pytest.raises(ValueError):
            a[0] = 1.0


def test_episode_prior_follows_the_codebook_order_not_the_file_order():
    d = valid_episode()
    d["prior"]["mean"] = dict(reversed(list(d["prior"]["mean"].items())))
    d["prior"]["weights"] = {"tilted": 0.2, "wide": 0.3, "narrow": 0.5}
    log = episode_from_dict(d)
    np.testing.assert_allclose(log.prior.weights, [0.3, 0.5, 0.2], rtol=1e-12)
    assert log.prior.mean[0, 3] == -4.2


def assert_episode_dicts_equal(a: dict, b: dict) -> None:
    """Equal, except prior weights (normalised through log-weights) compared to 1e-12."""
    a, b = copy.deepcopy(a), copy.deepcopy(b)
    wa, wb = a.get("prior", {}).pop("weights", {}), b.get("prior", {}).pop("weights", {})
    assert list(wa) == list(wb)
    for c in wa:
        assert math.isclose(wa[c], wb[c], rel_tol=1e-12)
    assert a == b


def test_episode_dict_round_trip():
    d = valid_episode()
    out = episode_to_dict(episode_from_dict(copy.deepcopy(d)))
    assert list(out) == list(d)  # the layout of CONVENTIONS, in its order
    assert_episode_dicts_equal(out, d)
    assert_episode_dicts_equal(episode_to_dict(episode_from_dict(out)), out)


def test_episode_file_round_trip(tmp_path):
    path = tmp_path / "logs" / "ep.json"
    log = episode_from_dict(valid_episode())
    save_episode(log, path)
    assert read_json(path)["format"] == EPISODE_FORMAT
    assert_episode_dicts_equal(episode_to_dict(load_episode(path)), episode_to_dict(log))


@pytest.mark.parametrize("drop", ["prior", "init_observations", "truth"])
def test_optional_parts_may_be_left_out(drop):
    d = valid_episode()
    del d[drop]
    log = episode_from_dict(d)
    out = episode_to_dict(log)
    assert drop not in out
    assert_episode_dicts_equal(out, d)


def test_truth_states_may_be_left_out():
    d = valid_episode()
    del d["truth"]["states"]
    log = episode_from_dict(d)
    assert log.truth_class == "wide" and log.truth_states is None
    assert episode_to_dict(log)["truth"] == {"class": "wide"}


def test_episode_with_no_steps():
    d = valid_episode()
    d["steps"] = []
    d["truth"]["states"] = d["truth"]["states"][:1]
    log = episode_from_dict(d)
    assert log.K == 0 and log.controls.shape == (0, 6)


def test_episode_built_in_code_is_validated_like_a_file():
    log = episode_from_dict(valid_episode())
    with pytest.raises(InputError, match=r"^steps\[1\]\.z: \[700\.0, 10\.0\] is outside the 640 x 480 image$"):
        EpisodeLog(
            codebook=log.codebook,
            camera=log.camera,
            Q=log.Q,
            R=log.R,
            prior=log.prior,
            init_observations=None,
            controls=np.zeros((2, 6)),
            observations=(None, np.array([700.0, 10.0])),
        )
    bad_prior = GaussianMixtureBelief.from_weights(log.prior.mean, log.prior.cov, [1.0, 1.0, 1.0], k=2)
    with pytest.raises(InputError, match="^prior: expected the belief at k = 0"):
        EpisodeLog(log.codebook, log.camera, log.Q, log.R, bad_prior, None, np.zeros((0, 6)), ())
    two = GaussianMixtureBelief.from_weights(log.prior.mean[:2], log.prior.cov[:2], [1.0, 1.0])
    with pytest.raises(InputError, match="^prior: expected 3 hypotheses"):
        EpisodeLog(log.codebook, log.camera, log.Q, log.R, two, None, np.zeros((0, 6)), ())
    with pytest.raises(InputError, match=r"^steps\[0\]\.u: expected 6 finite numbers"):
        EpisodeLog(log.codebook, log.camera, log.Q, log.R, log.prior, None, np.full((1, 6), np.nan), (None,))
    with pytest.raises(InputError, match="^steps: expected one observation per control"):
        EpisodeLog(log.codebook, log.camera, log.Q, log.R, log.prior, None, np.zeros((2, 6)), (None,))
    with pytest.raises(InputError, match="^truth: states given without a class"):
        EpisodeLog(
            log.codebook, log.camera, log.Q, log.R, log.prior, None, np.zeros((0, 6)), (), truth_states=np.zeros((1, 9))
        )


# ----------------------------------------------------------------------------- episodes: refusals


def _neither(d):
    del d["prior"]
    del d["init_observations"]


def _rename_prior_class(part):
    def mutate(d):
        d["prior"][part]["square"] = d["prior"][part].pop("tilted")

    return mutate


ASYM_Q = diag(Q_DIAG)
ASYM_Q[0][1] = 0.5
NEG_Q = diag(Q_DIAG[:8] + [-0.3])
BAD_COV = diag([0.01] * 8 + [0.0])
NAN_ROW_Q = diag(Q_DIAG)
NAN_ROW_Q[4][4] = NAN
FLIP = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]  # det = -1: a reflection

BAD_EPISODES = [
    # format tag, keys
    ("format-wrong", set_at(["format"], "fgmc-episode/2"), ["episode.format", "'fgmc-episode/2'", "'fgmc-episode/1'"]),
    ("format-missing", delete_at(["format"]), ["episode.format", "missing"]),
    ("only-format", lambda d: d.clear() or d.update(format="fgmc-episode/1"), ["episode", "missing key 'codebook'"]),
    ("codebook-missing", delete_at(["codebook"]), ["episode", "'codebook'"]),
    ("camera-missing", delete_at(["camera"]), ["episode", "'camera'"]),
    ("noise-missing", delete_at(["noise"]), ["episode", "'noise'"]),
    ("steps-missing", delete_at(["steps"]), ["episode", "'steps'"]),
    ("unknown-top-key", set_at(["priors"], {}), ["episode", "unknown key 'priors'"]),
    ("prior-null", set_at(["prior"], None), ["prior", "null"]),
    # codebook inside the log
    ("codebook-nan", set_at(["codebook", "classes", "narrow", 3], [0, NAN, 1]), ["codebook.classes.narrow[3]", "NaN"]),
    # camera
    ("camera-K-shape", set_at(["camera", "K"], [[380.0, 0.0, 320.0], [0.0, 380.0, 240.0]]), ["camera.K"]),
    ("camera-K-nan", set_at(["camera", "K", 0, 0], NAN), ["camera.K[0]", "NaN"]),
    ("camera-K-skew-row", set_at(["camera", "K", 1, 0], 5.0), ["camera.K", "fx, fy > 0"]),
    ("camera-K-negative-f", set_at(["camera", "K", 0, 0], -380.0), ["camera.K", "-380.0"]),
    ("camera-R-shape", set_at(["camera", "R_cb"], [[1.0, 0.0], [0.0, 1.0]]), ["camera.R_cb"]),
    ("camera-R-not-rotation", set_at(["camera", "R_cb"], FLIP), ["camera.R_cb", "not a rotation"]),
    ("camera-R-inf", set_at(["camera", "R_cb", 2, 1], -INF), ["camera.R_cb[2]", "-Infinity"]),
    ("camera-t-shape", set_at(["camera", "t_cb"], [0.0, 0.0]), ["camera.t_cb", "[0.0, 0.0]"]),
    ("camera-t-nan", set_at(["camera", "t_cb"], [0.0, NAN, 0.0]), ["camera.t_cb", "NaN"]),
    ("camera-width-zero", set_at(["camera", "width"], 0), ["camera.width", "positive integer", "0"]),
    ("camera-height-negative", set_at(["camera", "height"], -480), ["camera.height", "-480"]),
    ("camera-width-float", set_at(["camera", "width"], 640.5), ["camera.width", "640.5"]),
    ("camera-width-string", set_at(["camera", "width"], "640"), ["camera.width", "'640'"]),
    ("camera-width-bool", set_at(["camera", "width"], True), ["camera.width", "true"]),
    ("camera-key-missing", delete_at(["camera", "t_cb"]), ["camera", "'t_cb'"]),
    ("camera-key-unknown", set_at(["camera", "fov"], 80), ["camera", "'fov'"]),
    # noise
    ("noise-Q-shape", set_at(["noise", "Q"], diag(Q_DIAG[:8])), ["noise.Q", "9 x 9"]),
    ("noise-Q-row-nan", set_at(["noise", "Q"], NAN_ROW_Q), ["noise.Q[4]", "NaN"]),
    ("noise-Q-not-pd", set_at(["noise", "Q"], NEG_Q), ["noise.Q", "not symmetric positive definite", "-0.3"]),
    ("noise-Q-asymmetric", set_at(["noise", "Q"], ASYM_Q), ["noise.Q", "not symmetric", "0.5"]),
    ("noise-R-shape", set_at(["noise", "R"], [[10.0]]), ["noise.R", "2 x 2"]),
    ("noise-R-not-pd", set_at(["noise", "R"], [[10.0, 0.0], [0.0, 0.0]]), ["noise.R", "positive definite"]),
    ("noise-R-string", set_at(["noise", "R"], "diag(10, 10)"), ["noise.R", "'diag(10, 10)'"]),
    ("noise-key-missing", delete_at(["noise", "R"]), ["noise", "'R'"]),
    # prior
    ("prior-key-missing", delete_at(["prior", "cov"]), ["prior", "'cov'"]),
    ("prior-mean-short", set_at(["prior", "mean", "narrow"], [0.0] * 8), ["prior.mean.narrow", "9 finite numbers"]),
    ("prior-mean-nan", set_at(["prior", "mean", "wide", 4], NAN), ["prior.mean.wide", "NaN"]),
    ("prior-mean-missing-class", delete_at(["prior", "mean", "tilted"]), ["prior.mean", "missing class 'tilted'"]),
    ("prior-mean-unknown-class", _rename_prior_class("mean"), ["prior.mean", "unknown class 'square'"]),
    ("prior-cov-not-spd", set_at(["prior", "cov", "tilted"], BAD_COV), ["prior.cov.tilted", "positive definite"]),
    ("prior-cov-shape", set_at(["prior", "cov", "wide"], diag([1.0] * 3)), ["prior.cov.wide", "9 x 9"]),
    ("prior-cov-unknown-class", _rename_prior_class("cov"), ["prior.cov", "'square'"]),
    ("prior-weight-negative", set_at(["prior", "weights", "narrow"], -0.1), ["prior.weights.narrow", "-0.1"]),
    ("prior-weight-nan", set_at(["prior", "weights", "wide"], NAN), ["prior.weights.wide", "NaN"]),
    ("prior-weight-inf", set_at(["prior", "weights", "wide"], INF), ["prior.weights.wide", "Infinity"]),
    ("prior-weight-string", set_at(["prior", "weights", "wide"], "0.5"), ["prior.weights.wide", "'0.5'"]),
    (
        "prior-weights-zero",
        set_at(["prior", "weights"], {"wide": 0, "narrow": 0.0, "tilted": 0}),
        ["prior.weights", "positive sum"],
    ),
    ("prior-weights-missing-class", delete_at(["prior", "weights", "narrow"]), ["prior.weights", "'narrow'"]),
    ("prior-weights-unknown-class", _rename_prior_class("weights"), ["prior.weights", "'square'"]),
    # init_observations
    ("neither-prior-nor-init", _neither, ["prior", "init_observations"]),
    (
        "init-outside-u",
        set_at(["init_observations", 2], [700.0, 10.0]),
        ["init_observations[2]: [700.0, 10.0] is outside the 640 x 480 image"],
    ),
    ("init-outside-v-edge", set_at(["init_observations", 0], [10.0, 480.0]), ["init_observations[0]", "480.0"]),
    ("init-negative", set_at(["init_observations", 1], [-0.5, 10.0]), ["init_observations[1]", "-0.5"]),
    ("init-nan", set_at(["init_observations", 3], [NAN, 10.0]), ["init_observations[3]", "NaN"]),
    ("init-three-numbers", set_at(["init_observations", 4], [1.0, 2.0, 3.0]), ["init_observations[4]", "3.0"]),
    ("init-too-few", lambda d: d["init_observations"].pop(), ["init_observations", "6", "5"]),
    ("init-too-many", lambda d: d["init_observations"].append(None), ["init_observations", "6", "7"]),
    ("init-not-list", set_at(["init_observations"], {"0": [1, 2]}), ["init_observations", "list"]),
    # steps
    ("steps-not-list", set_at(["steps"], {"u": [0] * 6}), ["steps", "list"]),
    ("step-not-object", set_at(["steps", 1], [0.0] * 6), ["steps[1]", "JSON object"]),
    ("step-u-five", set_at(["steps", 1, "u"], [0.0] * 5), ["steps[1].u", "6 finite numbers"]),
    ("step-u-nan", set_at(["steps", 0, "u", 2], NAN), ["steps[0].u", "NaN"]),
    ("step-u-null", set_at(["steps", 2, "u"], None), ["steps[2].u", "null"]),
    (
        "step-z-outside",
        set_at(["steps", 0, "z"], [700.0, 10.0]),
        ["steps[0].z: [700.0, 10.0] is outside the 640 x 480"],
    ),
    ("step-z-edge-u", set_at(["steps", 0, "z"], [640.0, 10.0]), ["steps[0].z", "640.0"]),
    ("step-z-nan", set_at(["steps", 2, "z"], [1.0, NAN]), ["steps[2].z", "NaN"]),
    ("step-z-three", set_at(["steps", 2, "z"], [1.0, 2.0, 3.0]), ["steps[2].z", "[1.0, 2.0, 3.0]"]),
    ("step-z-missing", delete_at(["steps", 1, "z"]), ["steps[1]", "missing key 'z'"]),
    ("step-u-missing", delete_at(["steps", 1, "u"]), ["steps[1]", "missing key 'u'"]),
    ("step-unknown-key", set_at(["steps", 1, "t"], 7.0), ["steps[1]", "unknown key 't'"]),
    # truth
    (
        "truth-class-unknown",
        set_at(["truth", "class"], "square"),
        ["truth.class: 'square' is not a class of codebook 'paper-ellipses' (wide, narrow, tilted)"],
    ),
    ("truth-class-number", set_at(["truth", "class"], 1), ["truth.class", "1"]),
    ("truth-class-missing", delete_at(["truth", "class"]), ["truth", "'class'"]),
    ("truth-states-k-rows", lambda d: d["truth"]["states"].pop(), ["truth.states", "4 rows", "3"]),
    ("truth-states-short-row", set_at(["truth", "states", 2], [0.0] * 8), ["truth.states[2]", "9 finite numbers"]),
    ("truth-states-nan", set_at(["truth", "states", 3, 8], NAN), ["truth.states[3]", "NaN"]),
    ("truth-unknown-key", set_at(["truth", "seed"], 3), ["truth", "unknown key 'seed'"]),
]


def test_episode_exact_messages():
    d = valid_episode()
    d["truth"]["class"] = "square"
    with pytest.raises(InputError) as err:
        episode_from_dict(d)
    assert str(err.value) == "truth.class: 'square' is not a class of codebook 'paper-ellipses' (wide, narrow, tilted)"
    d = valid_episode()
    d["noise"]["Q"] = NEG_Q
    with pytest.raises(InputError) as err:
        episode_from_dict(d)
    assert str(err.value) == "noise.Q: not symmetric positive definite (smallest eigenvalue -0.3)"


def test_episode_top_level_not_object():
    with pytest.raises(InputError, match="^episode: expected a JSON object, got"):
        episode_from_dict([1, 2])


def test_camera_value_error_becomes_input_error():
    d = valid_episode()
    d["camera"]["K"][1][0] = 5.0
    with pytest.raises(InputError) as err:
        episode_from_dict(d)
    assert str(err.value).startswith("camera.K: ")
    assert err.value.__cause__ is None and err.value.__suppress_context__  # no chained ValueError traceback


def test_edge_pixels_inside_are_accepted():
    d = valid_episode()
    d["init_observations"][0] = [0.0, 0.0]
    d["steps"][0]["z"] = [639.999, 479.999]
    log = episode_from_dict(d)
    np.testing.assert_array_equal(log.init_observations[0], [0.0, 0.0])


def test_load_episode_prefixes_the_file(tmp_path):
    d = valid_episode()
    d["steps"][2]["z"] = [700.0, 10.0]
    path = tmp_path / "log.json"
    path.write_text(json.dumps(d))
    with pytest.raises(InputError) as err:
        load_episode(path)
    assert str(err.value) == f"{path}: steps[2].z: [700.0, 10.0] is outside the 640 x 480 image"


@pytest.mark.parametrize(
    "text, match",
    [
        (
            json.dumps(valid_episode()).replace('"R": [[10.0, 0.0]', '"R": [[NaN, 0.0]'),
            r"log\.json: noise\.R\[0\]: expected 2 finite numbers, got \[NaN, 0\.0\]",
        ),
        (
            '{"format": "fgmc-episode/1",\n "steps": [1 2]}',
            r"log\.json: not valid JSON \(line 2, column 14: Expecting ',' delimiter\)",
        ),
    ],
    ids=["nan-token", "invalid-json"],
)
def test_load_episode_refuses_a_bad_file(tmp_path, text, match):
    path = tmp_path / "log.json"
    path.write_text(text)
    with pytest.raises(InputError, match=match):
        load_episode(path)


# ----------------------------------------------------------------------------- traces


def make_beliefs(K: int = 3) -> list[GaussianMixtureBelief]:
    rng = np.random.default_rng(0)
    out = []
    for k in range(K + 1):
        mean = rng.normal(size=(3, 9))
        A = rng.normal(size=(3, 9, 9))
        cov = A @ np.transpose(A, (0, 2, 1)) + np.eye(9)
        w = np.array([1.0, 1.0 + k, 1.0 + 3 * k]) if k < K else np.array([0.0, 1e-3, 1.0])
        out.append(GaussianMixtureBelief.from_weights(mean, cov, w, k=k))
    return out


def valid_trace() -> dict:
    return trace_to_dict("ekf", CLASSES, make_beliefs())


def test_trace_layout():
    beliefs = make_beliefs()
    d = trace_to_dict("ekf", CLASSES, beliefs)
    assert d["format"] == TRACE_FORMAT and d["estimator"] == "ekf" and d["classes"] == list(CLASSES)
    assert [s["k"] for s in d["steps"]] == [0, 1, 2, 3]
    s = d["steps"][2]
    assert set(s) == {"k", "weights", "entropy", "map_class", "mean", "cov"}
    assert s["map_class"] == "tilted"
    assert math.isclose(sum(s["weights"].values()), 1.0, abs_tol=1e-12)
    assert math.isclose(s["entropy"], beliefs[2].entropy)
    assert d["steps"][3]["weights"]["wide"] == 0.0
    assert len(s["mean"]["narrow"]) == 9 and np.asarray(s["cov"]["narrow"]).shape == (9, 9)
    json.dumps(d, allow_nan=False)  # plain JSON types only


def test_trace_round_trip(tmp_path):
    beliefs = make_beliefs()
    trace = trace_from_dict(json.loads(json.dumps(trace_to_dict("isam2", CLASSES, beliefs))))
    assert isinstance(trace, Trace) and trace.estimator == "isam2" and trace.class_names == CLASSES
    assert len(trace.beliefs) == 4
    for a, b in zip(trace.beliefs, beliefs, strict=True):
        assert a.k == b.k
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.cov, b.cov)
        np.testing.assert_allclose(a.weights, b.weights, rtol=1e-12, atol=1e-300)
    path = tmp_path / "t" / "trace.json"
    save_trace(trace, path)
    again = load_trace(path)
    assert again.to_dict()["steps"][1]["mean"] == trace.to_dict()["steps"][1]["mean"]


def test_trace_to_dict_refuses_beliefs_out_of_order():
    beliefs = make_beliefs()
    with pytest.raises(ValueError, match="k = 2"):
        trace_to_dict("ekf", CLASSES, [beliefs[0], beliefs[2]])
    with pytest.raises(ValueError, match="hypotheses"):
        trace_to_dict("ekf", CLASSES[:2], beliefs)


def _step_set(k, key, value):
    return set_at(["steps", k, key], value)


def _step_weights(k, weights):
    def mutate(d):
        d["steps"][k]["weights"] = dict(zip(CLASSES, weights, strict=True))

    return mutate


BAD_TRACES = [
    ("format-wrong", set_at(["format"], "fgmc-trace/0"), ["trace.format", "'fgmc-trace/0'"]),
    ("format-missing", delete_at(["format"]), ["trace.format", "missing"]),
    ("estimator-missing", delete_at(["estimator"]), ["trace", "'estimator'"]),
    ("estimator-empty", set_at(["estimator"], ""), ["trace.estimator"]),
    ("classes-empty", set_at(["classes"], []), ["trace.classes"]),
    ("classes-duplicate", set_at(["classes"], ["wide", "wide", "tilted"]), ["trace.classes[1]", "'wide'"]),
    ("classes-not-strings", set_at(["classes"], ["wide", 2, "tilted"]), ["trace.classes[1]", "2"]),
    ("steps-empty", set_at(["steps"], []), ["trace.steps", "k = 0"]),
    ("step-key-missing", delete_at(["steps", 1, "entropy"]), ["trace.steps[1]", "'entropy'"]),
    ("step-key-unknown", _step_set(1, "time", 0.1), ["trace.steps[1]", "'time'"]),
    ("k-out-of-order", _step_set(2, "k", 3), ["trace.steps[2].k", "expected 2", "3"]),
    ("k-not-int", _step_set(0, "k", 0.0), ["trace.steps[0].k", "0.0"]),
    ("weights-sum", _step_weights(1, [0.5, 0.3, 0.1]), ["trace.steps[1].weights", "sum", "0.9"]),
    ("weights-negative", _step_weights(1, [-0.1, 0.6, 0.5]), ["trace.steps[1].weights.wide", "-0.1"]),
    ("weights-nan", _step_weights(1, [NAN, 0.5, 0.5]), ["trace.steps[1].weights.wide", "NaN"]),
    (
        "weights-unknown-class",
        lambda d: d["steps"][0]["weights"].update(square=0.0),
        ["trace.steps[0].weights", "'square'"],
    ),
    ("weights-missing-class", delete_at(["steps", 0, "weights", "narrow"]), ["trace.steps[0].weights", "'narrow'"]),
    ("entropy-mismatch", _step_set(1, "entropy", 0.1), ["trace.steps[1].entropy", "0.1"]),
    ("entropy-nan", _step_set(1, "entropy", NAN), ["trace.steps[1].entropy", "NaN"]),
    ("map-class-wrong", _step_set(3, "map_class", "wide"), ["trace.steps[3].map_class", "'wide'", "'tilted'"]),
    ("map-class-unknown", _step_set(3, "map_class", "square"), ["trace.steps[3].map_class", "'square'"]),
    ("mean-short", set_at(["steps", 2, "mean", "narrow"], [0.0] * 8), ["trace.steps[2].mean.narrow", "9"]),
    ("mean-missing-class", delete_at(["steps", 2, "mean", "narrow"]), ["trace.steps[2].mean", "'narrow'"]),
    ("cov-shape", set_at(["steps", 2, "cov", "wide"], diag([1.0] * 8)), ["trace.steps[2].cov.wide", "9 x 9"]),
    ("cov-nan", set_at(["steps", 2, "cov", "wide", 3, 3], NAN), ["trace.steps[2].cov.wide[3]", "NaN"]),
]


def test_trace_map_class_tie_is_accepted():
    d = valid_trace()
    d["steps"][0]["weights"] = {"wide": 0.5, "narrow": 0.5, "tilted": 0.0}
    d["steps"][0]["entropy"] = math.log(2.0)
    d["steps"][0]["map_class"] = "narrow"
    assert trace_from_dict(d).beliefs[0].map_index in (0, 1)


def test_load_trace_prefixes_the_file(tmp_path):
    d = valid_trace()
    d["steps"][1]["k"] = 5
    path = tmp_path / "trace.json"
    write_json_atomic(path, d)
    with pytest.raises(InputError, match=r"trace\.json: trace\.steps\[1\]\.k: expected 1"):
        load_trace(path)


#: (id, valid object factory, validator, mutation, fragments of the one-line refusal)
BAD_FILES = [(f"episode-{c[0]}", valid_episode, episode_from_dict, *c[1:]) for c in BAD_EPISODES] + [
    (f"trace-{c[0]}", valid_trace, trace_from_dict, *c[1:]) for c in BAD_TRACES
]


@pytest.mark.parametrize(
    "valid, validate, mutate, fragments", [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES]
)
def test_bad_episode_or_trace_is_refused_naming_the_field(valid, validate, mutate, fragments):
    d = valid()
    mutate(d)
    assert_refused(validate, d, fragments)


def _hold(walk_diag, jitter_diag) -> dict:
    return {"walk": diag(walk_diag), "jitter": diag(jitter_diag)}


def test_the_hold_noise_is_optional_and_round_trips():
    assert episode_from_dict(valid_episode()).Q_hold is None  # a log without it: the receiver held exactly
    d = valid_episode()
    d["noise"]["Q_hold"] = _hold([0, 0, 6.2e-4, 1.3e-3, 1.9e-3, 0], [5.4e-4, 5.5e-4, 0, 4.6e-4, 0, 8.9e-4])
    log = episode_from_dict(d)
    assert log.Q_hold.shape == (2, 6, 6)
    assert log.Q_hold[0, 2, 2] == 6.2e-4 and log.Q_hold[1, 5, 5] == 8.9e-4  # walk first, then jitter
    again = episode_to_dict(log)
    assert again["noise"]["Q_hold"] == d["noise"]["Q_hold"]
    assert episode_from_dict(json.loads(json.dumps(again))).Q_hold.tolist() == log.Q_hold.tolist()


@pytest.mark.parametrize(
    ("hold", "fragments"),
    [
        ({"walk": diag([1e-3] * 6)}, ["noise.Q_hold", "jitter"]),
        ({"walk": diag([1e-3] * 6), "jitter": diag([1e-3] * 6), "drift": 1}, ["noise.Q_hold", "drift"]),
        (_hold([1e-3] * 6, [-1e-3] + [0] * 5), ["noise.Q_hold.jitter", "positive semi-definite"]),
        ({"walk": [[1.0] * 6] * 5, "jitter": diag([0] * 6)}, ["noise.Q_hold.walk"]),
        ({"walk": diag([NAN] + [0] * 5), "jitter": diag([0] * 6)}, ["noise.Q_hold.walk"]),
    ],
)
def test_a_bad_hold_noise_is_refused_in_one_line_naming_it(hold, fragments):
    d = valid_episode()
    d["noise"]["Q_hold"] = hold
    assert_refused(episode_from_dict, d, fragments, prefix="noise.Q_hold")
