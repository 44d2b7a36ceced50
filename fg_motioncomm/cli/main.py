"""Entry point of ``fgmc``: one argparse parser, one lazily imported module per command.

Known user errors (:class:`~fg_motioncomm.errors.InputError`) become one line on stderr and
exit code 2; Ctrl-C exits with 130. The library names its own parameters in its messages
(``steps: must be at least 1``); :func:`with_flag` puts the command's flag in their place
(``--steps: must be at least 1``).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

#: command -> (module under fg_motioncomm.cli, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("demo_cmd", "the main demo: decode one paper-scenario episode live and draw it"),
    "simulate": ("simulate_cmd", "sample an episode from a world and write a fgmc-episode/1 log"),
    "replay": ("replay_cmd", "run an estimator over an episode log: per-step table, verdict, fgmc-trace/1 trace"),
    "compare": ("compare_cmd", "replay episode logs with several estimators and compare them"),
    "codebook": (
        "codebook_cmd",
        "check, show, analyze or design a trajectory codebook, or draw a seeded look-alike one",
    ),
    "decoder": ("decoder_cmd", "print a decoder preset to copy and edit, or check a decoder file"),
    "planner": ("planner_cmd", "print a planner preset to copy and edit, or check a planner file"),
    "run": ("run_cmd", "run one closed-loop episode (plan, act, observe, update) and write a fgmc-episode/1 log"),
    "send": ("send_cmd", "send a text as a symbol stream in one closed-loop episode and print what was decoded"),
    "bench": ("bench_cmd", "time the belief update, the estimators, the decoder and the planners (median of runs)"),
    "render": ("render_cmd", "draw an episode log: camera view per step (GIF/MP4) and a top-down plot (PNG)"),
    "experiment": ("experiment_cmd", "paired evaluation: episodes x policies x estimators x worlds (resumable)"),
    "plot": ("plot_cmd", "redraw the figures of an experiment run from its saved files"),
    "import": ("import_cmd", "turn a recording (a ROS 2 bag) into a fgmc-episode/1 log"),
    "export": ("export_cmd", "write an episode log (and its trace) as a recording (a ROS 2 bag)"),
}


#: Library parameter names whose flag is not ``--`` + the argparse destination.
PARAMETER_FLAGS: dict[str, str] = {
    "path": "--out",
    "out_dir": "--out",
    "scheduler": "--workers",
}


def with_flag(err: Exception, parser: argparse.ArgumentParser) -> str:
    """An error's library message with its parameter names replaced by the command's flags.

    ``"steps: must be at least 1, got 0"`` becomes ``"--steps: must be at least 1, got 0"`` when
    the command has an option whose destination is ``steps`` (or a :data:`PARAMETER_FLAGS`
    entry names it); the names in ``err.mentions`` (:class:`~fg_motioncomm.errors.InputError`)
    are replaced inside the message too. Any other message (a file's field, an already flagged
    one) is unchanged.
    """
    import re

    def longest(options: list[str]) -> str:  # "--hold-action", not its "--no-hold-action"
        return max([o for o in options if not o.startswith("--no-")] or options, key=len)

    flags = {  # an old flag name kept for scripts (its help hidden) does not name the destination
        a.dest: longest(a.option_strings)
        for a in _all_actions(parser)
        if a.option_strings and a.help != argparse.SUPPRESS
    }

    def flag_of(name: str) -> str | None:
        alias = PARAMETER_FLAGS.get(name)
        return flags.get(name) or (alias if alias in flags.values() else None)

    message = str(err)
    field, sep, rest = message.partition(": ")
    if sep and field.isidentifier() and flag_of(field):
        message = f"{flag_of(field)}: {rest}"
    for name in getattr(err, "mentions", ()):
        if flag_of(name):
            message = re.sub(rf"(?<= ){re.escape(name)}\b(?![/.])", flag_of(name), message)
    return message


def _all_actions(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    """The parser's actions and those of its sub-commands (``fgmc codebook show --out``)."""
    out = []
    for action in parser._actions:
        out.append(action)
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                out += _all_actions(sub)
    return out


def build_parser() -> argparse.ArgumentParser:
    """The full parser (imports every command module; used for --help and by tests)."""
    parser = argparse.ArgumentParser(prog="fgmc", description="Active motion-based communication toolkit.")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        mod = importlib.import_module(f"fg_motioncomm.cli.{module}")
        mod.add_arguments(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def _command_parser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser:
    """The sub-parser of ``command`` (its options name the flags of :func:`with_flag`)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices[command]
    return parser


def _version() -> str:
    from fg_motioncomm import __version__

    return f"fgmc {__version__}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``fgmc``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    if command in COMMANDS:
        # Only the chosen command's module (and its heavy imports) is loaded.
        module_name, help_text = COMMANDS[command]
        parser = argparse.ArgumentParser(prog="fgmc")
        sub = parser.add_subparsers(dest="command")
        mod = importlib.import_module(f"fg_motioncomm.cli.{module_name}")
        mod.add_arguments(sub.add_parser(command, help=help_text, description=help_text))
    else:
        parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if unknown:  # the command's own usage, not the top level's (the action's, for codebook show and the like)
        sub_parser = _command_parser(parser, args.command)
        action = getattr(args, "action", None)
        if action is not None:
            sub_parser = _command_parser(sub_parser, action)
        sub_parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    from fg_motioncomm.errors import EstimatorError, InputError

    mod = importlib.import_module(f"fg_motioncomm.cli.{COMMANDS[args.command][0]}")
    try:
        return int(mod.run(args) or 0)
    except InputError as err:
        message = with_flag(err, _command_parser(parser, args.command))
        print(f"fgmc {args.command}: error: {message}", file=sys.stderr)
        return 2
    except EstimatorError as err:
        print(f"fgmc {args.command}: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"fgmc {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
