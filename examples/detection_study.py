"""Detection study: the OpenCV detector's error against the true projection, and the physics world's R.

Two sets of frames, both rendered by ``sim.camera`` and detected by ``sim.detect``:

``scenario``
    every frame of ``--episodes`` physics-world episodes of the paper's scenario (the classes
    in turn, seeds ``seed + e``, ``--steps`` steps after the stationary execution, driven by
    ``fgmc simulate``'s keep-in-view policy): the distribution of distances, image positions and
    backgrounds the estimators actually meet.
``sweep``
    ``--sweep`` frames with the sender placed uniformly over the image and 40 px beyond its
    border, at depths uniform in [1.5, 8] m, seen from a random heading: a stress test of the
    border cases (discs cut by the border, centres just outside).

Frames are classified by the true projection (``sim.camera.Frame.visibility``): ``full`` (the
disc wholly inside), ``clipped`` (centre inside, disc cut), ``out`` (centre outside) and
``behind``. For each class the script reports the detection rate, the error ``z_detected -
h(s)`` (RMS, per-axis bias and standard deviation, 95th percentile, maximum), the outliers
(error above 1.5 px and 3 px) and, for ``out``/``behind``, the false detections.

The physics world's default ``R`` (``sim.world.PHYSICS_R``) is derived from the ``scenario``
set, over all detections of observable (``full`` or ``clipped``) frames: per axis, the larger of
the mean squared error (bias squared plus variance: the EKF treats the whole error as zero-mean
noise of covariance ``R``) and ``(q99 / 2.576)^2`` with ``q99`` the 99th percentile of the
absolute error (a Gaussian covering 99 % of the errors, for heavy tails); the larger axis is
taken for both and rounded up to 0.01 px^2.

Run: ``python examples/detection_study.py --episodes 12 --sweep 1500 --seed 0``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.geometry import so3_exp, so3_log
from fg_motioncomm.models import paper_camera
from fg_motioncomm.running.simulate import simulate_episode
from sim.camera import Background, FrameRenderer
from sim.detect import detect_blob
from sim.world import PhysicsWorld

CLASSES = ("full", "clipped", "out", "behind")


def scenario_frames(episodes: int, steps: int, seed: int) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
    """``(visibility, z_true, z_detected)`` of every frame of the physics-world episodes."""
    cb = load_codebook("paper")
    rows = []
    for e in range(episodes):
        m = e % cb.M
        world = PhysicsWorld(cb.waypoints, m, keep_frames=True)
        rng = np.random.default_rng(seed + e)
        log = simulate_episode(cb, cb.class_names[m], steps, rng, world=world, Q=world.Q, R=world.R)
        observations = list(log.init_observations) + list(log.observations)
        for frame, z in zip(world.frames, observations, strict=True):
            rows.append((frame.visibility, frame.z_true, z))
    return rows


def sweep_frames(n: int, seed: int) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
    """``(visibility, z_true, z_detected)`` of ``n`` frames with the sender placed at random."""
    rng = np.random.default_rng(seed)
    cam = paper_camera()
    renderer = FrameRenderer(cam, Background.generate(rng))
    K_inv = np.linalg.inv(cam.K)
    rows = []
    for i in range(n):
        if i % 250 == 0 and i:
            renderer = FrameRenderer(cam, Background.generate(rng))
        yaw = rng.uniform(-math.pi, math.pi)
        pitch = math.radians(rng.normal(0.0, 5.0))
        omega = so3_log(so3_exp([0.0, 0.0, yaw]) @ so3_exp([0.0, pitch, 0.0]))
        t = np.array([0.0, 0.0, 0.2])
        u, v = rng.uniform(-40, cam.width + 40), rng.uniform(-40, cam.height + 40)
        p_cam = K_inv @ np.array([u, v, 1.0]) * rng.uniform(1.5, 8.0)
        x = so3_exp(omega) @ (cam.R_cb @ p_cam + cam.t_cb) + t
        frame = renderer.render(np.concatenate([omega, t, x]), rng)
        det = detect_blob(frame.image)
        rows.append((frame.visibility, frame.z_true, None if det is None else det.z))
    return rows


def summarise(rows: list[tuple[str, np.ndarray, np.ndarray | None]]) -> dict:
    """Per visibility class: counts, detection rate, error statistics (px), outliers."""
    out: dict = {}
    for cls in CLASSES:
        sel = [(zt, zd) for v, zt, zd in rows if v == cls]
        det = [(zt, zd) for zt, zd in sel if zd is not None]
        entry: dict = {"frames": len(sel), "detected": len(det)}
        if cls in ("full", "clipped") and det:
            e = np.array([zd - zt for zt, zd in det])
            err = np.linalg.norm(e, axis=1)
            entry.update(
                rms_px=float(np.sqrt(np.mean(err**2))),
                bias_px=e.mean(axis=0).round(4).tolist(),
                sd_px=e.std(axis=0).round(4).tolist(),
                p95_px=float(np.percentile(err, 95)),
                max_px=float(err.max()),
                over_1_5px=int(np.sum(err > 1.5)),
                over_3px=int(np.sum(err > 3.0)),
            )
        elif cls in ("out", "behind"):
            entry["false_detections"] = len(det)
            if det:
                dist = [
                    float(max(-zt[0], zt[0] - 640, -zt[1], zt[1] - 480, 0.0)) if np.all(np.isfinite(zt)) else math.inf
                    for zt, _ in det
                ]
                entry["false_detection_centre_outside_by_px_max"] = max(dist)
        out[cls] = entry
    return out


def derive_R(rows: list[tuple[str, np.ndarray, np.ndarray | None]]) -> dict:
    """Derive ``R`` (px^2) from the detections of observable frames (see the module docstring)."""
    e = np.array([zd - zt for v, zt, zd in rows if v in ("full", "clipped") and zd is not None])
    mse = np.mean(e**2, axis=0)
    q99 = np.percentile(np.abs(e), 99, axis=0)
    var = np.maximum(mse, (q99 / 2.576) ** 2)
    r = math.ceil(float(var.max()) * 100.0 - 1e-9) / 100.0
    return {
        "detections": int(e.shape[0]),
        "mean_squared_error_px2": mse.round(5).tolist(),
        "abs_error_q99_px": q99.round(4).tolist(),
        "variance_px2": var.round(5).tolist(),
        "R_px2": [[r, 0.0], [0.0, r]],
    }


def main(argv: list[str] | None = None) -> int:
    """Run both sets and print a JSON report (also to ``--out``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=12, help="physics-world episodes (default: 12)")
    ap.add_argument("--steps", type=int, default=30, help="steps per episode (default: 30)")
    ap.add_argument("--sweep", type=int, default=1500, help="random-placement frames (default: 1500)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="also write the JSON report here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    scen = scenario_frames(args.episodes, args.steps, args.seed)
    t1 = time.perf_counter()
    sweep = sweep_frames(args.sweep, args.seed + 10_000)
    t2 = time.perf_counter()
    report = {
        "command": "python examples/detection_study.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "scenario": {"frames": len(scen), "seconds": round(t1 - t0, 1), **summarise(scen)},
        "sweep": {"frames": len(sweep), "seconds": round(t2 - t1, 1), **summarise(sweep)},
        "R": derive_R(scen),
    }
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
