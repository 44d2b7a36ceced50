"""Pinhole camera on the receiver (eqs. 6-9): intrinsics ``K``, mounting ``R_cb``, ``t_cb``.

Frames (``CONVENTIONS.md``): the camera frame is optical (z along the optical axis, x right,
y down); ``p_body = R_cb p_cam + t_cb``. A point projects as
``p_cam = R_cb^T (Exp(omega)^T (x - t)) - R_cb^T t_cb`` and ``z = (K p_cam)[:2] / (K p_cam)[2]``.
A point behind the camera (depth <= ``min_depth``) or outside the image is not observed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array

#: How far outside the image (in image sizes) a hypothesis may predict the sender and still be
#: updated by a detection (:meth:`Camera.can_explain`). Beyond it the sender is predicted so close
#: to the camera plane, or so far off, that eq. 15's linearisation means nothing: in the physics
#: world's random-policy episodes a hypothesis predicting the sender 4500-33000 px off, a few
#: centimetres in front of the lens, had a Jacobian of 1e5-3e6 px per unit, took the detection at
#: a Mahalanobis distance of 1 and left a covariance with eigenvalues of 1e-11 (iSAM2 then found
#: its graph indeterminate and ended the episode).
EXPLAIN_MARGIN = 1.0

#: Forward-facing camera of the paper: optical axis = body x, image right = body -y.
R_CB_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True, eq=False)
class Camera:
    """Calibrated pinhole camera mounted on the receiver.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
        Intrinsic matrix (px), upper triangular with ``K[2] = (0, 0, 1)``.
    R_cb : ndarray, shape (3, 3)
        Camera orientation in the body frame.
    t_cb : ndarray, shape (3,)
        Camera position in the body frame (m).
    width, height : int
        Image size (px). A pixel ``(u, v)`` is inside when ``0 <= u < width`` and
        ``0 <= v < height``.
    min_depth : float
        Points with camera depth at or below this (m) are "behind the camera".
    """

    K: Array
    R_cb: Array = field(default_factory=lambda: R_CB_FORWARD.copy())
    t_cb: Array = field(default_factory=lambda: np.zeros(3))
    width: int = 640
    height: int = 480
    min_depth: float = 1e-3

    def __post_init__(self) -> None:
        for name, shape in (("K", (3, 3)), ("R_cb", (3, 3)), ("t_cb", (3,))):
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(f"camera.{name}: expected a finite array of shape {shape}, got {value.tolist()!r}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if not np.allclose(self.K[2], [0.0, 0.0, 1.0]) or self.K[1, 0] != 0.0 or self.K[0, 0] <= 0 or self.K[1, 1] <= 0:
            raise ValueError(
                f"camera.K: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {self.K.tolist()}"
            )
        if not np.allclose(self.R_cb @ self.R_cb.T, np.eye(3), atol=1e-9) or np.linalg.det(self.R_cb) < 0:
            raise ValueError(f"camera.R_cb: not a rotation matrix: {self.R_cb.tolist()}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(f"camera.width/height: must be positive, got {self.width} x {self.height}")

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view (deg) for a centred principal point."""
        fx, fy = self.K[0, 0], self.K[1, 1]
        return (
            math.degrees(2 * math.atan(self.width / (2 * fx))),
            math.degrees(2 * math.atan(self.height / (2 * fy))),
        )

    def to_camera(self, p_body: ArrayLike) -> Array:
        """Body-frame points to camera-frame points, shape (..., 3) -> (..., 3)."""
        p = np.asarray(p_body, dtype=float) - self.t_cb
        return p @ self.R_cb  # R_cb^T p, batched over rows

    def pixels(self, p_cam: ArrayLike) -> Array:
        """Camera-frame points to pixels (eq. 6), shape (..., 3) -> (..., 2)."""
        q = np.asarray(p_cam, dtype=float) @ self.K.T
        return q[..., :2] / q[..., 2:3]

    def inside(self, z: ArrayLike, depth: ArrayLike) -> Array:
        """Whether pixels ``z`` (..., 2) with camera depths (...) are observed (..., bool)."""
        return self.can_explain(z, depth, margin=0.0)

    def can_explain(self, z_hat: ArrayLike, depth: ArrayLike, margin: float | None = None) -> Array:
        """Whether a hypothesis predicting pixels ``z_hat`` (..., 2) at depths (...) may explain a detection.

        True when the sender is in front of the camera (``depth > min_depth``) and its predicted
        pixel lies within ``margin`` image sizes of the image (:data:`EXPLAIN_MARGIN` when
        ``None``), ``-m W <= u < (1 + m) W`` and the same for ``v``. Otherwise eq. 15's
        linearisation has no meaning for a detection in the image: the estimators score it as
        clutter and keep the prediction (as behind the camera).
        """
        z = np.asarray(z_hat, dtype=float)
        depth = np.asarray(depth, dtype=float)
        m = EXPLAIN_MARGIN if margin is None else float(margin)
        mw, mh = m * self.width, m * self.height
        with np.errstate(invalid="ignore"):
            return (
                (depth > self.min_depth)
                & (z[..., 0] >= -mw)
                & (z[..., 0] < self.width + mw)
                & (z[..., 1] >= -mh)
                & (z[..., 1] < self.height + mh)
                & np.all(np.isfinite(z), axis=-1)
            )

    def clutter_log_density(self, false_alarm: float = 1e-3) -> float:
        """Log-density (per px^2) of a false detection: probability ``false_alarm`` spread uniformly
        over the image. The estimators score a detection with it under a hypothesis that puts its
        sender behind the camera (where eq. 15 has no meaning)."""
        return math.log(false_alarm / (self.width * self.height))

    def to_dict(self) -> dict:
        """The ``camera`` object of a ``fgmc-episode/1`` log."""
        return {
            "width": int(self.width),
            "height": int(self.height),
            "K": self.K.tolist(),
            "R_cb": self.R_cb.tolist(),
            "t_cb": self.t_cb.tolist(),
        }


def paper_camera() -> Camera:
    """The paper's camera: 640 x 480, FoV 80.1 x 64.5 deg, forward facing, at the body origin."""
    fx = 320.0 / math.tan(math.radians(80.1) / 2)
    fy = 240.0 / math.tan(math.radians(64.5) / 2)
    K = np.array([[fx, 0.0, 320.0], [0.0, fy, 240.0], [0.0, 0.0, 1.0]])
    return Camera(K=K)
