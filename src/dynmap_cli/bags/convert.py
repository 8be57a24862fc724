"""Decoded ROS messages (rosbags or genpy objects) to dynmap records."""

from __future__ import annotations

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
