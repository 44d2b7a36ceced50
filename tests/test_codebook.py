"""Codebooks: the built-ins' geometry, the shipped files, round trips and every refusal."""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import math

import numpy as np
import pytest
from edits import assert_refused, delete_at, set_at

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import (
    BUILTINS,
    CODEBOOK_FORMAT,
    DATA_DIR,
    Codebook,
    builtin_codebook,
    codebook_from_dict,
    load_codebook,
    paper_codebook,
    save_codebook,
    separable_codebook,
)
from fg_motioncomm.formats.jsonio import dumps_json
from fg_motioncomm.models.camera import paper_camera
from fg_motioncomm.reporting.plots import plane_axes, plot_codebook
from fg_motioncomm.scenario import nominal_start


def signed_area_yz(points: np.ndarray) -> float:
    """Shoelace area of the closed polygon in the (y, z) plane; negative = clockwise."""
    y, z = points[:, 1], points[:, 2]
    return 0.5 * float(np.sum(y * np.roll(z, -1) - np.roll(y, -1) * z))


# ----------------------------------------------------------------------------- the paper's codebook


def test_paper_codebook_shape_and_names():
    cb = paper_codebook()
    assert cb.name == "paper-ellipses"
    assert cb.class_names == ("wide", "narrow", "tilted")
    assert cb.waypoints.shape == (3, 6, 3)
    assert (cb.M, cb.n) == (3, 5)
    assert cb.units == "m"


def test_paper_codebook_lies_in_the_plane_x_0_with_an_exactly_shared_top_point():
    W = paper_codebook().waypoints
    assert np.all(W[..., 0] == 0.0)
    assert np.all(W[:, 0] == np.array([0.0, 0.0, 1.0]))
    # w0 is the highest waypoint of every class, and the only one at that height
    assert np.all(W[:, 1:, 2] < 1.0 - 0.3)


@pytest.mark.parametrize("m", range(3))
def test_paper_codebook_runs_clockwise(m):
    W = paper_codebook().waypoints
    assert signed_area_yz(W[m]) < -0.5  # clockwise with y to the right, z up, and not degenerate
    assert W[m, 1, 1] > 0.0  # leaves w0 towards +y (to the right)


def test_paper_wide_ellipse_matches_conventions_example():
    W = paper_codebook().waypoints
    np.testing.assert_array_equal(W[0, 1], [0.0, 0.8, 0.6])
    a_y, a_z = 0.8 / math.sin(math.radians(60.0)), 0.8
    np.testing.assert_allclose((W[0, :, 1] / a_y) ** 2 + ((W[0, :, 2] - 0.2) / a_z) ** 2, 1.0, atol=1e-3)


def test_paper_narrow_ellipse_is_the_wide_one_seen_obliquely():
    W = paper_codebook().waypoints
    np.testing.assert_allclose((W[1, :, 1] / 0.55) ** 2 + ((W[1, :, 2] - 0.2) / 0.8) ** 2, 1.0, atol=1e-3)
    np.testing.assert_array_equal(W[1, :, 2], W[0, :, 2])
    ratio = W[1, 1, 1] / W[0, 1, 1]
    assert 50.0 < math.degrees(math.acos(ratio)) < 56.0


def test_paper_tilted_ellipse_has_its_axes_and_tilt():
    """Fit the conic through the 6 waypoints (5 dof, 6 points: also checks they are on one ellipse)."""
    P = paper_codebook().waypoints[2][:, 1:]
    y, z = P[:, 0], P[:, 1]
    A = np.stack([y * y, y * z, z * z, y, z, np.ones_like(y)], axis=1)
    coef = np.linalg.svd(A)[2][-1]
    assert np.linalg.norm(A @ coef) < 1e-3 * np.linalg.norm(coef)
    a, b, c, d, e, f = coef
    M2 = np.array([[a, b / 2], [b / 2, c]])
    centre = np.linalg.solve(2 * M2, -np.array([d, e]))
    k = -(centre @ M2 @ centre + d * centre[0] + e * centre[1] + f)
    evals, evecs = np.linalg.eigh(M2 / k)
    semi = 1.0 / np.sqrt(evals)  # ascending eigenvalues: major axis first
    np.testing.assert_allclose(semi, [0.85, 0.6], atol=2e-3)
    major = evecs[:, 0]
    tilt = math.degrees(math.acos(abs(major[1])))  # angle from vertical (the z axis)
    assert abs(tilt - 35.0) < 0.5


def test_paper_classes_differ():
    W = paper_codebook().waypoints
    for i, j in itertools.combinations(range(3), 2):
        assert np.max(np.linalg.norm(W[i] - W[j], axis=1)) > 0.3


@pytest.mark.parametrize("make", [paper_codebook, separable_codebook])
def test_builtin_codebook_is_inside_the_image_from_the_nominal_start(make):
    cb = make()
    r = nominal_start(cb.waypoints)
    cam = paper_camera()
    p_cam = cam.to_camera(cb.waypoints.reshape(-1, 3) - r[3:])  # omega = 0: body axes = trajectory axes
    assert np.all(cam.inside(cam.pixels(p_cam), p_cam[:, 2]))


# ----------------------------------------------------------------------------- the separable codebook


def test_separable_codebook_is_far_apart_at_every_waypoint():
    cb = separable_codebook()
    assert cb.name == "separable"
    assert cb.waypoints.shape == (3, 6, 3)
    W = cb.waypoints
    assert np.all(W[..., 0] == 0.0)
    for i, j in itertools.combinations(range(cb.M), 2):
        gaps = np.linalg.norm(W[i, 1:] - W[j, 1:], axis=1)
        assert np.min(gaps) > 0.7, (cb.class_names[i], cb.class_names[j], gaps)
        assert np.mean(gaps) > 1.0
    centre = W.reshape(-1, 3).mean(axis=0)
    assert np.max(np.linalg.norm(W - centre, axis=-1)) < 1.6


@pytest.mark.parametrize("m", range(3))
def test_separable_classes_are_not_collinear(m):
    W = separable_codebook().waypoints[m]
    sv = np.linalg.svd(W - W.mean(axis=0), compute_uv=False)
    assert sv[1] > 0.3  # two in-plane directions: a pose can be fitted to it


# ----------------------------------------------------------------------------- files and round trips


@pytest.mark.parametrize("name", sorted(BUILTINS))
def test_shipped_file_equals_the_generated_codebook(name):
    path = DATA_DIR / f"{name}.json"
    generated = BUILTINS[name]()
    assert json.loads(path.read_text()) == generated.to_dict()
    assert path.read_text() == dumps_json(generated.to_dict()) + "\n", (
        "regenerate with: python -c 'from fg_motioncomm.formats.codebook import write_builtin_codebooks as w; w()'"
    )
    assert load_codebook(path) == generated


@pytest.mark.parametrize("name", sorted(BUILTINS))
def test_load_builtin_by_name(name):
    assert load_codebook(name) == builtin_codebook(name) == BUILTINS[name]()


@pytest.mark.parametrize("make", [paper_codebook, separable_codebook])
def test_dict_round_trip(make):
    cb = make()
    d = cb.to_dict()
    assert d["format"] == CODEBOOK_FORMAT
    back = codebook_from_dict(json.loads(json.dumps(d)))
    assert back == cb
    assert back.class_names == cb.class_names
    np.testing.assert_array_equal(back.waypoints, cb.waypoints)
    assert hash(back) == hash(cb)


def test_file_round_trip(tmp_path):
    cb = paper_codebook()
    path = tmp_path / "sub" / "cb.json"
    save_codebook(cb, path)
    assert load_codebook(path) == cb
    assert load_codebook(str(path)) == cb


def test_codebook_is_immutable():
    cb = paper_codebook()
    with pytest.raises(ValueError):
        cb.waypoints[0, 0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        cb.name = "other"  # type: ignore[misc]


def test_codebooks_that_differ_are_not_equal():
    cb = paper_codebook()
    W = cb.waypoints.copy()
    W[1, 3, 2] += 1e-3
    assert Codebook(cb.name, cb.class_names, W) != cb
    assert Codebook("other", cb.class_names, cb.waypoints) != cb


def test_index():
    cb = paper_codebook()
    assert [cb.index(c) for c in cb.class_names] == [0, 1, 2]
    with pytest.raises(InputError) as err:
        cb.index("square")
    assert "'square'" in str(err.value) and "wide, narrow, tilted" in str(err.value)


# ----------------------------------------------------------------------------- refusals


def valid_dict() -> dict:
    return paper_codebook().to_dict()


NAN, INF = float("nan"), float("inf")


def _call(fn):
    def mutate(d):
        fn(d)
        return d

    return mutate


BAD_CODEBOOKS = [
    ("format-wrong", set_at(["format"], "fgmc-codebook/2"), ["codebook.format", "fgmc-codebook/2"]),
    ("format-missing", delete_at(["format"]), ["codebook.format", "missing"]),
    ("name-missing", delete_at(["name"]), ["codebook", "'name'"]),
    ("classes-missing", delete_at(["classes"]), ["codebook", "'classes'"]),
    ("units-missing", delete_at(["units"]), ["codebook", "'units'"]),
    ("unknown-key", set_at(["colour"], "red"), ["codebook", "'colour'"]),
    ("units-cm", set_at(["units"], "cm"), ["codebook.units", "'cm'"]),
    ("name-empty", set_at(["name"], ""), ["codebook.name", "''"]),
    ("name-number", set_at(["name"], 3), ["codebook.name", "3"]),
    ("classes-list", set_at(["classes"], [[0, 0, 1]]), ["codebook.classes", "JSON object"]),
    ("one-class", _call(lambda d: [d["classes"].pop(c) for c in ("narrow", "tilted")]), ["codebook.classes", "2"]),
    ("empty-class-name", _call(lambda d: d["classes"].update({"": d["classes"]["wide"]})), ["codebook.classes", "''"]),
    ("class-not-list", set_at(["classes", "narrow"], "ellipse"), ["codebook.classes.narrow", "'ellipse'"]),
    (
        "three-waypoints",
        _call(lambda d: [v.__delitem__(slice(3, None)) for v in d["classes"].values()]),
        ["codebook.classes.wide", "at least 4", "3"],
    ),
    ("count-differs", _call(lambda d: d["classes"]["tilted"].pop()), ["codebook.classes.tilted", "6", "5"]),
    ("nan", set_at(["classes", "narrow", 3], [0, NAN, 1]), ["codebook.classes.narrow[3]", "[x, y, z]", "[0, NaN, 1]"]),
    ("infinity", set_at(["classes", "wide", 2], [0.0, INF, 1.0]), ["codebook.classes.wide[2]", "Infinity"]),
    ("minus-infinity", set_at(["classes", "wide", 5], [0.0, 1.0, -INF]), ["codebook.classes.wide[5]", "-Infinity"]),
    ("string-coordinate", set_at(["classes", "tilted", 1], [0, "1", 0]), ["codebook.classes.tilted[1]", "'1'"]),
    ("bool-coordinate", set_at(["classes", "tilted", 4], [0, True, 0]), ["codebook.classes.tilted[4]", "true"]),
    ("null-coordinate", set_at(["classes", "tilted", 4], [0, None, 0]), ["codebook.classes.tilted[4]", "null"]),
    ("null-waypoint", set_at(["classes", "narrow", 2], None), ["codebook.classes.narrow[2]", "null"]),
    ("two-coordinates", set_at(["classes", "narrow", 1], [0.5, 0.6]), ["codebook.classes.narrow[1]", "[0.5, 0.6]"]),
    ("four-coordinates", set_at(["classes", "narrow", 1], [0, 0.5, 0.6, 1]), ["codebook.classes.narrow[1]", "0.6"]),
    (
        "first-waypoint-differs",
        set_at(["classes", "tilted", 0], [0.1, 0, 1]),
        ["codebook.classes.tilted[0]", "[0.1, 0, 1]", "[0, 0, 1]", "'wide'"],
    ),
    (
        "first-waypoint-differs-slightly",
        set_at(["classes", "narrow", 0], [0.0, 1e-6, 1.0]),
        ["codebook.classes.narrow[0]", "1e-06", "'wide'"],
    ),
    ("nan-first-waypoint", set_at(["classes", "wide", 0], [NAN, 0, 1]), ["codebook.classes.wide[0]", "NaN"]),
]


@pytest.mark.parametrize("mutate, fragments", [c[1:] for c in BAD_CODEBOOKS], ids=[c[0] for c in BAD_CODEBOOKS])
def test_bad_codebook_is_refused_naming_the_field(mutate, fragments):
    assert_refused(codebook_from_dict, mutate(copy.deepcopy(valid_dict())), fragments, prefix="codebook")


def test_exact_messages_of_the_spec_examples():
    d = valid_dict()
    d["classes"]["narrow"][3] = [0, NAN, 1]
    with pytest.raises(
        InputError,
        match=r"^codebook\.classes\.narrow\[3\]: expected \[x, y, z\] finite numbers, "
        r"got \[0, NaN, 1\]$",
    ):
        codebook_from_dict(d)
    d = valid_dict()
    d["classes"]["tilted"][0] = [0.1, 0, 1]
    with pytest.raises(InputError) as err:
        codebook_from_dict(d)
    assert str(err.value) == (
        "codebook.classes.tilted[0]: first waypoint [0.1, 0, 1] differs from the shared first waypoint "
        "[0, 0, 1] of class 'wide'"
    )


def test_first_waypoint_just_outside_tolerance_shows_the_gap():
    d = valid_dict()
    d["classes"]["narrow"][0] = [0.0, 0.0, 1.00000001]
    with pytest.raises(InputError, match=r"first waypoint \[0, 0, 1\.00000001\] differs"):
        codebook_from_dict(d)


def test_first_waypoint_within_tolerance_is_shared():
    d = valid_dict()
    d["classes"]["narrow"][0] = [0.0, 1e-12, 1.0]
    assert codebook_from_dict(d).M == 3


def test_not_an_object_is_refused():
    with pytest.raises(InputError, match="^codebook: expected a JSON object"):
        codebook_from_dict([1, 2, 3])


def test_field_prefix_is_used():
    d = valid_dict()
    d["classes"]["wide"][1] = [0, 0]
    with pytest.raises(InputError, match=r"^episode\.codebook\.classes\.wide\[1\]:"):
        codebook_from_dict(d, field="episode.codebook")


@pytest.mark.parametrize(
    "names, waypoints, fragment",
    [
        (("a", "a"), np.zeros((2, 4, 3)), "'a' appears twice"),
        (("a",), np.zeros((1, 4, 3)), "at least 2 classes"),
        (("a", "b"), np.zeros((3, 4, 3)), "shape"),
        (("a", "b"), np.zeros((2, 3, 3)), "at least 4"),
        (("a", ""), np.zeros((2, 4, 3)), "non-empty"),
        (("a", "b"), np.full((2, 4, 3), np.nan), "codebook.classes.a[0]"),
    ],
)
def test_direct_construction_is_validated(names, waypoints, fragment):
    with pytest.raises(InputError) as err:
        Codebook("x", names, waypoints)
    assert fragment in str(err.value)


def test_load_unknown_builtin_name():
    with pytest.raises(InputError) as err:
        load_codebook("square")
    assert "'square'" in str(err.value) and "paper, separable" in str(err.value)
    with pytest.raises(InputError, match="not a built-in"):
        builtin_codebook("square")


def test_load_missing_file(tmp_path):
    path = tmp_path / "nope.json"
    with pytest.raises(InputError, match="nope.json: no such file"):
        load_codebook(path)


def test_load_invalid_json_names_line_and_column(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{"format": "fgmc-codebook/1",\n "name": "x"\n "units": "m"}')
    with pytest.raises(InputError) as err:
        load_codebook(path)
    assert str(err.value).startswith(f"{path}: not valid JSON (line 3, column 2:")


def test_load_invalid_codebook_names_file_and_field(tmp_path):
    d = valid_dict()
    d["classes"]["narrow"][3] = [0, NAN, 1]
    path = tmp_path / "cb.json"
    path.write_text(json.dumps(d))  # json writes the NaN token, which json.loads accepts
    with pytest.raises(InputError) as err:
        load_codebook(path)
    assert str(err.value).startswith(f"{path}: codebook.classes.narrow[3]: ")


def test_duplicate_class_in_file_is_refused(tmp_path):
    path = tmp_path / "dup.json"
    text = json.dumps(valid_dict())
    wide = json.dumps(valid_dict()["classes"]["wide"])
    path.write_text(text.replace('"narrow": ', f'"wide": {wide}, "narrow": '))
    with pytest.raises(InputError, match="duplicate key 'wide'"):
        load_codebook(path)


# ----------------------------------------------------------------------------- plots


def test_plot_codebook_writes_a_png(tmp_path):
    path = plot_codebook(paper_codebook(), tmp_path / "figs" / "paper.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_plane_axes_planar_and_tilted():
    W = paper_codebook().waypoints.reshape(-1, 3)
    right, up, *_ = plane_axes(W)
    np.testing.assert_array_equal(right, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(up, [0.0, 0.0, 1.0])
    c, s = math.cos(0.4), math.sin(0.4)
    yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    right, up, *_ = plane_axes(W @ yaw.T)
    normal = yaw @ np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose([right @ normal, up @ normal, right @ up], 0.0, atol=1e-12)
    np.testing.assert_allclose(up, [0.0, 0.0, 1.0], atol=1e-12)
    assert right[1] > 0.9
