"""Checks shared by the commands; each refusal is an InputError (one line, exit 2)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fg_motioncomm.estimators.decoder import DecoderSpec
    from fg_motioncomm.planners.spec import PlannerSpec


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


def spec_argument(text: str) -> tuple[str | None, dict[str, Any]]:
    """``NAME|FILE[,key=value,...]`` as ``(base, overrides)``: the preset or file, and the keys changed.

    A ``key`` may be dotted (``start.modes=1`` sets ``modes`` of ``start``); a value is read as JSON
    (``4``, ``null``, ``true``, ``"pose3"``) and otherwise taken as a string. ``base`` is ``None``
    when only overrides are given (the default preset is their base). A text that names an
    existing file is that file, commas and all.
    """
    import json
    import os

    from fg_motioncomm.errors import InputError

    if os.path.exists(text):
        return text, {}
    base: str | None = None
    overrides: dict[str, Any] = {}
    for item in (part.strip() for part in text.split(",")):
        if "=" not in item:
            if base is not None or not item:
                raise InputError(f"expected NAME|FILE[,key=value,...], got {text!r}")
            base = item
            continue
        key, _, raw = item.partition("=")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = overrides
        *parents, leaf = key.strip().split(".")
        for name in parents:
            node = node.setdefault(name, {})
            if not isinstance(node, dict):
                raise InputError(f"{key}: {name} is given a value and keys, in {text!r}")
        node[leaf] = value
    return base, overrides


def _merged(d: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    out = dict(d)
    for k, v in overrides.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def add_decoder_options(p: argparse.ArgumentParser, recorded: bool = False, estimator: bool = True) -> None:
    """``--decoder NAME|FILE[,key=value]`` and ``--estimator``, the one common override of the decoder's estimator.

    ``recorded``: the command decodes a log, whose recorded decoder is the default.
    """
    from fg_motioncomm.estimators import ESTIMATORS

    default = "the log's decoder, else default" if recorded else "default"
    p.add_argument(
        "--decoder",
        default=None,
        metavar="SPEC",
        help="how to decode: a preset (default, paper, ekf-twin) or a fgmc-decoder/1 file, optionally followed by "
        "changed keys, e.g. paper,start.modes=4 (`fgmc decoder show NAME` prints one to copy and edit) "
        f"(default: {default})",
    )
    if estimator:
        p.add_argument(
            "--estimator",
            default=None,
            help=f"decode with this estimator instead of the decoder's: {' or '.join(ESTIMATORS)} "
            "(default: the decoder's)",
        )


def add_planner_option(p: argparse.ArgumentParser) -> None:
    """``--planner NAME|FILE[,key=value]``: the search's settings and how a message's receiver may hold.

    The help states ``planners.HOLD_ITERATIONS`` in words, since importing the planners here would
    load their kernels for every command (a test holds the two together).
    """
    p.add_argument(
        "--planner",
        default=None,
        metavar="SPEC",
        help="how to plan: a preset (default, paper) or a fgmc-planner/1 file, optionally followed by changed keys, "
        "e.g. default,iterations=100 or hold=true (docs/planners.md) (default: default: 400 MCTS iterations "
        "moving, 600 where the receiver may hold; a message's searches hold by choice)",
    )


def _spec_from(given: str, kind: str, resolve: Callable[[str | None], Any], from_dict: Callable[..., Any]) -> Any:
    """The spec of ``--<kind> NAME|FILE[,key=value,...]``: the base resolved, the changed keys laid over it."""
    from fg_motioncomm.errors import InputError

    try:
        base, overrides = spec_argument(given)
        spec = resolve(base)
        return from_dict(_merged(spec.to_dict(), overrides), given) if overrides else spec
    except InputError as err:
        raise InputError(f"--{kind}: {str(err).removeprefix(f'{kind}: ')}") from None


def decoder_from(args: argparse.Namespace, recorded: DecoderSpec | None = None) -> DecoderSpec:
    """The decoder of ``--decoder`` (or ``recorded``, else the default) with ``--estimator`` applied, checked."""
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER, decoder_from_dict, resolve_decoder
    from fg_motioncomm.running.replay import check_estimator

    given = getattr(args, "decoder", None)
    if given is None:
        spec = recorded or DEFAULT_DECODER
    else:
        spec = _spec_from(given, "decoder", resolve_decoder, decoder_from_dict)
    estimator = getattr(args, "estimator", None)
    if estimator is not None:
        try:
            check_estimator(estimator)
        except InputError as err:
            raise InputError(f"--{err}") from None
    return spec.with_estimator(estimator)


def planner_from(args: argparse.Namespace) -> PlannerSpec:
    """The planner of ``--planner`` (the default preset when not given), checked."""
    from fg_motioncomm.planners.spec import DEFAULT_PLANNER, planner_from_dict, resolve_planner

    given = getattr(args, "planner", None)
    return DEFAULT_PLANNER if given is None else _spec_from(given, "planner", resolve_planner, planner_from_dict)


def check_decoding_arguments(args: argparse.Namespace) -> DecoderSpec:
    """The checks ``run``, ``demo`` and ``send`` share: the decoder and the planner, one line each.

    Returns the decoder (:func:`decoder_from`); sets ``args.estimator`` to its estimator and
    ``args.planner_spec`` to the planner (:func:`planner_from`).
    """
    spec = decoder_from(args)
    args.estimator = spec.estimator
    args.planner_spec = planner_from(args)
    return spec
