"""Camera calibrations: OpenCV calibration files, ROS ``camera_info`` YAML, and ``CameraInfo`` messages.

``--camera FILE`` (``fgmc simulate``, ``run``, ``replay``, ``import rosbag``) reads, with
``cv2.FileStorage``:

- an **OpenCV calibration** (YAML or XML, as ``cv2.FileStorage`` writes it and OpenCV's
  calibration samples save it): ``camera_matrix`` (3 x 3 ``!!opencv-matrix``),
  ``distortion_coefficients`` (1 x k or k x 1, k in 4, 5, 8, 12, 14), ``image_width``,
  ``image_height``;
- a **ROS camera_info YAML** (``camera_calibration_parsers``, what ``ros2 run camera_calibration``
  saves): the same keys with ``{rows, cols, data}`` matrices, plus ``distortion_model``
  (``plumb_bob`` or ``rational_polynomial``).

``distortion_coefficients`` may be left out (an undistorted camera). :func:`calibration_from_values`
checks the numbers of any source (also a ``sensor_msgs/msg/CameraInfo`` message) with one-line
errors that name the field and the value: ``K`` must be ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``
with ``fx, fy > 0`` (an all-zero ``K``, an uncalibrated driver's, is refused as such).

The model's camera is an ideal pinhole (:mod:`~fg_motioncomm.models.distortion`): a
:class:`Calibration` gives it ``K`` and the image size (:meth:`Calibration.camera`) and keeps the
distortion apart, for undistorting raw detections (:meth:`Calibration.undistort`).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.jsonio import short_repr
from fg_motioncomm.geometry import Array
from fg_motioncomm.models.camera import R_CB_FORWARD, Camera
from fg_motioncomm.models.distortion import COEFFICIENT_COUNTS, is_distorted, undistort_pixels

#: ROS distortion models read, with their numbers of coefficients (OpenCV's order).
DISTORTION_MODELS = {"plumb_bob": (5,), "rational_polynomial": (8,)}

#: The field names of a calibration in a file (OpenCV and ROS YAML share them).
FILE_FIELDS = {
    "K": "camera_matrix",
    "dist": "distortion_coefficients",
    "model": "distortion_model",
    "width": "image_width",
    "height": "image_height",
}
#: The field names of a ``sensor_msgs/msg/CameraInfo`` message.
MESSAGE_FIELDS = {"K": "k", "dist": "d", "model": "distortion_model", "width": "width", "height": "height"}


@dataclass(frozen=True, eq=False)
class Calibration:
    """A checked camera calibration.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
        Intrinsics (px).
    dist : ndarray, shape (k,)
        Distortion coefficients in OpenCV's order (``k = 0``: none).
    width, height : int
        Image size (px).
    model : str
        ``"plumb_bob"``, ``"rational_polynomial"``, ``"opencv"`` (an OpenCV file: the model is
        the number of coefficients) or ``"none"``.
    source : str
        Where it came from, for messages (``"calib.yaml (OpenCV calibration)"``).
    """

    K: Array
    dist: Array
    width: int
    height: int
    model: str
    source: str

    @property
    def distorted(self) -> bool:
        """Whether the distortion coefficients bend anything."""
        return is_distorted(self.dist)

    def camera(self, R_cb: ArrayLike | None = None, t_cb: ArrayLike | None = None) -> Camera:
        """The ideal pinhole camera of this calibration with a mount (default: the paper's forward camera).

        Parameters
        ----------
        R_cb : array-like, shape (3, 3), optional
            Camera orientation in the body frame.
        t_cb : array-like, shape (3,), optional
            Camera position in the body frame (m).
        """
        return Camera(
            K=self.K,
            R_cb=R_CB_FORWARD.copy() if R_cb is None else np.asarray(R_cb, dtype=float),
            t_cb=np.zeros(3) if t_cb is None else np.asarray(t_cb, dtype=float),
            width=self.width,
            height=self.height,
        )

    def undistort(self, z: ArrayLike) -> Array:
        """Ideal pixels (N, 2) of raw pixels ``z`` (N, 2) (px); unchanged without distortion."""
        return undistort_pixels(z, self.K, self.dist)

    def describe(self) -> str:
        """One phrase: size, focal lengths, distortion."""
        fx, fy = self.K[0, 0], self.K[1, 1]
        dist = f"{self.model} distortion" if self.distorted else "no distortion"
        return f"{self.width} x {self.height}, fx {fx:.1f}, fy {fy:.1f} px, {dist}"


def calibration_from_values(
    K: Any, dist: Any, model: Any, width: Any, height: Any, *, prefix: str, fields: dict[str, str], source: str
) -> Calibration:
    """Check the numbers of a calibration and build it.

    Parameters
    ----------
    K : sequence of 9 numbers, or 3 x 3
        Intrinsics, row-major.
    dist : sequence of numbers or None
        Distortion coefficients (``None`` or empty: none).
    model : str or None
        The ROS distortion model; ``None`` for an OpenCV file (the number of coefficients says it).
    width, height : int
        Image size (px).
    prefix : str
        Put before field names in messages (``"camera_info."``, ``"calib.yaml: "``).
    fields : dict
        The source's names of ``K``, ``dist``, ``model``, ``width``, ``height``
        (:data:`FILE_FIELDS` or :data:`MESSAGE_FIELDS`).
    source : str
        :attr:`Calibration.source`.

    Raises
    ------
    InputError
        One line: ``camera_info.k: [0, 0, ...] is all zeros: the camera is not calibrated``.
    """

    def name(key: str) -> str:
        return prefix + fields[key]

    size = []
    for key, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) <= 0:
            raise InputError(f"{name(key)}: expected a positive number of pixels, got {short_repr(value)}")
        size.append(int(value))
    try:
        k = np.array(K, dtype=float).ravel()
    except (TypeError, ValueError):
        raise InputError(f"{name('K')}: expected 9 numbers (3 x 3, row-major), got {short_repr(K)}") from None
    if k.size != 9 or not np.all(np.isfinite(k)):
        raise InputError(f"{name('K')}: expected 9 finite numbers (3 x 3, row-major), got {short_repr(k.tolist())}")
    if not np.any(k):
        raise InputError(f"{name('K')}: is all zeros: the camera is not calibrated")
    Km = k.reshape(3, 3)
    if not (np.all(Km[2] == [0.0, 0.0, 1.0]) and Km[1, 0] == 0.0 and Km[0, 0] > 0.0 and Km[1, 1] > 0.0):
        raise InputError(
            f"{name('K')}: {short_repr(Km.tolist())} is not a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
            "with fx, fy > 0"
        )
    try:
        d = np.zeros(0) if dist is None else np.array(dist, dtype=float).ravel()
    except (TypeError, ValueError):
        raise InputError(f"{name('dist')}: expected numbers, got {short_repr(dist)}") from None
    if not np.all(np.isfinite(d)):
        raise InputError(f"{name('dist')}: expected finite numbers, got {short_repr(d.tolist())}")
    if model is None:
        label = "opencv" if is_distorted(d) else "none"
        if d.size and d.size not in COEFFICIENT_COUNTS:
            counts = ", ".join(str(c) for c in COEFFICIENT_COUNTS)
            raise InputError(f"{name('dist')}: expected {counts} coefficients, got {d.size}: {short_repr(d.tolist())}")
    else:
        label = str(model)
        if label in DISTORTION_MODELS:
            if d.size not in DISTORTION_MODELS[label] and is_distorted(d):
                want = " or ".join(str(c) for c in DISTORTION_MODELS[label])
                raise InputError(
                    f"{name('dist')}: {label} has {want} coefficients, got {d.size}: {short_repr(d.tolist())}"
                )
        elif is_distorted(d):
            known = ", ".join(DISTORTION_MODELS)
            raise InputError(f"{name('model')}: {label!r} is not a distortion model fgmc undoes (it reads {known})")
        if not is_distorted(d):
            label = "none"
    return Calibration(K=Km, dist=d, width=size[0], height=size[1], model=label, source=source)


# ----------------------------------------------------------------------------- files


def _numbers(node: Any, field: str) -> list[float]:
    """The numbers of a ``cv2.FileNode``: a matrix (``!!opencv-matrix`` or ``{rows, cols, data}``) or a list."""
    data = node.getNode("data") if node.isMap() else node
    if not data.isSeq():
        raise InputError(f"{field}: expected a matrix (rows, cols, data) or a list of numbers")
    out = []
    for i in range(data.size()):
        item = data.at(i)
        if not (item.isReal() or item.isInt()):
            raise InputError(f"{field}: entry {i} is not a number")
        out.append(float(item.real()))
    if node.isMap() and not node.getNode("rows").empty() and not node.getNode("cols").empty():
        rows, cols = int(node.getNode("rows").real()), int(node.getNode("cols").real())
        if rows * cols != len(out):
            raise InputError(f"{field}: rows x cols = {rows} x {cols} but {len(out)} numbers in data")
    return out


def _integer(node: Any) -> Any:
    """An ``int`` node as an int; anything else as itself (for the message), ``None`` if not a scalar."""
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    return node.string() if node.isString() else None


def load_calibration(path: str | os.PathLike[str]) -> Calibration:
    """Read an OpenCV calibration (YAML/XML) or a ROS ``camera_info`` YAML file.

    Raises
    ------
    InputError
        One line naming the file and the field: ``calib.yaml: camera_matrix: missing ...``.
    """
    p = Path(path)
    shown = os.fspath(p)
    if not p.is_file():
        raise InputError(
            f"{shown}: no such file" if not p.exists() else f"{shown}: is a folder, not a calibration file"
        )
    if not os.access(p, os.R_OK):
        raise InputError(f"{shown}: cannot read: permission denied")
    import cv2

    try:
        fs = cv2.FileStorage(shown, cv2.FILE_STORAGE_READ)
    except (SystemError, cv2.error) as err:
        raise InputError(f"{shown}: not an OpenCV or ROS calibration file: {_parse_error(err)}") from None
    try:
        if not fs.isOpened():
            raise InputError(f"{shown}: not an OpenCV or ROS calibration file")
        root = fs.root()
        if not root.isMap():
            raise InputError(f"{shown}: not an OpenCV or ROS calibration file (no camera_matrix, image_width, ...)")
        nodes = {key: fs.getNode(name) for key, name in FILE_FIELDS.items()}
        for key in ("K", "width", "height"):
            if nodes[key].empty():
                raise InputError(
                    f"{shown}: {FILE_FIELDS[key]}: missing (a calibration file has camera_matrix, "
                    "distortion_coefficients, image_width and image_height)"
                )
        K = _numbers(nodes["K"], f"{shown}: camera_matrix")
        dist = None if nodes["dist"].empty() else _numbers(nodes["dist"], f"{shown}: distortion_coefficients")
        ros = not nodes["model"].empty()
        model = nodes["model"].string() if ros else None
        width = _integer(nodes["width"])
        height = _integer(nodes["height"])
    finally:
        fs.release()
    source = f"{shown} ({'ROS camera_info YAML' if ros else 'OpenCV calibration'})"
    return calibration_from_values(
        K, dist, model, width, height, prefix=f"{shown}: ", fields=FILE_FIELDS, source=source
    )


def _parse_error(err: BaseException) -> str:
    """OpenCV's parse error (held in the exception's cause) as ``line 3: Missing , between the elements``."""
    text = str(err.__cause__ or err.__context__ or err)
    m = re.search(r"\((\d+)\): ([^']*)'?\s*$", text.strip())
    return f"line {m.group(1)}: {m.group(2).strip()}" if m else text.strip().splitlines()[-1]
