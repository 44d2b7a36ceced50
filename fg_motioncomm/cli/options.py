"""Checks shared by the commands; each refusal is an InputError (one line, exit 2)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fg_motioncomm.estimators.decoder import DecoderSpec


#: The policies of ``fg_motioncomm.planners.POLICIES`` (repeated here so --help stays fast; a test holds them equal).
POLICIES = ("mcts", "greedy", "random", "stay")


def check_seed(value: int, option: str = "--seed") -> int:
    """A random seed must be a non-negative integer (numpy's ``SeedSequence`` takes no negative entropy)."""
    from fg_motioncomm.errors import InputError

    if value < 0:
        raise InputError(f"{option}: must be a non-negative integer, got {value}")
    return value


def add_episode_options(p: argparse.ArgumentParser) -> None:
    """``--codebook``, ``--class``, ``--steps``, ``--seed``: the episode of ``fgmc run`` and ``fgmc simulate``."""
    p.add_argument(
        "--codebook", default="paper", help="codebook file or built-in name: paper, separable (default: paper)"
    )
    p.add_argument(
        "--class", dest="true_class", default=None, help="class the sender flies (default: drawn from the seed)"
    )
    p.add_argument("--steps", type=int, default=30, help="steps after initialisation (default: 30)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")


#: ``DPWParams().iterations`` and ``planners.HOLD_ITERATIONS``, repeated so that ``--help`` does not
#: import the planners (a test holds them equal).
MCTS_ITERATIONS = 400
MCTS_HOLD_ITERATIONS = 4000


def add_mcts_options(p: argparse.ArgumentParser, max_time: bool = True) -> None:
    """``--iterations`` (and ``--max-time``): settings of the mcts policy, refused for other policies."""
    g = p.add_argument_group("mcts policy (docs/planners.md)")
    g.add_argument(
        "--iterations",
        type=int,
        default=None,
        help=f"MCTS iterations per action (default: {MCTS_ITERATIONS}; {MCTS_HOLD_ITERATIONS} where the receiver "
        "may choose to hold, --hold-action)",
    )
    if max_time:
        g.add_argument(
            "--max-time",
            type=float,
            default=None,
            help="MCTS wall-clock budget per action, seconds (default: none; the iterations decide)",
        )


def refuse_unused(args: argparse.Namespace, options: dict[str, str], used: bool, applies_to: str) -> None:
    """Refuse an option given for something the command does not run (rather than ignore it).

    Parameters
    ----------
    args : argparse.Namespace
    options : dict
        Destination -> flag of the options concerned (absent or ``None`` = not given).
    used : bool
        Whether the command runs what they apply to.
    applies_to : str
        What that is, for the message (``"the mcts policy"``).
    """
    from fg_motioncomm.errors import InputError

    if used:
        return
    for dest, flag in options.items():
        if getattr(args, dest, None) is not None:
            raise InputError(f"{flag}: applies to {applies_to}, which this command does not run")


def add_decoder_options(p: argparse.ArgumentParser, recorded: bool = False, estimator: bool = True) -> None:
    """``--decoder NAME|FILE`` and ``--estimator``, the one common override of the decoder's estimator.

    ``recorded``: the command decodes a log, whose recorded decoder is the default.
    """
    from fg_motioncomm.estimators import ESTIMATORS

    default = "the log's decoder, else default" if recorded else "default"
    p.add_argument(
        "--decoder",
        default=None,
        metavar="NAME|FILE",
        help="how to decode: a preset (default, paper, ekf-twin) or a fgmc-decoder/1 file; `fgmc decoder show NAME` "
        f"prints one to copy and edit (default: {default})",
    )
    if estimator:
        p.add_argument(
            "--estimator",
            default=None,
            help=f"decode with this estimator instead of the decoder's: {' or '.join(ESTIMATORS)} "
            "(default: the decoder's)",
        )


def decoder_from(args: argparse.Namespace, recorded: DecoderSpec | None = None) -> DecoderSpec:
    """The decoder of ``--decoder`` (or ``recorded``, else the default) with ``--estimator`` applied, checked."""
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER, resolve_decoder
    from fg_motioncomm.running.replay import check_estimator

    given = getattr(args, "decoder", None)
    try:
        spec = resolve_decoder(given) if given is not None else (recorded or DEFAULT_DECODER)
    except InputError as err:
        raise InputError(f"--decoder: {str(err).removeprefix('decoder: ')}") from None
    estimator = getattr(args, "estimator", None)
    if estimator is not None:
        try:
            check_estimator(estimator)
        except InputError as err:
            raise InputError(f"--{err}") from None
    return spec.with_estimator(estimator)


def check_decoding_arguments(args: argparse.Namespace) -> DecoderSpec:
    """The checks ``run``, ``demo`` and ``send`` share: the decoder and the mcts options, one line each.

    Returns the decoder (:func:`decoder_from`), and sets ``args.estimator`` to its estimator.
    """
    import math

    from fg_motioncomm.errors import InputError

    spec = decoder_from(args)
    args.estimator = spec.estimator
    refuse_unused(args, MCTS_FLAGS, args.policy == "mcts", "the mcts policy")
    if args.iterations is not None and args.iterations < 1:
        raise InputError(f"--iterations: must be at least 1, got {args.iterations}")
    if args.max_time is not None and not (math.isfinite(args.max_time) and args.max_time > 0):
        raise InputError(f"--max-time: must be a positive number of seconds, got {args.max_time}")
    return spec


#: Destination -> flag of the mcts options.
MCTS_FLAGS = {"iterations": "--iterations", "max_time": "--max-time"}
