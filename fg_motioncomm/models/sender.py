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
