"""What every format backend provides, and the message kinds dynmap reads."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from dynmap_cli.records import Record

SCAN_TYPES = frozenset({"sensor_msgs/msg/LaserScan"})
ODOM_TYPES = frozenset({"nav_msgs/msg/Odometry"})
TF_TYPES = frozenset({"tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"})
MAP_TYPES = frozenset({"nav_msgs/msg/OccupancyGrid"})

KIND_OF_TYPE: dict[str, str] = {
    **dict.fromkeys(SCAN_TYPES, "scan"),
    **dict.fromkeys(ODOM_TYPES, "odom"),
    **dict.fromkeys(TF_TYPES, "tf"),
    **dict.fromkeys(MAP_TYPES, "map"),
}


def normalize_msgtype(name: str) -> str:
    """``pkg/Type`` and ``pkg/msg/Type`` both become ``pkg/msg/Type``."""
    name = name.strip().lstrip("/")
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a log.

    Attributes:
        count: messages on the topic as the file's index or metadata states,
            ``None`` where the file does not say.
        kind: ``scan``, ``odom``, ``tf``, ``map`` or ``None`` for types dynmap ignores.
        static: for TF topics: latched ``/tf_static`` or transient-local.
    """

    name: str
    msgtype: str
    count: int | None
    serialization: str
    static: bool = False

    @property
    def kind(self) -> str | None:
        """What dynmap uses this topic for, or ``None``."""
        return KIND_OF_TYPE.get(self.msgtype)


@dataclass(frozen=True, slots=True)
class RawMessage:
    """A message before decoding: topic, log time (ns) and an opaque payload."""

    topic: str
    stamp: int
    payload: Any


class Backend(Protocol):
    """One log format behind one protocol (rosbags' reader design)."""

    format: str
    storage: str
    paths: list[Path]

    def topics(self) -> list[TopicInfo]:
        """Every topic in the log with its type."""
        ...

    def raw(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Messages of ``topics`` (all when ``None``) in log-time order, undecoded."""
        ...

    def decode(self, message: RawMessage) -> list[Record]:
        """Typed records of one message of a topic whose ``kind`` is not ``None``."""
        ...

    def close(self) -> None:
        """Release files."""
        ...
