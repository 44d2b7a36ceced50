"""OpenCV detection of the sender in a frame: the pixel observation ``z`` of eq. 10, or ``None``.

The sender is the only saturated orange thing in the scene (``sim.camera``), so the detector
works on the chroma ``c = R - max(G, B)`` (grey levels):

1. threshold ``c > threshold`` and take the 8-connected components (``cv2.connectedComponentsWithStats``);
   the largest one of at least ``min_area`` pixels is the sender, none means ``None``;
2. **whole blob** (its bounding box does not touch the image border): the centroid of the
   soft weights ``clip((c - weight_low) / (weight_high - weight_low), 0, 1)`` over the blob
   (dilated by 2 px to include its anti-aliased rim). Saturating the weights below the disc's
   darkest chroma makes them symmetric about the centre, so the shading does not bias it;
3. **blob cut by the border**: a least-squares circle (Kasa's algebraic fit) to the blob's
   contour without the points on the border, accepted only if it has at least
   ``min_arc_points`` points, its centre lies inside the image, and the visible blob covers at
   least ``min_visible_fraction`` of the fitted disc. Otherwise ``None``: a sender whose centre
   is outside the image is not observed (``CONVENTIONS.md``), and an arc too short to place the
   centre is not reported.

Pixel convention as in ``sim.camera``: the centre of pixel ``(i, j)`` is ``(i + 0.5, j + 0.5)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fg_motioncomm.geometry import Array


@dataclass(frozen=True)
class DetectorParams:
    """Detector thresholds (chroma in grey levels of 255).

    Parameters
    ----------
    threshold : float
        Chroma of the binary mask; the sender has ~140 (x gain, x shading), the background < 30.
    weight_low, weight_high : float
        Chroma mapped to weight 0 and 1 for the sub-pixel centroid.
    min_area : int
        Smallest blob (px) taken for the sender.
    min_arc_points : int
        Fewest contour points off the border for a circle fit.
    min_visible_fraction : float
        Smallest visible share of the fitted disc's area for a border-cut blob.
    """

    threshold: float = 60.0
    weight_low: float = 35.0
    weight_high: float = 85.0
    min_area: int = 6
    min_arc_points: int = 10
    min_visible_fraction: float = 0.4


@dataclass(frozen=True)
class Detection:
    """A detection and how it was obtained.

    Attributes
    ----------
    z : ndarray, shape (2,)
        Pixel (px), inside the image.
    area : int
        Blob area (px).
    method : str
        ``"centroid"`` (whole blob) or ``"circle"`` (border-cut blob, circle fit).
    radius_px : float
        Equivalent radius ``sqrt(area / pi)`` (centroid) or the fitted radius (circle) (px).
    """

    z: Array
    area: int
    method: str
    radius_px: float


def chroma(image: np.ndarray) -> Array:
    """``R - max(G, B)`` of a BGR uint8 image (H, W, 3) as float32 (H, W)."""
    b, g, r = cv2.split(image.astype(np.float32))
    return r - cv2.max(g, b)


def fit_circle(points: Array) -> tuple[Array, float]:
    """Least-squares circle through points (N, 2) (Kasa): centre (2,) and radius."""
    x, y = points[:, 0], points[:, 1]
    A = np.stack([x, y, np.ones_like(x)], axis=1)
    sol, *_ = np.linalg.lstsq(A, -(x * x + y * y), rcond=None)
    centre = -0.5 * sol[:2]
    r2 = float(centre @ centre - sol[2])
    return centre, float(np.sqrt(r2)) if r2 > 0 else float("nan")


def detect_blob(image: np.ndarray, params: DetectorParams | None = None) -> Detection | None:
    """Find the sender in ``image`` (H, W, 3) BGR uint8; ``None`` if it is not (reliably) there."""
    p = DetectorParams() if params is None else params
    h, w = image.shape[:2]
    c = chroma(image)
    mask = (c > p.threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    best = int(np.argmax(areas)) + 1
    area = int(stats[best, cv2.CC_STAT_AREA])
    if area < p.min_area:
        return None
    x0, y0 = int(stats[best, cv2.CC_STAT_LEFT]), int(stats[best, cv2.CC_STAT_TOP])
    bw, bh = int(stats[best, cv2.CC_STAT_WIDTH]), int(stats[best, cv2.CC_STAT_HEIGHT])
    blob = (labels == best).astype(np.uint8)
    touches = x0 == 0 or y0 == 0 or x0 + bw == w or y0 + bh == h
    if not touches:
        i0, i1 = max(x0 - 3, 0), min(x0 + bw + 3, w)
        j0, j1 = max(y0 - 3, 0), min(y0 + bh + 3, h)
        region = cv2.dilate(blob[j0:j1, i0:i1], np.ones((5, 5), np.uint8))
        wgt = np.clip((c[j0:j1, i0:i1] - p.weight_low) / (p.weight_high - p.weight_low), 0.0, 1.0) * region
        total = float(wgt.sum())
        if total <= 0.0:
            return None
        jj, ii = np.mgrid[j0:j1, i0:i1]
        z = np.array([float((wgt * ii).sum()) / total + 0.5, float((wgt * jj).sum()) / total + 0.5])
        return Detection(z, area, "centroid", float(np.sqrt(area / np.pi)))
    contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = np.concatenate([ct.reshape(-1, 2) for ct in contours]).astype(float)
    keep = (pts[:, 0] > 0) & (pts[:, 0] < w - 1) & (pts[:, 1] > 0) & (pts[:, 1] < h - 1)
    pts = np.unique(pts[keep], axis=0)
    if pts.shape[0] < p.min_arc_points:
        return None
    centre, r = fit_circle(pts + 0.5)
    # contour pixels are the blob's outermost pixels: their centres lie ~0.5 px inside the edge
    r_edge = r + 0.5
    if not np.isfinite(r) or not (0.0 <= centre[0] < w and 0.0 <= centre[1] < h):
        return None
    if area < p.min_visible_fraction * np.pi * r_edge**2:
        return None
    return Detection(centre, area, "circle", r_edge)


def detect(image: np.ndarray, params: DetectorParams | None = None) -> Array | None:
    """The pixel observation of the sender in ``image`` (H, W, 3) BGR uint8: (2,) px, or ``None``."""
    d = detect_blob(image, params)
    return None if d is None else d.z
