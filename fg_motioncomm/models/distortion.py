"""Lens distortion around the ideal pinhole of eq. 6: raw detector pixels <-> the model's pixels.

The model's camera (:class:`~fg_motioncomm.models.camera.Camera`) is an ideal pinhole: a log's
pixels, and every pixel the estimators see, are pixels of the image that pinhole would take.
A real lens bends rays first; its calibration gives distortion coefficients in OpenCV's (and
ROS's ``plumb_bob`` / ``rational_polynomial``) order ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])``.
:func:`undistort_pixels` maps a raw pixel to the ideal one with OpenCV (``cv2.undistortPoints``
with ``P = K``, so the ideal image has the same intrinsics and size); :func:`distort_pixels` is
its inverse (``cv2.projectPoints``), for writing synthetic recordings.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array

#: Numbers of coefficients OpenCV's distortion model takes.
COEFFICIENT_COUNTS = (4, 5, 8, 12, 14)
#: OpenCV's undistortion iterates until the reprojection moves less than this (px), at most
#: :data:`UNDISTORT_ITERATIONS` times (its default is a fixed 5 iterations, 1e-2 px off near the
#: corners of a strongly distorted image).
UNDISTORT_EPS_PX = 1e-12
UNDISTORT_ITERATIONS = 100


def is_distorted(dist: ArrayLike) -> bool:
    """Whether distortion coefficients ``dist`` (k,) bend anything (an empty or all-zero vector does not)."""
    d = np.asarray(dist, dtype=float).ravel()
    return bool(d.size and np.any(d != 0.0))


def undistort_pixels(z: ArrayLike, K: ArrayLike, dist: ArrayLike) -> Array:
    """Ideal pinhole pixels of raw (distorted) pixels.

    Parameters
    ----------
    z : array-like, shape (N, 2)
        Raw pixels (px) of the distorted image.
    K : array-like, shape (3, 3)
        Intrinsics (px); the ideal image uses the same ``K``.
    dist : array-like, shape (k,)
        Distortion coefficients, ``k`` in :data:`COEFFICIENT_COUNTS` (or empty).

    Returns
    -------
    ndarray, shape (N, 2)
        Ideal pixels (px). Without distortion the input is returned unchanged (bit for bit).
    """
    z = np.array(z, dtype=float).reshape(-1, 2)
    if not is_distorted(dist) or z.shape[0] == 0:
        return z
    import cv2

    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, UNDISTORT_ITERATIONS, UNDISTORT_EPS_PX)
    K = np.asarray(K, dtype=float)
    d = np.asarray(dist, dtype=float).ravel()
    out = cv2.undistortPoints(z.reshape(-1, 1, 2), K, d, P=K, criteria=criteria)
    return out.reshape(-1, 2)


def distort_pixels(z: ArrayLike, K: ArrayLike, dist: ArrayLike) -> Array:
    """Raw (distorted) pixels of ideal pinhole pixels: the inverse of :func:`undistort_pixels`.

    Parameters
    ----------
    z : array-like, shape (N, 2)
        Ideal pixels (px).
    K : array-like, shape (3, 3)
    dist : array-like, shape (k,)

    Returns
    -------
    ndarray, shape (N, 2)
        Raw pixels (px); unchanged without distortion.
    """
    z = np.array(z, dtype=float).reshape(-1, 2)
    if not is_distorted(dist) or z.shape[0] == 0:
        return z
    import cv2

    K = np.asarray(K, dtype=float)
    rays = np.column_stack([z, np.ones(len(z))]) @ np.linalg.inv(K).T
    out, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, np.asarray(dist, float).ravel())
    return out.reshape(-1, 2)
