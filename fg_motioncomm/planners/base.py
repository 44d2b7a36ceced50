"""The policy interface shared by every planner: ``plan(belief, rng) -> (action, info)``.

A policy maps the current Gaussian-mixture belief (eq. 23) to the next control ``u`` (6,);
every random choice comes from the ``numpy.random.Generator`` passed in, so a seed reproduces
a run. ``info`` is a :class:`PlanInfo` (in the spirit of MCTS.jl's ``action_info``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.geometry import Array
from fg_motioncomm.scenario import paper_actions


@dataclass(frozen=True)
class PlanInfo:
    """What a policy did to choose one action.

    Attributes
    ----------
    policy : str
        The policy's name (``"mcts"``, ``"greedy"``, ``"random"``, ``"stay"``).
    action_index : int
        Row of the policy's action table that was chosen (-1 if the action is not in a table).
    value : float
        Estimated value of the chosen action: mean return over the search horizon (MCTS), mean
        one-step reward (greedy); ``nan`` for policies that do not estimate one.
    iterations : int
        Search iterations (MCTS) or Monte Carlo samples (greedy); 0 otherwise.
    generative_calls : int
        Calls of Algorithm 2.
    search_time_s : float
        Wall-clock time of :meth:`Policy.plan` (s).
    tree_size : int
        State nodes in the search tree (root included); 0 without a tree.
    action_values : ndarray, shape (A,), or None
        Per-action value estimates (``nan`` for actions never tried).
    action_counts : ndarray, shape (A,), or None
        Per-action visit counts at the root (MCTS) or samples (greedy).
    hold : bool
        The chosen action is the MDP's hold (:attr:`BeliefMDP.hold_action`): the receiver is to
        hover, not to move (its control is zero).
    """

    policy: str
    action_index: int
    value: float = float("nan")
    iterations: int = 0
    generative_calls: int = 0
    search_time_s: float = 0.0
    tree_size: int = 0
    action_values: Array | None = None
    action_counts: Array | None = None
    hold: bool = False


@runtime_checkable
class Policy(Protocol):
    """A receiver control policy."""

    name: str

    def plan(self, belief: GaussianMixtureBelief, rng: np.random.Generator) -> tuple[Array, PlanInfo]:
        """Choose the control ``u`` (6,) to apply at ``belief``; return it with a :class:`PlanInfo`."""


def argmax_random_ties(values: Array, rng: np.random.Generator) -> int:
    """Index of the largest finite entry of ``values`` (1-D), exact ties broken uniformly by ``rng``.

    ``nan`` entries are ignored; ``rng`` is only used when there is a tie, so policies whose
    values never tie consume no random numbers here.
    """
    v = np.where(np.isnan(values), -np.inf, values)
    best = np.flatnonzero(v == v.max())
    return int(best[0]) if best.size == 1 else int(best[rng.integers(best.size)])


def action_table(actions: ArrayLike | None = None) -> Array:
    """A validated, read-only copy of a control table (the policies' action set).

    Parameters
    ----------
    actions : array-like, shape (A, 6), optional
        Rows ``u = (u_rot, u_trans)`` (rad, m), ``A >= 1``, finite; default
        :func:`~fg_motioncomm.scenario.paper_actions` (the paper's 35 actions).

    Returns
    -------
    ndarray, shape (A, 6)
        C-contiguous, not writeable.

    Raises
    ------
    ValueError
        Wrong shape or a non-finite entry.
    """
    acts = paper_actions() if actions is None else np.array(actions, dtype=float)
    if acts.ndim != 2 or acts.shape[1] != 6 or acts.shape[0] < 1 or not np.all(np.isfinite(acts)):
        raise ValueError(f"actions: expected a finite array of shape (A >= 1, 6), got shape {acts.shape}")
    acts = np.ascontiguousarray(acts)
    acts.setflags(write=False)
    return acts


def with_hold(actions: ArrayLike | None = None) -> tuple[Array, int]:
    """A control table with a hold appended: ``actions`` and a zero row, and that row's index.

    The hold is a row of its own even when ``actions`` has a zero control (the paper's table has
    one): a zero *move* is flown with the motion's noise ``Q``, a hold with the hover's
    (:class:`~.belief_mdp.BeliefMDP` ``hold_action``).

    Parameters
    ----------
    actions : array-like, shape (A, 6), optional
        The moves; default the paper's 35.

    Returns
    -------
    table : ndarray, shape (A + 1, 6)
        Read-only, as :func:`action_table`.
    hold_action : int
        ``A``.
    """
    moves = action_table(actions)
    return action_table(np.vstack([moves, np.zeros((1, 6))])), int(moves.shape[0])
