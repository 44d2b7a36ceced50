"""OpenCV detection of the sender in a frame: the pixel observation ``z`` of eq. 10, or ``None``.

What a user with a coloured marker on the sender would write, and nothing cleverer:

1. **colour threshold** in HSV (``cv2.inRange``): the orange of the sender's hub, hue
   ``hue_range`` (OpenCV's 0..180 scale), saturation and value above their minima;
2. **morphological closing** (3 x 3) to fill the specular highlight and join pixels split by
   noise, then the 8-connected components (``cv2.connectedComponentsWithStats``);
3. **shape filter**: at least ``min_area`` px, a bounding box no more elongated than
   ``max_aspect`` and filled at least ``min_fill`` (a post's orange stripe or a line of leaves
   is not a quadrotor);
4. the **largest** remaining component is the sender; its **centroid** (image moments of the
   binary blob, ``+ 0.5`` px for the pixel-centre convention) is ``z``.

So it is fooled the way such detectors are: an orange distractor larger than the sender's
image is reported instead of the sender (a false detection), an occluder or the border cuts
the blob and biases the centroid, a dark or blurred frame loses the sender (a miss). A centroid
is always inside the image; :func:`detect` still returns ``None`` for anything outside
``[0, W) x [0, H)`` so that no pixel outside the image ever reaches an estimator.

Pixel convention as in ``sim.camera``: the centre of pixel ``(i, j)`` is ``(i + 0.5, j + 0.5)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fg_motioncomm.geometry import Array


@dataclass(frozen=True)
class DetectorParams:
    """Detector thresholds.

    Parameters
    ----------
    hue_range : tuple of int
        Accepted hue (OpenCV scale, degrees / 2); the hub's orange is at ~10.
    min_saturation, min_value : int
        Smallest accepted saturation and value (0..255).
    close : bool
        Apply a 3 x 3 morphological closing to the mask.
    min_area : int
        Smallest blob (px) taken for the sender.
    max_aspect : float
        Largest ratio of the bounding box's long to short side.
    min_fill : float
        Smallest share of the bounding box covered by the blob.
    """

    hue_range: tuple[int, int] = (2, 20)
    min_saturation: int = 140
    min_value: int = 70
    close: bool = True
    min_area: int = 5
    max_aspect: float = 4.0
    min_fill: float = 0.3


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
        ``"centroid"`` (the blob is clear of the border) or ``"border"`` (it touches it).
    radius_px : float
        Equivalent radius ``sqrt(area / pi)`` (px).
    candidates : int
        Blobs that passed the shape filter.
    """

    z: Array
    area: int
    method: str
    radius_px: float
    candidates: int = 1


def colour_mask(image: np.ndarray, params: DetectorParams | None = None) -> np.ndarray:
    """Binary mask (H, W) uint8 of the detector's colour threshold on a BGR uint8 image (H, W, 3)."""
    p = DetectorParams() if params is None else params
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    lo = np.array([p.hue_range[0], p.min_saturation, p.min_value], np.uint8)
    hi = np.array([p.hue_range[1], 255, 255], np.uint8)
    mask = cv2.inRange(hsv, lo, hi)
    if p.close:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    return mask


def detect_blob(image: np.ndarray, params: DetectorParams | None = None) -> Detection | None:
    """Find the sender in ``image`` (H, W, 3) BGR uint8; ``None`` if no blob passes the filter."""
    p = DetectorParams() if params is None else params
    h, w = image.shape[:2]
    mask = colour_mask(image, p)
    n, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    best, best_area, passed = -1, 0, 0
    for i in range(1, n):
        area = int(stats[i, cv2.CC_STAT_AREA])
        bw, bh = int(stats[i, cv2.CC_STAT_WIDTH]), int(stats[i, cv2.CC_STAT_HEIGHT])
        if area < p.min_area or max(bw, bh) > p.max_aspect * min(bw, bh) or area < p.min_fill * bw * bh:
            continue
        passed += 1
        if area > best_area:
            best, best_area = i, area
    if best < 0:
        return None
    x0, y0 = int(stats[best, cv2.CC_STAT_LEFT]), int(stats[best, cv2.CC_STAT_TOP])
    bw, bh = int(stats[best, cv2.CC_STAT_WIDTH]), int(stats[best, cv2.CC_STAT_HEIGHT])
    touches = x0 == 0 or y0 == 0 or x0 + bw == w or y0 + bh == h
    z = np.asarray(centroids[best], dtype=float) + 0.5
    return Detection(z, best_area, "border" if touches else "centroid", float(np.sqrt(best_area / np.pi)), passed)


def detect(image: np.ndarray, params: DetectorParams | None = None) -> Array | None:
    """The pixel observation of the sender in ``image`` (H, W, 3) BGR uint8: (2,) px, or ``None``.

    ``None`` also for a (never expected) centroid outside ``[0, W) x [0, H)``.
    """
    d = detect_blob(image, params)
    if d is None:
        return None
    h, w = image.shape[:2]
    if not (np.all(np.isfinite(d.z)) and 0.0 <= d.z[0] < w and 0.0 <= d.z[1] < h):
        return None
    return d.z
