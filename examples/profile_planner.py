"""Where an MCTS-DPW search spends its time (paper settings, M = 3): tree vs Algorithm 2, and
inside Algorithm 2 the prediction (Algorithm 1, lines 2-6) vs the update (lines 7-12).

Every part is timed inside compiled loops, so Python call overhead is excluded except where
stated. Usage::

    python examples/profile_planner.py [--repeats 20] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np

from fg_motioncomm.estimators._ekf_kernels import predict_kernel, update_kernel, wrap_kernel
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.planners import BeliefMDP, GreedyPlanner, MCTSDPWPlanner
from fg_motioncomm.running.replay import initial_belief
from fg_motioncomm.running.simulate import simulate_episode


@numba.njit
def _predict_loop(reps, model, store):
    """Algorithm 1, lines 2-6, ``reps`` times (``model``: BeliefModel, ``store``: BeliefStore)."""
    actions, disp, Q, K, R_cb, t_cb, R = model.actions, model.disp[1], model.Q, model.K, model.R_cb, model.t_cb, model.R
    mean, cov, pmean, pcov, z_hat, depth, G, S = (
        store.mean[0], store.cov[0], store.pred_mean, store.pred_cov, store.z_hat, store.depth, store.G, store.S
    )  # fmt: skip
    for i in range(reps):
        a = i % actions.shape[0]
        predict_kernel(mean, cov, actions[a], disp, Q[a], K, R_cb, t_cb, R, pmean, pcov, z_hat, depth, G, S)


@numba.njit
def _update_loop(reps, model, store):
    """Algorithm 1, lines 7-12 and the attitude wrap, ``reps`` times."""
    R, min_depth, clutter = model.R, model.min_depth, model.clutter_loglik
    pmean, pcov, z_hat, depth, G, S = store.pred_mean, store.pred_cov, store.z_hat, store.depth, store.G, store.S
    mean, cov, logw = store.mean, store.cov, store.log_weights
    for _ in range(reps):
        update_kernel(
            pmean,
            pcov,
            z_hat,
            depth,
            G,
            S,
            logw[0],
            z_hat[0],
            R,
            min_depth,
            clutter,
            model.outlier_gate,
            model.innovation_dof,
            mean[1],
            cov[1],
            logw[1],
        )
        wrap_kernel(mean[1], cov[1])


def _per_call(fn, reps: int, repeats: int) -> float:
    fn(10)
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(reps)
        runs.append((time.perf_counter() - t0) / reps)
    return float(np.median(runs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cb = paper_codebook()
    log = simulate_episode(cb, "wide", 30, np.random.default_rng(args.seed))
    ekf = MultiHypothesisEKF(np.asarray(cb.waypoints), camera=log.camera, Q=log.Q, R=log.R)
    beliefs = ekf.run(initial_belief(log), log.controls, log.observations)[: log.K : 6]
    mdp = BeliefMDP(ekf)
    mcts, greedy = MCTSDPWPlanner(mdp), GreedyPlanner(mdp)

    plan, calls = [], []
    for r in range(args.repeats + 1):
        rng = np.random.default_rng(r)
        for b in beliefs:
            _, info = mcts.plan(b, rng)
            if r:
                plan.append(info.search_time_s)
                calls.append(info.generative_calls)
    alg2 = []
    for r in range(args.repeats):
        rng = np.random.default_rng(r)
        t0 = time.perf_counter()
        for b in beliefs:
            greedy.action_rewards(b, rng)
        alg2.append((time.perf_counter() - t0) / (len(beliefs) * 350))
    store = mdp.new_store(2)
    mdp.load(store, 0, beliefs[2])
    model = mdp.model_tuple()
    t_pred = _per_call(lambda n: _predict_loop(n, model, store), 20000, args.repeats)
    t_upd = _per_call(lambda n: _update_loop(n, model, store), 20000, args.repeats)

    t_plan, n_calls, t_alg2 = float(np.median(plan)), float(np.mean(calls)), float(np.median(alg2))
    print(f"MCTS-DPW, 400 iterations, depth 3, M = 3, {len(beliefs)} beliefs x {args.repeats} seeds")
    print(f"  plan (median)                       {t_plan * 1e3:8.2f} ms")
    print(f"  Algorithm-2 calls per search        {n_calls:8.0f}")
    print(f"  one Algorithm-2 call                {t_alg2 * 1e6:8.2f} us  (in greedy's compiled batch)")
    print(f"    prediction (Alg. 1 lines 2-6)     {t_pred * 1e6:8.2f} us")
    print(f"    update + wrap (lines 7-12)        {t_upd * 1e6:8.2f} us")
    print(f"    sampling, entropy, reward, copy   {(t_alg2 - t_pred - t_upd) * 1e6:8.2f} us")
    print(f"  Algorithm 2 in a search             {n_calls * t_alg2 * 1e3:8.2f} ms ({n_calls * t_alg2 / t_plan:.0%})")
    print(
        f"  tree + random draws + Python        {(t_plan - n_calls * t_alg2) * 1e3:8.2f} ms "
        f"({1 - n_calls * t_alg2 / t_plan:.0%})"
    )


if __name__ == "__main__":
    main()
