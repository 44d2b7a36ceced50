"""Worlds an episode runs in: the :class:`World` protocol, and the one place where world names are resolved.

``model`` is :class:`~fg_motioncomm.running.model_world.ModelWorld` (the filter's own equations);
``physics`` is :class:`sim.world.PhysicsWorld` (pymunk robots, a rendered camera and OpenCV
detection, ``docs/sim.md``). ``sim`` is imported only when the physics world is asked for, so
the library's models, estimators and planners never import it and the CLI starts fast.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.geometry import Array
from fg_motioncomm.models import Camera, paper_camera
from fg_motioncomm.running.model_world import ModelWorld
from fg_motioncomm.scenario import paper_Q, paper_R


class World(Protocol):
    """What an episode needs of a world (the model world here, the physics world in ``sim/``).

    Attributes
    ----------
    camera : Camera
        The receiver's camera (intrinsics, image size, mount).
    Q : ndarray, shape (9, 9)
        Process noise the world declares for ``s = (omega, t, x)`` (rad^2, m^2): what an
        estimator of this world should assume, and what its logs record.
    R : ndarray, shape (2, 2)
        Observation noise the world declares (px^2).
    Q_hold : ndarray, shape (2, 6, 6), or None
        How the receiver moves while it holds in the stationary execution, ``(walk, jitter)``
        (``noise.Q_hold`` of ``fgmc-episode/1``); ``None``: it holds exactly.
    """

    camera: Camera
    Q: Array
    R: Array
    Q_hold: Array | None

    def reset(self, rng: np.random.Generator) -> list[Array | None]:
        """Start an episode; return the ``n + 1`` observations of the stationary first execution."""

    def step(self, u: ArrayLike, rng: np.random.Generator) -> Array | None:
        """Apply control ``u`` (6,) for one step; return the observation taken after it."""

    def hold(self, rng: np.random.Generator) -> Array | None:
        """The receiver holds still for one step (no control, the hover's noise); return the observation."""

    def true_state(self) -> Array:
        """The current true joint state ``(omega, t, x)``, shape (9,)."""


#: World names accepted by :func:`make_world`.
WORLDS = ("model", "physics")


def default_R(name: str) -> Array:
    """Observation noise a world declares by default (px^2), shape (2, 2).

    ``model``: the paper's ``diag(10, 10)`` (Table I). ``physics``: ``sim.world.PHYSICS_R``,
    measured from its detector (``docs/sim.md``).
    """
    if name == "model":
        return paper_R()
    if name == "physics":
        from sim.world import PHYSICS_R

        return PHYSICS_R.copy()
    raise InputError(f"world: unknown world {name!r} (choose from {', '.join(WORLDS)})")


def default_Q(name: str) -> Array:
    """Process noise a world declares by default, shape (9, 9) (rad^2, m^2).

    ``model``: the paper's (Table I). ``physics``: ``sim.world.PHYSICS_Q``, measured from its
    robots (``docs/sim.md``).
    """
    if name == "model":
        return paper_Q()
    if name == "physics":
        from sim.world import PHYSICS_Q

        return PHYSICS_Q.copy()
    raise InputError(f"world: unknown world {name!r} (choose from {', '.join(WORLDS)})")


def make_world(
    name: str,
    codebook: Codebook,
    true_class_index: int,
    camera: Camera | None = None,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    message: tuple[int, ...] | None = None,
    steps_per_symbol: int = 0,
) -> World:
    """Build the named world for a codebook and the class its sender flies.

    Parameters
    ----------
    name : {"model", "physics"}
    codebook : Codebook
    true_class_index : int
        Index of the flown class in ``codebook.class_names``.
    camera : Camera, optional
        The paper's camera by default.
    Q : array-like, shape (9, 9), optional
        Process noise: sampled by the model world, only declared by the physics world.
        :func:`default_Q` of the world by default.
    R : array-like, shape (2, 2), optional
        Observation noise (px^2): sampled by the model world, only declared by the physics
        world. :func:`default_R` of the world by default.
    message : tuple of int, optional
        A symbol stream to fly instead of repeating one class: the class index of each symbol,
        ``message[0] == true_class_index`` (:func:`~fg_motioncomm.models.sender.message_via`).
    steps_per_symbol : int
        ``R n``, steps per symbol of ``message``.

    Returns
    -------
    World
        With attributes ``camera``, ``Q`` and ``R`` (what an episode log should record).

    Raises
    ------
    InputError
        Unknown name, bad class index, or a codebook the physics world cannot fly (its class's
        waypoints are not in one vertical plane).
    """
    if name not in WORLDS:
        raise InputError(f"world: unknown world {name!r} (choose from {', '.join(WORLDS)})")
    if not 0 <= int(true_class_index) < codebook.M:
        raise InputError(f"class index {true_class_index} is not in 0..{codebook.M - 1} of codebook {codebook.name!r}")
    camera = paper_camera() if camera is None else camera
    Q = default_Q(name) if Q is None else np.asarray(Q, dtype=float)
    R = default_R(name) if R is None else np.asarray(R, dtype=float)
    waypoints = np.asarray(codebook.waypoints)
    if message is not None:
        message = tuple(int(c) for c in message)
        if not message or message[0] != int(true_class_index) or not all(0 <= c < codebook.M for c in message):
            raise InputError(f"message: expected class indices in 0..{codebook.M - 1} starting with "
                             f"{true_class_index}, got {list(message)}")  # fmt: skip
        if steps_per_symbol < 1 or steps_per_symbol % codebook.n:
            raise InputError(
                f"steps_per_symbol: expected a positive multiple of n = {codebook.n}, got {steps_per_symbol}"
            )
    flown = {"message": message, "steps_per_symbol": int(steps_per_symbol)}
    if name == "model":
        return ModelWorld(waypoints, int(true_class_index), camera=camera, Q=Q, R=R, **flown)
    from sim.world import PhysicsWorld

    try:
        return PhysicsWorld(waypoints, int(true_class_index), camera=camera, Q=Q, R=R, **flown)
    except ValueError as err:
        cls = codebook.class_names[int(true_class_index)]
        what = f"class {cls!r}" if message is None else "the message's classes"
        raise InputError(f"world: physics: codebook {codebook.name!r}, {what}: {err}") from None
