"""Checks shared by the commands; each refusal is an InputError (one line, exit 2)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from fg_motioncomm.scenario import DEFAULT_INIT_MODES, DEFAULT_INIT_SPLIT

if TYPE_CHECKING:
    from fg_motioncomm.estimators.isam2 import ISAM2Settings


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


def add_estimator_option(p: argparse.ArgumentParser, what: str = "estimator") -> None:
    """``--estimator`` with the library's one default (``fg_motioncomm.estimators.DEFAULT_ESTIMATOR``)."""
    from fg_motioncomm.estimators import DEFAULT_ESTIMATOR, ESTIMATORS

    choices = " or ".join(ESTIMATORS)
    p.add_argument("--estimator", default=DEFAULT_ESTIMATOR, help=f"{what}: {choices} (default: {DEFAULT_ESTIMATOR})")


def add_threshold_option(p: argparse.ArgumentParser) -> None:
    """``--threshold``: the decision threshold of the verdict ("decoded" / "undecided")."""
    from fg_motioncomm.metrics import DECISION_THRESHOLD

    p.add_argument(
        "--threshold",
        type=float,
        default=DECISION_THRESHOLD,
        help="decoded when the final probability of the most probable class is above this, else undecided "
        f"(default: {DECISION_THRESHOLD:g})",
    )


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


#: Destination -> (flag, default) of the belief-mixture options.
MIXTURE_OPTIONS = {
    "init_modes": ("--init-modes", DEFAULT_INIT_MODES),
    "init_split": ("--init-split", DEFAULT_INIT_SPLIT),
    "init_tilt": ("--init-tilt", None),
    "split_above": ("--split-above", None),
    "max_per_class": ("--max-per-class", None),
}


def add_mixture_options(p: argparse.ArgumentParser) -> None:
    """``--init-modes``, ``--init-split``, ``--init-tilt``, ``--split-above``, ``--max-per-class`` (the mixture)."""
    from fg_motioncomm.estimators.mixture import MixtureSettings

    d = MixtureSettings()
    g = p.add_argument_group("belief mixture (docs/estimators.md, measured in docs/results.md)")
    default = {dest: value for dest, (_, value) in MIXTURE_OPTIONS.items()}
    g.add_argument(
        "--init-modes", type=int, default=default["init_modes"],
        help=f"most components per class at the start, one per local minimum of eq. 21 (default: {DEFAULT_INIT_MODES}; "
        "1 is the paper's prior)",
    )  # fmt: skip
    g.add_argument(
        "--init-split", type=int, default=default["init_split"],
        help="split every start component this many times along its most informative direction, each split triples "
        f"them (default: {DEFAULT_INIT_SPLIT}; 0: no split)",
    )  # fmt: skip
    g.add_argument(
        "--init-tilt", type=float, default=default["init_tilt"], metavar="DEG",
        help="condition the start on a level receiver, roll and pitch known to this many degrees (default: not at all)",
    )  # fmt: skip
    g.add_argument(
        "--split-above", type=float, default=default["split_above"], metavar="RATIO",
        help="manage the mixture after every step: prune, merge, and split a component whose curvature ratio exceeds "
        "this (default: no management)",
    )  # fmt: skip
    g.add_argument(
        "--max-per-class", type=int, default=default["max_per_class"],
        help=f"with --split-above: most components per class (default: {d.max_per_class})",
    )  # fmt: skip


def given_mixture_flags(args: argparse.Namespace) -> list[str]:
    """The belief-mixture options given on the command line (set to anything but their defaults)."""
    return [flag for dest, (flag, default) in MIXTURE_OPTIONS.items() if getattr(args, dest) != default]


def mixture_from(args: argparse.Namespace) -> dict:
    """``run_episode``'s ``init_modes``, ``init_split``, ``init_tilt_std`` (rad) and ``mixture``, checked."""
    import math

    from fg_motioncomm.errors import InputError
    from fg_motioncomm.estimators.mixture import MixtureSettings

    if args.init_modes < 1:
        raise InputError(f"--init-modes: must be a whole number >= 1, got {args.init_modes}")
    if not 0 <= args.init_split <= 3:
        raise InputError(f"--init-split: must be a whole number from 0 to 3 (27 pieces each), got {args.init_split}")
    tilt = args.init_tilt
    if tilt is not None and not (math.isfinite(tilt) and tilt > 0):
        raise InputError(f"--init-tilt: must be a positive number of degrees, got {tilt}")
    if args.max_per_class is not None and args.split_above is None:
        raise InputError("--max-per-class: applies to --split-above (mixture management), which is not given")
    mixture = None
    if args.split_above is not None:
        given = {"split_above": args.split_above}
        if args.max_per_class is not None:
            given["max_per_class"] = args.max_per_class
        mixture = MixtureSettings(**given)  # checked by its __post_init__; the CLI names the flag
    return {
        "init_modes": args.init_modes,
        "init_split": args.init_split,
        "init_tilt_std": None if tilt is None else math.radians(tilt),
        "mixture": mixture,
    }


def check_decoding_arguments(args: argparse.Namespace) -> None:
    """The checks ``run``, ``demo`` and ``send`` share: estimator, threshold and the mcts options, one line each."""
    import math

    from fg_motioncomm.errors import InputError
    from fg_motioncomm.running.replay import check_estimator
    from fg_motioncomm.running.verdict import check_threshold

    check_estimator(args.estimator)
    check_threshold(args.threshold)
    refuse_unused(args, MCTS_FLAGS, args.policy == "mcts", "the mcts policy")
    if args.iterations is not None and args.iterations < 1:
        raise InputError(f"--iterations: must be at least 1, got {args.iterations}")
    if args.max_time is not None and not (math.isfinite(args.max_time) and args.max_time > 0):
        raise InputError(f"--max-time: must be a positive number of seconds, got {args.max_time}")


def add_isam2_options(p: argparse.ArgumentParser) -> None:
    """``--isam2-preset``, ``--isam2-lag``, ``--isam2-chart``, ``--isam2-relinearize`` (the isam2 estimator)."""
    from fg_motioncomm.estimators.isam2 import ISAM2_PRESET_NAMES, ISAM2Settings

    d = ISAM2Settings()
    g = p.add_argument_group("isam2 estimator (docs/estimators.md)")
    g.add_argument(
        "--isam2-preset",
        choices=ISAM2_PRESET_NAMES,
        default=None,
        help="named settings, which the options below override: relinearising (the decoder of record) or "
        "ekf-twin (the paper's chart, first-estimate Jacobians, lag 5: the EKF as a smoother) "
        f"(default: {ISAM2_PRESET_NAMES[0]})",
    )
    g.add_argument("--isam2-lag", type=float, default=None, help=f"fixed lag in steps (default: {d.lag:g})")
    g.add_argument(
        "--isam2-chart",
        choices=("pose3", "paper"),
        default=None,
        help="prior and motion noise: a Gaussian on the Pose3 tangent, or the paper's additive (omega, t) model "
        f"(default: {d.chart})",
    )
    g.add_argument(
        "--isam2-relinearize",
        choices=("on", "off"),
        default=None,
        help="let iSAM2 relinearise, or keep every factor at its first-estimate Jacobians "
        f"(default: {'on' if d.relinearize else 'off'})",
    )


def isam2_settings_from(args: argparse.Namespace, isam2_used: bool) -> ISAM2Settings:
    """The ``ISAM2Settings`` of the options added by :func:`add_isam2_options`, checked.

    ``--isam2-preset`` chooses the base settings, the other options override single fields.
    ``isam2_used`` says whether the command runs the isam2 estimator at all; if not, any
    ``--isam2-*`` option is refused rather than ignored.
    """
    from dataclasses import replace

    from fg_motioncomm.estimators.isam2 import ISAM2_PRESET_NAMES, ISAM2Settings

    given = {
        "lag": args.isam2_lag,
        "chart": args.isam2_chart,
        "relinearize": None if args.isam2_relinearize is None else args.isam2_relinearize == "on",
    }
    given = {k: v for k, v in given.items() if v is not None}
    refuse_unused(args, ISAM2_FLAGS, isam2_used, "the isam2 estimator")
    base = ISAM2Settings.preset(args.isam2_preset or ISAM2_PRESET_NAMES[0])
    return replace(base, **given)  # checked by its __post_init__; the CLI names the flag


#: Destination -> flag of the isam2 options.
ISAM2_FLAGS = {
    "isam2_preset": "--isam2-preset",
    "isam2_lag": "--isam2-lag",
    "isam2_chart": "--isam2-chart",
    "isam2_relinearize": "--isam2-relinearize",
}
#: Destination -> flag of the mcts options.
MCTS_FLAGS = {"iterations": "--iterations", "max_time": "--max-time"}
