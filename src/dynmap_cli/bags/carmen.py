"""CARMEN laser logs (``.log``, ``.clf``, gzip or not).

Lines read: ``FLASER``/``RLASER`` (front/rear laser with the pose of the scan),
``ROBOTLASER1`` (its own angles and the laser pose), ``ODOM`` (raw odometry) and
``PARAM`` (field of view and laser offsets).  Other lines (``NEFF``, ``SYNC``,
``TRUEPOS``, comments) are skipped.  Decisions, also in ``docs/formats.md``:

- ``FLASER n r1..rn x y theta odom_x odom_y odom_theta timestamp host logger_timestamp``:
  the scan pose is ``x y theta`` (the GMapping-corrected pose in ``*-corrected``
  logs) moved forward by ``robot_frontlaser_offset``; beams span the
  ``laser_front_laser_fov`` PARAM (radians when at most 2*pi, else degrees;
  180 degrees without it) starting at ``-fov/2``; an odd beam count includes
  both end points (spacing ``fov/(n-1)``), an even one does not (``fov/n``).
- ``RLASER`` is the same for the rear laser, which looks backwards (yaw + pi).
- The clock is the ``timestamp`` field.  Lines are in recorded order; a stamp
  lower than the previous line's (zero or quantised stamps in some classic
  logs) is raised to it and counted in ``stamps_raised``.
- ``range_max`` is 80 m (SICK LMS 2xx); longer readings (81.91 m = no return)
  are beyond range.
"""

from __future__ import annotations

import gzip
import math
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

from dynmap_cli.bags.base import RawMessage, TopicInfo
from dynmap_cli.bounds import MAX_LINE_CHARS, read_line, short
from dynmap_cli.errors import BagError
from dynmap_cli.records import Odometry, Pose2D, Record, Scan

CARMEN_RANGE_MAX = 80.0
CARMEN_SUFFIXES = (".log", ".clf", ".log.gz", ".clf.gz", ".carmen", ".carmen.gz")

_TOPICS = {
    "FLASER": ("sensor_msgs/msg/LaserScan", "front_laser"),
    "RLASER": ("sensor_msgs/msg/LaserScan", "rear_laser"),
    "ROBOTLASER1": ("sensor_msgs/msg/LaserScan", "robot_laser"),
    "ODOM": ("nav_msgs/msg/Odometry", "base_link"),
}


def looks_like_carmen(path: Path) -> bool:
    """True when one of the first lines is a CARMEN record (``PARAM`` or a known record with a number).

    A CARMEN file name (``.log``, ``.clf``, ...) only lets the search look further (1000 lines
    instead of 50): a text file named ``.log`` without a record is not a CARMEN log.
    """
    lines = 1000 if path.name.lower().endswith(CARMEN_SUFFIXES) else 50
    try:
        with _open_text(path) as f:
            for _ in range(lines):
                line = f.readline(MAX_LINE_CHARS)
                if not line:
                    break
                words = line.split() if line[:1].isalpha() else []
                if len(words) >= 3 and words[0] == "PARAM":
                    return True
                if len(words) >= 4 and words[0] in _TOPICS and _number(words[1]):
                    return True
    except (OSError, UnicodeDecodeError, EOFError, gzip.BadGzipFile, zlib.error):
        return False
    return False


def _number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _open_text(path: Path) -> IO[str]:
    with path.open("rb") as f:
        magic = f.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rt", encoding="ascii", errors="strict")
    return path.open("r", encoding="ascii", errors="strict")


def _fov(value: str) -> float:
    fov = float(value)
    return fov if fov <= 2 * math.pi + 1e-6 else math.radians(fov)


class CarmenBackend:
    """One CARMEN log, streamed line by line."""

    format = "carmen"

    def __init__(self, path: Path) -> None:
        self.paths = [path]
        self.path = path
        with path.open("rb") as f:
            self.storage = "gzip text" if f.read(2) == b"\x1f\x8b" else "text"
        self.params: dict[str, str] = {}
        self.stamps_raised = 0
        self._counts: dict[str, int] | None = None

    def topics(self) -> list[TopicInfo]:
        """Laser and odometry line types present, counted in one pass."""
        if self._counts is None:
            counts: dict[str, int] = {}
            for msg in self.raw():
                counts[msg.topic] = counts.get(msg.topic, 0) + 1
            self._counts = counts
        return [
            TopicInfo(name=t, msgtype=_TOPICS[t][0], count=n, serialization="carmen") for t, n in self._counts.items()
        ]

    def raw(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Laser and odometry lines in file order, split into fields."""
        last = 0
        raised = 0
        lineno = 0
        try:
            with _open_text(self.path) as f:
                while line := read_line(f, self.path, lineno + 1, BagError):
                    lineno += 1
                    head, _, rest = line.partition(" ")
                    if head == "PARAM":
                        fields = rest.split()
                        if len(fields) >= 2:
                            self.params[fields[0]] = fields[1]
                        continue
                    if head not in _TOPICS:
                        continue
                    fields = rest.split()
                    if len(fields) < 4:
                        raise BagError(f"{self.path}: line {lineno}: truncated {head} line")
                    try:
                        stamp = round(float(fields[-3]) * 1e9)
                    except (ValueError, OverflowError) as err:  # not a number, or inf / nan
                        raise BagError(f"{self.path}: line {lineno}: bad timestamp {short(fields[-3])}") from err
                    if abs(stamp) >= 2**63:
                        raise BagError(f"{self.path}: line {lineno}: timestamp {short(fields[-3])} is out of range")
                    if stamp < last:
                        stamp = last
                        raised += 1
                    last = stamp
                    if topics is None or head in topics:
                        yield RawMessage(head, stamp, (lineno, fields))
        except (OSError, EOFError, gzip.BadGzipFile, UnicodeDecodeError) as err:
            raise BagError(f"{self.path}: cannot read the CARMEN log near line {lineno}: {err}") from err
        self.stamps_raised = raised

    def decode(self, message: RawMessage) -> list[Record]:
        """A :class:`Scan` or :class:`Odometry` of one line."""
        lineno, fields = message.payload
        assert isinstance(fields, list)
        try:
            return [self._decode(message.topic, fields, message.stamp)]
        except (ValueError, IndexError, OverflowError) as err:
            raise BagError(f"{self.path}: line {lineno}: malformed {message.topic} line ({err})") from err

    def _decode(self, kind: str, f: list[str], stamp: int) -> Record:
        frame = _TOPICS[kind][1]
        if kind == "ODOM":
            x, y, th = float(f[0]), float(f[1]), float(f[2])
            return Odometry(stamp, stamp, kind, "odom", frame, x, y, th)
        if kind == "ROBOTLASER1":
            start, fov, res, rmax = float(f[1]), float(f[2]), float(f[3]), float(f[4])
            n = int(f[7])
            ranges = np.array(f[8 : 8 + n], dtype=np.float32)
            k = 8 + n
            nrem = int(f[k])
            k += 1 + nrem
            lx, ly, lth = float(f[k]), float(f[k + 1]), float(f[k + 2])
            if ranges.shape[0] != n:
                raise ValueError(f"{n} beams announced, {ranges.shape[0]} present")
            inc = res if res > 0 else (fov / max(n - 1, 1))
            return Scan(stamp, stamp, kind, frame, start, inc, 0.0, rmax, ranges, Pose2D(lx, ly, lth))
        n = int(f[0])
        if len(f) < n + 1 + 6 + 3:
            raise ValueError(f"{n} beams announced, line has {len(f)} fields")
        ranges = np.array(f[1 : 1 + n], dtype=np.float32)
        x, y, th = float(f[1 + n]), float(f[2 + n]), float(f[3 + n])
        rear = kind == "RLASER"
        fov_key = "laser_rear_laser_fov" if rear else "laser_front_laser_fov"
        off_key = "robot_rearlaser_offset" if rear else "robot_frontlaser_offset"
        fov = _fov(self.params[fov_key]) if fov_key in self.params else math.pi
        offset = float(self.params.get(off_key, "0") or 0)
        if rear:
            th = th + math.pi
            offset = -offset
        inc = fov / (n - 1) if n % 2 == 1 and n > 1 else fov / max(n, 1)
        pose = Pose2D(x + offset * math.cos(th), y + offset * math.sin(th), math.atan2(math.sin(th), math.cos(th)))
        return Scan(stamp, stamp, kind, frame, -fov / 2, inc, 0.0, CARMEN_RANGE_MAX, ranges, pose)

    def close(self) -> None:
        """Nothing to release: the file is opened per pass."""
