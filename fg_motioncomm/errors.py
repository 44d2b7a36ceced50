"""The one exception type for a user's mistake (bad file, bad parameter)."""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input. ``str(err)`` is one line that names the field and the value.

    The CLI turns it into ``fgmc: error: <message>`` and exit code 2.
    """
