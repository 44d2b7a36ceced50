"""Belief-space planners of Sec. V: MCTS-DPW, greedy, random and stay, behind one interface.

Every policy answers ``plan(belief, rng) -> (u, PlanInfo)`` (:mod:`.base`). MCTS and greedy
search the belief MDP of :mod:`.belief_mdp` (Algorithm 2 around the estimator's EKF, reward
eq. 27 from :mod:`.reward`); the search loops and Algorithm 2 run compiled (:mod:`._kernels`),
and Algorithm 2 has a numpy twin (``BeliefMDP(..., backend="numpy")``).
"""

from __future__ import annotations

from fg_motioncomm.planners.base import PlanInfo, Policy, with_hold
from fg_motioncomm.planners.belief_mdp import BeliefMDP, Transition
from fg_motioncomm.planners.greedy import GreedyPlanner
from fg_motioncomm.planners.mcts_dpw import HOLD_ITERATIONS, DPWParams, DPWTree, MCTSDPWPlanner
from fg_motioncomm.planners.random import RandomPolicy, StayPolicy

#: Names accepted by :func:`make_policy` (and ``fgmc run --policy``).
POLICIES = ("mcts", "greedy", "random", "stay")

__all__ = [
    "POLICIES",
    "BeliefMDP",
    "DPWParams",
    "HOLD_ITERATIONS",
    "DPWTree",
    "GreedyPlanner",
    "MCTSDPWPlanner",
    "PlanInfo",
    "Policy",
    "RandomPolicy",
    "StayPolicy",
    "Transition",
    "make_policy",
    "with_hold",
]


def make_policy(
    name: str,
    mdp: BeliefMDP,
    *,
    params: DPWParams | None = None,
    samples_per_action: int = 10,
) -> Policy:
    """Build a policy by name on a belief MDP (whose action table the policy uses).

    Parameters
    ----------
    name : {"mcts", "greedy", "random", "stay"}
    mdp : BeliefMDP
    params : DPWParams, optional
        MCTS settings (default: :meth:`DPWParams.for_actions` of whether ``mdp`` has the hold
        action: the paper's without it, :data:`HOLD_ITERATIONS` iterations with it).
    samples_per_action : int
        Greedy's Algorithm-2 calls per action (default 10).

    Raises
    ------
    ValueError
        Unknown name.
    """
    if name == "mcts":
        return MCTSDPWPlanner(mdp, params)
    if name == "greedy":
        return GreedyPlanner(mdp, samples_per_action)
    if name == "random":  # the hold is a choice of the searches; these two only move
        return RandomPolicy(mdp.moves)
    if name == "stay":
        return StayPolicy(mdp.moves)
    raise ValueError(f"policy: unknown policy {name!r} (choose from {', '.join(POLICIES)})")
