"""Sender transition with the cyclic waypoint schedule (Sec. II-A, II-D).

Class m's waypoints ``w[0..n]``; the schedule ``j(k)`` runs 0, 1, ..., n, 1, ..., n, ...:
a repeated execution goes from waypoint n to waypoint 1 "through 0". Step k moves the
sender from ``w[j(k)]`` to ``w[j(k+1)]``: ``x' = x + (w[j(k+1)] - w[j(k)]) + v``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array


def waypoint_index(k: int, n: int) -> int:
    """Waypoint index ``j(k)`` at step ``k`` for a codebook with ``n + 1`` waypoints per class.

    Parameters
    ----------
    k : int
        Step, ``k >= 0`` (``k = 0`` is the start, at waypoint 0).
    n : int
        Number of segments, ``n >= 1``.

    Returns
    -------
    int
        ``0`` for ``k = 0``, else ``(k - 1) mod n + 1``.
    """
    if k < 0 or n < 1:
        raise ValueError(f"waypoint_index needs k >= 0 and n >= 1, got k={k}, n={n}")
    return 0 if k == 0 else (k - 1) % n + 1


def sender_displacement(waypoints: ArrayLike, k: int) -> Array:
    """Noise-free sender displacement of step ``k`` for every class.

    Parameters
    ----------
    waypoints : array-like, shape (M, n + 1, 3)
        Codebook waypoints in the trajectory frame (m).
    k : int
        Step index (``k >= 0``).

    Returns
    -------
    ndarray, shape (M, 3)
        ``w[:, j(k+1)] - w[:, j(k)]`` (m).
    """
    w = np.asarray(waypoints, dtype=float)
    n = w.shape[-2] - 1
    return w[..., waypoint_index(k + 1, n), :] - w[..., waypoint_index(k, n), :]


def message_via(waypoints: ArrayLike, message: ArrayLike, steps_per_symbol: int, k: int) -> list[Array]:
    """Nominal via points of the sender's path in step ``k`` of a symbol stream (a message).

    The sender flies symbol ``s = k // S`` (``S = steps_per_symbol``, a multiple of ``n``: ``R``
    executions of class ``message[s]``); inside a symbol the schedule is the single-class one of
    :func:`waypoint_index` with the symbol's own step count ``k mod S``. The first step of every
    symbol after the first goes from the finished class's ``w[n]`` through the shared first
    waypoint ``w[0]`` to the new class's ``w[1]``, as a repeated execution does.

    Parameters
    ----------
    waypoints : array-like, shape (M, n + 1, 3)
        Codebook waypoints (m); ``w[:, 0]`` is shared.
    message : array-like of int, shape (L,)
        Class index of each symbol.
    steps_per_symbol : int
        ``S = R n``, steps flown per symbol.
    k : int
        Step index, ``0 <= k < L S``.

    Returns
    -------
    list of ndarray, shape (3,)
        ``[start, (w[0],) end]`` (m); ``end - start`` is the step's displacement.

    Raises
    ------
    ValueError
        ``k`` outside the message, or ``S`` not a positive multiple of ``n``.
    """
    w = np.asarray(waypoints, dtype=float)
    msg = [int(c) for c in np.atleast_1d(np.asarray(message))]
    n = w.shape[-2] - 1
    S = int(steps_per_symbol)
    if S < 1 or S % n:
        raise ValueError(f"steps_per_symbol: expected a positive multiple of n = {n}, got {steps_per_symbol}")
    if not 0 <= k < len(msg) * S:
        raise ValueError(f"k: step {k} is outside the message's {len(msg)} x {S} steps")
    s, k_sym = divmod(int(k), S)
    cur = w[msg[s]]
    if k_sym == 0 and s > 0:
        return [w[msg[s - 1]][n], w[0, 0], cur[1]]
    j, j_next = waypoint_index(k_sym, n), waypoint_index(k_sym + 1, n)
    if j == n and j_next == 1:
        return [cur[n], cur[0], cur[1]]
    return [cur[j], cur[j_next]]
