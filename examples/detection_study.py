"""Detection study: the OpenCV detector's error against the true projection, and the physics world's R.

Two sets of frames, both rendered by ``sim.camera`` (quadrotor, clutter, occluders, lighting,
exposure, blur, noise) and detected by ``sim.detect``:

``scenario``
    every frame of ``--episodes`` physics-world episodes of the paper's scenario (the classes
    in turn, seeds ``seed + e``, ``--steps`` steps after the stationary execution, driven by
    ``fgmc simulate``'s keep-in-view policy, the physics world's ambiguous start): the
    distances, image positions, scenes and lighting the estimators actually meet.
``sweep``
    ``--sweep`` frames with the sender placed uniformly over the image and 40 px beyond its
    border, at depths uniform in [1.5, 8] m, seen from a random heading, in a new scene every
    100 frames: a stress test of distance, the border and clutter.

Frames are classified by the true projection (``sim.camera.Frame.visibility``): ``full`` (the
hub wholly inside), ``clipped`` (centre inside, hub cut by the border), ``out`` (centre outside)
and ``behind``. A detection of an observable frame is **on the sender** if it lies within
``2 r + 3`` px of ``h(s)`` (``r``: the hub's half width in the image, ``Frame.radius_px``; the
quadrotor's silhouette with its rotors is ``3.9 r`` wide), else a **false detection** (clutter
chosen instead of, or in the absence of, the sender); any detection of an unobservable frame is
false. A **miss** is an observable frame without a detection. For the detections on the sender:
RMS, per-axis bias and standard deviation, 95th/99th percentiles and maximum of ``|z - h(s)|``,
over all frames and by depth, by the sender's horizontal angle off the optical axis, by the
receiver's bearing around the trajectory (scenario set), and for occluded frames.

The physics world's default ``R`` (``sim.world.PHYSICS_R``) is derived from the ``scenario``
set's detections on the sender: per axis, the mean squared error (bias squared plus variance:
the EKF treats the whole error as zero-mean noise of covariance ``R``), rounded up to 0.05 px^2;
``R`` is diagonal. The report gives the detection NIS ``e^T R^-1 e`` under it (mean near 2 by
construction, on the scenario set) and its tail: the share above the chi-square 99 % point
9.21, which a Gaussian would put at 1 %; ``(q99 / 2.576)^2`` is what a Gaussian covering 99 % of
the errors per axis would need. False detections are not in ``R``: they are the outlier gate's
(``fg_motioncomm.estimators.ekf.gate_outliers``).

Run: ``nice -n 10 python examples/detection_study.py --episodes 24 --sweep 1500 --seed 0``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.geometry import so3_exp, so3_log
from fg_motioncomm.models import paper_camera
from fg_motioncomm.running.simulate import simulate_episode
from sim.camera import FrameRenderer, Motion, RenderParams, Scene
from sim.detect import detect
from sim.world import PhysicsWorld

CLASSES = ("full", "clipped", "out", "behind")
DEPTH_BINS = (1.5, 3.0, 4.0, 5.0, 6.5, 8.0)
ANGLE_BINS = (0.0, 10.0, 20.0, 30.0, 42.0)
BEARING_BINS = (0.0, 30.0, 45.0, 60.0, 90.0)


@dataclass(frozen=True)
class Row:
    """One frame: truth, detection and context."""

    visibility: str
    z_true: np.ndarray
    z: np.ndarray | None
    radius_px: float
    depth: float
    occluded: bool
    bearing_deg: float  # receiver's bearing around the trajectory's centroid from -x (nan in the sweep)

    @property
    def on_sender(self) -> bool:
        return (
            self.z is not None
            and self.visibility in ("full", "clipped")
            and bool(np.hypot(*(self.z - self.z_true)) <= 2 * self.radius_px + 3.0)
        )

    @property
    def false(self) -> bool:
        return self.z is not None and not self.on_sender

    @property
    def angle_deg(self) -> float:
        """Horizontal angle of the true projection off the optical axis (deg)."""
        cam = paper_camera()
        return abs(math.degrees(math.atan((self.z_true[0] - cam.K[0, 2]) / cam.K[0, 0])))


def scenario_rows(episodes: int, steps: int, seed: int) -> list[Row]:
    """Every frame of the physics-world episodes."""
    cb = load_codebook("paper")
    c = cb.waypoints.reshape(-1, 3).mean(axis=0)
    rows = []
    for e in range(episodes):
        m = e % cb.M
        world = PhysicsWorld(cb.waypoints, m, keep_frames=True)
        rng = np.random.default_rng(seed + e)
        log = simulate_episode(cb, cb.class_names[m], steps, rng, world=world, Q=world.Q, R=world.R)
        observations = list(log.init_observations) + list(log.observations)
        states = [log.truth_states[0]] * (cb.n + 1) + list(log.truth_states[1:])
        for frame, z, s in zip(world.frames, observations, states, strict=True):
            bearing = abs(math.degrees(math.atan2(c[1] - s[4], c[0] - s[3])))
            rows.append(Row(frame.visibility, frame.z_true, z, frame.radius_px, frame.depth, frame.occluded, bearing))
    return rows


def sweep_rows(n: int, seed: int) -> list[Row]:
    """``n`` frames with the sender placed at random (a new scene every 100 frames)."""
    rng = np.random.default_rng(seed)
    cam = paper_camera()
    params = RenderParams()
    K_inv = np.linalg.inv(cam.K)
    rows = []
    renderer = None
    for i in range(n):
        if i % 100 == 0:
            renderer = FrameRenderer(cam, Scene.generate(rng, params), params)
        assert renderer is not None
        yaw = rng.uniform(-math.pi, math.pi)
        pitch = math.radians(rng.normal(0.0, 3.0))
        omega = so3_log(so3_exp([0.0, 0.0, yaw]) @ so3_exp([0.0, pitch, 0.0]))
        t = np.array([0.0, 0.0, 0.2]) - 3.0 * np.array([math.cos(yaw), math.sin(yaw), 0.0])
        u, v = rng.uniform(-40, cam.width + 40), rng.uniform(-40, cam.height + 40)
        p_cam = K_inv @ np.array([u, v, 1.0]) * rng.uniform(1.5, 8.0)
        x = so3_exp(omega) @ (cam.R_cb @ p_cam + cam.t_cb) + t
        frame = renderer.render(np.concatenate([omega, t, x]), rng, Motion())
        z = detect(frame.image)
        rows.append(Row(frame.visibility, frame.z_true, z, frame.radius_px, frame.depth, frame.occluded, math.nan))
    return rows


def error_stats(rows: list[Row]) -> dict:
    """Error statistics (px) of the detections on the sender among ``rows``."""
    e = np.array([r.z - r.z_true for r in rows if r.on_sender]).reshape(-1, 2)
    if e.shape[0] == 0:
        return {"detections": 0}
    err = np.hypot(e[:, 0], e[:, 1])
    return {
        "detections": int(e.shape[0]),
        "rms_px": round(float(np.sqrt(np.mean(err**2))), 3),
        "bias_px": e.mean(axis=0).round(3).tolist(),
        "sd_px": e.std(axis=0).round(3).tolist(),
        "p95_px": round(float(np.percentile(err, 95)), 3),
        "p99_px": round(float(np.percentile(err, 99)), 3),
        "max_px": round(float(err.max()), 3),
    }


def rates(rows: list[Row]) -> dict:
    """Frame counts, miss and false-detection rates."""
    obs = [r for r in rows if r.visibility in ("full", "clipped")]
    unobs = [r for r in rows if r.visibility not in ("full", "clipped")]
    return {
        "frames": len(rows),
        "observable": len(obs),
        "miss_rate": round(sum(r.z is None for r in obs) / max(len(obs), 1), 4),
        "false_rate_observable": round(sum(r.false for r in obs) / max(len(obs), 1), 4),
        "false_rate_unobservable": round(sum(r.z is not None for r in unobs) / max(len(unobs), 1), 4),
        "unobservable": len(unobs),
        "occluded": sum(r.occluded for r in obs),
    }


def binned(rows: list[Row], key: str, edges: tuple[float, ...]) -> list[dict]:
    """Rates and errors of observable frames binned by ``key`` (a Row attribute)."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = [r for r in rows if r.visibility in ("full", "clipped") and lo <= getattr(r, key) < hi]
        if not sel:
            continue
        st = error_stats(sel)
        out.append({
            "bin": [lo, hi], "frames": len(sel),
            "miss_rate": round(sum(r.z is None for r in sel) / len(sel), 4),
            "false_rate": round(sum(r.false for r in sel) / len(sel), 4),
            **{k: st[k] for k in ("rms_px", "p95_px", "p99_px") if k in st},
        })  # fmt: skip
    return out


def summarise(rows: list[Row], bearings: bool) -> dict:
    """The report of one set."""
    out = {
        **rates(rows),
        "all": error_stats(rows),
        "by_class": {c: error_stats([r for r in rows if r.visibility == c]) for c in ("full", "clipped")},
        "occluded": error_stats([r for r in rows if r.occluded]),
        "by_depth_m": binned(rows, "depth", DEPTH_BINS),
        "by_angle_off_axis_deg": binned(rows, "angle_deg", ANGLE_BINS),
    }
    if bearings:
        out["by_receiver_bearing_deg"] = binned(rows, "bearing_deg", BEARING_BINS)
    return out


def derive_R(rows: list[Row]) -> dict:
    """Derive ``R`` (px^2) from the detections on the sender (module docstring); detection NIS under it."""
    e = np.array([r.z - r.z_true for r in rows if r.on_sender])
    mse = np.mean(e**2, axis=0)
    q99 = np.percentile(np.abs(e), 99, axis=0)
    r = [math.ceil(float(v) * 20.0 - 1e-9) / 20.0 for v in mse]
    nis = e[:, 0] ** 2 / r[0] + e[:, 1] ** 2 / r[1]
    return {
        "detections": int(e.shape[0]),
        "mean_squared_error_px2": mse.round(4).tolist(),
        "abs_error_q99_px": q99.round(3).tolist(),
        "gaussian_99_variance_px2": ((q99 / 2.576) ** 2).round(4).tolist(),
        "R_px2": [[r[0], 0.0], [0.0, r[1]]],
        "detection_nis_mean": round(float(nis.mean()), 3),
        "detection_nis_over_chi2_99": round(float(np.mean(nis > 9.21)), 4),
    }


def main(argv: list[str] | None = None) -> int:
    """Run both sets and print a JSON report (also to ``--out``)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=24, help="physics-world episodes (default: 24)")
    ap.add_argument("--steps", type=int, default=30, help="steps per episode (default: 30)")
    ap.add_argument("--sweep", type=int, default=1500, help="random-placement frames (default: 1500)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="also write the JSON report here")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    scen = scenario_rows(args.episodes, args.steps, args.seed)
    t1 = time.perf_counter()
    sweep = sweep_rows(args.sweep, args.seed + 10_000)
    t2 = time.perf_counter()
    report = {
        "command": "python examples/detection_study.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "scenario": {"seconds": round(t1 - t0, 1), **summarise(scen, True)},
        "sweep": {"seconds": round(t2 - t1, 1), **summarise(sweep, False)},
        "R": derive_R(scen),
    }
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
