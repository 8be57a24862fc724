"""Decoded ROS messages (rosbags or genpy objects) to dynmap records."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from dynmap_cli.records import (
    Grid,
    Odometry,
    Pose2D,
    Record,
    Scan,
    Transform,
    strip_frame,
    yaw_from_quaternion,
)


def stamp_ns(stamp: Any) -> int:
    """ROS 2 ``sec/nanosec`` or ROS 1 (genpy) ``secs/nsecs`` to int nanoseconds."""
    sec = getattr(stamp, "sec", None)
    if sec is not None:
        return int(sec) * 1_000_000_000 + int(stamp.nanosec)
    return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)


def _yaw(q: Any) -> float:
    return yaw_from_quaternion(float(q.x), float(q.y), float(q.z), float(q.w))


def scan_record(msg: Any, topic: str, stamp: int) -> Scan:
    """``sensor_msgs/LaserScan`` to a :class:`Scan`."""
    ranges = msg.ranges
    if not isinstance(ranges, np.ndarray) or ranges.dtype != np.float32:
        ranges = np.asarray(ranges, dtype=np.float32)
    return Scan(
        stamp=stamp,
        header_stamp=stamp_ns(msg.header.stamp),
        topic=topic,
        frame=strip_frame(msg.header.frame_id),
        angle_min=float(msg.angle_min),
        angle_increment=float(msg.angle_increment),
        range_min=float(msg.range_min),
        range_max=float(msg.range_max),
        ranges=ranges,
        angle_max_msg=float(msg.angle_max),
    )


def odometry_record(msg: Any, topic: str, stamp: int) -> Odometry:
    """``nav_msgs/Odometry`` to an :class:`Odometry`."""
    pose = msg.pose.pose
    return Odometry(
        stamp=stamp,
        header_stamp=stamp_ns(msg.header.stamp),
        topic=topic,
        frame=strip_frame(msg.header.frame_id),
        child=strip_frame(msg.child_frame_id),
        x=float(pose.position.x),
        y=float(pose.position.y),
        yaw=_yaw(pose.orientation),
    )


def transform_records(msg: Any, topic: str, stamp: int, *, static: bool) -> list[Transform]:
    """``tf2_msgs/TFMessage`` (or ROS 1 ``tf/tfMessage``) to :class:`Transform` records."""
    out = []
    for tfs in msg.transforms:
        tr = tfs.transform
        out.append(
            Transform(
                stamp=stamp,
                header_stamp=stamp_ns(tfs.header.stamp),
                topic=topic,
                parent=strip_frame(tfs.header.frame_id),
                child=strip_frame(tfs.child_frame_id),
                x=float(tr.translation.x),
                y=float(tr.translation.y),
                yaw=_yaw(tr.rotation),
                static=static,
            )
        )
    return out


def grid_record(msg: Any, topic: str, stamp: int) -> Grid:
    """``nav_msgs/OccupancyGrid`` to a :class:`Grid`.

    The data keeps its length as stored; a length that disagrees with
    ``width * height`` is reported by :func:`check_grid` users, not reshaped here.
    """
    info = msg.info
    data = msg.data
    arr = np.asarray(data)
    if arr.dtype != np.int8:
        arr = arr.astype(np.int16).astype(np.int8)
    width, height = int(info.width), int(info.height)
    if arr.size == width * height:
        arr = arr.reshape(height, width)
    origin = info.origin
    return Grid(
        stamp=stamp,
        header_stamp=stamp_ns(msg.header.stamp),
        topic=topic,
        frame=strip_frame(msg.header.frame_id),
        resolution=float(info.resolution),
        width=width,
        height=height,
        origin=Pose2D(float(origin.position.x), float(origin.position.y), _yaw(origin.orientation)),
        data=arr,
    )


def records_of(kind: str, msg: Any, topic: str, stamp: int, *, static: bool) -> list[Record]:
    """Records of a decoded message of the given ``kind`` (scan, odom, tf, map)."""
    if kind == "scan":
        return [scan_record(msg, topic, stamp)]
    if kind == "odom":
        return [odometry_record(msg, topic, stamp)]
    if kind == "tf":
        return list(transform_records(msg, topic, stamp, static=static))
    return [grid_record(msg, topic, stamp)]


_U32 = struct.Struct("<I")
_HDR1 = struct.Struct("<III")  # ROS 1 header: seq, secs, nsecs
_STAMP2 = struct.Struct("<iI")  # ROS 2 builtin_interfaces/Time: sec, nanosec
_SCAN_FLOATS = struct.Struct("<7f")  # angle_min .. range_max


def _scan_tail(
    data: bytes | memoryview, pos: int, *, stamp: int, header_stamp: int, frame: str, topic: str
) -> Scan | None:
    """The seven floats and the ranges array of a LaserScan body starting at ``pos``."""
    if pos + 32 > len(data):
        return None
    amin, amax, inc, _tinc, _stime, rmin, rmax = _SCAN_FLOATS.unpack_from(data, pos)
    pos += 28
    (n,) = _U32.unpack_from(data, pos)
    pos += 4
    if pos + 4 * n > len(data):
        return None
    ranges = np.frombuffer(data, dtype="<f4", count=n, offset=pos)
    return Scan(stamp, header_stamp, topic, strip_frame(frame), amin, inc, rmin, rmax, ranges, None, amax)


def fast_scan_ros1(data: bytes | memoryview, topic: str, stamp: int) -> Scan | None:
    """Decode a ROS 1 ``sensor_msgs/LaserScan`` without a generic deserialiser.

    Returns ``None`` when the bytes do not fit the layout (the caller then uses
    the generic deserialiser, which reports the problem).
    """
    if len(data) < 16:
        return None
    _seq, secs, nsecs = _HDR1.unpack_from(data, 0)
    (flen,) = _U32.unpack_from(data, 12)
    pos = 16 + flen
    if pos > len(data):
        return None
    frame = bytes(data[16:pos]).decode("utf-8", "replace")
    return _scan_tail(data, pos, stamp=stamp, header_stamp=secs * 1_000_000_000 + nsecs, frame=frame, topic=topic)


def fast_scan_cdr(data: bytes | memoryview, topic: str, stamp: int) -> Scan | None:
    """Decode a little-endian CDR ``sensor_msgs/LaserScan``; ``None`` when it does not fit."""
    if len(data) < 16 or data[1] != 1:  # encapsulation 0x0001 = CDR little endian
        return None
    sec, nanosec = _STAMP2.unpack_from(data, 4)
    (slen,) = _U32.unpack_from(data, 12)
    if slen == 0 or 16 + slen > len(data):
        return None
    frame = bytes(data[16 : 16 + slen - 1]).decode("utf-8", "replace")
    body = 16 + slen
    body += (-(body - 4)) % 4  # CDR alignment is relative to the end of the encapsulation header
    return _scan_tail(data, body, stamp=stamp, header_stamp=sec * 1_000_000_000 + nanosec, frame=frame, topic=topic)


_F64X7 = struct.Struct("<7d")


def _transform(
    data: bytes | memoryview,
    pos: int,
    stamp: int,
    header_stamp: int,
    topic: str,
    parent: str,
    child: str,
    *,
    static: bool,
) -> Transform:
    """The planar part of a ``geometry_msgs/Transform`` (7 float64 at ``pos``) as a :class:`Transform`."""
    x, y, _z, qx, qy, qz, qw = _F64X7.unpack_from(data, pos)
    return Transform(
        stamp,
        header_stamp,
        topic,
        strip_frame(parent),
        strip_frame(child),
        x,
        y,
        yaw_from_quaternion(qx, qy, qz, qw),
        static,
    )


def _ros1_string(data: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(data, pos)
    pos += 4
    if pos + n > len(data):
        raise ValueError("string beyond the message")
    return bytes(data[pos : pos + n]).decode("utf-8", "replace"), pos + n


def fast_tf_ros1(data: bytes | memoryview, topic: str, stamp: int, *, static: bool) -> list[Transform] | None:
    """Decode a ROS 1 ``tf2_msgs/TFMessage`` (or ``tf/tfMessage``); ``None`` when the bytes do not fit."""
    try:
        (count,) = _U32.unpack_from(data, 0)
        pos = 4
        out = []
        for _ in range(count):
            _seq, secs, nsecs = _HDR1.unpack_from(data, pos)
            parent, pos = _ros1_string(data, pos + 12)
            child, pos = _ros1_string(data, pos)
            out.append(_transform(data, pos, stamp, secs * 1_000_000_000 + nsecs, topic, parent, child, static=static))
            pos += 56
    except (struct.error, ValueError):
        return None
    return out if pos == len(data) else None


def _cdr_string(data: bytes | memoryview, pos: int) -> tuple[str, int]:
    pos += (-(pos - 4)) % 4
    (n,) = _U32.unpack_from(data, pos)
    pos += 4
    if n == 0 or pos + n > len(data):
        raise ValueError("string beyond the message")
    return bytes(data[pos : pos + n - 1]).decode("utf-8", "replace"), pos + n


def fast_tf_cdr(data: bytes | memoryview, topic: str, stamp: int, *, static: bool) -> list[Transform] | None:
    """Decode a little-endian CDR ``tf2_msgs/TFMessage``; ``None`` when the bytes do not fit."""
    if len(data) < 8 or data[1] != 1:
        return None
    try:
        (count,) = _U32.unpack_from(data, 4)
        pos = 8
        out = []
        for _ in range(count):
            pos += (-(pos - 4)) % 4
            sec, nanosec = _STAMP2.unpack_from(data, pos)
            parent, pos = _cdr_string(data, pos + 8)
            child, pos = _cdr_string(data, pos)
            pos += (-(pos - 4)) % 8
            out.append(_transform(data, pos, stamp, sec * 1_000_000_000 + nanosec, topic, parent, child, static=static))
            pos += 56
    except (struct.error, ValueError):
        return None
    return out if len(data) - pos < 8 else None
