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
(``fg_motioncomm.scenario.perturbed_start``, as the model world does) and a background, then the
receiver holds its start pose while the sender hovers at ``w[0]`` (observation 0) and flies
``w[0] -> w[1] -> ... -> w[n]`` (observations 1..n, one per 7 s), then flies back to ``w[0]``
unobserved: the episode starts (``k = 0``) with the sender at ``w[0]``. Step ``k`` then moves
the receiver by ``u_k`` while the sender flies ``w[j(k)] -> w[j(k+1)]`` (through ``w[0]`` from
``w[n]`` to ``w[1]``); the frame is taken at the end of the step. Every random draw comes from
the generator passed to ``reset``/``step``, and pymunk is deterministic, so the same seed
reproduces a world exactly.

The physics world adds no Gaussian noise to the observations: ``R`` is only what it declares to
the estimator (written into the episode log). Its default :data:`PHYSICS_R` comes from the
detection study ``examples/detection_study.py`` (``docs/sim.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array
from fg_motioncomm.models import Camera, message_via, paper_camera, waypoint_index
from fg_motioncomm.scenario import paper_Q, perturbed_start
from sim.camera import Background, Frame, FrameRenderer, RenderParams
from sim.detect import DetectorParams, detect
from sim.receiver import ReceiverParams, StepRecord, TopDownReceiver
from sim.sender import PlanarQuadrotor, SegmentRecord, SenderParams, TrajectoryPlane, WindParams

#: Default observation noise the physics world declares (px^2), from the detection study
#: (``docs/sim.md``): detection error per axis over the scenario's observable frames.
PHYSICS_R = np.diag([0.02, 0.02])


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
    sender, wind, receiver, render, detector : parameter records
        See :class:`~sim.sender.SenderParams`, :class:`~sim.sender.WindParams`,
        :class:`~sim.receiver.ReceiverParams`, :class:`~sim.camera.RenderParams`,
        :class:`~sim.detect.DetectorParams`.
    start : array-like, shape (6,), optional
        True start pose ``(omega, t)``; drawn with ``perturbed_start`` if omitted.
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
    Q: Array = field(default_factory=paper_Q)
    R: Array = field(default_factory=lambda: PHYSICS_R.copy())
    sender: SenderParams = field(default_factory=SenderParams)
    wind: WindParams = field(default_factory=WindParams)
    receiver: ReceiverParams = field(default_factory=ReceiverParams)
    render: RenderParams = field(default_factory=RenderParams)
    detector: DetectorParams = field(default_factory=DetectorParams)
    start: ArrayLike | None = None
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

        Draws, in this order, the start pose, the background, the robots' initial disturbance
        states, then the first execution's dynamics and frames.
        """
        w = self._w
        r0 = perturbed_start(self.waypoints, rng) if self.start is None else np.asarray(self.start, dtype=float)
        background = Background.generate(rng, self.render.panorama_size)
        self._renderer = FrameRenderer(self.camera, background, self.render)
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

    def true_state(self) -> Array:
        """The true joint state ``(omega, t, x)`` at the last observation time, shape (9,)."""
        return np.concatenate([self._robot.pose(), self._quad.position])

    def _observe(self, rng: np.random.Generator) -> Array | None:
        """Render the frame of the true state and detect the sender in it."""
        assert self._renderer is not None
        frame = self._renderer.render(self.true_state(), rng)
        self.last_frame = frame
        if self.keep_frames:
            self.frames.append(frame)
        return detect(frame.image, self.detector)
