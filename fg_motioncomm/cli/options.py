"""Checks shared by the commands; each refusal is an InputError (one line, exit 2)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fg_motioncomm.estimators.isam2 import ISAM2Settings


def check_seed(value: int, option: str = "--seed") -> int:
    """A random seed must be a non-negative integer (numpy's ``SeedSequence`` takes no negative entropy)."""
    from fg_motioncomm.errors import InputError

    if value < 0:
        raise InputError(f"{option}: must be a non-negative integer, got {value}")
    return value


def add_isam2_options(p: argparse.ArgumentParser) -> None:
    """``--isam2-lag``, ``--isam2-chart``, ``--isam2-relinearize`` (settings of the isam2 estimator)."""
    from fg_motioncomm.estimators.isam2 import ISAM2Settings

    d = ISAM2Settings()
    g = p.add_argument_group("isam2 estimator (docs/estimators.md)")
    g.add_argument("--isam2-lag", type=float, default=None, help=f"fixed lag in steps (default: {d.lag:g})")
    g.add_argument(
        "--isam2-chart",
        choices=("paper", "pose3"),
        default=None,
        help="prior and motion noise: the paper's additive (omega, t) model, or a Gaussian on the Pose3 tangent "
        f"(default: {d.chart})",
    )
    g.add_argument(
        "--isam2-relinearize",
        action="store_true",
        default=None,
        help="let iSAM2 relinearise (default: every factor keeps its first-estimate Jacobians)",
    )


def isam2_settings_from(args: argparse.Namespace, isam2_used: bool) -> ISAM2Settings:
    """The ``ISAM2Settings`` of the options added by :func:`add_isam2_options`, checked.

    ``isam2_used`` says whether the command runs the isam2 estimator at all; if not, any
    ``--isam2-*`` option is refused rather than ignored.
    """
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.estimators.isam2 import ISAM2Settings

    given = {
        "lag": args.isam2_lag,
        "chart": args.isam2_chart,
        "relinearize": args.isam2_relinearize,
    }
    given = {k: v for k, v in given.items() if v is not None}
    if given and not isam2_used:
        option = "--isam2-" + next(iter(given)).replace("_", "-")
        raise InputError(f"{option}: applies to the isam2 estimator, which this command does not run")
    return ISAM2Settings(**given)  # checked by its __post_init__; the CLI names the flag
