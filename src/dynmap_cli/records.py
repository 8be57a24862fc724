"""Typed records that flow from the readers to the replay and the core.

Every stamp is an ``int`` in nanoseconds.  ``stamp`` is the log (receive) time,
the clock of a replay; ``header_stamp`` is the stamp the message carried itself
(equal to ``stamp`` for formats without one).  Frame ids never start with ``/``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose: position in metres, heading ``yaw`` in radians."""

    x: float
    y: float
    yaw: float


@dataclass(frozen=True, slots=True)
class Scan:
    """One planar laser scan (``sensor_msgs/LaserScan``, CARMEN ``FLASER``).

    Attributes:
        ranges: float32, shape (n,), beam ``i`` at ``angle_min + i * angle_increment``.
        pose: pose of the sensor in the log's own world frame, when the format
            carries one (CARMEN); ``None`` for ROS logs (pose comes from TF).
    """

    stamp: int
    header_stamp: int
    topic: str
    frame: str
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: NDArray[np.float32] = field(repr=False)
    pose: Pose2D | None = None
    angle_max_msg: float = math.nan  # the message's own angle_max (NaN where the format has none)

    @property
    def beams(self) -> int:
        """Number of beams."""
        return int(self.ranges.shape[0])

    @property
    def angle_max(self) -> float:
        """Angle of the last beam."""
        return self.angle_min + self.angle_increment * max(self.beams - 1, 0)


@dataclass(frozen=True, slots=True)
class Odometry:
    """Planar odometry: pose of ``child`` in ``frame`` (``nav_msgs/Odometry``, CARMEN ``ODOM``)."""

    stamp: int
    header_stamp: int
    topic: str
    frame: str
    child: str
    x: float
    y: float
    yaw: float


@dataclass(frozen=True, slots=True)
class Transform:
    """One planar transform ``parent -> child`` from ``/tf`` or ``/tf_static``."""

    stamp: int
    header_stamp: int
    topic: str
    parent: str
    child: str
    x: float
    y: float
    yaw: float
    static: bool


@dataclass(frozen=True, slots=True)
class Grid:
    """An occupancy grid (``nav_msgs/OccupancyGrid``).

    Attributes:
        data: int8, shape (height, width), row 0 = lowest y (OccupancyGrid order),
            0..100 occupancy in percent, -1 unknown.
    """

    stamp: int
    header_stamp: int
    topic: str
    frame: str
    resolution: float
    width: int
    height: int
    origin: Pose2D
    data: NDArray[np.int8] = field(repr=False)


Record = Scan | Odometry | Transform | Grid


def strip_frame(frame: str) -> str:
    """Return a frame id without its leading slashes (``/laser`` -> ``laser``)."""
    return frame.lstrip("/")


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about z) of a quaternion; not required to be unit length.

    NaN for a quaternion of (near) zero length or with a NaN: it is no rotation, and the
    pose built from it is then skipped (and counted) as not finite.
    """
    n2 = x * x + y * y + z * z + w * w
    if not n2 > 1e-12 or not math.isfinite(n2):
        return math.nan
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)
