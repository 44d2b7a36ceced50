"""Planners (Sec. V): compiled Algorithm 2 vs its numpy twin, reward sign, MCTS-DPW vs exhaustive
expectimax, widening bounds at every node, reproducibility, greedy / random / stay, speed bookkeeping."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numba
import numpy as np
import pytest

from fg_motioncomm.belief import ENTROPY_FLOOR, GaussianMixtureBelief
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF, kalman_update
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.planners import (
    POLICIES,
    BeliefMDP,
    DPWParams,
    DPWTree,
    GreedyPlanner,
    MCTSDPWPlanner,
    RandomPolicy,
    StayPolicy,
    _kernels,
    make_policy,
)
from fg_motioncomm.planners.base import action_table, argmax_random_ties
from fg_motioncomm.planners.belief_mdp import sample_transition
from fg_motioncomm.planners.mcts_dpw import CHUNK, choose_action, grow_tree
from fg_motioncomm.planners.reward import entropy_reward, log_entropy_reward
from fg_motioncomm.running.replay import initial_belief
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.scenario import PAPER_START, paper_actions

CB = paper_codebook()
W = np.asarray(CB.waypoints)


@pytest.fixture(scope="module")
def ekf() -> MultiHypothesisEKF:
    return MultiHypothesisEKF(W)


@pytest.fixture(scope="module")
def mdp(ekf: MultiHypothesisEKF) -> BeliefMDP:
    return BeliefMDP(ekf)


@pytest.fixture(scope="module")
def beliefs(ekf: MultiHypothesisEKF) -> list[GaussianMixtureBelief]:
    """Realistic beliefs: the initialisation and later beliefs of a few recorded episodes."""
    out = []
    for seed, cls in ((0, "wide"), (1, "narrow"), (2, "tilted")):
        log = simulate_episode(CB, cls, 12, np.random.default_rng(seed))
        out += ekf.run(initial_belief(log, *PAPER_START), log.controls, log.observations)[::4]
    return out


def odd_beliefs(base: GaussianMixtureBelief) -> list[GaussianMixtureBelief]:
    """Beliefs that reach the corner cases: a hypothesis facing away (behind its camera), an
    attitude near pi that must be wrapped, a hypothesis with weight 0, a lopsided mixture."""
    out = []
    mean, cov = base.mean.copy(), base.cov.copy()
    mean[1, 2] += math.pi  # hypothesis 1 looks away from its sender
    out.append(GaussianMixtureBelief(mean, cov, base.log_weights, base.k))
    mean = base.mean.copy()
    mean[:, 0:3] = [0.0, 0.0, math.pi - 0.02]  # about to cross |omega| = pi
    mean[:, 3:6] = base.mean[:, 6:9] + [4.0, 0.0, 0.0]  # sender 4 m ahead (body x = -trajectory x)
    out.append(GaussianMixtureBelief(mean, cov * 3.0, base.log_weights, base.k + 3))
    with np.errstate(divide="ignore"):
        out.append(GaussianMixtureBelief.from_weights(base.mean, base.cov, [0.7, 0.0, 0.3], base.k + 1))
    out.append(GaussianMixtureBelief.from_weights(base.mean, base.cov, [1.0, 1e-9, 1e-12], base.k + 7))
    return out


# ------------------------------------------------------------------------------ Algorithm 2


def test_belief_step_matches_numpy_twin(mdp: BeliefMDP, beliefs) -> None:
    """The fused kernel equals Algorithm 2 written with the numpy EKF (``backend="numpy"``: predict ->
    sample, eq. 25 -> update -> reward, eq. 27) to 1e-10, on realistic and corner-case beliefs,
    observed and missing samples alike."""
    mdp_np = dataclasses.replace(mdp, backend="numpy")
    ekf_np = dataclasses.replace(mdp.ekf, backend="numpy")
    rng = np.random.default_rng(0)
    cases = beliefs + 4 * odd_beliefs(beliefs[0]) + odd_beliefs(beliefs[-1])
    seen = {True: 0, False: 0}
    wrapped = 0
    for b in cases:
        for _ in range(25):
            a, u, n = int(rng.integers(mdp.n_actions)), float(rng.random()), rng.standard_normal(2) * 3.0
            tr = mdp.transition(b, a, u, n)
            ref = mdp_np.transition(b, a, u, n)
            observed = ref.observed
            assert tr.observed == observed
            seen[observed] += 1
            assert tr.belief.k == ref.belief.k == b.k + 1
            np.testing.assert_allclose(tr.belief.mean, ref.belief.mean, rtol=0, atol=1e-10)
            np.testing.assert_allclose(tr.belief.cov, ref.belief.cov, rtol=0, atol=1e-10)
            np.testing.assert_allclose(tr.belief.log_weights, ref.belief.log_weights, rtol=0, atol=1e-10)
            assert tr.reward == pytest.approx(ref.reward, abs=1e-10)
            assert ref.reward == log_entropy_reward(b.entropy, ref.belief.entropy)  # eq. 27 of the numpy twin
            if observed:
                np.testing.assert_allclose(tr.z, ref.z, rtol=0, atol=1e-10)
            else:
                assert ref.z is None and ref.reward == 0.0
                np.testing.assert_array_equal(ref.belief.log_weights, b.log_weights)
            if observed:  # did the update leave |omega| <= pi, so that the kernel had to wrap?
                pred = ekf_np.predict(b, mdp.actions[a])
                raw = kalman_update(pred.mean, pred.cov, pred.z_hat, pred.G, pred.S, ekf_np.R, tr.z)[0]
                wrapped += bool(np.any(np.linalg.norm(raw[:, 0:3], axis=1) > math.pi))
            if not observed:
                assert tr.z is None and tr.reward == 0.0
                np.testing.assert_array_equal(tr.belief.log_weights, b.log_weights)
    assert seen[True] > 50 and seen[False] > 20 and wrapped > 0


def test_numpy_twin_reads_like_algorithm_2(mdp: BeliefMDP, beliefs) -> None:
    """The numpy backend is :func:`sample_transition` on the MDP's numpy EKF; the generate() of both
    backends draws the same random numbers; the searches refuse the numpy backend."""
    mdp_np = dataclasses.replace(mdp, backend="numpy")
    ekf_np = dataclasses.replace(mdp.ekf, backend="numpy")
    b = beliefs[3]
    tr = mdp_np.transition(b, 5, 0.3, [0.2, -0.4])
    ref = sample_transition(ekf_np, b, mdp.actions[5], 0.3, np.array([0.2, -0.4]))
    np.testing.assert_array_equal(tr.belief.cov, ref.belief.cov)
    assert tr.reward == ref.reward and tr.observed == ref.observed
    g_np, g = mdp_np.generate(b, 7, np.random.default_rng(3)), mdp.generate(b, 7, np.random.default_rng(3))
    np.testing.assert_allclose(g_np.belief.mean, g.belief.mean, rtol=0, atol=1e-10)
    assert g_np.reward == pytest.approx(g.reward, abs=1e-10)
    for make in (MCTSDPWPlanner, GreedyPlanner):
        with pytest.raises(ValueError, match="backend='numba'"):
            make(mdp_np)
    with pytest.raises(ValueError, match="backend"):
        BeliefMDP(mdp.ekf, backend="torch")
    with pytest.raises(ValueError, match="hypotheses"):
        mdp_np.transition(GaussianMixtureBelief(b.mean[:2], b.cov[:2], np.log([0.5, 0.5]), b.k), 0, 0.5, [0.0, 0.0])


def test_missing_when_sampled_hypothesis_is_behind_its_camera(mdp: BeliefMDP, beliefs) -> None:
    """A sample drawn from a hypothesis whose sender is behind its camera is a missing observation."""
    b = odd_beliefs(beliefs[0])[0]  # hypothesis 1 faces away
    a = int(np.flatnonzero(np.all(mdp.actions == 0.0, axis=1))[0])
    pred = dataclasses.replace(mdp.ekf, backend="numpy").predict(b, mdp.actions[a])
    assert pred.depth[1] <= 0 < pred.depth[0]
    w = b.weights
    u_in_1 = w[0] + 0.5 * w[1]  # picks hypothesis 1
    tr = mdp.transition(b, a, u_in_1, np.zeros(2))
    assert not tr.observed and tr.reward == 0.0
    tr0 = mdp.transition(b, a, 0.5 * w[0], np.zeros(2))  # hypothesis 0 at its predicted pixel: seen
    assert tr0.observed


def test_outside_image_is_missing(mdp: BeliefMDP, beliefs) -> None:
    b = beliefs[0]
    a = int(np.flatnonzero(np.all(mdp.actions == 0.0, axis=1))[0])
    far = mdp.transition(b, a, 0.1, np.array([1e4, 0.0]))
    assert not far.observed and far.z is None and far.reward == 0.0
    np.testing.assert_array_equal(far.belief.log_weights, b.log_weights)


def test_generate_is_reproducible(mdp: BeliefMDP, beliefs) -> None:
    t1 = mdp.generate(beliefs[1], 3, np.random.default_rng(5))
    t2 = mdp.generate(beliefs[1], 3, np.random.default_rng(5))
    assert t1.reward == t2.reward
    np.testing.assert_array_equal(t1.belief.cov, t2.belief.cov)


def test_entropy_kernel_equals_belief_entropy(beliefs) -> None:
    for b in beliefs + odd_beliefs(beliefs[0]):
        assert _kernels.entropy_kernel(b.log_weights) == pytest.approx(b.entropy, abs=1e-15)


# ------------------------------------------------------------------------------ reward (eq. 27)


def test_reward_is_log_entropy_ratio_with_floor() -> None:
    assert log_entropy_reward(1.0, 0.5) == pytest.approx(math.log(2.0), rel=1e-15)
    assert log_entropy_reward(0.01, 0.005) == pytest.approx(math.log(2.0), rel=1e-12)  # not discounted
    assert log_entropy_reward(0.3, 0.0) == pytest.approx(math.log(0.3 / ENTROPY_FLOOR))  # finite
    assert log_entropy_reward(0.0, 0.0) == 0.0
    assert log_entropy_reward(1e-14, 1e-15) == 0.0  # both below the floor
    assert log_entropy_reward(0.2, 0.1, floor=0.15) == pytest.approx(math.log(0.2 / 0.15))
    with pytest.raises(ValueError, match="floor"):
        log_entropy_reward(1.0, 0.5, floor=0.0)


def test_reward_positive_exactly_when_entropy_drops(mdp: BeliefMDP, beliefs) -> None:
    """On sampled transitions and on adversarial pairs (one ulp apart), sign(r) = sign(H - H')."""
    rng = np.random.default_rng(1)
    n_pos = n_neg = n_zero = 0
    for b in beliefs:
        for _ in range(20):
            tr = mdp.generate(b, int(rng.integers(mdp.n_actions)), rng)
            h, h2 = max(b.entropy, ENTROPY_FLOOR), max(tr.belief.entropy, ENTROPY_FLOOR)
            assert (tr.reward > 0) == (h2 < h) and (tr.reward < 0) == (h2 > h) and (tr.reward == 0) == (h2 == h)
            assert tr.reward == pytest.approx(entropy_reward(b, tr.belief), abs=1e-12)
            n_pos += tr.reward > 0
            n_neg += tr.reward < 0
            n_zero += tr.reward == 0
    assert n_pos > 0 and n_neg > 0 and n_zero > 0
    for h in rng.uniform(1e-9, 1.1, 200):
        for h2 in (np.nextafter(h, 0.0), np.nextafter(h, 2.0), h):
            r = log_entropy_reward(h, h2)
            rk = _kernels.reward_kernel(h, h2, ENTROPY_FLOOR)
            assert r == rk
            assert (r > 0) == (h2 < h) and (r < 0) == (h2 > h) and (r == 0) == (h2 == h)


# ------------------------------------------------------------------------------ a tiny belief problem

FLOOR = ENTROPY_FLOOR


@numba.njit
def _h2(p: float) -> float:
    h = 0.0
    for q in (p, 1.0 - p):
        if q > 0.0:
            h -= q * math.log(q)
    return h


@numba.njit
def toy_step(model, store, parent, a, child, u, n0, n1):
    """Two classes, two places. Action 0 "look" here (accuracy acc[place]), 1 "move" to the other
    place (no observation), 2 "side look" (accuracy side, anywhere). Binary observations."""
    acc, side, floor = model
    p, place, H = store
    p1 = p[parent]
    if a == 1:
        place[child] = 1 - place[parent]
        p[child] = p1
        H[child] = H[parent]
    else:
        q = acc[place[parent]] if a == 0 else side
        po1 = p1 * q + (1.0 - p1) * (1.0 - q)
        p[child] = p1 * q / po1 if u < po1 else p1 * (1.0 - q) / (1.0 - po1)
        place[child] = place[parent]
        H[child] = _h2(p[child])
    return _kernels.reward_kernel(H[parent], H[child], floor)


def toy_kernel(model, store, tree, par, depth, U, Z, P, R):
    return _kernels.dpw_search(toy_step, model, store, tree, par, depth, U, Z, P, R)


def expectimax(acc, side, p1: float, place: int, d: int) -> list[float]:
    """Exact action values at (p1, place) with d steps to go (enumerating actions and observations)."""
    vals = []
    for a in range(3):
        if a == 1:
            vals.append(max(expectimax(acc, side, p1, 1 - place, d - 1)) if d > 1 else 0.0)
            continue
        q = acc[place] if a == 0 else side
        po1 = p1 * q + (1 - p1) * (1 - q)
        v = 0.0
        for pn, po in ((p1 * q / po1, po1), (p1 * (1 - q) / (1 - po1), 1 - po1)):
            rest = max(expectimax(acc, side, pn, place, d - 1)) if d > 1 else 0.0
            v += po * (log_entropy_reward(_h2(p1), _h2(pn), FLOOR) + rest)
        vals.append(v)
    return vals


def toy_search(acc, side, params: DPWParams, seed: int) -> tuple[DPWTree, int, int]:
    cap = 1 + params.iterations * params.depth
    tree = DPWTree.empty(cap, 3)
    store = (np.zeros(cap), np.zeros(cap, np.int64), np.zeros(cap))
    store[0][0], store[2][0] = 0.5, _h2(0.5)
    rng = np.random.default_rng(seed)
    _, calls = grow_tree(tree, store, (np.asarray(acc, float), float(side), FLOOR), params, rng, toy_kernel)
    a, _, _ = choose_action(tree, params.final, rng)
    return tree, a, calls


TOYS = [  # (look accuracy here / there, side accuracy): best first action by expectimax over depth 3
    ((0.6, 0.95), 0.75),  # move (although greedy, one step ahead, would side-look)
    ((0.6, 0.7), 0.85),  # side look
    ((0.95, 0.6), 0.75),  # look here
]


def test_toy_expectimax_best_actions_differ() -> None:
    best = [int(np.argmax(expectimax(acc, side, 0.5, 0, 3))) for acc, side in TOYS]
    assert best == [1, 2, 0]
    one_step = expectimax(*TOYS[0], 0.5, 0, 1)
    assert int(np.argmax(one_step)) == 2  # a greedy planner gets the first problem wrong
    for acc, side in TOYS:  # clear margins, so 9 of 10 is a fair demand
        v = sorted(expectimax(acc, side, 0.5, 0, 3))
        assert v[-1] - v[-2] > 0.3


@pytest.mark.parametrize("toy", TOYS, ids=["move-first", "side-look", "look-here"])
def test_mcts_finds_the_expectimax_action(toy) -> None:
    """Paper settings (Table I, depth 3, 400 iterations): the expectimax action in >= 9 of 10 seeds."""
    acc, side = toy
    best = int(np.argmax(expectimax(acc, side, 0.5, 0, 3)))
    picks = [toy_search(acc, side, DPWParams(), seed)[1] for seed in range(10)]
    assert sum(p == best for p in picks) >= 9, picks


@pytest.mark.parametrize("toy", TOYS, ids=["move-first", "side-look", "look-here"])
@pytest.mark.parametrize("final", ["mean", "lcb", "visits"])
def test_mcts_with_common_numbers_finds_the_expectimax_action(toy, final: str) -> None:
    """Common random numbers at the root and each final rule keep the expectimax action (>= 9 of 10 seeds).

    ``visits`` and ``lcb`` rank by how often and how surely an action paid, so they run with an
    exploration constant that lets visits follow the means (k_ucb 1; at 10 the root is uniform).
    """
    acc, side = toy
    best = int(np.argmax(expectimax(acc, side, 0.5, 0, 3)))
    params = DPWParams(crn=True, final=final, k_ucb=10.0 if final == "mean" else 1.0)
    picks = [toy_search(acc, side, params, seed)[1] for seed in range(10)]
    assert sum(p == best for p in picks) >= 9, picks


@numba.njit
def recording_step(model, store, parent, a, child, u, n0, n1):
    """The toy's step, recording the draws each new node was made with (``store[3]``: (S, 3))."""
    drawn = store[3]
    drawn[child, 0] = u
    drawn[child, 1] = n0
    drawn[child, 2] = n1
    return toy_step(model, store[:3], parent, a, child, u, n0, n1)


def recording_kernel(model, store, tree, par, depth, U, Z, P, R):
    return _kernels.dpw_search(recording_step, model, store, tree, par, depth, U, Z, P, R)


def root_draws(crn: bool, seed: int) -> tuple[DPWTree, np.ndarray]:
    params = DPWParams(crn=crn, iterations=600)
    cap = 1 + params.iterations * params.depth
    tree = DPWTree.empty(cap, 3)
    store = (np.zeros(cap), np.zeros(cap, np.int64), np.zeros(cap), np.full((cap, 3), np.nan))
    store[0][0], store[2][0] = 0.5, _h2(0.5)
    grow_tree(tree, store, (np.array([0.6, 0.95]), 0.75, FLOOR), params, np.random.default_rng(seed), recording_kernel)
    return tree, store[3]


def test_common_numbers_give_every_root_action_the_same_draws() -> None:
    """With ``crn`` the i-th successor of every root action is drawn with the same (u, n0, n1); the u
    of successive successors spread over [0, 1) (a Weyl sequence); without, the draws differ."""
    tree, drawn = root_draws(True, 5)
    per_action = []
    for slot in range(3):
        kids = tree.children(0, slot)[::-1]  # oldest first: the i-th successor made
        assert len(kids) >= 3
        per_action.append(drawn[kids])
    shortest = min(len(d) for d in per_action)
    for d in per_action[1:]:
        np.testing.assert_array_equal(d[:shortest], per_action[0][:shortest])
    u = per_action[0][:, 0]
    gaps = np.diff(np.sort(np.concatenate([u, [u.min() + 1.0]])))
    # evenly spread (the golden-ratio sequence's gaps lie within a factor 2.6 of 1/N), where N
    # independent uniforms would leave a smallest gap of about 1/N^2
    assert 1 / (3 * u.size) < gaps.min() and gaps.max() < 3 / u.size and np.all((u >= 0) & (u < 1))
    deeper = [c for c in range(1, tree.n_nodes) if tree.parent[c] != 0]
    assert len(set(drawn[deeper, 0])) > len(deeper) // 2  # below the root, fresh draws
    tree, drawn = root_draws(False, 5)
    first = [drawn[tree.children(0, slot)[-1]] for slot in range(3)]
    assert not np.array_equal(first[0], first[1]) and not np.array_equal(first[1], first[2])


def test_lcb_prefers_a_sure_action_to_a_lucky_one() -> None:
    """Root rule ``lcb``: mean - sd / sqrt(n). Hand-made root: action 0 mean 1.0 from returns
    (3, -1) (sd 2.83, LCB -1.0); action 1 mean 0.8 from ten returns of 0.8 (LCB 0.8); action 2
    tried once (no spread: never preferred). ``mean`` takes action 0, ``visits`` and ``lcb`` action 1."""
    tree = DPWTree.empty(4, 3)
    tree.reset(np.zeros(3))
    tree.widened[0] = 3
    tree.order[0] = [0, 1, 2]
    tree.n_sa[0] = [2, 10, 1]
    tree.total_sa[0] = [2.0, 8.0, 5.0]
    tree.square_sa[0] = [10.0, 6.4, 25.0]
    n, q, sd = tree.root_spread()
    np.testing.assert_allclose(sd[:2], [math.sqrt(8.0), 0.0], atol=1e-12)
    assert np.isnan(sd[2])
    rng = np.random.default_rng(0)
    assert choose_action(tree, "mean", rng)[0] == 2  # the single lucky sample wins on the mean
    assert choose_action(tree, "lcb", rng)[0] == 1
    assert choose_action(tree, "visits", rng)[0] == 1


@pytest.mark.parametrize("bad", [{"final": "best"}, {"crn": 1}, {"crn": "yes"}])
def test_impossible_root_rules_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError, match=next(iter(bad))):
        DPWParams(**bad)


# ------------------------------------------------------------------------------ tree invariants


def children_after(n: int, C: float, alpha: float) -> int:
    """Children of an edge after n visits under the state-widening rule (new while c <= ceil(C n^alpha))."""
    c = 0
    for i in range(n):
        if c <= math.ceil(C * i**alpha):
            c += 1
    return c


def check_tree(tree: DPWTree, params: DPWParams, iterations: int, calls: int) -> None:
    A = tree.order.shape[1]
    S = tree.n_nodes
    assert S == 1 + calls
    assert tree.visits[0] == iterations
    depth = np.zeros(S, int)
    for s in range(1, S):
        depth[s] = depth[tree.parent[s]] + 1
    assert depth.max() <= params.depth
    for s in range(S):
        t = int(tree.visits[s])
        assert sorted(tree.order[s]) == list(range(A))
        # action widening: exactly min(A, ceil(C_u t^alpha_u)) actions available after t visits
        assert tree.widened[s] == (min(A, math.ceil(params.C_u * t**params.alpha_u)) if t > 0 else 0)
        assert np.all(tree.n_sa[s, tree.widened[s] :] == 0)
        if t > 0:
            assert tree.n_sa[s].sum() == t and depth[s] < params.depth
        else:
            assert tree.n_sa[s].sum() == 0
        for j in range(A):
            n = int(tree.n_sa[s, j])
            kids = tree.children(s, j)
            # state widening: the count follows the rule and stays within ceil(C (n-1)^alpha) + 1
            assert len(kids) == tree.n_children[s, j] == children_after(n, params.C, params.alpha)
            if n > 0:
                assert len(kids) <= math.ceil(params.C * (n - 1) ** params.alpha) + 1
            assert sum(int(tree.n_trans[c]) for c in kids) == n
            assert all(tree.parent[c] == s and tree.parent_slot[c] == j for c in kids)


@pytest.fixture(scope="module")
def planned(mdp: BeliefMDP, beliefs):
    planner = MCTSDPWPlanner(mdp)
    u, info = planner.plan(beliefs[2], np.random.default_rng(11))
    return planner, u, info


def test_widening_bounds_at_every_node(planned) -> None:
    planner, _, info = planned
    check_tree(planner.tree, planner.params, info.iterations, info.generative_calls)
    assert info.iterations == 400 and info.tree_size == planner.tree.n_nodes


def test_widening_bounds_on_a_deep_search() -> None:
    params = DPWParams(iterations=3000, depth=4, C=1.0, alpha=0.5, C_u=1.0, alpha_u=0.5)
    tree, _, calls = toy_search(*TOYS[0], params, seed=3)
    check_tree(tree, params, 3000, calls)
    assert tree.n_children.max() > 10 and tree.visits[0] == 3000


def test_same_seed_same_tree(mdp: BeliefMDP, beliefs, planned) -> None:
    planner, u, info = planned
    other = MCTSDPWPlanner(mdp)
    u2, info2 = other.plan(beliefs[2], np.random.default_rng(11))
    n = planner.tree.n_nodes
    assert other.tree.n_nodes == n
    for f in dataclasses.fields(DPWTree):
        np.testing.assert_array_equal(getattr(other.tree, f.name)[:n], getattr(planner.tree, f.name)[:n])
    for name in ("mean", "cov", "log_weights", "k", "entropy", "observed"):
        np.testing.assert_array_equal(getattr(other.store, name)[:n], getattr(planner.store, name)[:n])
    np.testing.assert_array_equal(u, u2)
    assert info.value == info2.value
    _, info3 = other.plan(beliefs[2], np.random.default_rng(12))
    assert not np.array_equal(other.tree.total_sa[:n], planner.tree.total_sa[:n]) or info3.value != info.value


def test_plan_info_and_final_choice(planned, mdp: BeliefMDP) -> None:
    planner, u, info = planned
    np.testing.assert_array_equal(u, mdp.actions[info.action_index])
    assert info.value == np.nanmax(info.action_values)
    assert info.action_counts.sum() == info.iterations
    n, q = planner.tree.root_statistics()
    tried = n > 0
    assert np.all(np.isnan(q[~tried])) and np.all(np.isfinite(q[tried]))
    assert info.search_time_s > 0 and info.generative_calls > info.iterations


def test_time_budget_truncates_at_a_chunk(mdp: BeliefMDP, beliefs) -> None:
    """A wall-clock budget stops at a chunk boundary; the tree is the iteration-budget tree of that length."""
    fast = MCTSDPWPlanner(mdp, DPWParams(max_time_s=1e-9))
    _, info = fast.plan(beliefs[0], np.random.default_rng(3))
    assert info.iterations == CHUNK
    short = MCTSDPWPlanner(mdp, DPWParams(iterations=CHUNK))
    _, info2 = short.plan(beliefs[0], np.random.default_rng(3))
    assert info2.tree_size == info.tree_size and info2.action_index == info.action_index
    np.testing.assert_array_equal(short.tree.n_sa[: info.tree_size], fast.tree.n_sa[: info.tree_size])


def test_dpw_params_defaults_and_validation() -> None:
    p = DPWParams()
    assert (p.k_ucb, p.C, p.alpha, p.C_u, p.alpha_u, p.depth, p.iterations) == (10.0, 3.0, 0.1, 10.0, 0.3, 3, 400)
    assert p.final == "mean" and p.max_time_s is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.depth = 4  # type: ignore[misc]
    for bad in ({"alpha": 1.0}, {"alpha_u": 0.0}, {"C": -1.0}, {"depth": 0}, {"iterations": 0}, {"final": "best"},
                {"max_time_s": 0.0}):  # fmt: skip
        with pytest.raises(ValueError):
            DPWParams(**bad)


# ------------------------------------------------------------------------------ greedy, random, stay


def test_greedy_takes_the_best_mean_of_ten_samples(mdp: BeliefMDP, beliefs) -> None:
    greedy = GreedyPlanner(mdp)
    b = beliefs[1]
    u, info = greedy.plan(b, np.random.default_rng(4))
    assert info.generative_calls == 350 and info.action_counts.tolist() == [10] * 35
    rewards, _ = greedy.action_rewards(b, np.random.default_rng(4))
    np.testing.assert_array_equal(rewards.mean(axis=1), info.action_values)
    assert info.action_index == int(np.argmax(info.action_values))
    np.testing.assert_array_equal(u, mdp.actions[info.action_index])
    # the batch kernel is Algorithm 2, sample by sample, with the same random numbers
    rng = np.random.default_rng(4)
    U, Z = rng.random((35, 10)), rng.standard_normal((35, 10, 2))
    for a in (0, 17, 34):
        for i in (0, 9):
            assert rewards[a, i] == mdp.transition(b, a, U[a, i], Z[a, i]).reward


def test_ucb_and_widening_helpers_are_the_rules_of_sec_v_b() -> None:
    """The inlined helpers of dpw_search against the formulas: eq. 28 and both widening rules."""
    rng = np.random.default_rng(2)
    for _ in range(200):
        total, k = float(rng.normal()), float(rng.uniform(0, 20))
        n, t = int(rng.integers(0, 50)), int(rng.integers(1, 500))
        expected = total / (n + 1) + k * math.sqrt(math.log(t) / (n + 1))
        assert _kernels.ucb_score(total, n, math.log(t), k) == pytest.approx(expected, rel=1e-14, abs=1e-14)
        C, alpha = float(rng.uniform(0.5, 10)), float(rng.uniform(0.05, 0.95))
        assert _kernels.actions_available(t, C, alpha, 35) == min(35, math.ceil(C * t**alpha))
        c = int(rng.integers(0, 10))
        assert _kernels.may_add_child(c, n, C, alpha) == (c <= math.ceil(C * n**alpha))
    assert _kernels.actions_available(1, 10.0, 0.3, 35) == 10 and _kernels.actions_available(10**6, 10.0, 0.3, 35) == 35
    assert _kernels.may_add_child(0, 0, 3.0, 0.1)  # the first application of an action samples a child
    assert not _kernels.may_add_child(1, 0, 3.0, 0.1)


def test_kernel_named_tuples_match_their_python_owners(mdp: BeliefMDP) -> None:
    """The tree's named tuple has the dataclass's fields; store and model are the MDP's named tuples."""
    assert _kernels.TreeArrays._fields == tuple(f.name for f in dataclasses.fields(DPWTree))
    tree = DPWTree.empty(4, 3).as_tuple()
    assert isinstance(tree, _kernels.TreeArrays) and tree.counters.shape == (1,)
    store = mdp.new_store(3)
    assert isinstance(store, _kernels.BeliefStore) and store.mean.shape == (3, 3, 9) and store.z.shape == (2,)
    model = mdp.model_tuple()
    assert isinstance(model, _kernels.BeliefModel) and model.actions is mdp.actions and model.n == W.shape[1] - 1


def test_action_table_is_checked_once_for_every_policy(ekf: MultiHypothesisEKF) -> None:
    np.testing.assert_array_equal(action_table(), paper_actions())
    assert not action_table().flags.writeable and action_table(paper_actions()[:, ::-1]).flags.c_contiguous
    for bad in (np.zeros((0, 6)), np.zeros((3, 5)), np.full((2, 6), np.nan), np.zeros(6)):
        for make in (action_table, RandomPolicy, StayPolicy, lambda a: BeliefMDP(ekf, actions=a)):
            with pytest.raises(ValueError, match=r"actions: expected a finite array of shape \(A >= 1, 6\)"):
                make(bad)


def test_random_and_stay(mdp: BeliefMDP, beliefs) -> None:
    rnd = RandomPolicy()
    picks = [rnd.plan(beliefs[0], np.random.default_rng(s))[1].action_index for s in range(400)]
    assert len(set(picks)) == 35
    u, info = rnd.plan(beliefs[0], np.random.default_rng(9))
    np.testing.assert_array_equal(u, paper_actions()[info.action_index])
    stay = StayPolicy()
    rng = np.random.default_rng(0)
    before = rng.bit_generator.state
    u, info = stay.plan(beliefs[0], rng)
    assert np.all(u == 0.0) and rng.bit_generator.state == before
    assert np.all(paper_actions()[info.action_index] == 0.0)
    assert StayPolicy(paper_actions()[:3]).action_index == -1


def test_configurable_action_set(ekf: MultiHypothesisEKF, beliefs) -> None:
    actions = paper_actions(lateral=(-0.5, 0.5), yaw_deg=(0.0,))
    small = BeliefMDP(ekf, actions=actions)
    for name in POLICIES:
        u, info = make_policy(name, small, params=DPWParams(iterations=50)).plan(beliefs[0], np.random.default_rng(0))
        assert any(np.array_equal(u, a) for a in actions) or name == "stay"


def test_make_policy_and_cli_names(mdp: BeliefMDP) -> None:
    from fg_motioncomm.cli.run_cmd import POLICIES as CLI_POLICIES

    assert CLI_POLICIES == POLICIES
    assert [make_policy(n, mdp).name for n in POLICIES] == list(POLICIES)
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("oracle", mdp)


def test_ties_are_broken_at_random() -> None:
    v = np.array([0.0, 1.0, np.nan, 1.0])
    picks = {argmax_random_ties(v, np.random.default_rng(s)) for s in range(50)}
    assert picks == {1, 3}
    rng = np.random.default_rng(0)
    before = rng.bit_generator.state
    assert argmax_random_ties(np.array([0.0, 2.0, 1.0]), rng) == 1 and rng.bit_generator.state == before


def test_planners_import_one_way() -> None:
    """models -> estimators -> planners: importing the planners loads no running, reporting, cli or sim module."""
    code = (
        "import sys, fg_motioncomm.planners; "
        "bad = [m for m in sys.modules if m.split('.')[0] == 'sim' or m.startswith(('fg_motioncomm.running', "
        "'fg_motioncomm.reporting', 'fg_motioncomm.cli'))]; print(bad); sys.exit(1 if bad else 0)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


# ------------------------------------------------------------------------------ the hold action

#: A hover far steadier than the paper's motion noise (rad^2, m^2).
STEADY = np.diag([1e-6, 1e-6, 1e-5, 1e-5, 1e-5, 1e-6])


def _hold_mdp(ekf: MultiHypothesisEKF, noise: np.ndarray, backend: str = "numba") -> BeliefMDP:
    from fg_motioncomm.planners import with_hold

    table, row = with_hold()
    return BeliefMDP(ekf, table, hold_action=row, hold_noise=noise, backend=backend)


def test_with_hold_appends_a_zero_row_after_the_paper_s_moves() -> None:
    from fg_motioncomm.planners import with_hold

    table, row = with_hold()
    assert table.shape == (36, 6) and row == 35
    assert np.array_equal(table[:35], paper_actions()) and np.all(table[35] == 0.0)


def test_the_hold_action_is_predicted_with_the_hover_s_noise_and_a_move_with_q(ekf, beliefs) -> None:
    """The compiled prediction of the hold row equals the numpy EKF's prediction with the hover's
    receiver noise; every move (the zero move too) keeps ``Q``."""
    from fg_motioncomm.estimators.ekf import step_noise

    mdp = _hold_mdp(ekf, STEADY)
    zero_move = int(np.flatnonzero(~paper_actions().any(axis=1))[0])
    for b in beliefs[:4]:
        for a, noise in ((mdp.hold_action, STEADY), (zero_move, None), (3, None)):
            store = mdp.new_store(2)
            mdp.load(store, 0, b)
            _kernels.belief_step(mdp.model_tuple(), store, 0, a, 1, 0.5, 0.1, -0.2)
            want = ekf.predict(b, mdp.actions[a], noise)
            np.testing.assert_allclose(store.pred_cov, want.cov, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(store.pred_mean, want.mean, rtol=1e-10, atol=1e-12)
    assert np.allclose(mdp.model_tuple().Q[mdp.hold_action], step_noise(ekf.Q, STEADY))
    assert np.array_equal(mdp.model_tuple().Q[zero_move], ekf.Q)


def test_the_hold_transition_s_compiled_and_numpy_twins_agree(ekf, beliefs) -> None:
    fast, slow = _hold_mdp(ekf, STEADY), _hold_mdp(ekf, STEADY, backend="numpy")
    for b in beliefs[:4]:
        t1 = fast.transition(b, fast.hold_action, 0.3, [0.4, -1.1])
        t2 = slow.transition(b, slow.hold_action, 0.3, [0.4, -1.1])
        assert t1.observed == t2.observed
        np.testing.assert_allclose(t1.belief.cov, t2.belief.cov, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(t1.belief.log_weights, t2.belief.log_weights, rtol=1e-10, atol=1e-10)
        assert t1.reward == pytest.approx(t2.reward, rel=1e-9, abs=1e-12)


def test_holding_is_worth_more_than_the_zero_move_when_the_hover_is_steadier_and_less_when_wilder(ekf, beliefs) -> None:
    """The value of the hold follows its noise: the same beliefs and the same random numbers, the
    hold against the zero move (the same control, ``Q``'s noise). Over the recorded beliefs and 200
    draws each, a hover 100 x steadier than ``Q``'s receiver block gains more entropy reduction
    (eq. 27) than the zero move, and one 100 x wilder less."""
    zero_move = int(np.flatnonzero(~paper_actions().any(axis=1))[0])
    rng = np.random.default_rng(0)
    draws = [(float(rng.random()), rng.standard_normal(2)) for _ in range(200)]
    gain = {}
    for name, noise in (("steady", STEADY), ("wild", 100.0 * ekf.Q[:6, :6])):
        mdp = _hold_mdp(ekf, noise)
        diff = [
            mdp.transition(b, mdp.hold_action, u, z).reward - mdp.transition(b, zero_move, u, z).reward
            for b in beliefs
            for u, z in draws
        ]
        gain[name] = (float(np.mean(diff)), float(np.std(diff) / math.sqrt(len(diff))))
    assert gain["steady"][0] > 3.0 * gain["steady"][1], gain
    assert gain["wild"][0] < -3.0 * gain["wild"][1], gain


def test_a_search_that_may_hold_gets_the_larger_budget_by_default(ekf, beliefs) -> None:
    """MCTS on an MDP with the hold defaults to ``HOLD_ITERATIONS`` (the best of 35 noisy move
    estimates beats the hold too often at the paper's 400, ``docs/planners.md``); without the hold
    it keeps the paper's settings, and settings given explicitly are taken as they are."""
    from fg_motioncomm.planners import HOLD_ITERATIONS, DPWParams, MCTSDPWPlanner, make_policy

    assert HOLD_ITERATIONS > DPWParams().iterations == 400
    assert make_policy("mcts", _hold_mdp(ekf, STEADY)).params == DPWParams(iterations=HOLD_ITERATIONS)
    assert make_policy("mcts", BeliefMDP(ekf)).params == DPWParams()
    assert MCTSDPWPlanner(_hold_mdp(ekf, STEADY), DPWParams(iterations=50)).params.iterations == 50
    _, info = make_policy("mcts", _hold_mdp(ekf, STEADY)).plan(beliefs[0], np.random.default_rng(0))
    assert info.iterations == HOLD_ITERATIONS


def test_random_and_stay_only_move_on_an_mdp_with_a_hold(ekf) -> None:
    mdp = _hold_mdp(ekf, STEADY)
    assert mdp.moves.shape == (35, 6) and np.array_equal(mdp.moves, paper_actions())
    assert make_policy("random", mdp).actions.shape == (35, 6)
    stay = make_policy("stay", mdp)
    assert stay.action_index == int(np.flatnonzero(~paper_actions().any(axis=1))[0])  # the zero move, not the hold
    rng = np.random.default_rng(0)
    b = GaussianMixtureBelief.from_weights(np.zeros((3, 9)), np.tile(np.eye(9), (3, 1, 1)), [1 / 3] * 3, 0)
    for name in ("random", "stay"):
        assert not any(make_policy(name, mdp).plan(b, rng)[1].hold for _ in range(50))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"hold_action": 3}, "hold_action: expected a zero row in 0..35, got 3"),
        ({"hold_action": 35}, "hold_noise: required with hold_action"),
        (
            {"hold_action": 35, "hold_noise": -STEADY},
            r"hold_noise: must be positive definite \(smallest eigenvalue -1e-05\)",
        ),
        ({"hold_action": 35, "hold_noise": np.eye(5)}, r"hold_noise: expected a symmetric \(6, 6\) matrix of finite"),
        ({"hold_noise": STEADY}, "hold_noise: given without hold_action"),
    ],
)
def test_a_bad_hold_is_refused_in_one_line(ekf, kwargs, message) -> None:
    from fg_motioncomm.planners import with_hold

    with pytest.raises(ValueError, match=message):
        BeliefMDP(ekf, with_hold()[0], **kwargs)
