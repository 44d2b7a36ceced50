"""``fgmc planner show`` / ``fgmc planner check``: print a planner spec to copy and edit, or validate one."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc planner``."""
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show_help = "print a planner (a preset or a file) as a complete fgmc-planner/1 object, to copy and edit"
    show = sub.add_parser("show", help=show_help, description=show_help)
    show.add_argument("planner", metavar="NAME|FILE", help="a preset (default, paper) or a fgmc-planner/1 file")
    show.add_argument("--out", default=None, help="write it to this file instead of printing it (default: print)")
    check_help = "validate a fgmc-planner/1 file (exit 2 with the field at fault) and say how it differs from default"
    check = sub.add_parser("check", help=check_help, description=check_help)
    check.add_argument("planner", metavar="FILE", help="a fgmc-planner/1 file (or a preset name)")


def run(args: argparse.Namespace) -> int:
    """Show or check the planner."""
    import json
    import sys

    from fg_motioncomm.formats.jsonio import check_output_path, json_differences
    from fg_motioncomm.planners.spec import DEFAULT_PLANNER, resolve_planner, save_planner

    if args.action == "show" and args.out is not None:
        check_output_path(args.out, "out")
    spec = resolve_planner(args.planner)
    if args.action == "show":
        if args.out is None:
            sys.stdout.write(json.dumps(spec.to_dict(), indent=2) + "\n")
        else:
            save_planner(spec, args.out)
            print(f"wrote {args.out}")
        return 0
    mine, theirs = ({k: v for k, v in s.to_dict().items() if k != "name"} for s in (DEFAULT_PLANNER, spec))
    diff = json_differences(mine, theirs)
    print(f"{args.planner}: a valid fgmc-planner/1 planner {spec.name!r}")
    print("same settings as the default preset" if not diff else "differs from the default preset in:")
    for line in diff:
        print(f"  {line}")
    return 0
