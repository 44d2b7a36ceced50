"""Write the project's own look-alike codebooks (``examples/codebooks/*.json``), used to judge decoding.

The paper's codebook is the one the method was tuned on; claims about decoding quality also need
codebooks built independently of it, whose classes are hard to tell apart from the scenario's
start. Two families:

``hexagon-affine``
    One planar hexagon in the vertical plane ``x = 0`` (6 waypoints, radius 0.8 m about
    ``(0, 0, 0.2)``, clockwise from its top ``w0 = (0, 0, 1)``) and two affine copies of it that keep
    ``w0``: ``w' = w0 + A (w - w0)`` with ``A`` a horizontal squeeze by 0.72 (what the hexagon looks
    like from about 44 deg off its normal) and a shear of 0.3 of the height into ``y`` with a
    vertical squeeze by 0.92. Seen near face-on from 4.2 m, the three differ by at most 0.26 m
    (about 2 deg of bearing), which is within the initialisation's pose uncertainty.
``hexagon-depth``
    The same hexagon, a copy squeezed horizontally by 0.72, and a copy that *leaves the plane*:
    the hexagon's image from the front but with depth offsets ``x = +-0.45 m`` alternating along
    the trajectory. From the front it projects almost onto the planar hexagon; only parallax (a
    sideways move) or a view from the side tells them apart.

Run ``python examples/lookalike_codebooks.py`` to (re)write the files; ``fgmc codebook show``
draws them.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from fg_motioncomm.formats.codebook import Codebook, save_codebook

W0 = np.array([0.0, 0.0, 1.0])


def hexagon(radius: float = 0.8) -> np.ndarray:
    """Six waypoints clockwise (y right, z up) from the top point ``W0``, shape (6, 3) (m)."""
    centre = W0 - np.array([0.0, 0.0, radius])
    phases = np.radians(60.0 * np.arange(6))
    return centre + radius * np.stack([np.zeros(6), np.sin(phases), np.cos(phases)], axis=1)


def affine(points: np.ndarray, A: np.ndarray) -> np.ndarray:
    """``w0 + A (w - w0)`` for an in-plane matrix ``A`` (2 x 2, acting on (y, z)); keeps ``W0``."""
    out = points.copy()
    out[:, 1:] = W0[1:] + (points[:, 1:] - W0[1:]) @ np.asarray(A, dtype=float).T
    return np.round(out, 4)


def hexagon_affine() -> Codebook:
    """Three affine copies of one planar hexagon (see the module docstring)."""
    h = hexagon()
    squeeze = affine(h, [[0.72, 0.0], [0.0, 1.0]])
    shear = affine(h, [[1.0, 0.3], [0.0, 0.92]])
    return Codebook("hexagon-affine", ("hexagon", "squeezed", "sheared"), np.stack([np.round(h, 4), squeeze, shear]))


def hexagon_depth() -> Codebook:
    """The hexagon, a squeezed copy, and a copy with alternating depth (see the module docstring)."""
    h = np.round(hexagon(), 4)
    squeeze = affine(h, [[0.72, 0.0], [0.0, 1.0]])
    deep = h.copy()
    deep[1:, 0] = [0.45 * (-1.0) ** j for j in range(1, 6)]
    # keep the image from the front: the receiver starts 4.2 m along -x, so a point at depth x is
    # 4.2 + x m away and its offsets from w0 must grow by (4.2 + x) / 4.2 to look the same
    scale = (4.2 + deep[1:, 0]) / 4.2
    deep[1:, 1:] = W0[1:] + (h[1:, 1:] - W0[1:]) * scale[:, None]
    return Codebook("hexagon-depth", ("hexagon", "squeezed", "deep"), np.stack([h, squeeze, np.round(deep, 4)]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "codebooks"), help="folder to write to")
    args = ap.parse_args()
    for cb in (hexagon_affine(), hexagon_depth()):
        path = Path(args.out) / f"{cb.name}.json"
        save_codebook(cb, path)
        spread = np.max(np.linalg.norm(cb.waypoints[:, None] - cb.waypoints[None], axis=-1))
        print(f"wrote {path}: {cb.M} classes x {cb.n + 1} waypoints, largest class-to-class gap {spread:.2f} m")
    print(f"(hexagon side {2 * 0.8 * math.sin(math.pi / 6):.2f} m)")


if __name__ == "__main__":
    main()
