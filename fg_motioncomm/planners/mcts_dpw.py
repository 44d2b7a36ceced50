"""Monte Carlo Tree Search (UCT) with Double Progressive Widening on the belief MDP (Sec. V-B).

Three separate things, as in MCTS.jl: :class:`DPWParams` holds only hyper-parameters (Table I
defaults), :class:`DPWTree` is the search tree as parallel arrays indexed by node id, and
:class:`MCTSDPWPlanner` holds params + belief MDP + tree and answers ``plan(belief, rng)``.

One iteration descends from the root for at most ``depth`` actions. At a state node b visited
for the t-th time (t counts this visit):

* **action widening**: the first ``min(A, ceil(C_u t^alpha_u))`` actions of the node's widening
  order are available (the k-th becomes available when ``k <= ceil(C_u t^alpha_u)``); the order is
  a uniformly random permutation drawn when the node is created;
* **UCB1** (eq. 28): among the available actions pick the largest
  ``totalReward(b,u) / (n(b,u) + 1) + k_ucb sqrt(log t / (n(b,u) + 1))`` (first in widening
  order on a tie);
* **state widening**: if the (b, u) edge has at most ``ceil(C n(b,u)^alpha)`` children, call
  Algorithm 2 and add the sampled b' as a new child; otherwise take an existing child b' with
  probability ``n(b,u,b') / n(b,u)``.

The search continues through new nodes down to the depth limit, where the value is 0; the
return of an iteration is the sum of its rewards (undiscounted: with eq. 27 it telescopes to
``log H(b_0) - log H(b_depth)``), backed up into ``n(b,u)`` and ``totalReward(b,u)`` of every edge
on the path. The action chosen at the root is the one with the best mean return
``totalReward / n`` (``final="mean"``, default), the most visits (``final="visits"``), or the
best lower confidence bound ``mean - sd / sqrt(n)`` (``final="lcb"``); see ``docs/planners.md``
for why.

**Common random numbers at the root** (``crn``): every root action's i-th sampled successor
takes the same draws (the uniform that picks the hypothesis of eq. 25, from a low-discrepancy
sequence, and the two pixel normals). Each action's first return is still an unbiased sample of
its own, but the actions are compared on the same simulated truths, so the difference of two
actions' means is far less noisy than with independent draws: the comparison the root makes.

The whole loop runs compiled (:func:`._kernels.dpw_search_belief`), in chunks of
:data:`CHUNK` iterations, between which the wall-clock budget is checked; the random numbers of
each chunk are drawn from the ``numpy.random.Generator`` before it runs, so a seed reproduces the
tree bit for bit (and a time budget only truncates it at a chunk boundary).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.geometry import Array
from fg_motioncomm.planners import _kernels
from fg_motioncomm.planners.base import PlanInfo, argmax_random_ties
from fg_motioncomm.planners.belief_mdp import BeliefMDP, require_compiled

#: Iterations per compiled call; the wall-clock budget is checked between chunks.
CHUNK = 64

#: The rules for the root's final choice (:attr:`DPWParams.final`).
FINAL_RULES = ("mean", "visits", "lcb")

#: Fractional part of the golden ratio: ``frac(v + i g)`` spreads the root's hypothesis picks
#: evenly over [0, 1) whatever their number (a Weyl sequence).
_GOLDEN = 0.6180339887498949

#: Default iteration budget of a search whose action set has the hold (``planners.with_hold``).
#: Holding is worth choosing only where no move beats it, and the best of 35 noisy move means
#: beats the hold's mean more often than the moves are worth (a winner's curse); the ``default``
#: planner preset's root (common random numbers, the most visited action) needs fewer
#: iterations for that comparison than the paper's best mean does (``docs/planners.md``, "The
#: hold's budget"). Sized to plan a held step in the moving search's time budget.
HOLD_ITERATIONS = 600


@dataclass(frozen=True)
class DPWParams:
    """Hyper-parameters of MCTS-DPW; defaults are the paper's (Table I, Sec. VI-B).

    Parameters
    ----------
    k_ucb : float
        Exploration constant of UCB1, eq. 28 (Table I: 10); 0 = pure exploitation.
    C : float
        State widening: a new child while #children <= ``ceil(C n(b,u)^alpha)`` (Table I: 3).
    alpha : float
        State widening exponent in ]0, 1[ (Table I: 0.1).
    C_u : float
        Action widening: ``min(A, ceil(C_u t^alpha_u))`` actions available at a node's t-th
        visit (Table I: 10).
    alpha_u : float
        Action widening exponent in ]0, 1[ (Table I: 0.3).
    depth : int
        Maximum number of actions along a path (Sec. VI-B: 3); value 0 beyond it.
    iterations : int
        Iteration budget (Sec. VI-B: 400).
    max_time_s : float or None
        Optional wall-clock budget (s), checked every :data:`CHUNK` iterations; the search stops
        at whichever budget is reached first.
    final : {"mean", "visits", "lcb"}
        Root action chosen by best mean return (default), by most visits, or by the best lower
        confidence bound ``mean - sd / sqrt(n)`` of its returns (actions tried once are not chosen
        while another was tried more often).
    crn : bool
        Common random numbers at the root (module docstring); off in the paper.
    """

    k_ucb: float = 10.0
    C: float = 3.0
    alpha: float = 0.1
    C_u: float = 10.0
    alpha_u: float = 0.3
    depth: int = 3
    iterations: int = 400
    max_time_s: float | None = None
    final: str = "mean"
    crn: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.k_ucb) and self.k_ucb >= 0):
            raise ValueError(f"k_ucb: must be a non-negative finite number, got {self.k_ucb!r}")
        for name in ("C", "C_u"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {v!r}")
        for name in ("alpha", "alpha_u"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ValueError(f"{name}: must be in ]0, 1[, got {v!r}")
        if int(self.depth) != self.depth or self.depth < 1:
            raise ValueError(f"depth: must be a positive integer, got {self.depth!r}")
        if int(self.iterations) != self.iterations or self.iterations < 1:
            raise ValueError(f"iterations: must be a positive integer, got {self.iterations!r}")
        if self.max_time_s is not None and not self.max_time_s > 0:
            raise ValueError(f"max_time_s: must be positive or None, got {self.max_time_s!r}")
        if self.final not in FINAL_RULES:
            raise ValueError(f"final: expected one of {', '.join(FINAL_RULES)}, got {self.final!r}")
        if not isinstance(self.crn, bool | np.bool_):
            raise ValueError(f"crn: expected true or false, got {self.crn!r}")

    @classmethod
    def for_actions(cls, hold: bool) -> DPWParams:
        """The default settings for a search without (``False``) or with (``True``) the hold action.

        The paper's (Table I) without it; with it, :data:`HOLD_ITERATIONS` iterations.
        """
        return cls(iterations=HOLD_ITERATIONS) if hold else cls()

    def vector(self) -> Array:
        """``(k_ucb, C, alpha, C_u, alpha_u, crn)`` for the kernel."""
        return np.array([self.k_ucb, self.C, self.alpha, self.C_u, self.alpha_u, float(self.crn)], dtype=float)

    def root_children(self) -> int:
        """The most successors a root action can get: ``ceil(C n^alpha) + 1`` at ``n = iterations``."""
        return int(math.ceil(self.C * self.iterations**self.alpha)) + 1


@dataclass(frozen=True, eq=False)
class DPWTree:
    """Search tree as parallel arrays; node 0 is the root, ``n_nodes`` are in use.

    State-node arrays have shape ``(S,)``; edge arrays ``(S, A)`` are indexed by the node and the
    *widening slot* ``j`` (the j-th action in the node's order, action id ``order[s, j]``).

    Attributes
    ----------
    visits : ndarray of int, shape (S,)
        ``t(b)``: times the node was visited (leaves at the depth limit stay at 0).
    widened : ndarray of int, shape (S,)
        Number of available actions (action progressive widening).
    order : ndarray of int, shape (S, A)
        The node's widening order, a random permutation of the action ids.
    n_sa : ndarray of int, shape (S, A)
        ``n(b, u)``.
    total_sa : ndarray, shape (S, A)
        ``totalReward(b, u)`` (sum of returns backed up through the edge).
    square_sa : ndarray, shape (S, A)
        Sum of the squared returns backed up through the edge (the root's ``final="lcb"``).
    first_child : ndarray of int, shape (S, A)
        First child of the edge (-1: none); siblings chain through ``next_sibling``.
    n_children : ndarray of int, shape (S, A)
        Number of children of the edge (state progressive widening).
    n_trans : ndarray of int, shape (S,)
        ``n(b, u, b')`` of the edge into each node.
    reward_in : ndarray, shape (S,)
        Reward of the transition into each node (eq. 27).
    next_sibling, parent, parent_slot : ndarray of int, shape (S,)
        Tree links (-1: none).
    counters : ndarray of int, shape (1,)
        ``[n_nodes]``.
    """

    visits: Array
    widened: Array
    order: Array
    n_sa: Array
    total_sa: Array
    square_sa: Array
    first_child: Array
    n_children: Array
    n_trans: Array
    reward_in: Array
    next_sibling: Array
    parent: Array
    parent_slot: Array
    counters: Array

    @classmethod
    def empty(cls, capacity: int, n_actions: int) -> DPWTree:
        """Allocate a tree for ``capacity`` state nodes and ``n_actions`` actions."""
        i = np.int64
        S, A = int(capacity), int(n_actions)
        return cls(
            visits=np.zeros(S, i),
            widened=np.zeros(S, i),
            order=np.zeros((S, A), i),
            n_sa=np.zeros((S, A), i),
            total_sa=np.zeros((S, A)),
            square_sa=np.zeros((S, A)),
            first_child=np.full((S, A), -1, i),
            n_children=np.zeros((S, A), i),
            n_trans=np.zeros(S, i),
            reward_in=np.zeros(S),
            next_sibling=np.full(S, -1, i),
            parent=np.full(S, -1, i),
            parent_slot=np.full(S, -1, i),
            counters=np.zeros(1, i),
        )

    @property
    def capacity(self) -> int:
        """Number of state nodes the arrays can hold."""
        return int(self.visits.shape[0])

    @property
    def n_nodes(self) -> int:
        """State nodes in use."""
        return int(self.counters[0])

    def as_tuple(self) -> _kernels.TreeArrays:
        """The arrays as the kernels take them (a named tuple with the same field names)."""
        return _kernels.TreeArrays(**{f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    def reset(self, u_perm: Array) -> None:
        """Clear the tree to a root node whose widening order is driven by ``u_perm`` (A,)."""
        self.counters[0] = 1
        _kernels.init_node(self.as_tuple(), 0, -1, -1, u_perm)

    def children(self, s: int, slot: int) -> list[int]:
        """Child node ids of edge ``(s, slot)``, newest first."""
        out = []
        c = int(self.first_child[s, slot])
        while c >= 0:
            out.append(c)
            c = int(self.next_sibling[c])
        return out

    def root_statistics(self) -> tuple[Array, Array]:
        """Per-action (by action id) root visits ``n`` and mean returns (``nan`` if never tried)."""
        n, q, _ = self.root_spread()
        return n, q

    def root_spread(self) -> tuple[Array, Array, Array]:
        """Root visits ``n``, mean returns and their sample standard deviations, by action id.

        The mean is ``nan`` for an action never tried, the standard deviation for one tried
        fewer than twice.
        """
        A = self.order.shape[1]
        n = np.zeros(A, np.int64)
        q = np.full(A, np.nan)
        sd = np.full(A, np.nan)
        w = int(self.widened[0])
        ids = self.order[0, :w]
        n_w = self.n_sa[0, :w]
        n[ids] = n_w
        tried = n_w > 0
        q[ids[tried]] = self.total_sa[0, :w][tried] / n_w[tried]
        two = n_w > 1
        m = q[ids[two]]
        var = (self.square_sa[0, :w][two] - n_w[two] * m * m) / (n_w[two] - 1)
        sd[ids[two]] = np.sqrt(np.maximum(var, 0.0))
        return n, q, sd


class MCTSDPWPlanner:
    """MCTS-DPW policy on a :class:`BeliefMDP` (``--policy mcts``).

    Parameters
    ----------
    mdp : BeliefMDP
    params : DPWParams, optional
        Default: :meth:`DPWParams.for_actions` of whether ``mdp`` has the hold action (the paper's
        settings without it, :data:`HOLD_ITERATIONS` iterations with it).

    Attributes
    ----------
    tree : DPWTree
        The tree of the last :meth:`plan` call (reused buffers: it is overwritten by the next).
    store : BeliefStore
        Beliefs of the tree's nodes (slot = node id), see :meth:`BeliefMDP.new_store`.

    Raises
    ------
    ValueError
        ``mdp.backend`` is not ``"numba"`` (the search runs the compiled Algorithm 2).
    """

    name = "mcts"

    def __init__(self, mdp: BeliefMDP, params: DPWParams | None = None) -> None:
        require_compiled(mdp, self.name)
        self.mdp = mdp
        self.params = DPWParams.for_actions(mdp.hold_action is not None) if params is None else params
        capacity = 1 + self.params.iterations * self.params.depth
        self.tree = DPWTree.empty(capacity, mdp.n_actions)
        self.store = mdp.new_store(capacity)
        self._active = mdp  # the MDP (component layout) the store is allocated for

    def plan(self, belief: GaussianMixtureBelief, rng: np.random.Generator) -> tuple[Array, PlanInfo]:
        """Search from ``belief`` and return the root's best action (see :attr:`DPWParams.final`)."""
        t0 = time.perf_counter()
        mdp = self.mdp.for_belief(belief)
        if mdp is not self._active:  # the belief's components differ from the last one's
            self.store, self._active = mdp.new_store(self.store.k.shape[0]), mdp
        mdp.load(self.store, 0, belief)
        iterations, calls = grow_tree(self.tree, self.store, mdp.model_tuple(), self.params, rng)
        a, n, q = choose_action(self.tree, self.params.final, rng)
        info = PlanInfo(
            policy=self.name,
            action_index=a,
            value=float(q[a]),
            iterations=iterations,
            generative_calls=calls,
            search_time_s=time.perf_counter() - t0,
            tree_size=self.tree.n_nodes,
            action_values=q,
            action_counts=n,
            hold=a == self.mdp.hold_action,
        )
        return self.mdp.actions[a].copy(), info


def grow_tree(
    tree: DPWTree,
    store: tuple,
    model: tuple,
    params: DPWParams,
    rng: np.random.Generator,
    kernel: Callable[..., int] | None = None,
) -> tuple[int, int]:
    """Reset ``tree`` to the root (state slot 0 of ``store``) and run the search in place.

    Parameters
    ----------
    tree : DPWTree
        Capacity at least ``1 + params.iterations * params.depth``.
    store, model : tuple
        The generative model's state store (slot 0 = the root belief, already loaded) and
        constants.
    params : DPWParams
    rng : numpy.random.Generator
        Draws, in this order: the root's widening order (A uniforms); with ``params.crn`` the
        root's common draws (one uniform offset of the Weyl sequence of hypothesis picks, then
        ``(J, 2)`` normals, J = :meth:`DPWParams.root_children`); then per chunk of
        :data:`CHUNK` iterations the uniforms ``(c, depth, 2)``, normals ``(c, depth, 2)`` and
        widening-order uniforms ``(c, depth, A)`` of :func:`._kernels.dpw_search`.
    kernel : callable, optional
        ``kernel(model, store, tree_tuple, par, depth, U, Z, P, R) -> calls``; default
        :func:`._kernels.dpw_search_belief` (Algorithm 2). Tests pass other generative models.

    Returns
    -------
    iterations, generative_calls : int
    """
    if tree.capacity < 1 + params.iterations * params.depth:
        raise ValueError(f"tree: capacity {tree.capacity} < 1 + iterations * depth")
    kernel = _kernels.dpw_search_belief if kernel is None else kernel
    t0 = time.perf_counter()
    A = tree.order.shape[1]
    tree.reset(rng.random(A))
    if params.crn:
        J = params.root_children()
        R = np.empty((J, 3))
        R[:, 0] = (rng.random() + _GOLDEN * np.arange(J)) % 1.0
        R[:, 1:] = rng.standard_normal((J, 2))
    else:
        R = np.zeros((1, 3))
    arrays, par = tree.as_tuple(), params.vector()
    done = calls = 0
    while done < params.iterations:
        c = min(CHUNK, params.iterations - done)
        U = rng.random((c, params.depth, 2))
        Z = rng.standard_normal((c, params.depth, 2))
        P = rng.random((c, params.depth, A))
        calls += int(kernel(model, store, arrays, par, params.depth, U, Z, P, R))
        done += c
        if params.max_time_s is not None and time.perf_counter() - t0 >= params.max_time_s:
            break
    return done, calls


def choose_action(tree: DPWTree, final: str, rng: np.random.Generator) -> tuple[int, Array, Array]:
    """The root action to take: best mean return (``"mean"``), most visits (``"visits"``), or best
    lower confidence bound ``mean - sd / sqrt(n)`` (``"lcb"``, among the actions tried most
    often if none was tried twice).

    Exact ties are broken uniformly with ``rng`` (``"visits"``: by mean return first).

    Returns
    -------
    action : int
        Action id.
    counts : ndarray of int, shape (A,)
        Root visits per action id.
    values : ndarray, shape (A,)
        Mean return per action id (``nan`` if never tried).
    """
    n, q, sd = tree.root_spread()
    if final == "visits":
        top = np.flatnonzero(n == n.max())
        return int(top[argmax_random_ties(q[top], rng)]), n, q
    if final == "lcb":
        lcb = np.where(n > 1, q - sd / np.sqrt(np.maximum(n, 1)), np.nan)
        if np.all(np.isnan(lcb)):
            return argmax_random_ties(q, rng), n, q
        return argmax_random_ties(lcb, rng), n, q
    return argmax_random_ties(q, rng), n, q
