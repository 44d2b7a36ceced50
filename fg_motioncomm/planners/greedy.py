"""Greedy one-step policy of Sec. VI-A: Algorithm 2 ten times per action, best mean reward.

For every action of the table the belief MDP is sampled ``samples_per_action`` times (350
Algorithm-2 calls for the paper's 35 actions and 10 samples) and the action with the largest
mean reward (eq. 27) is taken; exact ties (e.g. every sample unobserved, reward 0) are broken
uniformly at random. All samples run in one compiled call (:func:`._kernels.sample_rewards`).
"""

from __future__ import annotations

import time

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.geometry import Array
from fg_motioncomm.planners import _kernels
from fg_motioncomm.planners.base import PlanInfo, argmax_random_ties
from fg_motioncomm.planners.belief_mdp import BeliefMDP, require_compiled


class GreedyPlanner:
    """One-step Monte Carlo lookahead (``--policy greedy``).

    Parameters
    ----------
    mdp : BeliefMDP
    samples_per_action : int
        Algorithm-2 calls per action (paper: 10).

    Raises
    ------
    ValueError
        ``mdp.backend`` is not ``"numba"`` (the samples run the compiled Algorithm 2).
    """

    name = "greedy"

    def __init__(self, mdp: BeliefMDP, samples_per_action: int = 10) -> None:
        require_compiled(mdp, self.name)
        if int(samples_per_action) != samples_per_action or samples_per_action < 1:
            raise ValueError(f"samples_per_action: must be a positive integer, got {samples_per_action!r}")
        self.mdp = mdp
        self.samples_per_action = int(samples_per_action)
        self._store = mdp.new_store(2)
        self._active = mdp  # the MDP (component layout) the store is allocated for
        self._idx = np.arange(mdp.n_actions, dtype=np.int64)

    def action_rewards(self, belief: GaussianMixtureBelief, rng: np.random.Generator) -> tuple[Array, int]:
        """Sampled rewards, shape (A, samples_per_action), and how many samples were observed."""
        A, N = self.mdp.n_actions, self.samples_per_action
        u = rng.random((A, N))
        z = rng.standard_normal((A, N, 2))
        out = np.empty((A, N))
        mdp = self.mdp.for_belief(belief)
        if mdp is not self._active:  # the belief's components differ from the last one's
            self._store, self._active = mdp.new_store(2), mdp
        mdp.load(self._store, 0, belief)
        seen = _kernels.sample_rewards(mdp.model_tuple(), self._store, 0, 1, self._idx, u, z, out)
        return out, int(seen)

    def plan(self, belief: GaussianMixtureBelief, rng: np.random.Generator) -> tuple[Array, PlanInfo]:
        """The action with the best mean sampled reward."""
        t0 = time.perf_counter()
        rewards, _ = self.action_rewards(belief, rng)
        values = rewards.mean(axis=1)
        a = argmax_random_ties(values, rng)
        info = PlanInfo(
            policy=self.name,
            action_index=a,
            value=float(values[a]),
            iterations=int(rewards.size),
            generative_calls=int(rewards.size),
            search_time_s=time.perf_counter() - t0,
            action_values=values,
            action_counts=np.full(self.mdp.n_actions, self.samples_per_action),
            hold=a == self.mdp.hold_action,
        )
        return self.mdp.actions[a].copy(), info
