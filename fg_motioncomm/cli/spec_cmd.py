"""What ``fgmc decoder`` and ``fgmc planner`` share: ``show`` a spec to copy and edit, ``check`` a file."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any


def add_spec_arguments(p: argparse.ArgumentParser, kind: str, presets: str) -> None:
    """``show NAME|FILE [--out FILE]`` and ``check FILE`` for a ``fgmc-<kind>/1`` spec.

    Parameters
    ----------
    p : argparse.ArgumentParser
    kind : {"decoder", "planner"}
    presets : str
        The preset names, for the help (``"default, paper, ekf-twin"``).
    """
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show_help = f"print a {kind} (a preset or a file) as a complete fgmc-{kind}/1 object, to copy and edit"
    show = sub.add_parser("show", help=show_help, description=show_help)
    show.add_argument(kind, metavar="NAME|FILE", help=f"a preset ({presets}) or a fgmc-{kind}/1 file")
    show.add_argument("--out", default=None, help="write it to this file instead of printing it (default: print)")
    check_help = f"validate a fgmc-{kind}/1 file (exit 2 with the field at fault) and say how it differs from default"
    check = sub.add_parser("check", help=check_help, description=check_help)
    check.add_argument(kind, metavar="FILE", help=f"a fgmc-{kind}/1 file (or a preset name)")


def run_spec(args: argparse.Namespace, kind: str, resolve: Callable[[str], Any], default: Any) -> int:
    """Show or check the spec named by ``args.<kind>`` (``resolve`` reads it; ``default`` is compared against)."""
    from fg_motioncomm.formats.jsonio import check_output_path, json_differences, write_json_atomic

    if args.action == "show" and args.out is not None:
        check_output_path(args.out, "out")
    spec = resolve(getattr(args, kind))
    if args.action == "show":
        if args.out is None:
            sys.stdout.write(json.dumps(spec.to_dict(), indent=2) + "\n")
        else:
            write_json_atomic(args.out, spec.to_dict())
            print(f"wrote {args.out}")
        return 0
    mine, theirs = ({k: v for k, v in s.to_dict().items() if k not in ("format", "name")} for s in (default, spec))
    diff = json_differences(mine, theirs)
    print(f"{getattr(args, kind)}: a valid fgmc-{kind}/1 {kind} {spec.name!r}")
    print("same settings as the default preset" if not diff else "differs from the default preset in:")
    for line in diff:
        print(f"  {line}")
    return 0
