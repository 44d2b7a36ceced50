"""Exception types: a user's mistake (bad file, bad parameter), and an estimator's numerical failure."""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input. ``str(err)`` is one line that names the field and the value.

    The CLI turns it into ``fgmc: error: <message>`` and exit code 2.
    """


class EstimatorError(RuntimeError):
    """An estimator failed numerically on valid input (``str(err)``: one line, step and hypothesis).

    The CLI turns it into ``fgmc: error: <message>`` and exit code 1; experiments record it.
    """


def first_line(err: BaseException) -> str:
    """The first non-empty line of an exception's message (GTSAM's run over several), or its type."""
    return next((line.strip() for line in str(err).splitlines() if line.strip()), type(err).__name__)
