"""ROS 2 recordings: what ``fgmc import rosbag`` and ``fgmc export rosbag`` share (CONVENTIONS, "ROS 2 recordings").

A bag is read and written with ``rosbags`` (pure Python; sqlite3 and mcap storage; no ROS
install), an optional dependency: ``pip install "fg-motioncomm[ros]"``. Its message classes come
from the ROS 2 Humble type store (:data:`TYPESTORE`), whose definitions of the messages used here
are those of every later distribution too.

This module holds the topics and their types (:class:`Topics`), the timing rule
(:class:`Timing`: the stationary views at ``T0 + j P``, step ``k`` ending at
``T0 + (n + 1 + k) P``, a detection chosen in ``(T - W, T]``), times as integer nanoseconds
(``header.stamp`` is ``sec`` and ``nanosec``; a float of Unix seconds is only 0.2 us precise), and
poses: ROS quaternions ``(x, y, z, w)``, interpolation between odometry messages (linear in
position, geodesic in rotation) and controls from two poses,
``u = (Log(R_a^T R_b), R_a^T (t_b - t_a))`` (eqs. 2, 5).
"""

from __future__ import annotations

import decimal
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.errors import InputError
from fg_motioncomm.geometry import Array, so3_exp, so3_log

#: Message types read and written.
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
POSE_WITH_COVARIANCE = "geometry_msgs/msg/PoseWithCovarianceStamped"

#: Default period of one step (s): the sender takes 7 s between waypoints (Sec. VI-A).
DEFAULT_PERIOD_S = 7.0
#: Default half-open window ``(T - W, T]`` in which a detection counts for time ``T`` (s).
DEFAULT_WINDOW_S = 1.0
#: ``metadata.yaml`` ``custom_data`` key under which ``fgmc export rosbag`` records the log's noise.
NOISE_KEY = "fgmc.noise"
#: How ``--help`` and messages ask for the optional dependency.
INSTALL_HINT = 'pip install "fg-motioncomm[ros]"'


@dataclass(frozen=True)
class Topics:
    """Topic names of a recording (CONVENTIONS' defaults)."""

    detection: str = "/sender/detection"
    odometry: str = "/receiver/odometry"
    camera_info: str = "/camera/camera_info"
    tf_static: str = "/tf_static"
    probabilities: str = "/fgmc/class_probabilities"
    hypotheses: str = "/fgmc/hypotheses"
    receiver_pose: str = "/fgmc/receiver_pose"


def require_rosbags() -> Any:
    """The ``rosbags`` package, or an ``InputError`` saying how to install it."""
    try:
        import rosbags.rosbag2  # noqa: F401
        import rosbags.typesys  # noqa: F401
    except ImportError:
        raise InputError(f"rosbag: reading and writing ROS 2 bags needs the rosbags package: {INSTALL_HINT}") from None
    import rosbags

    return rosbags


def typestore() -> Any:
    """The ROS 2 Humble type store of ``rosbags`` (message classes, CDR (de)serialisation)."""
    require_rosbags()
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


# ----------------------------------------------------------------------------- time


def nanoseconds(value: float | int | str | decimal.Decimal, field: str) -> int:
    """Seconds (a number or its text, read exactly) as integer nanoseconds.

    Raises
    ------
    InputError
        Not a finite number (``field: expected seconds, got 'abc'``).
    """
    try:
        d = decimal.Decimal(str(value).strip())
    except decimal.InvalidOperation:
        raise InputError(f"{field}: expected a number of seconds, got {value!r}") from None
    if not d.is_finite():
        raise InputError(f"{field}: expected a finite number of seconds, got {value!r}")
    return int((d * 1_000_000_000).to_integral_value(rounding=decimal.ROUND_HALF_EVEN))


def seconds_text(ns: int) -> str:
    """Integer nanoseconds as exact seconds text (``1700000042.5``)."""
    sign = "-" if ns < 0 else ""
    whole, frac = divmod(abs(int(ns)), 1_000_000_000)
    return f"{sign}{whole}" + (f".{frac:09d}".rstrip("0") if frac else "")


def stamp_ns(stamp: Any) -> int:
    """A ``builtin_interfaces/msg/Time`` as integer nanoseconds: ``sec * 1e9 + nanosec``."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@dataclass(frozen=True)
class Timing:
    """The clock of an episode in a recording (CONVENTIONS, "ROS 2 recordings").

    Parameters
    ----------
    start_ns : int
        ``T0``: the sender at waypoint 0 of the stationary execution (ns, the stamps' clock).
    period_ns : int
        ``P``: one step (ns).
    window_ns : int
        ``W``: a detection counts for time ``T`` when ``T - W < stamp <= T`` (ns); ``0 < W <= P``,
        so no detection counts twice.
    n : int
        Waypoints per class minus one.
    """

    start_ns: int
    period_ns: int
    window_ns: int
    n: int

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise InputError(f"period: must be a positive number of seconds, got {seconds_text(self.period_ns)}")
        if not 0 < self.window_ns <= self.period_ns:
            raise InputError(
                f"window: must be more than 0 and at most the period ({seconds_text(self.period_ns)} s), "
                f"got {seconds_text(self.window_ns)}"
            )

    @classmethod
    def of(cls, start: Any, period: Any, window: Any, n: int) -> Timing:
        """From seconds (numbers or text, read exactly); the messages name ``start``, ``period``, ``window``."""
        return cls(nanoseconds(start, "start"), nanoseconds(period, "period"), nanoseconds(window, "window"), int(n))

    def view_ns(self, j: int) -> int:
        """When the stationary execution's waypoint ``j`` (0..n) is viewed: ``T0 + j P``."""
        return self.start_ns + j * self.period_ns

    def step_end_ns(self, k: int) -> int:
        """``T_k = T0 + (n + 1 + k) P``: the end of step ``k`` (``k = 0``: the episode's start)."""
        return self.start_ns + (self.n + 1 + k) * self.period_ns

    def in_window(self, stamp: int, T: int) -> bool:
        """Whether a detection stamped ``stamp`` counts for time ``T`` (ns)."""
        return T - self.window_ns < stamp <= T


# ----------------------------------------------------------------------------- poses


def rotation_from_quaternion(q: ArrayLike) -> Array:
    """Rotation matrices of ROS quaternions ``(x, y, z, w)``, shape (..., 4) -> (..., 3, 3) (normalised first)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=-2,
    )


def quaternion_from_rotation(R: ArrayLike) -> Array:
    """The ROS quaternion ``(x, y, z, w)`` (``w >= 0``) of a rotation matrix, shape (3, 3) -> (4,)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.empty(4)
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
        q[3] = (R[k, j] - R[j, k]) / s
    q = q / np.linalg.norm(q)
    return -q if q[3] < 0 else q


def interpolate_pose(stamps: Array, R: Array, t: Array, T: int, max_gap_ns: int) -> tuple[Array, Array] | None:
    """The pose at time ``T`` between the messages around it; ``None`` when they do not bracket ``T``.

    Parameters
    ----------
    stamps : ndarray of int, shape (N,)
        Message times (ns), sorted.
    R : ndarray, shape (N, 3, 3)
        Orientations (body w.r.t. the odometry frame).
    t : ndarray, shape (N, 3)
        Positions (m).
    T : int
        The time (ns).
    max_gap_ns : int
        Messages further apart than this do not bracket anything (a gap in the odometry).

    Returns
    -------
    (ndarray (3, 3), ndarray (3,)) or None
        ``R(T) = R_a Exp(f Log(R_a^T R_b))`` and ``t(T) = t_a + f (t_b - t_a)`` with
        ``f = (T - T_a) / (T_b - T_a)``; the message itself when one is stamped ``T``.
    """
    b = int(np.searchsorted(stamps, T, side="left"))
    if b < len(stamps) and stamps[b] == T:
        return R[b], t[b]
    a = b - 1
    if a < 0 or b >= len(stamps) or stamps[b] - stamps[a] > max_gap_ns:
        return None
    f = (T - int(stamps[a])) / (int(stamps[b]) - int(stamps[a]))
    Rab = so3_log(R[a].T @ R[b])
    return R[a] @ so3_exp(f * Rab), t[a] + f * (t[b] - t[a])


def control_between(Ra: Array, ta: Array, Rb: Array, tb: Array) -> Array:
    """The control ``u`` (6,) that takes pose ``a`` to pose ``b``: ``(Log(R_a^T R_b), R_a^T (t_b - t_a))``."""
    return np.concatenate([so3_log(Ra.T @ Rb), Ra.T @ (tb - ta)])
