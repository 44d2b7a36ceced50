"""Consistent defaults and help: one default estimator, every --help states its defaults, options that do not
apply are refused alike, and docs/cli.md matches --help."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from fg_motioncomm.cli.main import COMMANDS, build_parser, main
from fg_motioncomm.estimators import DEFAULT_ESTIMATOR

DOCS = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


def command_parsers() -> dict[str, argparse.ArgumentParser]:
    """``{"demo": parser, ..., "codebook show": parser, "codebook check": parser}``."""
    out: dict[str, argparse.ArgumentParser] = {}

    def walk(parser: argparse.ArgumentParser, prefix: str) -> None:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            out[prefix] = parser
        for a in subs:
            for name, sub in a.choices.items():
                walk(sub, f"{prefix} {name}".strip())

    walk(build_parser(), "")
    return out


def options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions if a.option_strings and not isinstance(a, argparse._HelpAction)]


def states_default(a: argparse.Action) -> bool:
    """Whether an option's help says ``(required)``, or ``default`` with the default's value when it has one."""
    text = a.help or ""
    if a.required:
        return "(required)" in text
    if "default" not in text:
        return False
    if a.default is None or isinstance(a.default, bool):
        return True
    return (f"{a.default:g}" if isinstance(a.default, float) else str(a.default)) in text


@pytest.mark.parametrize("command", sorted(command_parsers()))
def test_every_option_states_its_default(command: str) -> None:
    missing = [
        max(a.option_strings, key=len)
        for a in options(command_parsers()[command])
        if not isinstance(a, argparse._StoreTrueAction) and not states_default(a)  # a flag is off unless given
    ]
    assert not missing, f"fgmc {command}: options whose help does not state the default: {missing}"


@pytest.mark.parametrize("command", ["demo", "run", "replay", "render"])
def test_one_default_estimator(command: str) -> None:
    action = next(a for a in options(command_parsers()[command]) if a.dest == "estimator")
    assert action.default == DEFAULT_ESTIMATOR == "isam2"


def test_experiment_and_the_api_use_the_same_default() -> None:
    import inspect

    from fg_motioncomm.running.closed_loop import run_closed_loop, run_episode
    from fg_motioncomm.running.replay import replay

    action = next(a for a in options(command_parsers()["experiment"]) if a.dest == "estimators")
    assert action.default == DEFAULT_ESTIMATOR
    for fn in (replay, run_episode, run_closed_loop):
        assert inspect.signature(fn).parameters["estimator"].default == DEFAULT_ESTIMATOR


def test_the_iterations_default_is_the_planners() -> None:
    from fg_motioncomm.cli.options import MCTS_HOLD_ITERATIONS, MCTS_ITERATIONS
    from fg_motioncomm.planners import HOLD_ITERATIONS, DPWParams

    assert MCTS_ITERATIONS == DPWParams().iterations
    assert MCTS_HOLD_ITERATIONS == HOLD_ITERATIONS


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--policy", "greedy", "--iterations", "50"], "--iterations: applies to the mcts policy"),
        (["run", "--policy", "random", "--max-time", "1"], "--max-time: applies to the mcts policy"),
        (["demo", "--policy", "stay", "--iterations", "50", "--out", "{tmp}/d"], "--iterations: applies to the mcts"),
        (["experiment", "--policies", "greedy", "--iterations", "50", "--out", "{tmp}/e"], "--iterations: applies"),
        (["run", "--estimator", "ekf", "--isam2-lag", "3"], "--isam2-lag: applies to the isam2 estimator"),
        (["demo", "--estimator", "ekf", "--isam2-preset", "ekf-twin", "--out", "{tmp}/d"], "--isam2-preset: applies"),
        (["run", "--threshold", "1.5"], "--threshold: expected a probability between 0 and 1"),
    ],
)
def test_options_that_do_not_apply_are_refused_alike(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    if "applies" in message:
        assert err[0].endswith("which this command does not run")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- docs/cli.md


def doc_rows() -> dict[str, str]:
    """``{"demo": "fgmc demo [--out fgmc-demo] ...", "codebook show": ..., "import rosbag": ...}`` from docs/cli.md."""
    rows = {}
    for line in DOCS.read_text().splitlines():
        m = re.match(r"\| `fgmc ([a-z]+(?: (?:show|check|analyze|design|rosbag))?)(?: |`)(.*?)` \|", line)
        if m:
            rows[m.group(1)] = m.group(2).replace("\\|", "|")
    return rows


def test_every_command_has_a_row() -> None:
    assert set(doc_rows()) == set(command_parsers())
    assert {c.split()[0] for c in doc_rows()} == set(COMMANDS)


@pytest.mark.parametrize("command", sorted(command_parsers()))
def test_docs_match_help(command: str) -> None:
    """The row names every option of --help and no other; a value written for an option is its default."""
    row = doc_rows()[command]
    parser = command_parsers()[command]
    flags = {}
    for a in options(parser):  # a --X / --no-X pair is written as both
        pair = isinstance(a, argparse.BooleanOptionalAction)
        flags.update({s: a for s in (a.option_strings if pair else [max(a.option_strings, key=len)])})
    written = dict(re.findall(r"(--[a-z0-9-]+)(?: ([^\s\]]+))?", row))
    assert set(written) == set(flags), f"docs/cli.md `fgmc {command}`: {sorted(set(written) ^ set(flags))}"
    for flag, value in written.items():
        a = flags[flag]
        if not value or value.isupper() or value.startswith(("tcp:", "episode.", "LOG", "N")):
            continue  # a metavar (FILE, N, S, PNG, ...), not a value
        first = value.split("|")[0]
        if a.default is None:
            continue  # a value to give (an example), not a default
        if isinstance(a.default, float):
            assert float(first) == a.default, (command, flag, value)
        else:
            assert first == str(a.default), (command, flag, value, a.default)
        if a.choices and "|" in value:
            assert set(value.split("|")) <= set(a.choices), (command, flag, value)
