"""Serialise simulated messages into ROS 1 bags, ROS 2 bags (sqlite3, mcap) and plain MCAP."""

from __future__ import annotations

import math
import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from dynmap_cli.errors import DynmapError

TYPES = {
    "scan": "sensor_msgs/msg/LaserScan",
    "odom": "nav_msgs/msg/Odometry",
    "tf": "tf2_msgs/msg/TFMessage",
    "tf_static": "tf2_msgs/msg/TFMessage",
    "map": "nav_msgs/msg/OccupancyGrid",
}

_FOREVER = QosTime(sec=9223372036, nsec=854775807)
STATIC_QOS = Qos(
    history=QosHistory.KEEP_LAST,
    depth=1,
    reliability=QosReliability.RELIABLE,
    durability=QosDurability.TRANSIENT_LOCAL,
    deadline=_FOREVER,
    lifespan=_FOREVER,
    liveliness=QosLiveliness.AUTOMATIC,
    liveliness_lease_duration=_FOREVER,
    avoid_ros_namespace_conventions=False,
)


class _Builder:
    """Makes rosbags message objects for one typestore (ROS 1 headers carry a seq)."""

    def __init__(self, store: Typestore, *, ros1: bool) -> None:
        self.s = store
        self.ros1 = ros1
        self.t = store.types
        self.seq = 0

    def header(self, stamp: int, frame: str) -> Any:
        time = self.t["builtin_interfaces/msg/Time"](sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
        if self.ros1:
            self.seq += 1
            return self.t["std_msgs/msg/Header"](seq=self.seq, stamp=time, frame_id=frame)
        return self.t["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    def quat(self, yaw: float) -> Any:
        return self.t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))

    def pose(self, x: float, y: float, yaw: float) -> Any:
        return self.t["geometry_msgs/msg/Pose"](
            position=self.t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=self.quat(yaw)
        )

    def build(self, kind: str, stamp: int, d: dict[str, Any]) -> Any:
        t = self.t
        if kind == "scan":
            return t["sensor_msgs/msg/LaserScan"](
                header=self.header(stamp, "laser"),
                angle_min=d["angle_min"],
                angle_max=d["angle_min"] + d["angle_increment"] * (len(d["ranges"]) - 1),
                angle_increment=d["angle_increment"],
                time_increment=0.0,
                scan_time=d["scan_time"],
                range_min=d["range_min"],
                range_max=d["range_max"],
                ranges=d["ranges"],
                intensities=np.zeros(0, np.float32),
            )
        if kind == "odom":
            x, y, yaw = d["pose"]
            cov = np.zeros(36, np.float64)
            return t["nav_msgs/msg/Odometry"](
                header=self.header(stamp, "odom"),
                child_frame_id="base_link",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(x, y, yaw), covariance=cov),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](
                        linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                        angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                    ),
                    covariance=cov,
                ),
            )
        if kind in {"tf", "tf_static"}:
            tfs = []
            for parent, child, (x, y, yaw) in d["transforms"]:
                tfs.append(
                    t["geometry_msgs/msg/TransformStamped"](
                        header=self.header(stamp, parent),
                        child_frame_id=child,
                        transform=t["geometry_msgs/msg/Transform"](
                            translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0), rotation=self.quat(yaw)
                        ),
                    )
                )
            return t["tf2_msgs/msg/TFMessage"](transforms=tfs)
        ox, oy = d["origin"]
        info = t["nav_msgs/msg/MapMetaData"](
            map_load_time=t["builtin_interfaces/msg/Time"](sec=stamp // 1_000_000_000, nanosec=0),
            resolution=float(d["resolution"]),
            width=int(d["width"]),
            height=int(d["height"]),
            origin=self.pose(ox, oy, 0.0),
        )
        return t["nav_msgs/msg/OccupancyGrid"](
            header=self.header(stamp, "map"), info=info, data=np.ascontiguousarray(d["data"]).reshape(-1)
        )


def write_log(
    messages: Iterable[Any],
    path: Path,
    fmt: str,
    *,
    epoch_ns: int,
    compression: str | None = None,
    chunk_bytes: int | None = None,
) -> int:
    """Write emitted messages to ``path`` in ``fmt``; returns the number of scans.

    ``fmt``: ``ros1`` (``compression`` none, bz2 or lz4), ``ros2-mcap`` or ``mcap`` (a bare
    ros2-profile MCAP file; ``compression`` none or zstd: zstd chunks, rosbag2's storage
    compression), ``ros2-sqlite3``.  ``chunk_bytes``: ROS 1 chunk size (rosbags' default,
    1 MiB, when None).
    """
    if fmt == "mcap":
        folder = path.parent / (path.name + ".d")
        n = write_log(messages, folder, "ros2-mcap", epoch_ns=epoch_ns, compression=compression)
        (folder / f"{folder.name}.mcap").rename(path)
        shutil.rmtree(folder)
        return n
    ros1 = fmt == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in store.fielddefs:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    builder = _Builder(store, ros1=ros1)
    scans = 0
    conns: dict[str, Any] = {}
    if ros1:
        w1 = Writer1(path)
        if chunk_bytes is not None:
            w1.chunk_threshold = chunk_bytes
        if compression:
            w1.set_compression(
                {"bz2": Writer1.CompressionFormat.BZ2, "lz4": Writer1.CompressionFormat.LZ4}[compression]
            )
        writer: Writer1 | Writer2 = w1
    elif fmt in {"ros2-mcap", "ros2-sqlite3"}:
        plugin = StoragePlugin.MCAP if fmt == "ros2-mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
        if compression:
            if compression != "zstd" or fmt != "ros2-mcap":
                raise DynmapError(f"{fmt} logs are written without {compression} compression")
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    else:
        raise DynmapError(f"unknown output format {fmt!r}")
    with writer:
        for m in messages:
            if m.topic not in conns:
                msgtype = TYPES[m.kind]
                if isinstance(writer, Writer1):
                    conns[m.topic] = writer.add_connection(
                        m.topic, msgtype, typestore=store, latching=1 if m.kind == "tf_static" else None
                    )
                else:
                    qos = [STATIC_QOS] if m.kind == "tf_static" else []
                    conns[m.topic] = writer.add_connection(m.topic, msgtype, typestore=store, offered_qos_profiles=qos)
            stamp = epoch_ns + round(m.t * 1e9)
            msg = builder.build(m.kind, stamp, m.data)
            data = store.serialize_ros1(msg, TYPES[m.kind]) if ros1 else store.serialize_cdr(msg, TYPES[m.kind])
            writer.write(conns[m.topic], stamp, data)
            scans += m.kind == "scan"
    return scans
