"""The one place where world names (``--world model|physics``) are resolved.

``model`` is :class:`~fg_motioncomm.experiment.world.ModelWorld` (the filter's own equations);
``physics`` is :class:`sim.world.PhysicsWorld` (pymunk robots, a rendered camera and OpenCV
detection, ``docs/sim.md``). ``sim`` is imported only when the physics world is asked for, so
the library's models, estimators and planners never import it and the CLI starts fast.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.codebook import Codebook
from fg_motioncomm.errors import InputError
from fg_motioncomm.experiment.world import ModelWorld, World
from fg_motioncomm.geometry import Array
from fg_motioncomm.models import Camera, paper_camera
from fg_motioncomm.scenario import paper_Q, paper_R

#: World names accepted by :func:`make_world` (and ``--world``).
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
    raise InputError(f"--world: unknown world {name!r} (choose from {', '.join(WORLDS)})")


def make_world(
    name: str,
    codebook: Codebook,
    true_class_index: int,
    camera: Camera | None = None,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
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
        Process noise: sampled by the model world, only declared by the physics world. The
        paper's by default.
    R : array-like, shape (2, 2), optional
        Observation noise (px^2): sampled by the model world, only declared by the physics
        world. :func:`default_R` of the world by default.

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
        raise InputError(f"--world: unknown world {name!r} (choose from {', '.join(WORLDS)})")
    if not 0 <= int(true_class_index) < codebook.M:
        raise InputError(f"class index {true_class_index} is not in 0..{codebook.M - 1} of codebook {codebook.name!r}")
    camera = paper_camera() if camera is None else camera
    Q = paper_Q() if Q is None else np.asarray(Q, dtype=float)
    R = default_R(name) if R is None else np.asarray(R, dtype=float)
    waypoints = np.asarray(codebook.waypoints)
    if name == "model":
        return ModelWorld(waypoints, int(true_class_index), camera=camera, Q=Q, R=R)
    from sim.world import PhysicsWorld

    try:
        return PhysicsWorld(waypoints, int(true_class_index), camera=camera, Q=Q, R=R)
    except ValueError as err:
        cls = codebook.class_names[int(true_class_index)]
        raise InputError(f"--world physics: codebook {codebook.name!r}, class {cls!r}: {err}") from None
