"""Random streams: every draw comes from a ``numpy.random.Generator`` the caller passes in."""

from __future__ import annotations

import numpy as np

from fg_motioncomm.errors import InputError


def require_rng(rng: object, name: str = "rng") -> np.random.Generator:
    """``rng`` as a Generator: a Generator as it is, a non-negative integer seed through ``default_rng``.

    ``None`` (which would draw from the operating system's entropy, so that no seed reproduces
    the run) and anything else are refused with one line that names ``name``.
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, int | np.integer) and not isinstance(rng, bool) and rng >= 0:
        return np.random.default_rng(int(rng))
    raise InputError(f"{name}: expected a numpy.random.Generator or a non-negative integer seed, got {rng!r}")
