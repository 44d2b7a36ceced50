"""The planner spec: a validated value with presets, read from files or ``NAME,key=value`` and recorded in logs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.cli.options import planner_from, spec_argument
from fg_motioncomm.errors import InputError
from fg_motioncomm.planners import HOLD_ITERATIONS, DPWParams
from fg_motioncomm.planners.spec import (
    DEFAULT_PLANNER,
    PLANNER_PRESETS,
    PlannerSpec,
    planner_from_dict,
    resolve_planner,
    save_planner,
)


def test_the_presets_are_table_one_and_the_projects_budget() -> None:
    """paper: Table I and Sec. VI-B (400 iterations, depth 3, k_ucb 10, moves only); default: budget by action set."""
    paper = PLANNER_PRESETS["paper"]
    assert paper.dpw(True) == paper.dpw(False) == DPWParams(k_ucb=10.0, C=3.0, alpha=0.1, C_u=10.0, alpha_u=0.3,
                                                             depth=3, iterations=400)  # fmt: skip
    assert paper.hold_action is False and paper.hold is False
    assert DEFAULT_PLANNER.dpw(False).iterations == 400 and DEFAULT_PLANNER.dpw(True).iterations == HOLD_ITERATIONS
    assert DEFAULT_PLANNER.hold_action is None  # the message default decides


def test_the_default_root_and_keys_left_out() -> None:
    """default: the ablation's root (k_ucb 1, common random numbers, most visits) on Table I's widening;
    a file's keys left out come from the preset its name names, else from default."""
    d = DEFAULT_PLANNER.dpw(False)
    assert (d.k_ucb, d.crn, d.final) == (1.0, True, "visits")
    assert (d.C, d.alpha, d.C_u, d.alpha_u, d.depth) == (3.0, 0.1, 10.0, 0.3, 3)
    assert planner_from_dict({"name": "paper"}) == PLANNER_PRESETS["paper"]
    assert planner_from_dict({"name": "paper", "iterations": 50}) == PLANNER_PRESETS["paper"].replace(iterations=50)
    mine = planner_from_dict({"name": "mine", "depth": 2})
    assert mine == DEFAULT_PLANNER.replace(name="mine", depth=2)


@pytest.mark.parametrize("name", sorted(PLANNER_PRESETS))
def test_a_planner_round_trips_through_its_file(name: str, tmp_path: Path) -> None:
    spec = PLANNER_PRESETS[name]
    path = tmp_path / "p.json"
    save_planner(spec, path)
    assert resolve_planner(str(path)) == spec == planner_from_dict(json.loads(path.read_text()))


@pytest.mark.parametrize(
    ("obj", "message"),
    [
        ({"iterations": 0}, "iterations: expected a whole number >= 1 or null, got 0"),
        ({"iterations": 2.5}, "iterations: expected a whole number >= 1 or null, got 2.5"),
        ({"max_time_s": 0}, "max_time_s: expected a positive number of seconds or null, got 0.0"),
        ({"alpha": 1.5}, "alpha: must be in ]0, 1[, got 1.5"),
        ({"depth": 0}, "depth: must be a positive integer, got 0"),
        ({"final": "best"}, "final: expected one of mean, visits, lcb, got 'best'"),
        ({"crn": "yes"}, "crn: expected true or false, got 'yes'"),
        ({"hold": True, "hold_action": True}, "hold_action: the receiver already holds through the whole message"),
        ({"hold": "yes"}, "hold: expected true or false, got 'yes'"),
        ({"budget": 3}, "budget: unknown key"),
        ({"format": "fgmc-planner/9"}, "format: expected 'fgmc-planner/1'"),
    ],
)
def test_a_bad_planner_is_refused_with_the_field(obj: dict, message: str) -> None:
    with pytest.raises(InputError) as err:
        planner_from_dict(obj, "p.json")
    assert str(err.value).startswith("p.json: ") and message in str(err.value)


def test_changed_keys_after_a_name_are_parsed_as_json_values() -> None:
    assert spec_argument("paper,iterations=50,max_time_s=1.5") == ("paper", {"iterations": 50, "max_time_s": 1.5})
    assert spec_argument("hold=true") == (None, {"hold": True})
    assert spec_argument("default,start.modes=1,isam2.chart=paper") == (
        "default", {"start": {"modes": 1}, "isam2": {"chart": "paper"}}
    )
    assert spec_argument("mixture=null") == (None, {"mixture": None})
    with pytest.raises(InputError, match="expected NAME|FILE"):
        spec_argument("paper,default")
    spec = planner_from(argparse.Namespace(planner="paper,iterations=50"))
    assert spec == PLANNER_PRESETS["paper"].replace(iterations=50)


def test_a_run_records_what_its_planner_searched(tmp_path: Path) -> None:
    out = tmp_path / "l.json"
    assert main(["run", "--steps", "2", "--estimator", "ekf", "--planner", "paper,iterations=24", "--quiet",
                 "--out", str(out)]) == 0  # fmt: skip
    planner = json.loads(out.read_text())["planner"]
    assert planner["policy"] == "mcts" and planner["iterations"] == 24 and planner["hold_action"] is False


def test_planner_show_prints_a_preset_that_check_takes_back(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["planner", "show", "paper"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert PlannerSpec(**{k: v for k, v in shown.items() if k != "format"}) == PLANNER_PRESETS["paper"]
    path = tmp_path / "p.json"
    path.write_text(json.dumps({**shown, "iterations": 64}))
    assert main(["planner", "check", str(path)]) == 0
    assert "iterations: null -> 64" in capsys.readouterr().out
