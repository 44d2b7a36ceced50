"""``--camera FILE``: a camera calibration file for ``simulate``, ``run``, ``replay`` and ``import rosbag``.

The file is an OpenCV calibration (YAML/XML) or a ROS ``camera_info`` YAML
(:func:`~fg_motioncomm.formats.calibration.load_calibration`). The model's camera is an ideal
pinhole: the file gives its ``K`` and image size. Its distortion coefficients are undone on raw
detections (``import rosbag``); ``simulate`` and ``run`` simulate the ideal pinhole (their pixels
are those of undistorted detections) and ``replay`` takes a log's pixels as the pinhole's, as the
format says; both say so in one line on stderr when the file has distortion.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fg_motioncomm.formats.calibration import Calibration

CAMERA_HELP = (
    "camera calibration file: OpenCV calibration YAML/XML (camera_matrix, distortion_coefficients, image_width, "
    "image_height) or ROS camera_info YAML"
)


def add_camera_option(p: argparse.ArgumentParser, default: str) -> None:
    """``--camera FILE``; ``default`` says what is used without it."""
    p.add_argument("--camera", default=None, metavar="FILE", help=f"{CAMERA_HELP} (default: {default})")


def calibration_from(args: argparse.Namespace) -> Calibration | None:
    """The checked calibration of ``--camera``, or ``None``; a refusal names ``--camera``."""
    if getattr(args, "camera", None) is None:
        return None
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.calibration import load_calibration

    try:
        return load_calibration(args.camera)
    except InputError as err:
        raise InputError(f"--camera: {err}") from None


def note_distortion(calibration: Calibration | None, what: str) -> None:
    """Say on stderr, in one line, that a calibration's distortion is not applied to ``what``."""
    if calibration is not None and calibration.distorted:
        print(f"note: --camera {calibration.source} has {calibration.model} distortion; {what} (docs/real-robot.md)",
              file=sys.stderr)  # fmt: skip
