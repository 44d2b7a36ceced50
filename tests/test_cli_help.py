"""Consistent defaults and help: one default estimator, every --help states its defaults, options that do not
apply are refused alike, and docs/cli.md matches --help."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.estimators import DEFAULT_ESTIMATOR

DOCS = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


def command_parsers() -> dict[str, argparse.ArgumentParser]:
    """``{"demo": parser, ..., "codebook show": parser, "codebook check": parser}``."""
    from fg_motioncomm.cli.reference import command_parsers as parsers

    return parsers()


def options(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [
        a
        for a in parser._actions
        if a.option_strings and not isinstance(a, argparse._HelpAction) and a.help != argparse.SUPPRESS
    ]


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


DECODING = ["demo", "run", "send", "replay", "compare", "experiment", "render"]


@pytest.mark.parametrize("command", DECODING)
def test_every_decoding_command_takes_a_decoder_and_defaults_to_the_default_preset(command: str) -> None:
    """``--decoder`` everywhere a command decodes; left out, the default preset (its estimator isam2)."""
    from fg_motioncomm.cli.options import decoder_from
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER

    acts = {a.dest: a for a in options(command_parsers()[command])}
    assert acts["decoder"].default is None
    if "estimator" in acts:  # the one common override: none unless given
        assert acts["estimator"].default is None
    args = argparse.Namespace(decoder=None, estimator=None)
    assert decoder_from(args) == DEFAULT_DECODER and DEFAULT_DECODER.estimator == DEFAULT_ESTIMATOR == "isam2"
    args = argparse.Namespace(decoder="paper", estimator="isam2")
    spec = decoder_from(args)
    assert (spec.name, spec.estimator, spec.innovation_dof) == ("paper", "isam2", None)


def test_experiment_and_the_api_use_the_same_default() -> None:
    import inspect

    from fg_motioncomm.running.closed_loop import run_closed_loop, run_episode
    from fg_motioncomm.running.message import run_message
    from fg_motioncomm.running.replay import replay

    action = next(a for a in options(command_parsers()["experiment"]) if a.dest == "estimators")
    assert action.default is None  # the decoder's estimator
    for fn in (replay, run_episode, run_closed_loop, run_message):
        params = inspect.signature(fn).parameters
        assert params["estimator"].default is None and params["decoder"].default is None


def test_the_cli_policies_are_the_planners() -> None:
    from fg_motioncomm.cli.options import POLICIES as CLI_POLICIES
    from fg_motioncomm.planners import POLICIES

    assert CLI_POLICIES == POLICIES


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--planner", "iterations=0"], "--planner: iterations=0: iterations: expected a whole number >= 1"),
        (["run", "--planner", "max_time_s=-1"], "--planner: max_time_s=-1: max_time_s: expected a positive number"),
        (["demo", "--planner", "fast", "--out", "{tmp}/d"], "--planner: unknown preset 'fast' (choose from"),
        (["experiment", "--planner", "k_ucb=x", "--out", "{tmp}/e"], "--planner: k_ucb=x: k_ucb: expected a number"),
        (["send", "A", "--planner", "hold=true,hold_action=true"], "hold_action: the receiver already holds"),
        (["run", "--decoder", "paper,start.modes=0"], "--decoder: paper,start.modes=0: start.modes: expected a whole"),
        (["run", "--decoder", "nosuch"], "--decoder: unknown preset 'nosuch' (choose from default, paper, ekf-twin"),
        (["demo", "--decoder", "{tmp}/d.json", "--out", "{tmp}/d"], "--decoder: {tmp}/d.json: no such decoder file"),
        (["run", "--estimator", "ukf"], "--estimator: unknown estimator 'ukf'"),
        (["experiment", "--decoder", "x", "--out", "{tmp}/e"], "--decoder: unknown preset 'x'"),
    ],
)
def test_options_that_do_not_apply_are_refused_alike(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    message = message.replace("{tmp}", str(tmp_path))
    assert len(err) == 1 and message in err[0], err
    if "applies" in message:
        assert err[0].endswith("which this command does not run")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- docs/cli.md


def test_docs_carry_the_options_tables_of_help() -> None:
    """docs/cli.md's options section is exactly what the parsers give (regenerate it when an option changes)."""
    from fg_motioncomm.cli.reference import BEGIN, END, reference_markdown

    text = DOCS.read_text()
    assert BEGIN in text and END in text
    block = text[text.index(BEGIN) : text.index(END) + len(END)] + "\n"
    assert block == reference_markdown(), "docs/cli.md: run `python -m fg_motioncomm.cli.reference` and paste it"


@pytest.mark.parametrize("command", sorted(command_parsers()))
def test_every_command_has_its_table_and_each_option_a_row_with_its_default(command: str) -> None:
    """Independent of the generator: each option of --help appears in the command's table, its default named."""
    text = DOCS.read_text()
    head = f"### `fgmc {command}`"
    assert head in text, head
    section = text[text.index(head) :].split("\n### ", 1)[0]
    for a in options(command_parsers()[command]):
        flag = max(a.option_strings, key=len)
        row = next((line for line in section.splitlines() if f"`{flag}`" in line), None)
        assert row is not None, f"docs/cli.md `fgmc {command}`: no row for {flag}"
        if a.default not in (None, False, True) and not a.required:
            shown = f"{a.default:g}" if isinstance(a.default, float) else str(a.default)
            assert shown in row, (command, flag, a.default)


#: The most options a command may have, ``-h`` included.
MAX_OPTIONS = 14


@pytest.mark.parametrize("command", sorted(command_parsers()))
def test_no_command_has_more_than_fourteen_options(command: str) -> None:
    # an old flag name kept for scripts (its help hidden) is not an option the user sees
    n = sum(1 for a in command_parsers()[command]._actions if a.option_strings and a.help != argparse.SUPPRESS)
    assert n <= MAX_OPTIONS, f"fgmc {command}: {n} options (with -h), more than {MAX_OPTIONS}"


def test_the_planner_help_states_the_hold_budget() -> None:
    from fg_motioncomm.planners import HOLD_ITERATIONS

    planner = next(a for a in options(command_parsers()["run"]) if "--planner" in a.option_strings)
    assert f"400 MCTS iterations moving, {HOLD_ITERATIONS} where the receiver may hold" in planner.help
