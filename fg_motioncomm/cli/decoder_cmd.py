"""``fgmc decoder show`` / ``fgmc decoder check``: print a decoder spec to copy and edit, or validate one."""

from __future__ import annotations

import argparse

from fg_motioncomm.cli.spec_cmd import add_spec_arguments, run_spec


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc decoder``."""
    add_spec_arguments(p, "decoder", "default, paper, ekf-twin")


def run(args: argparse.Namespace) -> int:
    """Show or check the decoder."""
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER, resolve_decoder

    return run_spec(args, "decoder", resolve_decoder, DEFAULT_DECODER)
