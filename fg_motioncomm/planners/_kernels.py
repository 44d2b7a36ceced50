"""Compiled (numba) kernels of the planners: Algorithm 2 and the MCTS-DPW search loop (Sec. V).

Everything a search touches lives in plain arrays, grouped in named tuples, so that one numba
call runs many iterations without returning to Python:

* :class:`BeliefModel` holds the constants of the belief MDP (action table, waypoint
  displacements, camera, noise, entropy floor), built by :class:`BeliefMDP
  <fg_motioncomm.planners.belief_mdp.BeliefMDP>`;
* :class:`BeliefStore` holds beliefs indexed by a slot (the tree's state-node id), plus scratch
  arrays for the prediction;
* :class:`TreeArrays` holds the DPW tree as parallel arrays (those of :class:`DPWTree
  <fg_motioncomm.planners.mcts_dpw.DPWTree>`).

Algorithm 2 (:func:`belief_step`) reuses the jitted Algorithm-1 kernels of
:mod:`fg_motioncomm.estimators._ekf_kernels` (prediction, Joseph update, attitude wrap) so the
planner's belief transition is the estimator's, number for number. Its numpy twin is
:func:`fg_motioncomm.planners.belief_mdp.sample_transition` (``BeliefMDP(..., backend="numpy")``),
and those of :func:`entropy_kernel` and :func:`reward_kernel` are
:func:`fg_motioncomm.belief.entropy_from_log_weights` and
:func:`fg_motioncomm.planners.reward.log_entropy_reward`; ``tests/test_planners.py`` holds each
pair together.

The search (:func:`dpw_search`) is written with small inlined helpers, one per rule of Sec. V-B:
:func:`ucb_score` (eq. 28), :func:`actions_available` (action progressive widening) and
:func:`may_add_child` (state progressive widening).

Random numbers are never drawn here: the caller draws uniforms and standard normals with a
``numpy.random.Generator`` and passes them in, so a seed reproduces a search bit for bit.

:func:`dpw_search` is generic in the generative model (``step`` is a jitted function passed as
an argument, which numba cannot cache); :func:`dpw_search_belief` binds it to
:func:`belief_step` and is cached on disk, so the CLI does not recompile it. The cache is the one
of :func:`fg_motioncomm._jit.kernel`: an edit of any kernel module (``estimators/_ekf_kernels.py``
included) recompiles these kernels.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fg_motioncomm._jit import kernel
from fg_motioncomm.estimators._ekf_kernels import predict_kernel, schedule_position, update_kernel, wrap_kernel

# Indices into the float parameter vector of dpw_search.
P_KUCB, P_C, P_ALPHA, P_CU, P_ALPHAU, P_CRN = 0, 1, 2, 3, 4, 5


class BeliefModel(NamedTuple):
    """Constants of the belief MDP handed to :func:`belief_step` (M hypotheses = mixture components, A actions)."""

    actions: np.ndarray  #: (A, 6) control table ``u = (u_rot, u_trans)`` (rad, m)
    disp: np.ndarray  #: (n + 1, M, 3) sender displacement per schedule position ``j(k)`` (m)
    Q: np.ndarray  #: (A, 9, 9) process noise per action (a hold's receiver block is the hover's)
    K: np.ndarray  #: (3, 3) camera intrinsics (px)
    R_cb: np.ndarray  #: (3, 3) camera orientation in the body frame
    t_cb: np.ndarray  #: (3,) camera position in the body frame (m)
    R: np.ndarray  #: (2, 2) pixel noise (px^2)
    min_depth: float  #: camera depth at or below which a sender is behind the camera (m)
    clutter_loglik: float  #: log-density of a detection under a hypothesis behind its camera (or gating it out)
    outlier_gate: bool  #: hypotheses treat a detection less likely than clutter as clutter (the EKF's rule)
    innovation_dof: float  #: Student-t degrees of freedom of the weights' innovation density (0: Gaussian)
    width: float  #: image width (px)
    height: float  #: image height (px)
    entropy_floor: float  #: floor (nats) on both entropies of eq. 27
    n: int  #: period of the waypoint schedule ``j(k) = (k - 1) mod n + 1`` (steps)
    classes: np.ndarray  #: (M,) int64 class of each hypothesis (mixture component)
    n_classes: int  #: number of classes
    grouped: bool  #: whether some class has several components (else hypothesis m is class m)


class BeliefStore(NamedTuple):
    """Beliefs indexed by a slot ``s`` (S slots, M hypotheses), and the scratch of :func:`belief_step`."""

    mean: np.ndarray  #: (S, M, 9)
    cov: np.ndarray  #: (S, M, 9, 9)
    log_weights: np.ndarray  #: (S, M), normalised
    k: np.ndarray  #: (S,) int, steps applied
    entropy: np.ndarray  #: (S,) class entropy (nats), eq. 26
    observed: np.ndarray  #: (S,) bool, whether the observation into the slot was seen
    pred_mean: np.ndarray  #: (M, 9) scratch: predicted means
    pred_cov: np.ndarray  #: (M, 9, 9) scratch: predicted covariances
    z_hat: np.ndarray  #: (M, 2) scratch: predicted pixels
    depth: np.ndarray  #: (M,) scratch: predicted camera depths (m)
    G: np.ndarray  #: (M, 2, 9) scratch: observation Jacobians
    S: np.ndarray  #: (M, 2, 2) scratch: innovation covariances
    z: np.ndarray  #: (2,) the last sampled observation (px)


class TreeArrays(NamedTuple):
    """The DPW tree as parallel arrays (S state nodes, A actions); see :class:`~.mcts_dpw.DPWTree`."""

    visits: np.ndarray  #: (S,) t(b)
    widened: np.ndarray  #: (S,) number of actions made available
    order: np.ndarray  #: (S, A) the node's widening order (a random permutation, :func:`init_node`)
    n_sa: np.ndarray  #: (S, A) n(b, u) per widening slot
    total_sa: np.ndarray  #: (S, A) totalReward(b, u)
    square_sa: np.ndarray  #: (S, A) sum of the squared returns backed up through the edge
    first_child: np.ndarray  #: (S, A) first child of the edge (-1: none)
    n_children: np.ndarray  #: (S, A) children of the edge
    n_trans: np.ndarray  #: (S,) n(b, u, b') of the transition into each node
    reward_in: np.ndarray  #: (S,) its reward
    next_sibling: np.ndarray  #: (S,) next child of the same edge (-1: none)
    parent: np.ndarray  #: (S,) parent node (-1: root)
    parent_slot: np.ndarray  #: (S,) widening slot of the edge from the parent
    counters: np.ndarray  #: (1,) [number of nodes]


@kernel
def entropy_kernel(logw: np.ndarray) -> float:
    """Entropy (nats) of normalised log-weights ``(M,)``, eq. 26 (as ``belief.entropy_from_log_weights``)."""
    acc = 0.0
    for m in range(logw.shape[0]):
        p = math.exp(logw[m])
        if p > 0.0:
            acc += -p * logw[m]
    return max(acc, 0.0)


@kernel
def class_entropy_kernel(logw: np.ndarray, classes: np.ndarray, n_classes: int, grouped: bool) -> float:
    """Entropy (nats) of the *class* distribution of component log-weights ``(M,)``, eq. 26.

    Each class's log-probability is the log-sum-exp of its components' (as
    ``belief.class_log_weights``); without ``grouped`` (one component per class) this is
    :func:`entropy_kernel` of ``logw`` itself, the same arithmetic.
    """
    if not grouped:
        return entropy_kernel(logw)
    top = np.full(n_classes, -np.inf)
    for m in range(logw.shape[0]):
        c = classes[m]
        if logw[m] > top[c]:
            top[c] = logw[m]
    acc = np.zeros(n_classes)
    for m in range(logw.shape[0]):
        c = classes[m]
        if top[c] > -np.inf:
            acc[c] += math.exp(logw[m] - top[c])
    lc = np.empty(n_classes)
    for c in range(n_classes):
        lc[c] = top[c] + math.log(acc[c]) if acc[c] > 0.0 else -np.inf
    return entropy_kernel(lc)


@kernel
def reward_kernel(h: float, h_next: float, floor: float) -> float:
    """Eq. 27 with ``l = log``: ``log max(h, floor) - log max(h_next, floor)``.

    Written as ``log1p((a - b) / b)`` so that its sign is exactly that of ``a - b``: positive
    exactly when the (floored) entropy drops, zero when it is unchanged.
    """
    a = max(h, floor)
    b = max(h_next, floor)
    return math.log1p((a - b) / b)


@kernel
def belief_step(model, store, parent: int, a: int, child: int, u_hyp: float, n0: float, n1: float) -> float:
    """Algorithm 2: sample ``b'`` from ``b`` (store slot ``parent``) under action ``a``, into slot ``child``.

    1. Predict every hypothesis (Algorithm 1, lines 2-6) with action ``a``'s process noise
       ``Q[a]`` (``Q`` for every move; a hold's receiver block is the hover's).
    2. Sample ``z`` from the predicted mixture (eq. 25): hypothesis ``m`` is the first whose
       cumulative weight exceeds ``u_hyp``; ``z = z_hat_m + L_m (n0, n1)`` with ``L_m`` the
       lower Cholesky factor of ``H_m``.
    3. If hypothesis ``m`` puts its sender behind its camera, or ``z`` falls outside the image,
       the observation is missing: ``b'`` is the prediction (weights unchanged). Otherwise update
       with Algorithm 1 (lines 7-12).
    4. Reward eq. 27 (:func:`reward_kernel`).

    Parameters
    ----------
    model : BeliefModel
    store : BeliefStore
    parent, child : int
        Store slots of ``b`` and ``b'`` (distinct).
    a : int
        Row of the action table.
    u_hyp : float
        Uniform in [0, 1): picks the hypothesis of eq. 25.
    n0, n1 : float
        Standard normals: the pixel noise of the sample.

    Returns
    -------
    float
        The reward; ``store.observed[child]`` records whether ``z`` was observed.
    """
    actions, disp, Q, K, R_cb, t_cb, R = model.actions, model.disp, model.Q, model.K, model.R_cb, model.t_cb, model.R
    min_depth, clutter, width, height = model.min_depth, model.clutter_loglik, model.width, model.height
    floor, n = model.entropy_floor, model.n
    classes, n_classes, grouped = model.classes, model.n_classes, model.grouped
    mean, cov, logw, ks, H, observed = store.mean, store.cov, store.log_weights, store.k, store.entropy, store.observed
    pmean, pcov, z_hat, depth, G, Sz, z = (
        store.pred_mean, store.pred_cov, store.z_hat, store.depth, store.G, store.S, store.z
    )  # fmt: skip
    k = ks[parent]
    j = schedule_position(k, n)
    predict_kernel(
        mean[parent], cov[parent], actions[a], disp[j], Q[a], K, R_cb, t_cb, R, pmean, pcov, z_hat, depth, G, Sz
    )
    M = pmean.shape[0]
    lw = logw[parent]
    m_pick = M - 1
    cum = 0.0
    for m in range(M):
        cum += math.exp(lw[m])
        if u_hyp < cum:
            m_pick = m
            break
    seen = False
    if depth[m_pick] > min_depth:
        l00 = math.sqrt(Sz[m_pick, 0, 0])
        l10 = Sz[m_pick, 1, 0] / l00
        l11 = math.sqrt(Sz[m_pick, 1, 1] - l10 * l10)
        z[0] = z_hat[m_pick, 0] + l00 * n0
        z[1] = z_hat[m_pick, 1] + l10 * n0 + l11 * n1
        seen = 0.0 <= z[0] < width and 0.0 <= z[1] < height
    if seen:
        update_kernel(
            pmean,
            pcov,
            z_hat,
            depth,
            G,
            Sz,
            lw,
            z,
            R,
            min_depth,
            clutter,
            model.outlier_gate,
            model.innovation_dof,
            mean[child],
            cov[child],
            logw[child],
        )
    else:
        mean[child, :, :] = pmean
        cov[child, :, :, :] = pcov
        logw[child, :] = lw
    wrap_kernel(mean[child], cov[child])
    ks[child] = k + 1
    observed[child] = seen
    H[child] = class_entropy_kernel(logw[child], classes, n_classes, grouped) if seen else H[parent]
    return reward_kernel(H[parent], H[child], floor)


@kernel
def sample_rewards(model, store, parent: int, child: int, action_idx, u_hyp, normals, out) -> int:
    """Run Algorithm 2 ``N`` times for each listed action (the greedy policy's Monte Carlo).

    Parameters
    ----------
    model : BeliefModel
    store : BeliefStore
    parent, child : int
        Store slots of ``b`` and of the (overwritten) samples ``b'``.
    action_idx : ndarray of int, shape (B,)
    u_hyp : ndarray, shape (B, N)
    normals : ndarray, shape (B, N, 2)
    out : ndarray, shape (B, N)
        Rewards, written in place.

    Returns
    -------
    int
        How many of the ``B N`` samples were observed.
    """
    observed = store.observed
    seen = 0
    for b in range(action_idx.shape[0]):
        for i in range(u_hyp.shape[1]):
            out[b, i] = belief_step(
                model, store, parent, action_idx[b], child, u_hyp[b, i], normals[b, i, 0], normals[b, i, 1]
            )
            seen += observed[child]
    return seen


@kernel
def init_node(tree, c: int, parent: int, slot: int, u_perm) -> None:
    """Reset state node ``c`` (child of ``parent`` via widening slot ``slot``; -1 for the root).

    Its widening order is the Fisher-Yates permutation of ``0 .. A-1`` driven by the uniforms
    ``u_perm (A,)``: position ``w`` swaps with ``w + floor(u_perm[w] (A - w))``. ``tree`` is a
    :class:`TreeArrays`.
    """
    order = tree.order
    A = order.shape[1]
    n_sa, total_sa, first_child, n_children = tree.n_sa, tree.total_sa, tree.first_child, tree.n_children
    square_sa = tree.square_sa
    tree.visits[c] = 0
    tree.widened[c] = 0
    for q in range(A):
        order[c, q] = q
        n_sa[c, q] = 0
        total_sa[c, q] = 0.0
        square_sa[c, q] = 0.0
        first_child[c, q] = -1
        n_children[c, q] = 0
    for w in range(A - 1):
        jj = w + int(u_perm[w] * (A - w))
        if jj >= A:
            jj = A - 1
        tmp = order[c, w]
        order[c, w] = order[c, jj]
        order[c, jj] = tmp
    tree.n_trans[c] = 0
    tree.reward_in[c] = 0.0
    tree.next_sibling[c] = -1
    tree.parent[c] = parent
    tree.parent_slot[c] = slot


@kernel(inline="always")
def ucb_score(total_reward: float, n: int, log_t: float, k_ucb: float) -> float:
    """UCB1 score of an edge, eq. 28: ``totalReward / (n + 1) + k_ucb sqrt(log t / (n + 1))``.

    Parameters
    ----------
    total_reward : float
        ``totalReward_t(b, u)``, the sum of the returns backed up through the edge.
    n : int
        ``n_t(b, u)``, the applications of ``u`` at ``b`` so far.
    log_t : float
        ``log t`` with ``t`` the visits of ``b``, the current one included (``t >= 1``).
    k_ucb : float
        Exploration constant (Table I: 10).
    """
    n1 = n + 1.0
    return total_reward / n1 + k_ucb * math.sqrt(log_t / n1)


@kernel(inline="always")
def actions_available(t: int, C_u: float, alpha_u: float, n_actions: int) -> int:
    """Action progressive widening (Sec. V-B-2): ``min(A, ceil(C_u t^alpha_u))`` actions at visit ``t``.

    The k-th action of the node's widening order becomes available once ``k <= ceil(C_u t^alpha_u)``;
    ``t`` counts the visits of the node, the current one included.
    """
    return min(n_actions, int(math.ceil(C_u * t**alpha_u)))


@kernel(inline="always")
def may_add_child(n_children: int, n: int, C: float, alpha: float) -> bool:
    """State progressive widening (Sec. V-B-2): a new child ``b'`` while ``#children <= ceil(C n^alpha)``.

    ``n = n_t(b, u)`` counts the applications of the edge *before* this one, so the first always
    samples a child; otherwise an existing child is taken with probability ``n(b, u, b') / n(b, u)``.
    """
    return n_children <= int(math.ceil(C * n**alpha))


@kernel(inline="always", cache=False)
def dpw_search(step, model, store, tree, par, depth_max: int, U, Z, P, R) -> int:
    """Run ``U.shape[0]`` MCTS-DPW iterations from node 0 (Sec. V-B), growing ``tree`` in place.

    Parameters
    ----------
    step : jitted function
        Generative model ``step(model, store, parent, a, child, u, n0, n1) -> reward`` that
        writes the sampled successor of state slot ``parent`` into slot ``child``.
    model, store : tuple
        Passed through to ``step`` (for Algorithm 2: :class:`BeliefModel`, :class:`BeliefStore`).
    tree : TreeArrays
        Capacity S state nodes, A actions.
    par : ndarray, shape (6,)
        ``k_ucb, C, alpha, C_u, alpha_u, crn`` (``crn > 0``: common random numbers at the root).
    depth_max : int
        Maximum number of actions along a path; the value at the depth limit is 0.
    U : ndarray, shape (I, depth_max, 2)
        Uniforms per iteration and level: existing-child choice, hypothesis of eq. 25.
    Z : ndarray, shape (I, depth_max, 2)
        Standard normals: the pixel noise of eq. 25.
    P : ndarray, shape (I, depth_max, A)
        Uniforms for the widening order of a node created at that iteration and level.
    R : ndarray, shape (J, 3)
        With ``crn``: the draws ``(u, n0, n1)`` of the root's children, the i-th child of every
        root action taking row i (the last row beyond J), so that the actions' first returns
        differ by the action and not by the luck of their samples; unused without.

    Returns
    -------
    int
        Number of generative-model calls made.
    """
    visits, widened, order, n_sa, total_sa = tree.visits, tree.widened, tree.order, tree.n_sa, tree.total_sa
    first_child, n_children, n_trans, next_sibling = tree.first_child, tree.n_children, tree.n_trans, tree.next_sibling
    reward_in, counters = tree.reward_in, tree.counters
    A = order.shape[1]
    k_ucb = par[P_KUCB]
    C = par[P_C]
    alpha = par[P_ALPHA]
    C_u = par[P_CU]
    alpha_u = par[P_ALPHAU]
    crn = par[P_CRN] > 0.0
    square_sa = tree.square_sa
    path_s = np.empty(depth_max, dtype=np.int64)
    path_k = np.empty(depth_max, dtype=np.int64)
    path_r = np.empty(depth_max)
    calls = 0
    for it in range(U.shape[0]):
        s = 0
        for d in range(depth_max):
            visits[s] += 1
            t = visits[s]
            widened[s] = actions_available(t, C_u, alpha_u, A)
            lt = math.log(t)
            best = -np.inf
            kb = 0
            for kk in range(widened[s]):  # the best UCB1 score; the first in widening order on a tie
                score = ucb_score(total_sa[s, kk], n_sa[s, kk], lt, k_ucb)
                if score > best:
                    best = score
                    kb = kk
            nsa = n_sa[s, kb]
            if may_add_child(n_children[s, kb], nsa, C, alpha):
                c = counters[0]
                counters[0] = c + 1
                init_node(tree, c, s, kb, P[it, d])
                next_sibling[c] = first_child[s, kb]
                first_child[s, kb] = c
                n_children[s, kb] += 1
                n_trans[c] = 1
                if crn and d == 0:
                    i = min(n_children[s, kb] - 1, R.shape[0] - 1)
                    r = step(model, store, s, order[s, kb], c, R[i, 0], R[i, 1], R[i, 2])
                else:
                    r = step(model, store, s, order[s, kb], c, U[it, d, 1], Z[it, d, 0], Z[it, d, 1])
                reward_in[c] = r
                calls += 1
            else:
                # An existing child with probability n(b,u,b') / n(b,u).
                target = U[it, d, 0] * nsa
                c = first_child[s, kb]
                acc = n_trans[c]
                while acc <= target and next_sibling[c] >= 0:
                    c = next_sibling[c]
                    acc += n_trans[c]
                n_trans[c] += 1
                r = reward_in[c]
            path_s[d] = s
            path_k[d] = kb
            path_r[d] = r
            s = c
        g = 0.0  # value at the depth limit
        for d in range(depth_max - 1, -1, -1):
            g += path_r[d]
            n_sa[path_s[d], path_k[d]] += 1
            total_sa[path_s[d], path_k[d]] += g
            square_sa[path_s[d], path_k[d]] += g * g
    return calls


@kernel
def dpw_search_belief(model, store, tree, par, depth_max: int, U, Z, P, R) -> int:
    """:func:`dpw_search` with Algorithm 2 (:func:`belief_step`) as the generative model (cached)."""
    return dpw_search(belief_step, model, store, tree, par, depth_max, U, Z, P, R)
