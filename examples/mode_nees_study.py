"""Per-mode consistency of the multi-modal start: is each component's covariance honest?

    python examples/mode_nees_study.py [--codebooks paper,examples/codebooks/hexagon-affine.json,...]
        [--world model] [--episodes 150] [--seed 7] [--samples 4000] [--json out.json]

For every codebook and episode ``e`` (true class ``e % M``, start and noise from
``numpy.random.default_rng(seed + e)``, the world's declared noise), one stationary execution is
recorded (``simulate_episode``) and two starts are built from it as ``fgmc replay`` builds them
(``running.replay.initial_belief``): the paper's prior (one Gaussian per class,
``scenario.PAPER_START``) and the default start (``scenario.DEFAULT_INIT_MODES`` minima of eq. 21
per class). Only the true class's components are scored, with their weights renormalised within
the class: the class-conditional density of the start state ``s_0`` (9 dof, ``omega, t, x``).

Per mode (issue 11, item 2):

``own mode``
    the component the truth belongs to, ``argmax_i w_i N(s_0; mu_i, P_i)`` (its responsibility),
    its NEES ``e^T P_i^-1 e`` (9 dof; chi2(9): median 8.34, 95 % 16.92) and its rank by weight
    (0: the heaviest). Selecting the mode by the density biases this NEES low; it says whether
    the covariance of the mode that explains the truth is of the right size.
``heaviest mode``
    the NEES against the class's heaviest component (what a one-Gaussian reading would use).
``mixture coverage``
    the highest-density level of the truth under the class mixture: the share of ``--samples``
    draws from the mixture whose density exceeds the truth's (for one Gaussian this is the chi2(9)
    cdf of its NEES). A consistent density puts this level uniform on (0, 1): the share of
    episodes below 0.5, 0.9, 0.95 and 0.99 should be those numbers.

Attitude errors are rotation-vector differences on the mean's branch (no 2 pi jumps).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.reference import MixtureDensity
from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.running.replay import initial_belief
from fg_motioncomm.running.simulate import simulate_episode
from fg_motioncomm.scenario import DEFAULT_INIT_MODES, PAPER_START

#: chi2(9) median and 95 % quantile.
CHI2_9_MEDIAN = 8.343
CHI2_9_Q95 = 16.919
LEVELS = (0.5, 0.9, 0.95, 0.99)
#: The paper's codebook and our two look-alike ones (the second leaves the plane).
DEFAULT_CODEBOOKS = "paper,examples/codebooks/hexagon-affine.json,examples/codebooks/hexagon-depth.json"


def state_error(truth: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """``truth - mean`` (9,), the rotation vector on the mean's branch."""
    d = truth - mean
    th = np.linalg.norm(truth[:3])
    if th > 1e-9 and np.linalg.norm(d[:3]) > 1.0:
        alt = truth[:3] - 2 * math.pi * truth[:3] / th
        if np.linalg.norm(alt - mean[:3]) < np.linalg.norm(d[:3]):
            d[:3] = alt - mean[:3]
    return d


def class_mixture(belief: GaussianMixtureBelief, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Means (J, 9), covariances (J, 9, 9) and normalised log-weights (J,) of class ``m``."""
    idx = np.asarray(belief.components_of(m))
    lw = belief.log_weights[idx]
    lw = lw - np.logaddexp.reduce(lw)
    return belief.mean[idx], belief.cov[idx], lw


def score(truth: np.ndarray, belief: GaussianMixtureBelief, m: int, rng: np.random.Generator, samples: int) -> dict:
    """Own-mode NEES and rank, heaviest-mode NEES and HPD level of ``truth`` under class ``m``."""
    mean, cov, lw = class_mixture(belief, m)
    nees = np.array([float(e @ np.linalg.solve(c, e)) for e, c in
                     ((state_error(truth, mu), c) for mu, c in zip(mean, cov, strict=True))])  # fmt: skip
    logdet = np.array([np.linalg.slogdet(c)[1] for c in cov])
    resp = lw - 0.5 * nees - 0.5 * logdet
    own = int(np.argmax(resp))
    order = np.argsort(-lw, kind="stable")
    density = MixtureDensity(mean, cov, lw)  # the reference's class start density
    lp_draws = density.log_pdf(density.draw(samples, rng))
    on_branch = mean[own] + state_error(truth, mean[own])  # the truth's rotation vector on its mode's branch
    lp_truth = float(density.log_pdf(on_branch[None, :])[0])
    return {
        "components": int(mean.shape[0]),
        "own_nees": float(nees[own]),
        "own_rank": int(np.nonzero(order == own)[0][0]),
        "heaviest_nees": float(nees[order[0]]),
        "level": float(np.mean(lp_draws > lp_truth)),
    }


def summarise(rows: list[dict]) -> dict:
    """Medians, 95 % points and coverage shares over episodes."""
    own = np.array([r["own_nees"] for r in rows])
    heavy = np.array([r["heaviest_nees"] for r in rows])
    level = np.array([r["level"] for r in rows])
    rank = np.array([r["own_rank"] for r in rows])
    return {
        "episodes": len(rows),
        "components_mean": round(float(np.mean([r["components"] for r in rows])), 2),
        "own_mode_nees_median": round(float(np.median(own)), 2),
        "own_mode_nees_p95": round(float(np.percentile(own, 95)), 1),
        "own_mode_inside_chi2_95": round(float(np.mean(own <= CHI2_9_Q95)), 3),
        "own_mode_is_heaviest": round(float(np.mean(rank == 0)), 3),
        "heaviest_mode_nees_median": round(float(np.median(heavy)), 2),
        "coverage": {f"{a:g}": round(float(np.mean(level <= a)), 3) for a in LEVELS},
    }


def study(spec: str, world_name: str, episodes: int, seed: int, samples: int) -> dict:
    """Score both starts on ``episodes`` stationary executions of codebook ``spec``."""
    cb = load_codebook(spec)
    rows: dict[str, list[dict]] = {"paper_start": [], "default_start": []}
    failures = 0
    for e in range(episodes):
        m = e % cb.M
        rng = np.random.default_rng(seed + e)
        if world_name == "physics":
            from sim.world import PhysicsWorld

            world = PhysicsWorld(cb.waypoints, m)
            log = simulate_episode(cb, cb.class_names[m], 1, rng, world=world, Q=world.Q, R=world.R)
        else:
            log = simulate_episode(cb, cb.class_names[m], 1, rng)
        truth = np.asarray(log.truth_states[0], dtype=float)
        try:
            starts = {"paper_start": initial_belief(log, *PAPER_START), "default_start": initial_belief(log)}
        except InputError:  # no pose fits (a false detection in the stationary execution)
            failures += 1
            continue
        for name, b in starts.items():
            rows[name].append(score(truth, b, m, rng, samples))
    return {"codebook": spec, "world": world_name, "init_failures": failures,
            **{name: summarise(r) for name, r in rows.items()}}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the study and print a JSON report (also to ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--codebooks", default=DEFAULT_CODEBOOKS, help="comma-separated codebook files or built-in names")
    ap.add_argument("--world", choices=("model", "physics"), default="model")
    ap.add_argument("--episodes", type=int, default=150, help="stationary executions per codebook (default: 150)")
    ap.add_argument("--seed", type=int, default=7, help="episode e uses numpy.random.default_rng(seed + e)")
    ap.add_argument("--samples", type=int, default=4000, help="mixture draws per episode for the coverage level")
    ap.add_argument("--json", help="also write the report to this file")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.samples < 100:
        print("mode_nees_study: --episodes must be >= 1 and --samples >= 100", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    report = {
        "command": "python examples/mode_nees_study.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "default_init_modes": DEFAULT_INIT_MODES,
        "studies": [study(s, args.world, args.episodes, args.seed, args.samples) for s in args.codebooks.split(",")],
    }
    report["seconds"] = round(time.perf_counter() - t0, 1)
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
