"""One reader for every log format: :func:`open_bag`.

``open_bag(path)`` picks the backend from what the path is (rosbags' readers are
the model): ROS 1 ``.bag`` files (one or several), a ROS 2 bag folder or a bare
``.db3``/``.mcap`` storage file, a plain ``.mcap`` of any profile, or a CARMEN
log.  Records come out in log-time order and are decoded one message at a time,
so a log is never loaded whole.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dynmap_cli.bags.base import Backend, RawMessage, TopicInfo, normalize_msgtype
from dynmap_cli.bags.carmen import CarmenBackend, looks_like_carmen
from dynmap_cli.bags.mcap_backend import McapBackend, mcap_profile
from dynmap_cli.bags.rosbags_backend import RosbagsBackend
from dynmap_cli.bounds import require_regular_file, short
from dynmap_cli.errors import BagError, TopicError, UnsupportedFormatError
from dynmap_cli.records import Record

__all__ = ["Bag", "Selection", "TopicInfo", "detect_format", "normalize_msgtype", "open_bag"]

ROS1_MAGIC = b"#ROSBAG V2.0"
MCAP_MAGIC = b"\x89MCAP"
SQLITE_MAGIC = b"SQLite format 3\x00"


def detect_format(path: Path) -> str:
    """``ros1``, ``ros2``, ``mcap`` (not ros2 profile) or ``carmen`` for one path.

    Raises:
        BagError: the path does not exist, is empty or is in no format dynmap reads.
    """
    if not path.exists():
        raise BagError(f"{path}: no such file or folder")
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "ros2"
        hint = ""
        if any(p.is_file() and p.suffix in {".bag", ".mcap", ".db3", ".log", ".gz", ".clf"} for p in path.iterdir()):
            hint = f"; to map every log in it, one output each, use 'dynmap batch {path} -o OUT'"
        raise UnsupportedFormatError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag{hint}")
    require_regular_file(path, "log", BagError)
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as err:
        raise BagError(f"{path}: cannot read the file ({err.strerror})") from err
    if not head:
        raise BagError(f"{path}: the file is empty")
    if head.startswith(ROS1_MAGIC):
        return "ros1"
    if head.startswith((b"#ROSRECORD V1.2", b"#ROSBAG V1.")):
        version = head.split(b"\n")[0].decode("ascii", "replace").split(" V")[-1]
        raise UnsupportedFormatError(
            f"{path}: ROS bag format version {version} is not supported; dynmap reads version 2.0 "
            "(convert it with 'rosbag fix' on a ROS 1 machine)"
        )
    if head.startswith(b"#ROSBAG"):
        raise UnsupportedFormatError(f"{path}: unknown ROS bag version {head[:14]!r}")
    if head.startswith(MCAP_MAGIC):
        return "ros2" if mcap_profile(path) == "ros2" else "mcap"
    if head.startswith(SQLITE_MAGIC):
        return "ros2"
    if looks_like_carmen(path):
        return "carmen"
    raise UnsupportedFormatError(f"{path}: not a log dynmap reads (ROS 1 bag, ROS 2 bag, MCAP or CARMEN log)")


def _backend(paths: Sequence[Path], *, salvage: bool = False) -> Backend:
    formats = [detect_format(p) for p in paths]
    if salvage:
        from dynmap_cli.bags.salvage import Ros1SalvageBackend, salvage_backend  # noqa: PLC0415

        if len(paths) > 1:
            if set(formats) != {"ros1"}:
                raise BagError("only ROS 1 .bag files can be read together")
            return Ros1SalvageBackend(list(paths))
        if formats[0] == "carmen":
            return CarmenBackend(paths[0], salvage=True)  # read up to a cut-off or damaged gzip stream
        return salvage_backend(paths[0], formats[0])  # type: ignore[no-any-return]
    if len(paths) > 1:
        if set(formats) != {"ros1"}:
            raise BagError(
                "only ROS 1 .bag files can be read together; got "
                + ", ".join(f"{p} ({f})" for p, f in zip(paths, formats, strict=True))
            )
        return RosbagsBackend(list(paths), ros2=False)
    fmt, path = formats[0], paths[0]
    if fmt == "ros1":
        return RosbagsBackend([path], ros2=False)
    if fmt == "ros2":
        return RosbagsBackend([path], ros2=True)
    if fmt == "mcap":
        return McapBackend(path)
    return CarmenBackend(path)


@dataclass(frozen=True)
class Selection:
    """Which topics a replay reads, and why not others.

    Attributes:
        scan: the laser scan topic (``None`` when the log has none).
        odom: the odometry topic or ``None``.
        tf: every TF topic.
        map: the OccupancyGrid topic, only when asked for with ``--map-topic``.
        warnings: what a user should know (several candidates, ...).
    """

    scan: str | None
    odom: str | None
    tf: tuple[str, ...]
    map: str | None
    warnings: tuple[str, ...] = ()
    problems: tuple[str, ...] = ()
    bad_choices: tuple[str, ...] = ()

    @property
    def topics(self) -> set[str]:
        """All topics read."""
        out = set(self.tf)
        out.update(t for t in (self.scan, self.odom, self.map) if t is not None)
        return out


@dataclass
class Bag:
    """An open log: topics, selection and typed records in time order."""

    backend: Backend
    scan_topic: str | None = None
    odom_topic: str | None = None
    map_topic: str | None = None
    _topics: list[TopicInfo] | None = field(default=None, repr=False)

    @property
    def format(self) -> str:
        """``ros1``, ``ros2``, ``mcap`` or ``carmen``."""
        return self.backend.format

    @property
    def storage(self) -> str:
        """How the messages are stored (``bag``, ``sqlite3``, ``mcap``, ``gzip text``...)."""
        return self.backend.storage

    @property
    def paths(self) -> list[Path]:
        """The files read."""
        return self.backend.paths

    @property
    def topics(self) -> list[TopicInfo]:
        """Every topic of the log, sorted by name."""
        if self._topics is None:
            self._topics = sorted(self.backend.topics(), key=lambda t: t.name)
        return self._topics

    def _pick(self, kind: str, wanted: str | None, option: str, *, required: bool) -> tuple[str | None, str | None]:
        """The topic of ``kind``: the one asked for, or the only candidate."""
        candidates = [t.name for t in self.topics if t.kind == kind]
        if wanted is not None:
            by_name = {t.name: t for t in self.topics}
            alt = wanted if wanted in by_name else ("/" + wanted.lstrip("/"))
            if alt not in by_name and wanted.lstrip("/") in by_name:
                alt = wanted.lstrip("/")
            topic = by_name.get(alt)
            if topic is None:
                return None, (
                    f"{self.display}: no topic {wanted!r} ({option}); "
                    f"{kind} topics in the log: {', '.join(candidates) or 'none'}"
                )
            if topic.kind != kind:
                return None, f"{self.display}: topic {wanted!r} ({option}) is a {topic.msgtype}, not a {kind} topic"
            return topic.name, None
        if len(candidates) == 1:
            return candidates[0], None
        if len(candidates) > 1:
            return None, (f"{self.display}: several {kind} topics: {', '.join(candidates)}; choose one with {option}")
        return None, (f"{self.display}: no {kind} topic in the log" if required else None)

    @property
    def salvage(self) -> list[dict[str, Any]] | None:
        """What a salvaging read recovered and lost (per file), None when not salvaging."""
        reports = getattr(self.backend, "salvage", None)
        return None if reports is None else [r.as_dict() for r in reports]

    @property
    def display(self) -> str:
        """The path(s) as a user typed them."""
        return ", ".join(str(p) for p in self.paths)

    def selection(self) -> Selection:
        """The topics a replay would read, with the problems that stop it."""
        problems: list[str] = []
        warnings: list[str] = []
        bad: list[str] = []
        scan, why = self._pick("scan", self.scan_topic, "--scan-topic", required=True)
        if why:
            problems.append(why)
            if self.scan_topic is not None:
                bad.append(why)
        odom, why = self._pick("odom", self.odom_topic, "--odom-topic", required=False)
        if why:
            (problems if self.odom_topic is not None else warnings).append(why)
            if self.odom_topic is not None:
                bad.append(why)
        grid = None
        if self.map_topic is not None:
            grid, why = self._pick("map", self.map_topic, "--map-topic", required=True)
            if why:
                problems.append(why)
                bad.append(why)
        tf = tuple(t.name for t in self.topics if t.kind == "tf")
        return Selection(scan, odom, tf, grid, tuple(warnings), tuple(problems), tuple(bad))

    def raw(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Undecoded messages (all topics when ``None``) in log-time order.

        Raises:
            BagError: a message cannot be read, or its stamp does not fit in 64 bits.
        """
        for message in self.backend.raw(topics):
            if not -(2**63) < message.stamp < 2**63:
                raise BagError(
                    f"{self.display}: topic {short(message.topic)}: a stamp of {message.stamp} ns is beyond 64 bits"
                )
            yield message

    def records(self, topics: set[str] | None = None) -> Iterator[Record]:
        """Typed records of the selected topics (or of ``topics``) in log-time order.

        Raises:
            TopicError: the scan topic is missing or ambiguous (the message lists candidates).
            BagError: a message cannot be read or decoded.
        """
        if topics is None:
            sel = self.selection()
            if sel.problems:
                raise TopicError(sel.problems[0])
            topics = sel.topics
        decode = self.backend.decode
        for message in self.raw(topics):
            yield from decode(message)

    def __iter__(self) -> Iterator[Record]:
        """Same as :meth:`records` with the default selection."""
        return self.records()


def _as_paths(path: str | Path | Sequence[str | Path]) -> list[Path]:
    if isinstance(path, str | Path):
        return [Path(path)]
    return [Path(p) for p in path]


@contextmanager
def open_bag(
    path: str | Path | Sequence[str | Path],
    *,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    map_topic: str | None = None,
    salvage: bool = False,
) -> Iterator[Bag]:
    """Open a log (or several ROS 1 bags read as one) for streaming.

    Args:
        path: a file or ROS 2 bag folder, or a sequence of ROS 1 ``.bag`` files.
        scan_topic: the LaserScan topic, when the choice by message type is not wanted.
        odom_topic: the Odometry topic, likewise.
        map_topic: the OccupancyGrid topic to read (none is read without it).
        salvage: read a damaged log as far as it goes (:mod:`dynmap_cli.bags.salvage`).

    Yields:
        The open :class:`Bag`; iterate it for records in time order.

    Raises:
        BagError: the log cannot be opened; the message names the file and the problem.
    """
    paths = _as_paths(path)
    if not paths:
        raise BagError("no log given")
    backend = _backend(paths, salvage=salvage)
    try:
        yield Bag(backend, scan_topic, odom_topic, map_topic)
    finally:
        backend.close()
