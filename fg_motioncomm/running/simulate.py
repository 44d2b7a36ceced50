"""Episode generation: run a world with a simple keep-in-view receiver and record a log.

``fgmc simulate`` uses this to write ``fgmc-episode/1`` logs with ``init_observations`` and
``truth``; the planners of Sec. V replace the simple policy in closed-loop runs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.formats.episode import EpisodeLog
from fg_motioncomm.geometry import Array
from fg_motioncomm.models import Camera, paper_camera
from fg_motioncomm.running.closed_loop import episode_header
from fg_motioncomm.running.model_world import ModelWorld
from fg_motioncomm.running.world import World
from fg_motioncomm.scenario import YAW_STEPS_DEG, paper_Q, paper_R


@dataclass(frozen=True)
class KeepInViewPolicy:
    """Yaw towards the last detection, step sideways at random (for parallax).

    Parameters
    ----------
    camera : Camera
        Gives the pixel -> bearing conversion.
    yaw_steps_deg : tuple of float
        Allowed yaw steps (deg); the one closest to the detection's bearing is taken.
    lateral_steps : tuple of float
        Lateral steps (m) drawn uniformly each step.
    """

    camera: Camera = field(default_factory=paper_camera)
    yaw_steps_deg: tuple[float, ...] = YAW_STEPS_DEG
    lateral_steps: tuple[float, ...] = (-0.5, 0.0, 0.5)

    def __call__(self, last_z: Array | None, last_yaw: float, rng: np.random.Generator) -> Array:
        """Control ``u`` (6,) given the last observation (or ``None``) and the last yaw (rad).

        Without a detection the receiver keeps turning the way it last turned, so that a
        sender that left the image is searched for where it was last seen.
        """
        if last_z is None:
            bearing = math.copysign(math.radians(25.0), last_yaw) if last_yaw != 0.0 else 0.0
        else:
            bearing = -math.atan2(last_z[0] - self.camera.K[0, 2], self.camera.K[0, 0])
        yaws = np.radians(self.yaw_steps_deg)
        yaw = float(yaws[np.argmin(np.abs(yaws - bearing))])
        u_y = float(self.lateral_steps[rng.integers(len(self.lateral_steps))])
        return np.array([0.0, 0.0, yaw, 0.0, u_y, 0.0])


def simulate_episode(
    codebook: Codebook,
    true_class: str,
    steps: int,
    rng: np.random.Generator,
    world: World | None = None,
    camera: Camera | None = None,
    Q: Array | None = None,
    R: Array | None = None,
    on_step: Callable[[int], None] | None = None,
) -> EpisodeLog:
    """Record one episode of ``steps`` steps after the stationary initial execution.

    Parameters
    ----------
    codebook : Codebook
    true_class : str
        The class the sender flies; must be in the codebook.
    steps : int
        Number of steps ``K >= 1`` after initialisation (30 = 6 executions for n = 5).
    rng : numpy.random.Generator
        Every random draw of the episode (start, noise, policy) comes from it.
    world : World, optional
        Defaults to a :class:`ModelWorld` with the given camera and noise.
    camera, Q, R : optional
        The paper's camera, ``Q`` and ``R`` (Table I) by default; written into the log.
    on_step : callable, optional
        Called with the number of steps done after each step (progress output).

    Returns
    -------
    EpisodeLog
        Without ``prior`` (the estimator initialises from ``init_observations``), with ``truth``.
    """
    if steps < 1:
        raise InputError(f"steps: must be at least 1, got {steps}")
    m = codebook.index(true_class)
    camera = paper_camera() if camera is None else camera
    Q = paper_Q() if Q is None else np.asarray(Q, dtype=float)
    R = paper_R() if R is None else np.asarray(R, dtype=float)
    if world is None:
        world = ModelWorld(np.asarray(codebook.waypoints), m, camera=camera, Q=Q, R=R)
    init_obs = world.reset(rng)
    policy = KeepInViewPolicy(camera=world.camera)
    states = [world.true_state()]
    controls: list[Array] = []
    observations: list[Array | None] = []
    seen = [z for z in init_obs if z is not None]
    last_z = seen[-1] if seen else None
    last_yaw = 0.0
    for k in range(steps):
        u = policy(last_z, last_yaw, rng)
        z = world.step(u, rng)
        controls.append(u)
        observations.append(z)
        states.append(world.true_state())
        last_yaw = float(u[2])
        last_z = z
        if on_step is not None:
            on_step(k + 1)
    return dataclasses.replace(
        episode_header(codebook, world, Q, R, init_obs),
        controls=np.array(controls),
        observations=tuple(observations),
        truth_class=true_class,
        truth_states=np.array(states),
    )
