"""Can the model decode a codebook? The checks of ``fgmc codebook check``, run by every command that flies one.

A codebook file can be valid (``fgmc-codebook/1``) and still be one the receiver cannot decode
or even initialise from. :func:`check_codebook` refuses, with one line naming the class:

- **collinear or coincident waypoints**: the initialisation fits the receiver's pose to one
  class's waypoints (Sec. IV, eq. 21), which needs at least 4 distinct waypoints that are not on
  one line;
- **two classes alike**: equal waypoints, or waypoints within :data:`MIN_CLASS_DISTANCE_M` (rms)
  of each other after the best rigid motion. The receiver does not know its own pose, so a class
  that is a rotated copy of another (for instance its mirror image in its plane, which is the
  same figure seen from behind) produces the same observations from another pose;
- **too large or too small to be seen from the scenario's start**: from the nominal start of the
  paper's scenario (:func:`~fg_motioncomm.scenario.nominal_start`, 4.2 m from the centroid,
  looking at it) with the paper's camera, every waypoint must be in the image and the class must
  span at least :data:`MIN_IMAGE_SPAN_PX` (a sub-pixel trajectory carries no message).

The built-in codebooks pass (tested). Messages start with the class's field,
``codebook.classes.<name>``; :func:`load_checked_codebook` prefixes the file.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import BUILTINS, Codebook, load_codebook
from fg_motioncomm.geometry import Array
from fg_motioncomm.models import Camera, observe, paper_camera
from fg_motioncomm.scenario import START_DISTANCE, nominal_start

#: Waypoints are collinear when the second singular value of the centred points is at most this
#: fraction of the first (the initialisation's ``estimators.init.PLANAR_TOL``; a test holds them equal).
COLLINEAR_TOL = 1e-6
#: Two waypoints of a class coincide when closer than this fraction of the class's extent.
COINCIDE_TOL = 1e-6
#: Distinct waypoints a pose fit needs (``estimators.init.MIN_OBSERVATIONS``).
MIN_DISTINCT_WAYPOINTS = 4
#: Two classes closer than this (m, rms over the waypoints after the best rigid motion) are refused.
MIN_CLASS_DISTANCE_M = 0.01
#: A class must span at least this many pixels (along u or v) seen from the start.
MIN_IMAGE_SPAN_PX = 1.0


@dataclass(frozen=True)
class CodebookReport:
    """What :func:`check_codebook` measured on a codebook that passed.

    Attributes
    ----------
    image_span_px : dict of str to float
        Per class, its larger extent (u or v) in the image from the start (px).
    closest_pair : tuple of (str, str, float)
        The two classes most alike and their rms distance after the best rigid motion (m).
    start_distance_m : float
        Distance of the start from the waypoints' centroid (m).
    """

    image_span_px: dict[str, float]
    closest_pair: tuple[str, str, float]
    start_distance_m: float

    def describe(self) -> str:
        """Two lines for ``fgmc codebook check``."""
        a, b, d = self.closest_pair
        spans = self.image_span_px.values()
        return (
            f"closest classes: {a} and {b}, {d:.3f} m apart (rms, after the best rigid motion)\n"
            f"image size from the start {self.start_distance_m:g} m away: {min(spans):.0f} to {max(spans):.0f} px"
        )


def rigid_distance(a: Array, b: Array) -> float:
    """Rms distance (m) between corresponding points after the rigid motion that best maps ``a`` onto ``b``.

    Parameters
    ----------
    a, b : ndarray, shape (N, 3)

    Returns
    -------
    float
        ``min over R in SO(3), t of sqrt(mean |R a_i + t - b_i|^2)`` (Kabsch). Proper rotations only; for
        planar points this includes the mirror image in their plane (a half turn about an in-plane axis).
    """
    A = a - a.mean(axis=0)
    B = b - b.mean(axis=0)
    U, _, Vt = np.linalg.svd(A.T @ B)
    d = 1.0 if np.linalg.det(Vt.T @ U.T) >= 0 else -1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return float(np.sqrt(np.mean(np.sum((A @ R.T - B) ** 2, axis=1))))


def _class_shape_problem(w: Array) -> str | None:
    """Why one class's waypoints (n + 1, 3) cannot be fitted a pose to, or ``None``."""
    extent = float(np.max(np.ptp(w, axis=0)))
    if extent <= 0.0:
        return "all waypoints coincide; the receiver's pose cannot be fitted to them (Sec. IV)"
    distinct: list[Array] = []
    for p in w:
        if all(np.linalg.norm(p - q) > COINCIDE_TOL * extent for q in distinct):
            distinct.append(p)
    if len(distinct) < MIN_DISTINCT_WAYPOINTS:
        return (
            f"only {len(distinct)} distinct waypoints (others coincide); fitting the receiver's pose needs "
            f"{MIN_DISTINCT_WAYPOINTS} (Sec. IV)"
        )
    s = np.linalg.svd(w - w.mean(axis=0), compute_uv=False)
    if s[1] <= COLLINEAR_TOL * s[0]:
        return "the waypoints are collinear (on one line); the receiver's pose cannot be fitted to them (Sec. IV)"
    return None


def check_codebook(codebook: Codebook, camera: Camera | None = None) -> CodebookReport:
    """Refuse a codebook the model cannot initialise from or decode (see the module docstring).

    Parameters
    ----------
    codebook : Codebook
    camera : Camera, optional
        The receiver's camera; the paper's by default.

    Returns
    -------
    CodebookReport

    Raises
    ------
    InputError
        ``codebook.classes.<name>: <what the model cannot do>``, naming the class once.
    """
    camera = paper_camera() if camera is None else camera
    W = np.asarray(codebook.waypoints, dtype=float)
    names = codebook.class_names
    for m, name in enumerate(names):
        problem = _class_shape_problem(W[m])
        if problem:
            raise InputError(f"codebook.classes.{name}: {problem}")
    closest = (names[0], names[1], math.inf)
    for i in range(len(names)):
        for j in range(i):
            plain = float(np.max(np.linalg.norm(W[i] - W[j], axis=1)))
            if plain < MIN_CLASS_DISTANCE_M:
                raise InputError(
                    f"codebook.classes.{names[i]}: the same trajectory as class {names[j]!r} (waypoints at most "
                    f"{plain:.3f} m apart, less than {MIN_CLASS_DISTANCE_M:g} m); the two cannot be told apart"
                )
            d = rigid_distance(W[j], W[i])
            if d < MIN_CLASS_DISTANCE_M:
                raise InputError(
                    f"codebook.classes.{names[i]}: class {names[j]!r} turned rigidly (e.g. mirrored in its plane) is "
                    f"within {d:.3f} m rms of it (less than {MIN_CLASS_DISTANCE_M:g} m); a receiver that does not "
                    "know its pose cannot tell the two apart"
                )
            if d < closest[2]:
                closest = (names[j], names[i], d)
    r = nominal_start(W)
    start = f"the start {START_DISTANCE:g} m from the waypoints' centroid"
    spans: dict[str, float] = {}
    for m, name in enumerate(names):
        s = np.concatenate([np.broadcast_to(r, (W.shape[1], 6)), W[m]], axis=1)
        z, depth = observe(s, camera)
        inside = camera.inside(z, depth)
        if not np.all(inside):
            j = int(np.flatnonzero(~inside)[0])
            where = (
                "behind the camera"
                if depth[j] <= camera.min_depth
                else (f"at ({z[j, 0]:.0f}, {z[j, 1]:.0f}) px, outside the {camera.width} x {camera.height} image")
            )
            raise InputError(
                f"codebook.classes.{name}: too large to be seen from {start}: waypoint {j} would be {where}"
            )
        spans[name] = float(np.max(np.ptp(z, axis=0)))
        if spans[name] < MIN_IMAGE_SPAN_PX:
            raise InputError(
                f"codebook.classes.{name}: too small to be seen from {start}: it spans {spans[name]:.2g} px in the "
                f"image (at least {MIN_IMAGE_SPAN_PX:g} px)"
            )
    return CodebookReport(spans, closest, START_DISTANCE)


def load_checked_codebook(spec: str | os.PathLike[str]) -> tuple[Codebook, CodebookReport]:
    """:func:`~fg_motioncomm.formats.codebook.load_codebook` and :func:`check_codebook`; a refusal names the file.

    Raises
    ------
    InputError
        ``<file>: codebook.classes.<name>: <problem>`` (a built-in's name in place of the file).
    """
    codebook = load_codebook(spec)
    try:
        return codebook, check_codebook(codebook)
    except InputError as err:
        where = f"codebook {spec!r}" if isinstance(spec, str) and spec in BUILTINS else os.fspath(spec)
        raise InputError(f"{where}: {err}") from None
