"""Compiled (numba) kernels of the planners: Algorithm 2 and the MCTS-DPW search loop (Sec. V).

Everything a search touches lives in plain arrays so that one numba call runs many iterations
without returning to Python:

* the **model** tuple holds the constants of the belief MDP (action table, waypoint
  displacements, camera, noise, entropy floor), see :meth:`BeliefMDP.model_tuple
  <fg_motioncomm.planners.belief_mdp.BeliefMDP.model_tuple>`;
* the **store** tuple holds beliefs indexed by a slot (the tree's state-node id): means
  ``(S, M, 9)``, covariances ``(S, M, 9, 9)``, log-weights ``(S, M)``, step counts ``(S,)``,
  entropies ``(S,)``, plus scratch arrays for the prediction;
* the **tree** tuple holds the DPW tree as parallel arrays (see :func:`dpw_search`).

Algorithm 2 (:func:`belief_step`) reuses the jitted Algorithm-1 kernels of
:mod:`fg_motioncomm.estimators._ekf_kernels` (prediction, Joseph update, attitude wrap) so the
planner's belief transition is the estimator's, number for number; ``tests/test_planners.py``
holds it to the numpy EKF to 1e-10.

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

import numpy as np

from fg_motioncomm._jit import kernel
from fg_motioncomm.estimators._ekf_kernels import predict_kernel, update_kernel, wrap_kernel

# Indices into the float parameter vector of dpw_search.
P_KUCB, P_C, P_ALPHA, P_CU, P_ALPHAU = 0, 1, 2, 3, 4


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
    """Algorithm 2: sample ``b'`` from ``b = store[parent]`` under action ``a``; write it to ``store[child]``.

    1. Predict every hypothesis (Algorithm 1, lines 2-6).
    2. Sample ``z`` from the predicted mixture (eq. 25): hypothesis ``m`` is the first whose
       cumulative weight exceeds ``u_hyp``; ``z = z_hat_m + L_m (n0, n1)`` with ``L_m`` the
       lower Cholesky factor of ``H_m``.
    3. If hypothesis ``m`` puts its sender behind its camera, or ``z`` falls outside the image,
       the observation is missing: ``b'`` is the prediction (weights unchanged). Otherwise update
       with Algorithm 1 (lines 7-12).
    4. Reward eq. 27 (:func:`reward_kernel`).

    Parameters
    ----------
    model : tuple
        ``(actions (A, 6), disp (n + 1, M, 3), Q (9, 9), K (3, 3), R_cb (3, 3), t_cb (3,),
        R (2, 2), min_depth, clutter_loglik, width, height, entropy_floor, n)``.
    store : tuple
        ``(mean (S, M, 9), cov (S, M, 9, 9), logw (S, M), k (S,), H (S,), observed (S,),
        pmean (M, 9), pcov (M, 9, 9), z_hat (M, 2), depth (M,), G (M, 2, 9), Sz (M, 2, 2),
        z (2,))``; the last seven are scratch.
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
        The reward; ``store[5][child]`` records whether ``z`` was observed.
    """
    actions, disp, Q, Kc, R_cb, t_cb, Rz, min_depth, clutter, width, height, floor, n = model
    mean, cov, logw, ks, H, observed, pmean, pcov, z_hat, depth, G, Sz, z = store
    k = ks[parent]
    j = 0 if k == 0 else (k - 1) % n + 1
    predict_kernel(
        mean[parent], cov[parent], actions[a], disp[j], Q, Kc, R_cb, t_cb, Rz, pmean, pcov, z_hat, depth, G, Sz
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
            pmean, pcov, z_hat, depth, G, Sz, lw, z, Rz, min_depth, clutter, mean[child], cov[child], logw[child]
        )
    else:
        mean[child, :, :] = pmean
        cov[child, :, :, :] = pcov
        logw[child, :] = lw
    wrap_kernel(mean[child], cov[child])
    ks[child] = k + 1
    observed[child] = seen
    H[child] = entropy_kernel(logw[child]) if seen else H[parent]
    return reward_kernel(H[parent], H[child], floor)


@kernel
def sample_rewards(model, store, parent: int, child: int, action_idx, u_hyp, normals, out) -> int:
    """Run Algorithm 2 ``N`` times for each listed action (the greedy policy's Monte Carlo).

    Parameters
    ----------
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
    seen = 0
    for b in range(action_idx.shape[0]):
        for i in range(u_hyp.shape[1]):
            out[b, i] = belief_step(
                model, store, parent, action_idx[b], child, u_hyp[b, i], normals[b, i, 0], normals[b, i, 1]
            )
            seen += store[5][child]
    return seen


@kernel
def init_node(tree, c: int, parent: int, slot: int, u_perm) -> None:
    """Reset state node ``c`` (child of ``parent`` via widening slot ``slot``; -1 for the root).

    Its widening order is the Fisher-Yates permutation of ``0 .. A-1`` driven by the uniforms
    ``u_perm (A,)``: position ``w`` swaps with ``w + floor(u_perm[w] (A - w))``.
    """
    (visits, widened, order, n_sa, total_sa, first_child, n_children, n_trans, reward_in, next_sibling,
     parent_node, parent_slot, counters) = tree  # fmt: skip
    A = order.shape[1]
    visits[c] = 0
    widened[c] = 0
    for q in range(A):
        order[c, q] = q
        n_sa[c, q] = 0
        total_sa[c, q] = 0.0
        first_child[c, q] = -1
        n_children[c, q] = 0
    for w in range(A - 1):
        jj = w + int(u_perm[w] * (A - w))
        if jj >= A:
            jj = A - 1
        tmp = order[c, w]
        order[c, w] = order[c, jj]
        order[c, jj] = tmp
    n_trans[c] = 0
    reward_in[c] = 0.0
    next_sibling[c] = -1
    parent_node[c] = parent
    parent_slot[c] = slot


@kernel(inline="always", cache=False)
def dpw_search(step, model, store, tree, par, depth_max: int, U, Z, P) -> int:
    """Run ``U.shape[0]`` MCTS-DPW iterations from node 0 (Sec. V-B), growing ``tree`` in place.

    Parameters
    ----------
    step : jitted function
        Generative model ``step(model, store, parent, a, child, u, n0, n1) -> reward`` that
        writes the sampled successor of state slot ``parent`` into slot ``child``.
    model, store : tuple
        Passed through to ``step``.
    tree : tuple of arrays (capacity S state nodes, A actions)
        ``visits (S,)`` t(b); ``widened (S,)`` number of actions made available;
        ``order (S, A)`` the node's widening order (a random permutation, :func:`init_node`);
        ``n_sa (S, A)`` n(b, u) per widening slot; ``total_sa (S, A)`` totalReward(b, u);
        ``first_child (S, A)``, ``n_children (S, A)``; ``n_trans (S,)`` n(b, u, b') of the
        transition into each node; ``reward_in (S,)`` its reward; ``next_sibling (S,)``;
        ``parent (S,)`` parent node; ``parent_slot (S,)``; ``counters (1,)`` = [number of nodes].
    par : ndarray, shape (5,)
        ``k_ucb, C, alpha, C_u, alpha_u``.
    depth_max : int
        Maximum number of actions along a path; the value at the depth limit is 0.
    U : ndarray, shape (I, depth_max, 2)
        Uniforms per iteration and level: existing-child choice, hypothesis of eq. 25.
    Z : ndarray, shape (I, depth_max, 2)
        Standard normals: the pixel noise of eq. 25.
    P : ndarray, shape (I, depth_max, A)
        Uniforms for the widening order of a node created at that iteration and level.

    Returns
    -------
    int
        Number of generative-model calls made.
    """
    (visits, widened, order, n_sa, total_sa, first_child, n_children, n_trans, reward_in, next_sibling,
     parent_node, parent_slot, counters) = tree  # fmt: skip
    A = order.shape[1]
    k_ucb = par[P_KUCB]
    C = par[P_C]
    alpha = par[P_ALPHA]
    C_u = par[P_CU]
    alpha_u = par[P_ALPHAU]
    path_s = np.empty(depth_max, dtype=np.int64)
    path_k = np.empty(depth_max, dtype=np.int64)
    path_r = np.empty(depth_max)
    calls = 0
    for it in range(U.shape[0]):
        s = 0
        for d in range(depth_max):
            visits[s] += 1
            t = visits[s]
            # Action progressive widening: the k-th action is available once k <= ceil(C_u t^alpha_u).
            allowed = min(A, int(math.ceil(C_u * t**alpha_u)))
            widened[s] = allowed
            # UCB1, eq. 28.
            lt = math.log(t)
            best = -np.inf
            kb = 0
            for kk in range(widened[s]):
                n1p = n_sa[s, kk] + 1.0
                score = total_sa[s, kk] / n1p + k_ucb * math.sqrt(lt / n1p)
                if score > best:
                    best = score
                    kb = kk
            # State progressive widening: a new child while #children <= ceil(C n(b,u)^alpha).
            nsa = n_sa[s, kb]
            if n_children[s, kb] <= int(math.ceil(C * nsa**alpha)):
                c = counters[0]
                counters[0] = c + 1
                init_node(tree, c, s, kb, P[it, d])
                next_sibling[c] = first_child[s, kb]
                first_child[s, kb] = c
                n_children[s, kb] += 1
                n_trans[c] = 1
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
    return calls


@kernel
def dpw_search_belief(model, store, tree, par, depth_max: int, U, Z, P) -> int:
    """:func:`dpw_search` with Algorithm 2 (:func:`belief_step`) as the generative model (cached)."""
    return dpw_search(belief_step, model, store, tree, par, depth_max, U, Z, P)
