"""Checks shared by the commands; each refusal is an InputError (one line, exit 2)."""

from __future__ import annotations


def check_seed(value: int, option: str = "--seed") -> int:
    """A random seed must be a non-negative integer (numpy's ``SeedSequence`` takes no negative entropy)."""
    from fg_motioncomm.errors import InputError

    if value < 0:
        raise InputError(f"{option}: must be a non-negative integer, got {value}")
    return value
