"""Entry point of ``fgmc``: one argparse parser, one lazily imported module per command.

Known user errors (:class:`~fg_motioncomm.errors.InputError`) become one line on stderr and
exit code 2; Ctrl-C exits with 130.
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
    "replay": ("replay_cmd", "run an estimator over an episode log and write a fgmc-trace/1 trace"),
    "compare": ("compare_cmd", "replay episode logs with several estimators and compare them"),
    "codebook": ("codebook_cmd", "show or check a trajectory codebook"),
    "run": ("run_cmd", "run one closed-loop episode (plan, act, observe, update) and write a fgmc-episode/1 log"),
    "bench": ("bench_cmd", "benchmark belief updates (median of repeated runs)"),
    "render": ("render_cmd", "draw an episode log: camera view per step (GIF/MP4) and a top-down plot (PNG)"),
    "experiment": ("experiment_cmd", "paired evaluation: episodes x policies x estimators x worlds (resumable)"),
    "plot": ("plot_cmd", "redraw the figures of an experiment run from its saved files"),
}


def build_parser() -> argparse.ArgumentParser:
    """The full parser (imports every command module; used for --help and by tests)."""
    parser = argparse.ArgumentParser(prog="fgmc", description="Active motion-based communication toolkit.")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        mod = importlib.import_module(f"fg_motioncomm.cli.{module}")
        mod.add_arguments(sub.add_parser(name, help=help_text, description=help_text))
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
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    from fg_motioncomm.errors import EstimatorError, InputError

    mod = importlib.import_module(f"fg_motioncomm.cli.{COMMANDS[args.command][0]}")
    try:
        return int(mod.run(args) or 0)
    except InputError as err:
        print(f"fgmc {args.command}: error: {err}", file=sys.stderr)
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
