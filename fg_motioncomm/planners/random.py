"""Baselines without lookahead: a uniformly random action (Sec. VI-A) and "stay" (never move).

``stay`` shows what motion buys: the receiver keeps its start pose and only the sender's own
motion informs the belief.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.geometry import Array
from fg_motioncomm.planners.base import PlanInfo, action_table


class RandomPolicy:
    """A uniformly random row of the action table each step (``--policy random``).

    Parameters
    ----------
    actions : array-like, shape (A, 6), optional
        Default: the paper's 35 actions.
    """

    name = "random"

    def __init__(self, actions: ArrayLike | None = None) -> None:
        self.actions = action_table(actions)

    def plan(self, belief: GaussianMixtureBelief, rng: np.random.Generator) -> tuple[Array, PlanInfo]:
        """Draw one action with ``rng.integers``."""
        t0 = time.perf_counter()
        a = int(rng.integers(self.actions.shape[0]))
        return self.actions[a].copy(), PlanInfo(self.name, a, search_time_s=time.perf_counter() - t0)


class StayPolicy:
    """The zero control every step (``--policy stay``); draws no random numbers.

    Parameters
    ----------
    actions : array-like, shape (A, 6), optional
        Only used to report the zero action's row (-1 if the table has none).
    """

    name = "stay"

    def __init__(self, actions: ArrayLike | None = None) -> None:
        acts = action_table(actions)
        rows = np.flatnonzero(np.all(acts == 0.0, axis=1))
        self.action_index = int(rows[0]) if rows.size else -1

    def plan(self, belief: GaussianMixtureBelief, rng: np.random.Generator) -> tuple[Array, PlanInfo]:
        """Return ``u = 0``."""
        return np.zeros(6), PlanInfo(self.name, self.action_index)
