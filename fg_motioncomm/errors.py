"""Exception types: a user's mistake (bad file, bad parameter), and an estimator's numerical failure."""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input. ``str(err)`` is one line that names the field and the value.

    The library names its own parameters (``steps: must be at least 1, got 0``); the CLI turns
    the message into ``fgmc <command>: error: --steps: must be at least 1, got 0`` and exit
    code 2.

    Parameters
    ----------
    message : str
        One line, starting with the field or parameter at fault.
    mentions : tuple of str
        Other parameter names the message refers to (``("seed",)`` in ``out_dir: runs/x holds a
        run with seed 1, not 0``), so that the CLI can name their flags too.
    """

    def __init__(self, message: str, *, mentions: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.mentions = tuple(mentions)


class EstimatorError(RuntimeError):
    """An estimator failed numerically on valid input (``str(err)``: one line, step and hypothesis).

    The CLI turns it into ``fgmc: error: <message>`` and exit code 1; experiments record it.
    """


def first_line(err: BaseException) -> str:
    """The first non-empty line of an exception's message (GTSAM's run over several), or its type."""
    return next((line.strip() for line in str(err).splitlines() if line.strip()), type(err).__name__)
