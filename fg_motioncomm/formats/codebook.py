"""Trajectory codebooks (Sec. II-A): the waypoints of every message class, and their file format.

A codebook holds, for each of ``M`` classes, ``n + 1`` waypoints ``w[0..n]`` in the trajectory
frame (m, z up). All classes start at the same waypoint ``w[0]`` (the receiver knows when an
execution starts, not where it goes). The file format is ``fgmc-codebook/1`` of
``CONVENTIONS.md``; :func:`codebook_from_dict` refuses anything else with one line that names
the class and the waypoint at fault.

Built-in codebooks (also shipped as ``fg_motioncomm/formats/data/<name>.json``, generated from this code
by :func:`write_builtin_codebooks`):

``paper`` (name ``paper-ellipses``)
    The experiment's codebook (Fig. 4): three ellipses of 6 waypoints (n = 5) in the vertical
    plane x = 0, each run clockwise seen with y to the right and z up, each from the shared top
    point ``w0 = (0, 0, 1)`` at 60 deg phase steps:

    - ``wide``: centre (0, 0, 0.2), semi-axes ``a_y = 0.8 / sin 60 deg = 0.9238``, ``a_z = 0.8``;
      waypoint i is ``(0, a_y sin(60 i deg), 0.2 + a_z cos(60 i deg))``, so ``w1 = (0, 0.8, 0.6)``.
    - ``narrow``: the same with ``a_y = 0.55``. It is what ``wide`` looks like from about 53 deg
      off its normal (``cos 53 deg * 0.9238 ~ 0.55``), so a receiver that sees the plane obliquely
      cannot tell the two apart until it moves round to the front.
    - ``tilted``: semi-axes 0.85 and 0.6, the major axis tilted 35 deg from vertical (its upper
      end to the left, towards -y), placed so that ``w0`` is its topmost point (centre
      (0, 0.2193, 0.2233)). Phase 0 is ``w0``; the phases step by 60 deg clockwise.

    All three share ``w0`` as their topmost point with a horizontal tangent there, and all
    extend over about 1.6 m; from an oblique viewpoint their images are close, which is what
    makes the prior of the initialisation ambiguous (Fig. 5) and motion worth planning.
    Coordinates are rounded to 0.1 mm; ``w0`` is exactly shared.

``separable``
    Three shapes of 6 waypoints in the plane x = 0, sharing ``w0 = (0, 0, 1)``, that differ by
    about 1 m or more at every waypoint index from w1 on, so any estimator should decode them from
    a frontal view within a few steps (a test fixture, not the paper's):

    - ``circle``: radius 1 m about the origin, clockwise from the top, 60 deg steps.
    - ``zigzag``: 2 m straight down from ``w0`` while alternating 0.4 m left and right.
    - ``sweep``: 2 m sideways, from 1 m left to 1 m right of ``w0``, along the top (z 0.8 .. 1.4).

    None of them is collinear, so a pose can be fitted to any one of them.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.jsonio import (
    check_format,
    check_keys,
    expect_list,
    expect_object,
    expect_str,
    finite_array,
    join_list,
    load_validated,
    read_only,
    short_repr,
    write_json_atomic,
)
from fg_motioncomm.geometry import Array

CODEBOOK_FORMAT = "fgmc-codebook/1"
#: Two classes' first waypoints are "the same" when they differ by less than this (m).
SHARED_START_TOL = 1e-9
#: Fewest waypoints ``n + 1`` a class may have.
MIN_WAYPOINTS = 4
#: Directory of the shipped codebook files.
DATA_DIR = Path(__file__).resolve().parent / "data"

_WAYPOINT = "[x, y, z] finite numbers"


def _fmt_point(p: ArrayLike) -> str:
    """``[0.1, 0, 1]``: a point for a message, 12 significant digits (enough to show a 1e-9 m gap)."""
    return "[" + ", ".join(f"{float(v):.12g}" for v in np.asarray(p, dtype=float)) + "]"


def _check(name: Any, class_names: tuple[Any, ...], waypoints: Array, units: Any, field: str) -> None:
    """Every rule of ``fgmc-codebook/1`` on already-parsed values; messages start with ``field``."""
    expect_str(name, f"{field}.name")
    if units != "m":
        raise InputError(f"{field}.units: expected 'm', got {short_repr(units)}")
    if len(class_names) < 2:
        raise InputError(f"{field}.classes: expected at least 2 classes, got {len(class_names)}")
    seen: set[str] = set()
    for c in class_names:
        if not isinstance(c, str) or not c:
            raise InputError(f"{field}.classes: class names must be non-empty strings, got {short_repr(c)}")
        if c in seen:
            raise InputError(f"{field}.classes: class name {c!r} appears twice")
        seen.add(c)
    if waypoints.ndim != 3 or waypoints.shape[0] != len(class_names) or waypoints.shape[2] != 3:
        raise InputError(
            f"{field}.classes: expected waypoints of shape ({len(class_names)}, n + 1, 3), got {waypoints.shape}"
        )
    if waypoints.shape[1] < MIN_WAYPOINTS:
        raise InputError(
            f"{field}.classes.{class_names[0]}: expected at least {MIN_WAYPOINTS} waypoints, got {waypoints.shape[1]}"
        )
    for m, c in enumerate(class_names):
        for j, w in enumerate(waypoints[m]):
            if not np.all(np.isfinite(w)):
                raise InputError(f"{field}.classes.{c}[{j}]: expected {_WAYPOINT}, got {short_repr(w)}")
    w0 = waypoints[0, 0]
    for m, c in enumerate(class_names[1:], start=1):
        if np.max(np.abs(waypoints[m, 0] - w0)) > SHARED_START_TOL:
            raise InputError(
                f"{field}.classes.{c}[0]: first waypoint {_fmt_point(waypoints[m, 0])} differs from the shared "
                f"first waypoint {_fmt_point(w0)} of class {class_names[0]!r}"
            )


@dataclass(frozen=True, eq=False)
class Codebook:
    """A validated trajectory codebook.

    Parameters
    ----------
    name : str
        Codebook name (``paper-ellipses``), non-empty.
    class_names : tuple of str
        ``M >= 2`` unique, non-empty class names; their order is the hypothesis order everywhere.
    waypoints : ndarray, shape (M, n + 1, 3)
        Waypoints per class in the trajectory frame (m), ``n + 1 >= 4``, finite, with
        ``waypoints[:, 0]`` the same for all classes (within ``SHARED_START_TOL``). Stored read-only.
    units : str
        Always ``"m"``.

    Raises
    ------
    InputError
        Any rule of ``fgmc-codebook/1`` broken (message prefixed ``codebook``).
    """

    name: str
    class_names: tuple[str, ...]
    waypoints: Array
    units: str = "m"

    def __post_init__(self) -> None:
        names = tuple(self.class_names)
        try:
            w = np.array(self.waypoints, dtype=float)
        except (TypeError, ValueError):
            raise InputError("codebook.classes: waypoints are not an (M, n + 1, 3) array of numbers") from None
        _check(self.name, names, w, self.units, "codebook")
        object.__setattr__(self, "class_names", names)
        object.__setattr__(self, "waypoints", read_only(w))

    @property
    def M(self) -> int:
        """Number of classes (hypotheses)."""
        return int(self.waypoints.shape[0])

    @property
    def n(self) -> int:
        """Number of segments of one execution (``n + 1`` waypoints per class)."""
        return int(self.waypoints.shape[1]) - 1

    def index(self, name: str) -> int:
        """Position of class ``name`` in :attr:`class_names`.

        Raises
        ------
        InputError
            ``name`` is not a class of this codebook.
        """
        try:
            return self.class_names.index(name)
        except ValueError:
            raise InputError(
                f"{name!r} is not a class of codebook {self.name!r} ({join_list(self.class_names)})"
            ) from None

    def to_dict(self) -> dict[str, Any]:
        """The ``fgmc-codebook/1`` object (plain lists and floats)."""
        return {
            "format": CODEBOOK_FORMAT,
            "name": self.name,
            "units": self.units,
            "classes": {c: self.waypoints[m].tolist() for m, c in enumerate(self.class_names)},
        }

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Codebook):
            return NotImplemented
        return (
            self.name == other.name
            and self.class_names == other.class_names
            and self.units == other.units
            and np.array_equal(self.waypoints, other.waypoints)
        )

    def __hash__(self) -> int:
        return hash((self.name, self.class_names, self.units, self.waypoints.tobytes()))


def codebook_from_dict(d: Any, field: str = "codebook") -> Codebook:
    """Validate a parsed ``fgmc-codebook/1`` object and build the :class:`Codebook`.

    Parameters
    ----------
    d : object
        Parsed JSON.
    field : str
        Path of the object in its file, the prefix of every message.

    Raises
    ------
    InputError
        One line naming the field, the class and the waypoint at fault, e.g.
        ``codebook.classes.narrow[3]: expected [x, y, z] finite numbers, got [0, NaN, 1]``.
    """
    d = expect_object(d, field)
    check_format(d, field, CODEBOOK_FORMAT)
    check_keys(d, field, ("format", "name", "units", "classes"))
    name = expect_str(d["name"], f"{field}.name")
    if d["units"] != "m":
        raise InputError(f"{field}.units: expected 'm', got {short_repr(d['units'])}")
    classes = expect_object(d["classes"], f"{field}.classes")
    if len(classes) < 2:
        raise InputError(f"{field}.classes: expected at least 2 classes, got {len(classes)} ({join_list(classes)})")
    names = tuple(classes)
    rows = []
    for c in names:
        cfield = f"{field}.classes.{c}"
        if not c:
            raise InputError(f"{field}.classes: class names must be non-empty strings, got ''")
        pts = expect_list(classes[c], cfield, what="waypoints [x, y, z]")
        if len(pts) < MIN_WAYPOINTS:
            raise InputError(f"{cfield}: expected at least {MIN_WAYPOINTS} waypoints [x, y, z], got {len(pts)}")
        if rows and len(pts) != len(rows[0]):
            raise InputError(f"{cfield}: expected {len(rows[0])} waypoints like class {names[0]!r}, got {len(pts)}")
        rows.append([finite_array(p, f"{cfield}[{j}]", (3,), what=_WAYPOINT) for j, p in enumerate(pts)])
    waypoints = np.array(rows, dtype=float)
    _check(name, names, waypoints, "m", field)
    return Codebook(name=name, class_names=names, waypoints=waypoints)


# ----------------------------------------------------------------------------- built-ins


def _r(x: float) -> float:
    """Round to 0.1 mm, without a negative zero."""
    return round(float(x), 4) + 0.0


def paper_codebook() -> Codebook:
    """The paper's three ambiguous ellipses (Fig. 4); see the module docstring for the shapes."""
    w0 = (0.0, 0.0, 1.0)
    phases = [math.radians(60.0 * i) for i in range(6)]

    def upright(a_y: float, a_z: float, z_c: float) -> list[tuple[float, float, float]]:
        return [w0] + [(0.0, _r(a_y * math.sin(p)), _r(z_c + a_z * math.cos(p))) for p in phases[1:]]

    # tilted: major axis e1 (towards the upper left), minor axis e2, in (y, z); e1 -> e2 is clockwise
    a, b, tilt = 0.85, 0.6, math.radians(35.0)
    e1 = np.array([-math.sin(tilt), math.cos(tilt)])
    e2 = np.array([math.cos(tilt), math.sin(tilt)])
    top = math.atan2(b * e2[1], a * e1[1])  # parameter of the topmost point
    centre = np.array([0.0, 1.0]) - (a * math.cos(top) * e1 + b * math.sin(top) * e2)
    tilted = [w0]
    for p in phases[1:]:
        y, z = centre + a * math.cos(p + top) * e1 + b * math.sin(p + top) * e2
        tilted.append((0.0, _r(y), _r(z)))

    a_z = 0.8
    a_y_wide = a_z / math.sin(math.radians(60.0))
    classes = {
        "wide": upright(a_y_wide, a_z, 0.2),
        "narrow": upright(0.55, a_z, 0.2),
        "tilted": tilted,
    }
    return Codebook("paper-ellipses", tuple(classes), np.array(list(classes.values())))


def separable_codebook() -> Codebook:
    """Three very different shapes (circle, zig-zag, sweep), for tests that must decode quickly."""
    circle = [(0.0, _r(math.sin(math.radians(60.0 * i))), _r(math.cos(math.radians(60.0 * i)))) for i in range(6)]
    # (y, z) in the plane x = 0
    zigzag = [(0.0, y, z) for y, z in ((0.0, 1.0), (-0.4, 0.6), (0.4, 0.2), (-0.4, -0.2), (0.4, -0.6), (-0.4, -1.0))]
    sweep = [(0.0, y, z) for y, z in ((0.0, 1.0), (-1.0, 1.0), (-0.5, 1.4), (0.0, 0.8), (0.5, 1.4), (1.0, 1.0))]
    classes = {"circle": circle, "zigzag": zigzag, "sweep": sweep}
    return Codebook("separable", tuple(classes), np.array(list(classes.values())))


#: Built-in codebooks by the name :func:`load_codebook` accepts.
BUILTINS: dict[str, Callable[[], Codebook]] = {"paper": paper_codebook, "separable": separable_codebook}


def builtin_codebook(name: str) -> Codebook:
    """A built-in codebook by name (``paper``, ``separable``), built from code.

    Raises
    ------
    InputError
        Unknown name.
    """
    try:
        return BUILTINS[name]()
    except KeyError:
        raise InputError(f"codebook {name!r}: not a built-in codebook ({join_list(BUILTINS)})") from None


def load_codebook(spec: str | os.PathLike[str]) -> Codebook:
    """A built-in codebook by name, or a ``fgmc-codebook/1`` file.

    Parameters
    ----------
    spec : str or path-like
        ``"paper"`` / ``"separable"`` (a ``str`` equal to a built-in name always means the
        built-in), otherwise the path of a JSON file.

    Raises
    ------
    InputError
        Unknown name, unreadable file or invalid codebook; one line, prefixed with the file.
    """
    if isinstance(spec, str) and spec in BUILTINS:
        return builtin_codebook(spec)
    path = Path(spec)
    if not path.exists() and path.suffix == "" and len(path.parts) == 1:
        raise InputError(f"codebook {os.fspath(spec)!r}: not a built-in codebook ({join_list(BUILTINS)}) nor a file")
    return load_validated(path, codebook_from_dict)


def save_codebook(codebook: Codebook, path: str | os.PathLike[str]) -> None:
    """Write ``codebook`` as a ``fgmc-codebook/1`` file (atomically)."""
    write_json_atomic(path, codebook.to_dict())


def write_builtin_codebooks(directory: str | os.PathLike[str] = DATA_DIR) -> list[Path]:
    """(Re)generate the shipped ``<name>.json`` files of the built-in codebooks.

    Run ``python -c "from fg_motioncomm.formats.codebook import write_builtin_codebooks as w; w()"``
    after changing a built-in; a test checks that the shipped files match the code.

    Returns
    -------
    list of Path
        The files written.
    """
    out = []
    for name, make in BUILTINS.items():
        path = Path(directory) / f"{name}.json"
        save_codebook(make(), path)
        out.append(path)
    return out
