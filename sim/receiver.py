"""The receiver: a top-down rigid body (x, y, yaw) in pymunk executing the commanded steps (Sec. II-B).

The paper's receiver is a hovering quadrotor that moves sideways and yaws (Sec. VI-A). Seen from
above it is a rigid body in its own pymunk space (no gravity) with a horizontal force and a yaw
torque, both limited, linear drag, and a random disturbance (Ornstein-Uhlenbeck force and torque:
wind gusts and rotor imbalance). It behaves like a position-controlled multirotor, not like the
model's ``t' = t + Exp(omega) u_trans``:

* **odometry**: the controller acts on the robot's *own* pose estimate (visual-inertial
  odometry), which drifts from the truth: a random walk in position and yaw, plus a scale error
  of the distances and angles travelled, drawn per episode. The commanded ``u`` is what the
  estimator gets (as on a robot); the executed motion is what the drifted odometry made of it;
* **target**: the command applied to the estimated pose at the start of the step, as in eqs. 2
  and 5 (``(x, y) += Rz(yaw) (u_x, u_y)``, ``yaw += u_yaw``), in the heading frame;
* **control**: a PID tracks a minimum-jerk reference over ``move_time``; the horizontal force
  and the yaw torque act through a first-order lag (the attitude loop of a multirotor), so the
  position and yaw overshoot and ring, then settle while the step ends;
* **attitude**: roll and pitch are the start's trim (camera mount and hover trim, drawn with the
  start) plus the tilt that makes the horizontal force at that instant (``atan(F / m g)``) plus a
  vibration jitter; altitude is held at the start height with a hold error per observation.

Only ``u_x``, ``u_y`` and ``u_yaw`` can be executed; other components are refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pymunk
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array, so3_exp, so3_log
from sim.sender import GRAVITY, PiecewiseMinJerk

#: Control components other than (u_x, u_y, yaw) larger than this are refused.
PLANAR_CONTROL_TOL = 1e-9
#: Documented tolerance of the executed step against the command (heading frame of the step's
#: start): position error (m) and yaw error (deg), for :meth:`ReceiverParams.undisturbed` (no
#: drift, no disturbance) and for the defaults (a field robot: see ``docs/sim.md`` for the
#: measured distribution).
STEP_TOL_UNDISTURBED = (0.005, 0.1)
STEP_TOL_DISTURBED = (0.40, 8.0)


@dataclass(frozen=True)
class ReceiverParams:
    """Physical, control, odometry and disturbance parameters of the top-down receiver (SI units).

    Parameters
    ----------
    mass : float
        kg (a Hummingbird, 0.68 kg).
    inertia : float
        Yaw moment of inertia (kg m^2).
    max_force : float
        Limit of the horizontal control force's magnitude (N).
    max_torque : float
        Limit of the yaw control torque (N m).
    drag, angular_drag : float
        Linear drag (N s / m) and yaw damping (N m s / rad).
    pos_kp, pos_kd, pos_ki : float
        Position PID gains (1/s^2, 1/s, 1/s^3).
    yaw_kp, yaw_kd, yaw_ki : float
        Yaw PID gains (1/s^2, 1/s, 1/s^3).
    integral_limit : float
        Clamp of each error integral (m s or rad s).
    force_lag, torque_lag : float
        Time constants (s) of the first-order lag between the commanded and the applied
        horizontal force (the tilt dynamics) and yaw torque.
    move_time : float
        Time over which the reference moves (s); the step then holds.
    step_time : float
        Duration of a step (s), 7 s in the paper.
    dt : float
        Physics and control period (s).
    force_sd, torque_sd : float
        Stationary standard deviations of the disturbance force per axis (N) and torque (N m).
    disturbance_tau : float
        Correlation time of the disturbances (s).
    odometry_walk : float
        Random walk of the odometry's position error (m / sqrt(s)) per axis.
    odometry_yaw_walk_deg : float
        Random walk of the odometry's yaw error (deg / sqrt(s)).
    odometry_scale_sd : float
        Per-episode scale error of the odometry's distances and yaw angles (relative, sd).
    altitude_sd : float
        Altitude-hold error at each observation (m).
    tilt_wobble_sd_deg : float
        Roll and pitch vibration jitter at each observation (deg).
    """

    mass: float = 0.68
    inertia: float = 0.012
    max_force: float = 2.0
    max_torque: float = 0.1
    drag: float = 0.2
    angular_drag: float = 0.005
    pos_kp: float = 6.0
    pos_kd: float = 3.0
    pos_ki: float = 1.5
    yaw_kp: float = 12.0
    yaw_kd: float = 4.5
    yaw_ki: float = 3.0
    integral_limit: float = 0.5
    force_lag: float = 0.15
    torque_lag: float = 0.08
    move_time: float = 4.5
    step_time: float = 7.0
    dt: float = 0.01
    force_sd: float = 0.12
    torque_sd: float = 0.004
    disturbance_tau: float = 2.0
    odometry_walk: float = 0.012
    odometry_yaw_walk_deg: float = 0.3
    odometry_scale_sd: float = 0.02
    altitude_sd: float = 0.03
    tilt_wobble_sd_deg: float = 0.3

    def __post_init__(self) -> None:
        for name in ("mass", "inertia", "max_force", "max_torque", "move_time", "step_time", "dt", "disturbance_tau"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ReceiverParams.{name}: must be positive, got {getattr(self, name)!r}")
        if self.move_time > self.step_time:
            raise ValueError(f"ReceiverParams.move_time: {self.move_time} s exceeds step_time {self.step_time} s")
        for name in (
            "force_sd", "torque_sd", "altitude_sd", "tilt_wobble_sd_deg", "force_lag", "torque_lag",
            "odometry_walk", "odometry_yaw_walk_deg", "odometry_scale_sd",
        ):  # fmt: skip
            if getattr(self, name) < 0.0:
                raise ValueError(f"ReceiverParams.{name}: must be >= 0, got {getattr(self, name)!r}")

    @classmethod
    def undisturbed(cls) -> ReceiverParams:
        """The same robot with perfect odometry, without disturbances or altitude/tilt noise."""
        return cls(
            force_sd=0.0, torque_sd=0.0, altitude_sd=0.0, tilt_wobble_sd_deg=0.0,
            odometry_walk=0.0, odometry_yaw_walk_deg=0.0, odometry_scale_sd=0.0,
        )  # fmt: skip


def ypr_from_rotvec(omega: ArrayLike) -> tuple[float, float, float]:
    """Yaw, pitch, roll (rad) of ``Exp(omega) = Rz(yaw) Ry(pitch) Rx(roll)``."""
    R = so3_exp(np.asarray(omega, dtype=float))
    yaw = math.atan2(R[1, 0], R[0, 0])
    pitch = -math.asin(min(max(R[2, 0], -1.0), 1.0))
    roll = math.atan2(R[2, 1], R[2, 2])
    return yaw, pitch, roll


def rotvec_from_ypr(yaw: float, pitch: float, roll: float) -> Array:
    """Rotation vector of ``Rz(yaw) Ry(pitch) Rx(roll)`` (rad), shape (3,)."""
    R = so3_exp([0.0, 0.0, yaw]) @ so3_exp([0.0, pitch, 0.0]) @ so3_exp([roll, 0.0, 0.0])
    return so3_log(R)


@dataclass(frozen=True)
class StepRecord:
    """Commanded versus executed motion of one step, in the heading frame at the step's start.

    Attributes
    ----------
    commanded : ndarray, shape (3,)
        ``(u_x (m), u_y (m), u_yaw (rad))``.
    executed : ndarray, shape (3,)
        Actual ``(forward, left, yaw change)`` from the start pose to the pose at the step time.
    overshoot : ndarray, shape (3,)
        Largest excursion past the target along the commanded direction during the step
        (m, m, rad; 0 without one).
    """

    commanded: Array
    executed: Array
    overshoot: Array = field(default_factory=lambda: np.zeros(3))


@dataclass
class TopDownReceiver:
    """The receiver in its own pymunk space; its pose at the step time is the truth.

    Parameters
    ----------
    params : ReceiverParams
    """

    params: ReceiverParams = field(default_factory=ReceiverParams)
    space: pymunk.Space = field(init=False, repr=False)
    body: pymunk.Body = field(init=False, repr=False)
    height: float = field(init=False, default=0.0)
    pitch: float = field(init=False, default=0.0)
    roll: float = field(init=False, default=0.0)
    disturbance: list[float] = field(init=False, repr=False)
    integral: list[float] = field(init=False, repr=False)
    applied: list[float] = field(init=False, repr=False)
    odometry_error: list[float] = field(init=False, repr=False)
    scale: tuple[float, float] = field(init=False, default=(1.0, 1.0))
    observed: Array = field(init=False, repr=False)
    rate: Array = field(init=False, repr=False)

    def reset(self, start: ArrayLike, rng: np.random.Generator) -> None:
        """Place the receiver at rest at ``start = (omega, t)`` (6,) (rad, m).

        The start's roll and pitch become the trim tilt and its height the held altitude; the
        disturbances start from their stationary law, the odometry from zero error with this
        episode's scale errors (position, yaw).
        """
        p = self.params
        start = np.asarray(start, dtype=float)
        yaw, self.pitch, self.roll = ypr_from_rotvec(start[0:3])
        self.height = float(start[5])
        self.space = pymunk.Space()
        self.body = pymunk.Body(p.mass, p.inertia)
        self.body.position = (float(start[3]), float(start[4]))
        self.body.angle = yaw
        self.space.add(self.body)
        sd = np.array([p.force_sd, p.force_sd, p.torque_sd])
        self.disturbance = (rng.standard_normal(3) * sd).tolist() if np.any(sd > 0) else [0.0, 0.0, 0.0]
        self.integral = [0.0, 0.0, 0.0]
        self.applied = [0.0, 0.0, 0.0]
        self.odometry_error = [0.0, 0.0, 0.0]
        if p.odometry_scale_sd > 0:
            sc = 1.0 + rng.normal(0.0, p.odometry_scale_sd, size=2)
            self.scale = (float(sc[0]), float(sc[1]))
        else:
            self.scale = (1.0, 1.0)
        self.observed = start.copy()
        self.rate = np.zeros(3)

    @property
    def yaw(self) -> float:
        """Current yaw (rad, counter-clockwise from the trajectory frame's x seen from above)."""
        return float(self.body.angle)

    def pose(self) -> Array:
        """The pose at the last observation, ``(omega, t)`` (6,) (rad, m)."""
        return self.observed.copy()

    def velocity(self) -> Array:
        """Velocity at the last observation (m/s), trajectory frame, shape (3,)."""
        v = self.body.velocity
        return np.array([v.x, v.y, 0.0])

    def hold(self, rng: np.random.Generator, duration: float | None = None) -> None:
        """Hold the current pose for ``duration`` (s, a step by default), then take the pose."""
        self._run(np.zeros(3), rng, duration)

    def execute(self, u: ArrayLike, rng: np.random.Generator) -> StepRecord:
        """Execute one command ``u = (u_rot, u_trans)`` (6,) (rad, m, body axes) over one step.

        Raises
        ------
        ValueError
            ``u`` has a roll, pitch or vertical component (the body cannot execute them).
        """
        u = np.asarray(u, dtype=float)
        if u.shape != (6,) or not np.all(np.isfinite(u)):
            raise ValueError(f"u: expected 6 finite numbers, got {u.tolist()!r}")
        if np.max(np.abs(u[[0, 1, 5]])) > PLANAR_CONTROL_TOL:
            raise ValueError(f"u: the top-down receiver executes only (u_x, u_y, yaw); got {u.tolist()}")
        x0, y0, yaw0 = self.body.position.x, self.body.position.y, self.yaw
        cmd = np.array([u[3], u[4], u[2]])
        overshoot = self._run(cmd, rng, None)
        c, s = math.cos(yaw0), math.sin(yaw0)
        dx, dy = self.body.position.x - x0, self.body.position.y - y0
        executed = np.array([c * dx + s * dy, -s * dx + c * dy, self.yaw - yaw0])
        return StepRecord(cmd, executed, overshoot)

    def _run(self, cmd: Array, rng: np.random.Generator, duration: float | None) -> Array:
        """Track ``cmd = (forward, left, yaw)`` from the estimated pose for one step, then observe.

        Returns the overshoot past the target along the command (3,) (m, m, rad), true frame.
        """
        p = self.params
        duration = p.step_time if duration is None else duration
        body = self.body
        e = self.odometry_error
        # the robot's own estimate of its pose, and the target it sets from it
        x0, y0, yaw0 = body.position.x + e[0], body.position.y + e[1], float(body.angle) + e[2]
        c, s = math.cos(yaw0), math.sin(yaw0)
        target = np.array([x0 + c * cmd[0] - s * cmd[1], y0 + s * cmd[0] + c * cmd[1], yaw0 + cmd[2]])
        ref = PiecewiseMinJerk([np.array([x0, y0, yaw0]), target], min(p.move_time, duration))
        n_sub = int(round(duration / p.dt))
        R_pos, R_vel, R_acc = ref.sample(np.arange(n_sub) * p.dt)
        rows = np.concatenate([R_pos, R_vel, R_acc], axis=1).tolist()
        sd = (p.force_sd, p.force_sd, p.torque_sd)
        disturbed = any(v > 0 for v in sd)
        xi = rng.standard_normal((n_sub, 3)) if disturbed else None
        walk = (p.odometry_walk, p.odometry_walk, math.radians(p.odometry_yaw_walk_deg))
        drifting = any(v > 0 for v in walk)
        eta = rng.standard_normal((n_sub, 3)) * (np.array(walk) * math.sqrt(p.dt)) if drifting else None
        decay = math.exp(-p.dt / p.disturbance_tau)
        kick = math.sqrt(1.0 - decay * decay)
        lag_f = 1.0 - math.exp(-p.dt / p.force_lag) if p.force_lag > 0 else 1.0
        lag_t = 1.0 - math.exp(-p.dt / p.torque_lag) if p.torque_lag > 0 else 1.0
        d, it, ap = self.disturbance, self.integral, self.applied
        m, lim = p.mass, p.integral_limit
        sc_pos, sc_yaw = self.scale
        # overshoot bookkeeping along the commanded direction (true frame, from the true start)
        tx0, ty0, tyaw0 = body.position.x, body.position.y, float(body.angle)
        dirn = np.array([c * cmd[0] - s * cmd[1], s * cmd[0] + c * cmd[1]])
        dist = float(np.hypot(*dirn))
        unit = dirn / dist if dist > 0 else np.zeros(2)
        peak = np.zeros(3)
        for i in range(n_sub):
            rx, ry, rpsi, vx, vy, vpsi, ax, ay, apsi = rows[i]
            pos, vel = body.position, body.velocity
            ex, ey, epsi = rx - (pos.x + e[0]), ry - (pos.y + e[1]), rpsi - (body.angle + e[2])
            it[0] = min(max(it[0] + ex * p.dt, -lim), lim)
            it[1] = min(max(it[1] + ey * p.dt, -lim), lim)
            it[2] = min(max(it[2] + epsi * p.dt, -lim), lim)
            fx = m * (ax + p.pos_kp * ex + p.pos_kd * (vx - vel.x) + p.pos_ki * it[0]) + p.drag * vx
            fy = m * (ay + p.pos_kp * ey + p.pos_kd * (vy - vel.y) + p.pos_ki * it[1]) + p.drag * vy
            norm = math.hypot(fx, fy)
            if norm > p.max_force:
                fx, fy = fx * p.max_force / norm, fy * p.max_force / norm
            tq = p.inertia * (apsi + p.yaw_kp * epsi + p.yaw_kd * (vpsi - body.angular_velocity) + p.yaw_ki * it[2])
            tq = min(max(tq + p.angular_drag * vpsi, -p.max_torque), p.max_torque)
            ap[0] += lag_f * (fx - ap[0])
            ap[1] += lag_f * (fy - ap[1])
            ap[2] += lag_t * (tq - ap[2])
            body.apply_force_at_world_point((ap[0] - p.drag * vel.x + d[0], ap[1] - p.drag * vel.y + d[1]), pos)
            body.torque = body.torque + ap[2] - p.angular_drag * body.angular_velocity + d[2]
            self.space.step(p.dt)
            if disturbed:
                for j in range(3):
                    d[j] = d[j] * decay + sd[j] * kick * xi[i, j]
            if drifting or sc_pos != 1.0 or sc_yaw != 1.0:
                # odometry: random walk plus a scale error on what was travelled in this period
                v, w = body.velocity, body.angular_velocity
                e[0] += (sc_pos - 1.0) * v.x * p.dt + (eta[i, 0] if drifting else 0.0)
                e[1] += (sc_pos - 1.0) * v.y * p.dt + (eta[i, 1] if drifting else 0.0)
                e[2] += (sc_yaw - 1.0) * w * p.dt + (eta[i, 2] if drifting else 0.0)
            q = body.position
            along = (q.x - tx0) * unit[0] + (q.y - ty0) * unit[1] - dist
            peak[0] = max(peak[0], along) if dist > 0 else 0.0
            turn = (body.angle - tyaw0 - cmd[2]) * (1.0 if cmd[2] >= 0 else -1.0)
            peak[2] = max(peak[2], turn) if cmd[2] != 0 else 0.0
        self._observe(rng)
        return np.array([peak[0], 0.0, peak[2]])

    def _observe(self, rng: np.random.Generator) -> None:
        """Draw the altitude and tilt residuals and store the pose and rates at this observation time."""
        p = self.params
        dz = rng.normal(0.0, p.altitude_sd) if p.altitude_sd > 0 else 0.0
        wobble = np.radians(rng.normal(0.0, p.tilt_wobble_sd_deg, size=2)) if p.tilt_wobble_sd_deg > 0 else (0, 0)
        # the tilt that makes the applied horizontal force, in the heading frame
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        f_fwd = c * self.applied[0] + s * self.applied[1]
        f_left = -s * self.applied[0] + c * self.applied[1]
        pitch = self.pitch + math.atan2(f_fwd, self.params.mass * GRAVITY) + float(wobble[0])
        roll = self.roll - math.atan2(f_left, self.params.mass * GRAVITY) + float(wobble[1])
        omega = rotvec_from_ypr(self.yaw, pitch, roll)
        t = np.array([self.body.position.x, self.body.position.y, self.height + dz])
        self.observed = np.concatenate([omega, t])
        self.rate = np.array([0.0, 0.0, float(self.body.angular_velocity)])
