"""The sender: a planar quadrotor in pymunk flying the codebook's waypoints (Sec. II-A, VI-A).

The paper flies a RotorS Hummingbird in Gazebo; here the sender is a rigid body in its own
pymunk space whose plane is the codebook's vertical trajectory plane: horizontal in-plane axis
``a`` (pymunk x) and height ``b`` (pymunk y, gravity along -y). Two rotors at ``+-arm`` along
the body's horizontal axis push along its up axis with thrusts limited to ``[0, max_thrust]``
and a first-order motor lag; the air drags on the body proportionally to its velocity relative
to the wind. A cascaded controller flies it:

* **position** (outer loop, PID with acceleration and drag feed-forward) tracks a minimum-jerk
  reference from waypoint to waypoint and asks for a force vector ``F = m (a_cmd + g)``;
* **attitude** (inner loop, PD) turns the body so that its thrust axis points along ``F``
  (tilt limited to ``max_tilt_deg``), and the collective thrust is ``F`` projected on that axis;
* **allocation** splits collective thrust and torque between the two rotors and clips them.

One step of the episode is one segment of ``step_time = 7 s`` (Sec. VI-A): the reference moves
over the first ``move_time`` seconds and then holds the target, so that the sender hovers at
the waypoint when the observation is taken. The repeated execution's segment ``w[n] -> w[1]``
passes through ``w[0]`` (Sec. II-D). Each segment's reference starts where the sender *is*
(its own position estimate at the start of the step), not at the previous waypoint: nothing
snaps it back to the schedule. Deviations from the waypoints come from the dynamics, the
controller's lag, the wind (a mean wind drawn per episode plus gusts) and the sender's
navigation error (its position estimate, GPS/VIO-like, drifts from the truth as a slow
Ornstein-Uhlenbeck process in the plane and across it: the controller puts its *estimate* on
the waypoint), never from added Gaussian noise; the sender's actual position at the step time
is the ground truth.

The dynamics are planar: the codebook's waypoints of the flown class must lie in one vertical
plane. Across the plane only the navigation error moves the sender (a position hold that puts
its drifting estimate on the plane).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pymunk
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array

GRAVITY = 9.81
#: Waypoints further than this (m) from the best-fit vertical plane are refused.
PLANE_TOL = 1e-3
#: Documented tolerance (m) of the sender's position at each step time (= at its waypoint), and
#: of its closest approach to ``w[0]`` on the way ``w[n] -> w[1]``: without wind and navigation
#: error (``WindParams.calm()``, ``SenderParams.ideal_navigation()``), and with the defaults
#: (a mean wind up to 2 m/s, gusts of 0.5 m/s, navigation error 5 cm): ``docs/sim.md``.
WAYPOINT_TOL_CALM = 0.01
WAYPOINT_TOL_WIND = 0.30


@dataclass(frozen=True)
class SenderParams:
    """Physical and control parameters of the planar quadrotor (SI units).

    The defaults are of the order of an AscTec Hummingbird (0.68 kg, 0.17 m arm, thrust to
    weight ratio 2).

    Parameters
    ----------
    mass : float
        kg.
    inertia : float
        Moment of inertia about the axis normal to the plane (kg m^2).
    arm : float
        Distance of each rotor from the centre of mass (m).
    max_thrust : float
        Upper thrust limit of one rotor (N); the lower limit is 0.
    motor_tau : float
        Time constant of the rotors' first-order lag (s).
    drag : float
        Linear translational drag coefficient (N s / m) on the velocity relative to the air.
    angular_drag : float
        Rotational damping (N m s / rad).
    pos_kp, pos_kd, pos_ki : float
        Outer-loop gains (1/s^2, 1/s, 1/s^3).
    integral_limit : float
        Clamp of the integral of the position error (m s).
    att_kp, att_kd : float
        Inner-loop gains (1/s^2, 1/s).
    max_tilt_deg : float
        Largest commanded tilt from vertical (deg).
    step_time : float
        Duration of one step = one segment (s), 7 s in the paper.
    move_time : float
        Part of the step over which the reference moves (s); the rest is hover.
    dt : float
        Physics and control period (s).
    nav_sd : float
        Stationary standard deviation of the navigation error per in-plane axis (m).
    nav_cross_sd : float
        Stationary standard deviation of the navigation error across the plane (m).
    nav_tau : float
        Correlation time of the navigation error (s).
    """

    mass: float = 0.68
    inertia: float = 0.007
    arm: float = 0.17
    max_thrust: float = 0.68 * GRAVITY
    motor_tau: float = 0.02
    drag: float = 0.2
    angular_drag: float = 0.002
    pos_kp: float = 8.0
    pos_kd: float = 5.0
    pos_ki: float = 3.0
    integral_limit: float = 0.5
    att_kp: float = 150.0
    att_kd: float = 20.0
    max_tilt_deg: float = 35.0
    step_time: float = 7.0
    move_time: float = 5.5
    dt: float = 0.01
    nav_sd: float = 0.05
    nav_cross_sd: float = 0.02
    nav_tau: float = 20.0

    @classmethod
    def ideal_navigation(cls) -> SenderParams:
        """The same quadrotor with a perfect position estimate."""
        return cls(nav_sd=0.0, nav_cross_sd=0.0)

    def __post_init__(self) -> None:
        if self.nav_sd < 0.0 or self.nav_cross_sd < 0.0:
            raise ValueError("SenderParams: nav_sd and nav_cross_sd must be >= 0")
        for name in ("mass", "inertia", "arm", "max_thrust", "motor_tau", "step_time", "move_time", "dt", "nav_tau"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"SenderParams.{name}: must be positive, got {getattr(self, name)!r}")
        if self.move_time > self.step_time:
            raise ValueError(f"SenderParams.move_time: {self.move_time} s exceeds step_time {self.step_time} s")
        if 2.0 * self.max_thrust <= self.mass * GRAVITY:
            raise ValueError("SenderParams.max_thrust: two rotors cannot lift the mass")


@dataclass(frozen=True)
class WindParams:
    """Wind in the sender's plane: a mean plus Ornstein-Uhlenbeck gusts, per in-plane axis.

    Parameters
    ----------
    mean : tuple of float
        Fixed part of the mean air velocity ``(a, b)`` in the plane (m/s).
    mean_speed_max : float
        Each episode adds a horizontal mean wind of speed ``U(0, mean_speed_max)`` from a
        uniform direction; its in-plane component acts on the sender (m/s).
    gust_sd : float
        Stationary standard deviation of the gusts per axis (m/s); 0 = steady wind.
    gust_tau : float
        Correlation time of the gusts (s).
    """

    mean: tuple[float, float] = (0.0, 0.0)
    mean_speed_max: float = 2.0
    gust_sd: float = 0.5
    gust_tau: float = 3.0

    @classmethod
    def calm(cls) -> WindParams:
        """No wind at all (the sender then only deviates through its own dynamics)."""
        return cls(mean=(0.0, 0.0), mean_speed_max=0.0, gust_sd=0.0)

    def __post_init__(self) -> None:
        if self.gust_sd < 0.0 or not self.gust_tau > 0.0:
            raise ValueError(f"WindParams: need gust_sd >= 0 and gust_tau > 0, got {self.gust_sd}, {self.gust_tau}")


@dataclass(frozen=True)
class TrajectoryPlane:
    """A vertical plane and its 2-D coordinates ``(a, b)``: ``p = origin + a e_h + b e_z``.

    Attributes
    ----------
    origin : ndarray, shape (3,)
        A point of the plane at height 0 (m).
    e_h : ndarray, shape (3,)
        Unit horizontal in-plane axis (pymunk x).
    """

    origin: Array
    e_h: Array

    @classmethod
    def from_points(cls, points: ArrayLike, tol: float = PLANE_TOL) -> TrajectoryPlane:
        """Best-fit vertical plane through ``points`` (N, 3) (m).

        The horizontal axis is the principal direction of the points' ``(x, y)`` (``+y`` if they
        share one ``(x, y)``), signed to have a non-negative ``y`` (else ``x``) component.

        Raises
        ------
        ValueError
            A point lies more than ``tol`` m off the plane.
        """
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        c = p[:, :2].mean(axis=0)
        d = p[:, :2] - c
        if np.max(np.abs(d)) < 1e-12:
            e = np.array([0.0, 1.0])
        else:
            e = np.linalg.svd(d, full_matrices=False)[2][0]
        if e[1] < -1e-12 or (abs(e[1]) <= 1e-12 and e[0] < 0):
            e = -e
        normal = np.array([-e[1], e[0]])
        off = np.abs(d @ normal)
        if np.max(off) > tol:
            j = int(np.argmax(off))
            raise ValueError(
                f"waypoint {j} is {off[j]:.4f} m off the best vertical plane: the planar sender flies in one "
                f"vertical plane (tolerance {tol} m)"
            )
        return cls(np.array([c[0], c[1], 0.0]), np.array([e[0], e[1], 0.0]))

    def to_plane(self, p: ArrayLike) -> Array:
        """3-D points (..., 3) -> plane coordinates (..., 2) (m)."""
        q = np.asarray(p, dtype=float) - self.origin
        return np.stack([q @ self.e_h, q[..., 2]], axis=-1)

    def to_world(self, ab: ArrayLike) -> Array:
        """Plane coordinates (..., 2) -> 3-D points (..., 3) in the trajectory frame (m)."""
        ab = np.asarray(ab, dtype=float)
        return self.origin + ab[..., 0:1] * self.e_h + ab[..., 1:2] * np.array([0.0, 0.0, 1.0])


def min_jerk(tau: float) -> tuple[float, float, float]:
    """Minimum-jerk profile ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` and its derivatives in tau.

    Parameters
    ----------
    tau : float
        Normalised time, clipped to ``[0, 1]``.

    Returns
    -------
    s, ds, dds : float
        Position fraction and its first two derivatives with respect to ``tau``.
    """
    tau = min(max(tau, 0.0), 1.0)
    t2 = tau * tau
    return (
        t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2),
        30.0 * t2 * (1.0 - 2.0 * tau + t2),
        60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2),
    )


class PiecewiseMinJerk:
    """Rest-to-rest minimum-jerk reference through a list of points, then hold the last one.

    Parameters
    ----------
    points : sequence of array-like, shape (d,)
        Via points (at least 2); the reference stops at each.
    move_time : float
        Total time of the motion (s), split between the pieces in proportion to their length
        (equally if all have zero length).
    """

    def __init__(self, points: Sequence[ArrayLike], move_time: float) -> None:
        pts = [np.asarray(p, dtype=float) for p in points]
        if len(pts) < 2:
            raise ValueError("PiecewiseMinJerk needs at least 2 points")
        lengths = np.array([np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:], strict=True)])
        share = lengths / lengths.sum() if lengths.sum() > 0 else np.full(len(lengths), 1.0 / len(lengths))
        self.points = pts
        self.durations = share * move_time
        self.starts = np.concatenate([[0.0], np.cumsum(self.durations)[:-1]])

    def __call__(self, t: float) -> tuple[Array, Array, Array]:
        """Reference position, velocity and acceleration at time ``t`` (s) after the start."""
        for i, (t0, T) in enumerate(zip(self.starts, self.durations, strict=True)):
            if t < t0 + T and T > 0:
                a, b = self.points[i], self.points[i + 1]
                s, ds, dds = min_jerk((t - t0) / T)
                d = b - a
                return a + s * d, (ds / T) * d, (dds / T**2) * d
        z = np.zeros_like(self.points[-1])
        return self.points[-1].copy(), z, z

    def sample(self, times: ArrayLike) -> tuple[Array, Array, Array]:
        """Vectorised :meth:`__call__`: position, velocity, acceleration at ``times`` (N,), each (N, d)."""
        t = np.asarray(times, dtype=float)
        d = self.points[0].shape[0]
        pos = np.broadcast_to(self.points[-1], (t.shape[0], d)).copy()
        vel = np.zeros((t.shape[0], d))
        acc = np.zeros((t.shape[0], d))
        done = np.zeros(t.shape[0], dtype=bool)
        for i, (t0, T) in enumerate(zip(self.starts, self.durations, strict=True)):
            if T <= 0:
                continue
            sel = ~done & (t < t0 + T)
            tau = np.clip((t[sel] - t0) / T, 0.0, 1.0)[:, None]
            s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
            ds = 30.0 * tau**2 * (1.0 - 2.0 * tau + tau**2)
            dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * tau**2)
            a, b = self.points[i], self.points[i + 1]
            pos[sel] = a + s * (b - a)
            vel[sel] = (ds / T) * (b - a)
            acc[sel] = (dds / T**2) * (b - a)
            done |= sel
        return pos, vel, acc


@dataclass
class SegmentRecord:
    """What happened during one flown segment.

    Attributes
    ----------
    position : ndarray, shape (3,)
        Sender position at the end of the segment (m), the ground truth at the step time.
    closest : ndarray, shape (P,)
        Closest approach (m) to each via point but the first during the segment.
    max_tilt_deg : float
        Largest tilt from vertical reached (deg).
    saturated : bool
        Whether a rotor command was clipped at a limit during the segment.
    """

    position: Array
    closest: Array
    max_tilt_deg: float
    saturated: bool


@dataclass
class PlanarQuadrotor:
    """The sender in its own pymunk space (one rigid body, two rotors, drag, wind).

    Parameters
    ----------
    plane : TrajectoryPlane
        The vertical plane it flies in.
    params : SenderParams
    wind : WindParams
    """

    plane: TrajectoryPlane
    params: SenderParams = field(default_factory=SenderParams)
    wind: WindParams = field(default_factory=WindParams)
    space: pymunk.Space = field(init=False, repr=False)
    body: pymunk.Body = field(init=False, repr=False)
    thrust: list[float] = field(init=False, repr=False)
    integral: list[float] = field(init=False, repr=False)
    air: list[float] = field(init=False, repr=False)
    air_mean: tuple[float, float] = field(init=False, default=(0.0, 0.0))
    nav: list[float] = field(init=False, repr=False)
    time: float = field(init=False, default=0.0)

    def reset(self, position: ArrayLike, rng: np.random.Generator) -> None:
        """Hover at ``position`` (3,) (m), at rest; draw the episode's mean wind, and the gusts and the
        navigation error from their stationary laws (the sender hovers with its *estimate* at ``position``)."""
        p = self.params
        self.space = pymunk.Space()
        self.space.gravity = (0.0, -GRAVITY)
        self.body = pymunk.Body(p.mass, p.inertia)
        a, b = self.plane.to_plane(position)
        self.body.position = (float(a), float(b))
        self.space.add(self.body)
        if self.wind.mean_speed_max > 0:
            speed, heading = rng.uniform(0.0, self.wind.mean_speed_max), rng.uniform(-math.pi, math.pi)
            along = speed * (math.cos(heading) * self.plane.e_h[0] + math.sin(heading) * self.plane.e_h[1])
        else:
            along = 0.0
        self.air_mean = (float(self.wind.mean[0] + along), float(self.wind.mean[1]))
        sd = np.array([p.nav_sd, p.nav_sd, p.nav_cross_sd])
        self.nav = (rng.standard_normal(3) * sd).tolist() if np.any(sd > 0) else [0.0, 0.0, 0.0]
        self.body.position = (float(a) - self.nav[0], float(b) - self.nav[1])
        hover = 0.5 * p.mass * GRAVITY
        self.thrust = [hover, hover]
        self.integral = [0.0, 0.0]
        gust = rng.normal(0.0, self.wind.gust_sd, size=2) if self.wind.gust_sd > 0 else np.zeros(2)
        self.air = [self.air_mean[0] + float(gust[0]), self.air_mean[1] + float(gust[1])]
        self.time = 0.0

    @property
    def position(self) -> Array:
        """Current position in the trajectory frame, shape (3,) (m): in the plane, and across it
        the navigation error's hold offset."""
        normal = np.array([-self.plane.e_h[1], self.plane.e_h[0], 0.0])
        return self.plane.to_world(np.array([self.body.position.x, self.body.position.y])) - self.nav[2] * normal

    @property
    def velocity(self) -> Array:
        """Current velocity in the trajectory frame, shape (3,) (m/s) (in the plane)."""
        v = self.body.velocity
        return v.x * self.plane.e_h + np.array([0.0, 0.0, v.y])

    @property
    def tilt_rotvec(self) -> Array:
        """Rotation vector of the current tilt, shape (3,) (rad): about the plane's normal."""
        normal = np.array([-self.plane.e_h[1], self.plane.e_h[0], 0.0])
        # pymunk's counter-clockwise angle in (a, b) turns e_h towards z: about -normal x ... = normal
        return -self.tilt * normal

    @property
    def tilt(self) -> float:
        """Current tilt from vertical (rad, signed, pymunk's counter-clockwise angle)."""
        return float(self.body.angle)

    def fly(self, via: Sequence[ArrayLike], rng: np.random.Generator, duration: float | None = None) -> SegmentRecord:
        """Fly one segment through the 3-D via points ``via`` (first = the reference's start).

        Parameters
        ----------
        via : sequence of array-like, shape (3,)
            Scheduled start (ignored: the reference starts at the sender's own position
            estimate), optional intermediate points, and the target (m).
        rng : numpy.random.Generator
            The gusts' increments.
        duration : float, optional
            Segment length (s); ``params.step_time`` by default.

        Returns
        -------
        SegmentRecord
        """
        p = self.params
        duration = p.step_time if duration is None else duration
        nav = self.nav
        here = np.array([self.body.position.x + nav[0], self.body.position.y + nav[1]])
        ref = PiecewiseMinJerk([here] + [self.plane.to_plane(v) for v in via[1:]], min(p.move_time, duration))
        n_sub = int(round(duration / p.dt))
        targets = [self.plane.to_plane(v) for v in via[1:]]
        track = np.empty((n_sub, 2))
        wind_on = self.wind.gust_sd > 0.0
        xi = rng.standard_normal((n_sub, 2)) if wind_on else None
        nav_sd = np.array([p.nav_sd, p.nav_sd, p.nav_cross_sd])
        nav_on = bool(np.any(nav_sd > 0))
        nav_decay = math.exp(-p.dt / p.nav_tau)
        nav_kick = (nav_sd * math.sqrt(1.0 - nav_decay * nav_decay)).tolist()
        zeta = rng.standard_normal((n_sub, 3)) if nav_on else None
        decay = math.exp(-p.dt / self.wind.gust_tau)
        kick = self.wind.gust_sd * math.sqrt(1.0 - decay * decay)
        motor = 1.0 - math.exp(-p.dt / p.motor_tau)
        max_tilt = math.radians(p.max_tilt_deg)
        body, th, it, air = self.body, self.thrust, self.integral, self.air
        m, l = p.mass, p.arm
        ma, mb = self.air_mean
        tilt_seen, saturated = 0.0, False
        times = np.arange(n_sub) * p.dt
        R_pos, R_vel, R_acc = ref.sample(times)
        ref_rows = np.concatenate([R_pos, R_vel, R_acc], axis=1).tolist()
        for i in range(n_sub):
            rx, ry, vrx, vry, arx, ary = ref_rows[i]
            pos, vel = body.position, body.velocity
            # --- outer loop: position PID with acceleration and (still-air) drag feed-forward
            ex, ey = rx - (pos.x + nav[0]), ry - (pos.y + nav[1])
            it[0] = min(max(it[0] + ex * p.dt, -p.integral_limit), p.integral_limit)
            it[1] = min(max(it[1] + ey * p.dt, -p.integral_limit), p.integral_limit)
            ax = arx + p.pos_kp * ex + p.pos_kd * (vrx - vel.x) + p.pos_ki * it[0]
            ay = ary + p.pos_kp * ey + p.pos_kd * (vry - vel.y) + p.pos_ki * it[1]
            fx = m * ax + p.drag * vrx
            fy = m * (ay + GRAVITY) + p.drag * vry
            # --- inner loop: tilt the thrust axis (-sin th, cos th) along F
            theta = body.angle
            theta_des = min(max(math.atan2(-fx, max(fy, 1e-6)), -max_tilt), max_tilt)
            err = math.remainder(theta_des - theta, 2.0 * math.pi)
            torque = p.inertia * (p.att_kp * err - p.att_kd * body.angular_velocity)
            collective = max(-fx * math.sin(theta) + fy * math.cos(theta), 0.0)
            # --- allocation (torque = arm * (f_right - f_left)) with limits, then motor lag
            f_r = 0.5 * collective + 0.5 * torque / l
            f_l = 0.5 * collective - 0.5 * torque / l
            c_r = min(max(f_r, 0.0), p.max_thrust)
            c_l = min(max(f_l, 0.0), p.max_thrust)
            saturated |= c_r != f_r or c_l != f_l
            th[0] += motor * (c_r - th[0])
            th[1] += motor * (c_l - th[1])
            body.apply_force_at_local_point((0.0, th[0]), (l, 0.0))
            body.apply_force_at_local_point((0.0, th[1]), (-l, 0.0))
            body.apply_force_at_world_point((-p.drag * (vel.x - air[0]), -p.drag * (vel.y - air[1])), pos)
            body.torque = body.torque - p.angular_drag * body.angular_velocity
            self.space.step(p.dt)
            if wind_on:
                air[0] = ma + (air[0] - ma) * decay + kick * xi[i, 0]
                air[1] = mb + (air[1] - mb) * decay + kick * xi[i, 1]
            if nav_on:
                for j in range(3):
                    nav[j] = nav[j] * nav_decay + nav_kick[j] * zeta[i, j]
            q = body.position
            track[i] = (q.x, q.y)
            tilt_seen = max(tilt_seen, abs(body.angle))
        self.time += n_sub * p.dt
        closest = np.array([np.min(np.hypot(*(track - w).T)) for w in targets])
        return SegmentRecord(self.position, closest, math.degrees(tilt_seen), bool(saturated))
