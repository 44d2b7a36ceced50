"""``fgmc codebook check``: a valid file the model cannot decode or initialise from is refused, naming the class once;
every command that flies a codebook runs the same check before any work; names never become paths."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.codebooks import check as codebook_check
from fg_motioncomm.codebooks.check import check_codebook, load_checked_codebook, rigid_distance
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.init import MIN_OBSERVATIONS, PLANAR_TOL
from fg_motioncomm.formats.codebook import BUILTINS, builtin_codebook, codebook_from_dict, paper_codebook

PAPER = paper_codebook().to_dict()


def edited(edit) -> dict:
    d = copy.deepcopy(PAPER)
    edit(d["classes"])
    return d


def collinear(c: dict) -> None:
    c["narrow"] = [[0.0, 0.0, 1.0 - 0.3 * j] for j in range(6)]


def three_distinct(c: dict) -> None:
    c["narrow"] = [[0.0, 0.0, 1.0], [0.0, 0.5, 0.5], [0.0, 0.5, 0.5], [0.0, -0.5, 0.5], [0.0, -0.5, 0.5],
                   [0.0, 0.0, 1.0]]  # fmt: skip


def all_coincide(c: dict) -> None:
    c["narrow"] = [[0.0, 0.0, 1.0]] * 6


def identical(c: dict) -> None:
    c["tilted"] = copy.deepcopy(c["wide"])


def nearly_identical(c: dict) -> None:
    c["tilted"] = [[x, y + (0.004 if j else 0.0), z] for j, (x, y, z) in enumerate(c["wide"])]


def mirrored(c: dict) -> None:
    c["tilted"] = [[x, -y, z] for x, y, z in c["tilted"]]
    c["narrow"] = [[x, -y, z] for x, y, z in c["tilted"]]  # tilted's mirror image in the plane x = 0


def huge(c: dict) -> None:
    c["wide"] = [[x, 6.0 * y, z] for x, y, z in c["wide"]]


def tiny(c: dict) -> None:
    c["narrow"] = [[x, 0.0005 * y, 1.0 + 0.0005 * (z - 1.0)] for x, y, z in c["narrow"]]  # a millimetre wide


REFUSED = {
    "collinear": (collinear, "narrow", "collinear"),
    "three_distinct": (three_distinct, "narrow", "only 3 distinct waypoints"),
    "all_coincide": (all_coincide, "narrow", "all waypoints coincide"),
    "identical": (identical, "tilted", "the same trajectory as class 'wide' (waypoints at most 0.000 m apart"),
    "nearly_identical": (nearly_identical, "tilted", "at most 0.004 m apart"),
    "mirrored": (mirrored, "tilted", "class 'narrow' turned rigidly (e.g. mirrored in its plane) is within"),
    "huge": (huge, "wide", "too large to be seen from the start 4.2 m"),
    "tiny": (tiny, "narrow", "too small to be seen from the start 4.2 m"),
}


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_the_check_refuses_what_the_model_cannot_do(case: str) -> None:
    edit, cls, needle = REFUSED[case]
    cb = codebook_from_dict(edited(edit))  # a valid fgmc-codebook/1 file ...
    with pytest.raises(InputError) as err:
        check_codebook(cb)  # ... that the model cannot use
    message = str(err.value)
    assert message.startswith(f"codebook.classes.{cls}: ") and needle in message, message
    assert message.count(cls) == 1 or case in ("identical", "nearly_identical")  # the class named once


@pytest.mark.parametrize("name", sorted(BUILTINS))
def test_the_builtins_pass(name: str) -> None:
    report = check_codebook(builtin_codebook(name))
    assert set(report.image_span_px) == set(builtin_codebook(name).class_names)
    assert min(report.image_span_px.values()) > 100 and report.closest_pair[2] > 0.1


def test_the_tolerances_are_the_initialisations() -> None:
    assert codebook_check.COLLINEAR_TOL == PLANAR_TOL
    assert codebook_check.MIN_DISTINCT_WAYPOINTS == MIN_OBSERVATIONS


def test_rigid_distance_sees_rotations_and_mirror_images() -> None:
    w = np.array(paper_codebook().waypoints)[2]
    R = np.array([[math.cos(1.0), -math.sin(1.0), 0.0], [math.sin(1.0), math.cos(1.0), 0.0], [0.0, 0.0, 1.0]])
    assert rigid_distance(w, w @ R.T + [1.0, 2.0, 3.0]) < 1e-12
    assert rigid_distance(w, w * [1.0, -1.0, 1.0]) < 1e-12  # the mirror image in the plane x = 0
    assert rigid_distance(w, np.array(paper_codebook().waypoints)[0]) > 0.1


# ----------------------------------------------------------------------------- the CLI


def write(tmp_path: Path, d: dict, name: str = "cb.json") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


def test_cli_check_refuses_with_one_line_naming_file_and_class(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write(tmp_path, edited(collinear))
    assert main(["codebook", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"fgmc codebook: error: {path}: codebook.classes.narrow: the waypoints are collinear")
    assert err[0].count("narrow") == 1 and "waypoints[" not in err[0]


def test_cli_check_accepts_the_builtins(capsys: pytest.CaptureFixture[str]) -> None:
    for name in sorted(BUILTINS):
        assert main(["codebook", "check", name]) == 0
        out = capsys.readouterr().out
        assert "the model can initialise from and decode every class" in out and "closest classes" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["codebook", "show", "{cb}", "--out", "{tmp}/cb.png"],
        ["simulate", "--codebook", "{cb}", "--out", "{tmp}/ep.json"],
        ["run", "--codebook", "{cb}", "--steps", "2", "--out", "{tmp}/ep.json"],
        ["demo", "--codebook", "{cb}", "--steps", "2", "--out", "{tmp}/demo"],
        ["experiment", "--codebook", "{cb}", "--episodes", "1", "--steps", "1", "--out", "{tmp}/run"],
    ],
    ids=lambda a: a[0] if a[0] != "codebook" else "show",
)
def test_every_command_that_flies_a_codebook_checks_it_first(
    argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "in").mkdir()
    path = write(tmp_path / "in", edited(mirrored))
    work = tmp_path / "work"
    work.mkdir()
    import fg_motioncomm.running.closed_loop as closed_loop

    monkeypatch.setattr(closed_loop, "run_closed_loop", lambda *a, **k: pytest.fail("work started"))
    args = [a.replace("{cb}", str(path)).replace("{tmp}", str(work)) for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{path}: codebook.classes.tilted:" in err[0] and "turned rigidly" in err[0]
    assert list(work.iterdir()) == []  # nothing written, no folder made


def test_replay_of_a_log_whose_class_cannot_be_initialised_names_file_and_class_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "ep.json"
    assert main(["simulate", "--steps", "2", "--seed", "1", "--out", str(log)]) == 0
    d = json.loads(log.read_text())
    collinear(d["codebook"]["classes"])  # a file written by hand, or by another tool
    log.write_text(json.dumps(d))
    capsys.readouterr()
    assert main(["replay", str(log)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"fgmc replay: error: {log}: codebook.classes.narrow: ")
    assert "collinear" in err[0] and err[0].count("waypoints:") == 0 and "waypoints[" not in err[0]


def test_a_name_never_becomes_a_path(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch) -> None:
    d = copy.deepcopy(PAPER)
    d["name"] = "../../x"
    work = tmp_path / "a" / "b" / "work"
    work.mkdir(parents=True)
    path = write(tmp_path, d)
    monkeypatch.chdir(work)
    assert main(["codebook", "show", str(path)]) == 0
    assert "wrote codebook-x.png" in capsys.readouterr().out
    assert sorted(p.name for p in work.iterdir()) == ["codebook-x.png"]
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["b"]  # nothing written or made above
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "cb.json"]


@pytest.mark.parametrize(
    ("name", "stem"), [("../../x", "x"), ("/etc/passwd", "etc_passwd"), ("..", "codebook"), ("a b/c", "a_b_c")]
)
def test_safe_file_stem(name: str, stem: str) -> None:
    from fg_motioncomm.formats.jsonio import safe_file_stem

    assert safe_file_stem(name, "codebook") == stem


def test_load_checked_codebook_names_a_builtin() -> None:
    cb, report = load_checked_codebook("paper")
    assert cb.name == "paper-ellipses" and report.start_distance_m == 4.2
