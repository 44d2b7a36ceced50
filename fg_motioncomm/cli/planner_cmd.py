"""``fgmc planner show`` / ``fgmc planner check``: print a planner spec to copy and edit, or validate one."""

from __future__ import annotations

import argparse

from fg_motioncomm.cli.spec_cmd import add_spec_arguments, run_spec


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc planner``."""
    add_spec_arguments(p, "planner", "default, paper")


def run(args: argparse.Namespace) -> int:
    """Show or check the planner."""
    from fg_motioncomm.planners.spec import DEFAULT_PLANNER, resolve_planner

    return run_spec(args, "planner", resolve_planner, DEFAULT_PLANNER)
