"""How does the physics world's receiver move while it "holds" during the stationary execution?

    python examples/hold_study.py [--episodes 60] [--seed 1000] [--codebook paper]

The initialisation (Sec. IV) assumes that the receiver does not move while the sender flies its
first execution. A hovering multirotor does: its odometry drifts (yaw and horizontal position walk),
and it tilts in every gust and bobs in height at each capture. This study runs the stationary
execution of ``--episodes`` physics-world episodes (``PhysicsWorld.reset``, the ambiguous start, the
classes in turn) and records the true receiver pose at each of the ``n + 1`` views. View ``j`` is
``h = n + 1 - j`` periods before ``k = 0``, the pose the prior describes. Per pose component it
fits the model of ``estimators.init._gauss_newton_cov``,

    Var(pose_j - pose_0) = h W + 2 J,

by least squares of the mean squared difference against ``h`` (``W``: the random walk per period,
``J``: the independent error at each capture, both clipped at zero), and prints the table and the
values rounded up to two digits, which ``sim.world.PHYSICS_Q_HOLD`` declares (``docs/sim.md``).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.running.world import make_world

NAMES = ("roll", "pitch", "yaw", "t_x", "t_y", "t_z")


def hold_differences(codebook_spec: str, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Periods ``h`` (N,) and pose differences ``pose_j - pose_0`` (N, 6) of every view of every episode."""
    cb = load_codebook(codebook_spec)
    hs, ds = [], []
    for e in range(episodes):
        world = make_world("physics", cb, e % cb.M)
        poses: list[np.ndarray] = []
        observe = world._observe

        def recording(rng: np.random.Generator, world=world, poses=poses, observe=observe):
            poses.append(world._robot.pose().copy())
            return observe(rng)

        world._observe = recording  # type: ignore[method-assign]
        world.reset(np.random.default_rng(seed + e))
        final = world.true_state()[:6]
        n1 = len(poses)
        for j, p in enumerate(poses):
            hs.append(n1 - j)
            ds.append(p - final)
    return np.array(hs, dtype=float), np.array(ds)


def fit_walk_jitter(h: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ``W`` and ``J`` (6,) of ``mean(d^2 | h) = h W + 2 J`` over the distinct ``h``."""
    levels = np.unique(h)
    msq = np.array([(d[h == v] ** 2).mean(axis=0) for v in levels])  # (L, 6)
    A = np.stack([levels, 2.0 * np.ones_like(levels)], axis=1)
    coef, *_ = np.linalg.lstsq(A, msq, rcond=None)
    return np.clip(coef[0], 0.0, None), np.clip(coef[1], 0.0, None)


def round_up(x: float) -> float:
    """``x`` rounded up to two significant digits (0 stays 0)."""
    if x <= 0.0:
        return 0.0
    e = math.floor(math.log10(x)) - 1
    return math.ceil(x / 10.0**e) * 10.0**e


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--codebook", default="paper")
    args = ap.parse_args()
    h, d = hold_differences(args.codebook, args.episodes, args.seed)
    print(f"{args.episodes} stationary executions, {len(h)} views")
    print("mean square of pose_j - pose_0 by periods h before k = 0 (rad^2, m^2, x 1e-4):")
    print("h    " + "  ".join(f"{n:>7s}" for n in NAMES))
    for v in np.unique(h):
        row = (d[h == v] ** 2).mean(axis=0) * 1e4
        print(f"{int(v):<4d} " + "  ".join(f"{x:7.2f}" for x in row))
    W, J = fit_walk_jitter(h, d)
    print("walk W per period: " + ", ".join(f"{n} {w:.2e}" for n, w in zip(NAMES, W, strict=True)))
    print("jitter J per capture: " + ", ".join(f"{n} {j:.2e}" for n, j in zip(NAMES, J, strict=True)))
    print("rounded up: walk diag", [round_up(float(w)) for w in W], "jitter diag", [round_up(float(j)) for j in J])


if __name__ == "__main__":
    main()
