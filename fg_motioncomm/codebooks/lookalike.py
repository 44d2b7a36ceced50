"""Seeded look-alike codebooks: families of trajectories that are hard to tell apart, for held-out evaluation.

A decoder tuned on the codebooks it is measured on says little about the next codebook. Each
family here draws a fresh instance from a seed, so that an evaluation can be run on codebooks no
setting was chosen on:

``affine``
    A random star-shaped loop in the vertical plane ``x = 0`` through the shared first waypoint
    ``w0 = (0, 0, 1)``, and copies under random affine maps of the plane that keep ``w0`` (a squeeze
    of 0.65-0.9 along a random direction, a shear of up to 0.3): what the loop looks like from a
    viewpoint off its normal, so an oblique receiver cannot tell them apart.
``mirror``
    The loop and copies reflected about its vertical axis (``y -> -y``, so that they run the other
    way round) under a random affine map as above, alternating with plain affine copies. The
    reflection alone would be the loop seen from behind, which no receiver can tell apart; with
    the map it is a loop whose order of turns is the only clue.
``projective``
    The loop and copies under random plane homographies that keep ``w0`` (the affine part as above
    and a perspective term of up to 0.25 per metre): the image of the loop under another viewpoint.
``depth``
    The loop, a squeezed copy, and a copy that leaves the plane: alternating depths of 0.3-0.5 m,
    its in-plane offsets from ``w0`` scaled by ``(4.2 + x) / 4.2`` so that from the nominal start
    it projects almost onto the loop; only parallax tells them apart.
``loop``
    Non-planar loops: the loop and copies whose depth follows a random smooth profile (one or two
    periods, up to 0.5 m), each image-preserving from the nominal start as in ``depth``.

Every instance is checked as ``fgmc codebook check`` checks a file
(:func:`~fg_motioncomm.codebooks.check.check_codebook`); an instance that fails is redrawn from
the same stream. The planar families (``affine``, ``mirror``, ``projective``) lie in ``x = 0``, which the
physics world can fly.
"""

from __future__ import annotations

import math

import numpy as np

from fg_motioncomm.codebooks.check import check_codebook
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.geometry import Array
from fg_motioncomm.randomness import require_rng
from fg_motioncomm.scenario import START_DISTANCE

#: The families :func:`lookalike_codebook` draws from.
FAMILIES = ("affine", "mirror", "projective", "depth", "loop")
#: The shared first waypoint (m): the top of every loop.
W0 = np.array([0.0, 0.0, 1.0])
#: Draws of one instance before the family is given up on (each fails ``check_codebook``).
MAX_DRAWS = 50


def base_loop(rng: np.random.Generator, waypoints: int, radius: float = 0.8) -> Array:
    """A random star-shaped loop in the plane ``x = 0``, clockwise from its top ``W0``, shape (waypoints, 3) (m).

    The angles about the centre ``W0 - (0, 0, radius)`` are evenly spaced with a jitter of a
    quarter step, the radii ``radius (1 + U(-0.25, 0.25))``; the first point is ``W0`` itself.
    """
    step = 2.0 * math.pi / waypoints
    phases = step * np.arange(waypoints) + rng.uniform(-0.25, 0.25, waypoints) * step
    phases[0] = 0.0
    radii = radius * (1.0 + rng.uniform(-0.25, 0.25, waypoints))
    radii[0] = radius
    centre = W0 - np.array([0.0, 0.0, radius])
    return centre + radii[:, None] * np.stack([np.zeros(waypoints), np.sin(phases), np.cos(phases)], axis=1)


def _affine_matrix(rng: np.random.Generator) -> Array:
    """A squeeze of 0.65-0.9 along a random direction of the plane, then a shear of up to 0.3, shape (2, 2)."""
    a = rng.uniform(0.0, math.pi)
    c, s = math.cos(a), math.sin(a)
    rot = np.array([[c, -s], [s, c]])
    squeeze = rot @ np.diag([rng.uniform(0.65, 0.9), 1.0]) @ rot.T
    shear = np.array([[1.0, rng.uniform(-0.3, 0.3)], [0.0, 1.0]])
    return shear @ squeeze


def _in_plane(points: Array, offsets: Array) -> Array:
    """``points`` with their (y, z) replaced by ``W0 + offsets`` (offsets from ``W0``, shape (N, 2))."""
    out = points.copy()
    out[:, 1:] = W0[1:] + offsets
    return out


def _image_preserving_depth(points: Array, depth: Array) -> Array:
    """Points moved to depth ``x = depth`` with their offsets from ``W0`` scaled to keep the frontal image."""
    out = points.copy()
    out[:, 0] = depth
    scale = (START_DISTANCE + depth) / START_DISTANCE
    out[:, 1:] = W0[1:] + (points[:, 1:] - W0[1:]) * scale[:, None]
    return out


def _copy(family: str, base: Array, index: int, rng: np.random.Generator) -> Array:
    """Class ``index`` (>= 1) of a family, drawn from ``base``."""
    offsets = base[:, 1:] - W0[1:]
    if family == "affine" or (family == "depth" and index == 1) or (family == "mirror" and index % 2 == 0):
        return _in_plane(base, offsets @ _affine_matrix(rng).T)
    if family == "mirror":
        return _in_plane(base, (offsets * np.array([-1.0, 1.0])) @ _affine_matrix(rng).T)
    if family == "projective":
        g = rng.uniform(-0.25, 0.25, 2)
        mapped = offsets @ _affine_matrix(rng).T
        return _in_plane(base, mapped / (1.0 + offsets @ g)[:, None])
    n = base.shape[0]
    if family == "depth":
        amplitude = rng.uniform(0.3, 0.5)
        depth = amplitude * (-1.0) ** np.arange(n)
    else:  # loop: a smooth depth profile along the loop, one or two periods
        periods = int(rng.integers(1, 3))
        phase = rng.uniform(0.0, 2.0 * math.pi)
        depth = rng.uniform(0.25, 0.5) * np.sin(2.0 * math.pi * periods * np.arange(n) / n + phase)
    depth[0] = 0.0  # every class starts at the shared w0
    return _image_preserving_depth(base, depth)


def lookalike_codebook(
    family: str, rng: np.random.Generator | int, *, classes: int = 3, waypoints: int = 6, name: str | None = None
) -> Codebook:
    """A seeded instance of a look-alike family (module docstring), checked as ``fgmc codebook check`` checks.

    Parameters
    ----------
    family : {"affine", "mirror", "projective", "depth", "loop"}
    rng : numpy.random.Generator or int
        The stream (a seed is ``default_rng(seed)``): one seed, one instance.
    classes : int
        ``M``, 2-8; class 0 is the base loop (in the plane ``x = 0``).
    waypoints : int
        ``n + 1``, 4-12, the first ``W0`` for every class.
    name : str, optional
        The codebook's name (default ``lookalike-<family>``).

    Returns
    -------
    Codebook
        Classes ``base``, ``copy1``, ``copy2``, ...; waypoints rounded to 0.1 mm.

    Raises
    ------
    InputError
        An unknown family, ``classes`` or ``waypoints`` out of range, or :data:`MAX_DRAWS` draws
        that all fail the check.
    """
    if family not in FAMILIES:
        raise InputError(f"family: unknown family {family!r} (choose from {', '.join(FAMILIES)})")
    if isinstance(classes, bool) or not isinstance(classes, int) or not 2 <= classes <= 8:
        raise InputError(f"classes: expected a whole number from 2 to 8, got {classes!r}")
    if isinstance(waypoints, bool) or not isinstance(waypoints, int) or not 4 <= waypoints <= 12:
        raise InputError(f"waypoints: expected a whole number from 4 to 12, got {waypoints!r}")
    rng = require_rng(rng)
    names = ("base", *(f"copy{i}" for i in range(1, classes)))
    last = ""
    for _ in range(MAX_DRAWS):
        base = base_loop(rng, waypoints)
        W = np.stack([base, *(_copy(family, base, i, rng) for i in range(1, classes))])
        W[:, 0] = W0
        codebook = Codebook(name or f"lookalike-{family}", names, np.round(W, 4))
        try:
            check_codebook(codebook)
        except InputError as err:
            last = str(err)
            continue
        return codebook
    raise InputError(f"family: {MAX_DRAWS} draws of {family!r} all failed the codebook check (the last: {last})")
