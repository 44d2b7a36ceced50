"""The physics world (``--world physics``): pymunk robots, a rendered camera, OpenCV detection.

Implements the :class:`fg_motioncomm.running.world.World` protocol with a world that is
*not* the filter's model, so that estimators and planners face real model mismatch:

* the sender (:mod:`sim.sender`) is a planar quadrotor flying the true class's waypoints, one
  segment per 7 s step, its deviations coming from its dynamics and the wind;
* the receiver (:mod:`sim.receiver`) is a top-down rigid body executing each command through a
  controller under disturbances, its altitude and tilt held with small noise;
* the observation is what :func:`sim.detect.detect` finds in the frame rendered
  (:mod:`sim.camera`) from the receiver's true camera pose, or ``None``.

Time line of an episode (``CONVENTIONS.md``): :meth:`PhysicsWorld.reset` draws the true start
(:func:`ambiguous_start`: the paper's ambiguous viewpoints, see :class:`StartParams`) and a
scene (:class:`sim.camera.Scene`: background, clutter, occluders, lighting), then the
receiver holds its start pose while the sender hovers at ``w[0]`` (observation 0) and flies
``w[0] -> w[1] -> ... -> w[n]`` (observations 1..n, one per 7 s), then flies back to ``w[0]``
unobserved: the episode starts (``k = 0``) with the sender at ``w[0]``. Step ``k`` then moves
the receiver by ``u_k`` while the sender flies ``w[j(k)] -> w[j(k+1)]`` (through ``w[0]`` from
``w[n]`` to ``w[1]``); the frame is taken at the end of the step. Every random draw comes from
the generator passed to ``reset``/``step``, and pymunk is deterministic, so the same seed
reproduces a world exactly.

The physics world adds no Gaussian noise to the observations or the states: ``Q`` and ``R`` are
only what it declares to the estimator (written into the episode log). Its defaults
:data:`PHYSICS_R` and :data:`PHYSICS_Q` are measured: ``examples/detection_study.py`` and
``examples/consistency_study.py`` (``docs/sim.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array, so3_exp, so3_log
from fg_motioncomm.models import Camera, message_via, paper_camera, waypoint_index
from fg_motioncomm.scenario import (
    START_DISTANCE,
    START_DISTANCE_SD,
    START_HEIGHT_SD,
    START_TILT_SD_DEG,
    START_YAW_SD_DEG,
)
from sim.camera import Frame, FrameRenderer, Motion, RenderParams, Scene
from sim.detect import DetectorParams, detect
from sim.receiver import ReceiverParams, StepRecord, TopDownReceiver
from sim.sender import PlanarQuadrotor, SegmentRecord, SenderParams, TrajectoryPlane, WindParams

#: Default observation noise the physics world declares (px^2), from the detection study
#: (``docs/sim.md``): detection error per axis over the scenario's observable frames.
PHYSICS_R = np.diag([0.55, 0.1])
#: Default process noise the physics world declares, shape (9, 9) (rad^2, m^2): per component the
#: mean square process error of the steps the planners take (mcts, greedy, random, stay, 60
#: episodes each of the 2026-12-15 physics run, ``docs/sim.md``), the largest of the four policies,
#: rounded up to two digits. The first measurement (``examples/consistency_study.py --paper-q``,
#: the keep-in-view policy's small steps: receiver translation 2.1e-3) was 1.3-1.7 x too small for
#: the planners' 1 m steps (receiver NEES 7.4 for 6 dof under MCTS). Against the paper's Q: roll
#: and pitch alike (the hover tilt in wind), yaw 11x and receiver translation 14x smaller, sender
#: 2x larger.
PHYSICS_Q = np.diag([1.2e-3, 1.2e-3, 9.0e-4, 3.7e-3, 3.7e-3, 2.7e-3, 2.3e-4, 2.1e-3, 2.3e-3])
#: How the receiver moves while it holds during the stationary execution, ``(walk, jitter)``, shape
#: (2, 6, 6) (rad^2, m^2; ``noise.Q_hold`` of the log): yaw and horizontal position drift as a
#: random walk per period (odometry drift), roll, pitch and height are an independent error at each
#: capture (hover tilt in wind, altitude hold). Measured by ``examples/hold_study.py`` over 60
#: stationary executions (the pose at each view against the pose at ``k = 0``), rounded up to two
#: digits (``docs/sim.md``).
PHYSICS_Q_HOLD = np.stack([
    np.diag([0.0, 0.0, 6.2e-4, 1.3e-3, 1.9e-3, 0.0]),
    np.diag([5.4e-4, 5.5e-4, 0.0, 4.6e-4, 0.0, 8.9e-4]),
])  # fmt: skip


@dataclass(frozen=True)
class StartParams:
    """Where the physics world's receiver starts: spread over the codebook's ambiguous viewpoints.

    The paper starts the receiver where "different trajectory classes and priors" explain the
    stationary execution, 4.2 m from the trajectory. For the ``paper`` codebook, ``wide`` seen
    from 53 deg off the plane's normal looks like ``narrow`` seen head-on (its docstring), so the
    bearing from the plane's normal (the trajectory frame's -x axis) is drawn with a random sign
    and a magnitude uniform in ``bearing_deg``, centred on 53 deg. The other draws are the model
    world's (``fg_motioncomm.scenario.perturbed_start``).

    Parameters
    ----------
    bearing_deg : tuple of float
        Range of ``|beta|`` (deg), the bearing around the waypoints' centroid from its -x axis.
    distance, distance_sd : float
        Distance to the centroid (m): mean and Gaussian sd.
    height_sd : float
        Height about the centroid's (m), Gaussian sd.
    yaw_sd_deg : float
        Yaw error about facing the centroid (deg), Gaussian sd.
    tilt_sd_deg : float
        Roll and pitch (deg), Gaussian sd each.
    """

    bearing_deg: tuple[float, float] = (38.0, 68.0)
    distance: float = START_DISTANCE
    distance_sd: float = START_DISTANCE_SD
    height_sd: float = START_HEIGHT_SD
    yaw_sd_deg: float = START_YAW_SD_DEG
    tilt_sd_deg: float = START_TILT_SD_DEG

    def __post_init__(self) -> None:
        lo, hi = self.bearing_deg
        if not 0.0 <= lo <= hi < 90.0:
            raise ValueError(f"StartParams.bearing_deg: expected 0 <= low <= high < 90, got {self.bearing_deg}")

    @classmethod
    def model_world(cls) -> StartParams:
        """The model world's start region (``|beta| <= 30 deg``, ``scenario.START_BEARING_MAX_DEG``)."""
        return cls(bearing_deg=(0.0, 30.0))


def ambiguous_start(waypoints: ArrayLike, rng: np.random.Generator, params: StartParams | None = None) -> Array:
    """Draw the physics world's true start pose ``(omega, t)`` (6,) (rad, m), see :class:`StartParams`.

    The receiver stands at bearing ``beta = sign * U(bearing_deg)`` around the waypoints'
    centroid (``sign`` +-1 with equal odds), at ``distance + N(0, distance_sd^2)`` m, height
    ``centroid + N(0, height_sd^2)``, facing the centroid up to ``N(0, yaw_sd^2)``, with roll and
    pitch ``N(0, tilt_sd^2)`` (``Rz(yaw) Ry(pitch) Rx(roll)``).

    Parameters
    ----------
    waypoints : array-like, shape (M, n + 1, 3)
    rng : numpy.random.Generator
    params : StartParams, optional
    """
    p = StartParams() if params is None else params
    c = np.asarray(waypoints, dtype=float).reshape(-1, 3).mean(axis=0)
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    beta = sign * math.radians(rng.uniform(*p.bearing_deg))
    dist = p.distance + rng.normal(0.0, p.distance_sd)
    t = c + np.array([-dist * math.cos(beta), -dist * math.sin(beta), rng.normal(0.0, p.height_sd)])
    yaw = beta + math.radians(rng.normal(0.0, p.yaw_sd_deg))
    roll, pitch = np.radians(rng.normal(0.0, p.tilt_sd_deg, size=2))
    R = so3_exp([0.0, 0.0, yaw]) @ so3_exp([0.0, pitch, 0.0]) @ so3_exp([roll, 0.0, 0.0])
    return np.concatenate([so3_log(R), t])


def segment_via(waypoints: Array, k: int) -> list[Array]:
    """Via points of the sender's segment in step ``k``: ``[w[j(k)], (w[0],) w[j(k+1)]]``.

    The repeated execution's segment ``w[n] -> w[1]`` passes through ``w[0]`` (Sec. II-D).

    Parameters
    ----------
    waypoints : ndarray, shape (n + 1, 3)
        The flown class's waypoints (m).
    k : int
        Step index, ``k >= 0``.
    """
    n = waypoints.shape[0] - 1
    j, j_next = waypoint_index(k, n), waypoint_index(k + 1, n)
    if j == n and j_next == 1 and n > 1:
        return [waypoints[n], waypoints[0], waypoints[1]]
    return [waypoints[j], waypoints[j_next]]


@dataclass(eq=False)
class PhysicsWorld:
    """Physical sender and receiver, a rendered camera and OpenCV detection (``--world physics``).

    Parameters
    ----------
    waypoints : array-like, shape (M, n + 1, 3)
        Codebook waypoints (m); the flown class's must lie in one vertical plane.
    true_class : int
        Index of the class the sender flies.
    camera : Camera
        The receiver's camera (the paper's by default); frames are rendered with it.
    Q : ndarray, shape (9, 9)
        Process noise the world declares to the estimator (the paper's by default); the
        dynamics do not use it.
    R : ndarray, shape (2, 2)
        Observation noise the world declares (px^2), :data:`PHYSICS_R` by default; no noise
        is added from it.
    Q_hold : ndarray, shape (2, 6, 6), or None
        The receiver's motion while it holds in the stationary execution that the world declares
        (``(walk, jitter)``, :data:`PHYSICS_Q_HOLD` by default); the robot does not use it.
    sender, wind, receiver, render, detector : parameter records
        See :class:`~sim.sender.SenderParams`, :class:`~sim.sender.WindParams`,
        :class:`~sim.receiver.ReceiverParams`, :class:`~sim.camera.RenderParams`,
        :class:`~sim.detect.DetectorParams`.
    start : array-like, shape (6,), optional
        True start pose ``(omega, t)``; drawn with :func:`ambiguous_start` if omitted.
    start_params : StartParams
        The start distribution when ``start`` is omitted.
    message : tuple of int, optional
        A symbol stream: the class index of each symbol (the first is ``true_class``, flown in the
        stationary execution); step ``k`` flies :func:`fg_motioncomm.models.message_via`'s segment
        in the vertical plane of all the message's classes. ``None``: ``true_class`` repeated.
    steps_per_symbol : int
        ``R n``, steps per symbol of ``message`` (unused without one).
    keep_frames : bool
        Keep every rendered :class:`~sim.camera.Frame` in :attr:`frames` (memory: 0.9 MB each);
        the last one is always in :attr:`last_frame`.

    Attributes
    ----------
    k : int
        Steps taken since :meth:`reset`.
    last_frame : Frame or None
    frames : list of Frame
    segments : list of SegmentRecord
        The sender's segments of the episode's steps.
    executed : list of StepRecord
        The receiver's commanded and executed motion per step.

    Examples
    --------
    >>> import numpy as np
    >>> from fg_motioncomm.formats.codebook import load_codebook
    >>> cb = load_codebook("paper")
    >>> world = PhysicsWorld(cb.waypoints, cb.index("wide"))
    >>> rng = np.random.default_rng(0)
    >>> len(world.reset(rng))
    6
    >>> z = world.step([0, 0, 0, 0, 0.5, 0], rng)  # half a metre to the left
    """

    waypoints: ArrayLike
    true_class: int
    camera: Camera = field(default_factory=paper_camera)
    Q: Array = field(default_factory=lambda: PHYSICS_Q.copy())
    R: Array = field(default_factory=lambda: PHYSICS_R.copy())
    Q_hold: Array | None = field(default_factory=lambda: PHYSICS_Q_HOLD.copy())
    sender: SenderParams = field(default_factory=SenderParams)
    wind: WindParams = field(default_factory=WindParams)
    receiver: ReceiverParams = field(default_factory=ReceiverParams)
    render: RenderParams = field(default_factory=RenderParams)
    detector: DetectorParams = field(default_factory=DetectorParams)
    start: ArrayLike | None = None
    start_params: StartParams = field(default_factory=StartParams)
    message: tuple[int, ...] | None = None
    steps_per_symbol: int = 0
    keep_frames: bool = False
    k: int = field(init=False, default=0)
    last_frame: Frame | None = field(init=False, default=None)
    frames: list[Frame] = field(init=False, default_factory=list)
    segments: list[SegmentRecord] = field(init=False, default_factory=list)
    executed: list[StepRecord] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        w = np.array(self.waypoints, dtype=float)
        if w.ndim != 3 or w.shape[2] != 3 or w.shape[1] < 2:
            raise ValueError(f"waypoints: expected shape (M, n + 1, 3), got {w.shape}")
        if not 0 <= int(self.true_class) < w.shape[0]:
            raise ValueError(f"true_class: {self.true_class} is not in 0..{w.shape[0] - 1}")
        w.setflags(write=False)
        self.waypoints = w
        self.true_class = int(self.true_class)
        self.Q = np.array(self.Q, dtype=float)
        self.R = np.array(self.R, dtype=float)
        self._w = w[self.true_class]
        flown = self._w if self.message is None else w[sorted(set(self.message))]
        self._plane = TrajectoryPlane.from_points(flown)
        self._quad = PlanarQuadrotor(self._plane, self.sender, self.wind)
        self._robot = TopDownReceiver(self.receiver)
        self._renderer: FrameRenderer | None = None

    def reset(self, rng: np.random.Generator) -> list[Array | None]:
        """Start an episode; return the ``n + 1`` observations of the stationary first execution.

        Draws, in this order, the start pose, the scene, the robots' initial disturbance
        states, then the first execution's dynamics and frames.
        """
        w = self._w
        if self.start is None:
            r0 = ambiguous_start(self.waypoints, rng, self.start_params)
        else:
            r0 = np.asarray(self.start, dtype=float)
        centroid = self.waypoints.reshape(-1, 3).mean(axis=0)
        scene = Scene.generate(rng, self.render, centroid)
        self._renderer = FrameRenderer(self.camera, scene, self.render)
        self._robot.reset(r0, rng)
        self._quad.reset(w[0], rng)
        self.frames, self.segments, self.executed = [], [], []
        self.last_frame = None
        obs = [self._observe(rng)]
        for j in range(1, w.shape[0]):
            self._quad.fly([w[j - 1], w[j]], rng)
            self._robot.hold(rng)
            obs.append(self._observe(rng))
        self._quad.fly([w[-1], w[0]], rng)  # back to w[0], unobserved: the episode starts there
        self._robot.hold(rng)
        self.k = 0
        return obs

    def step(self, u: ArrayLike, rng: np.random.Generator) -> Array | None:
        """Apply ``u`` (6,) during one 7 s step while the sender flies its segment; then observe.

        Raises
        ------
        ValueError
            ``u`` has a roll, pitch or vertical component, or :meth:`reset` was not called.
        """
        if self._renderer is None:
            raise ValueError("PhysicsWorld.step: call reset(rng) first")
        if self.message is None:
            via = segment_via(self._w, self.k)
        else:
            via = message_via(self.waypoints, self.message, self.steps_per_symbol, self.k)
        self.segments.append(self._quad.fly(via, rng))
        self.executed.append(self._robot.execute(u, rng))
        self.k += 1
        return self._observe(rng)

    def hold(self, rng: np.random.Generator) -> Array | None:
        """The receiver holds its pose for one step while the sender flies its segment; then observe.

        The robot tracks a zero command, as for ``step(0)``: what changes is only what the
        decoder is told, the hover's noise (``PHYSICS_Q_HOLD``) instead of the moving ``Q``.
        """
        return self.step(np.zeros(6), rng)

    def true_state(self) -> Array:
        """The true joint state ``(omega, t, x)`` at the last observation time, shape (9,)."""
        return np.concatenate([self._robot.pose(), self._quad.position])

    def _observe(self, rng: np.random.Generator) -> Array | None:
        """Render the frame of the true state (with the robots' motion) and detect the sender in it.

        A detection outside ``[0, W) x [0, H)`` is returned as ``None``: no pixel outside the
        image reaches an estimator.
        """
        assert self._renderer is not None
        robot, quad = self._robot, self._quad
        motion = Motion(robot.rate, robot.velocity(), quad.velocity, quad.tilt_rotvec)
        frame = self._renderer.render(self.true_state(), rng, motion)
        self.last_frame = frame
        if self.keep_frames:
            self.frames.append(frame)
        z = detect(frame.image, self.detector)
        if z is None or not bool(self.camera.inside(z, 1.0)):
            return None
        return z
