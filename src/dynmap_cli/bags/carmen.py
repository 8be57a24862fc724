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
  logs) is raised to it and counted in ``stamps_raised``; so is a lone stamp
  more than ``SPIKE_NS`` ahead of the line before whose next line goes back to
  between the two (it takes the stamp of the line before).  When most laser
  lines repeat the stamp of the one before (stamps printed with six significant
  digits), the lines of each run of one stamp are spread evenly up to the next
  stamp (:meth:`CarmenBackend.quantised`).
- ``range_max`` is the ``robot_front_laser_max`` / ``robot_rear_laser_max``
  PARAM, else 80 m (SICK LMS 2xx), lowered to the log's *repeated maximum*
  when it has one: many loggers write a no-return beam as a fixed cap (81.91 m,
  81.83 m, 51.15 m, 50 m, 32.767 m), which is a reading at or above
  ``range_max`` and so a no-return beam (REP 117), not a hit
  (:func:`repeated_maximum`, :func:`lowest_cap`).
"""

from __future__ import annotations

import gzip
import math
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.bags.base import RawMessage, TopicInfo
from dynmap_cli.bounds import MAX_LINE_CHARS, read_line, short
from dynmap_cli.errors import BagError
from dynmap_cli.records import Odometry, Pose2D, Record, Scan

CARMEN_RANGE_MAX = 80.0
#: the note of ``report.json`` counting the raised stamps of a log's lines (all of the log's lines, whatever
#: part of it a run maps: a fact of the file, counted once per log when sessions are merged)
STAMPS_RAISED_NOTE = (
    "CARMEN lines in the log with a stamp out of order (lower than the line before, a lone stamp far ahead of "
    "both neighbours, or past the year 2116), set to the stamp of the line before"
)
#: stamps beyond this (ns, 2**62: year 2116) are garbage in some classic logs, raised like a stamp that goes back
MAX_STAMP_NS = 2**62
#: a stamp this far (ns) ahead of the line before, whose next line goes back to between the two, is a lone bad
#: stamp: it takes the stamp of the line before (raising every later line to it would stretch the rest of the log)
SPIKE_NS = 60 * 10**9
#: at most this many lines going back after a stamp far ahead are held while it is decided (memory bound)
SPIKE_WAIT = 1000
#: readings within this of the log's maximum belong to its cap (loggers jitter a cap by about 0.1 m)
CAP_WIDTH = 0.5
#: a cap holds at least this many times the readings per CAP_WIDTH of the 5 m below it ...
CAP_RATIO = 10.0
#: ... and at least this share of all readings (and 10 readings)
CAP_SHARE = 0.001
#: a log is quantised when more than this share of its laser lines repeat the stamp of the one before
QUANTISED_SHARE = 0.5
#: spacing of the last run of a quantised log (no next stamp to spread it to): 0.1 s, a classic laser's rate
QUANTISED_STEP_NS = 100_000_000
_MAX_KEYS = {"FLASER": "robot_front_laser_max", "RLASER": "robot_rear_laser_max"}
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


def repeated_maximum(ranges: NDArray[np.floating]) -> float | None:
    """The no-return cap of a log's readings, or None: the range from which readings are caps.

    A cap is the log's maximum reading M written again and again: the readings
    within ``CAP_WIDTH`` of M are at least ``CAP_SHARE`` of all readings (and at
    least 10), and ``CAP_RATIO`` times as many as in an average ``CAP_WIDTH``
    of the 5 m below.  Real far hits thin out with range; a cap is a spike at
    the end.  Returns ``M - CAP_WIDTH``.
    """
    r = np.asarray(ranges, dtype=np.float64)
    r = r[np.isfinite(r) & (r > 0)]
    if r.size == 0:
        return None
    top = float(r.max())
    lo = top - CAP_WIDTH
    at_cap = int(np.count_nonzero(r >= lo))
    below = int(np.count_nonzero((r >= lo - 5.0) & (r < lo)))
    per_width = below * CAP_WIDTH / 5.0
    if at_cap >= max(10, CAP_SHARE * r.size) and at_cap >= CAP_RATIO * (per_width + 1.0):
        return lo
    return None


def _spread(run: list[RawMessage], step: int) -> Iterator[RawMessage]:
    """The messages of a run with one stamp, the k-th moved ``k * step`` ns later."""
    for k, msg in enumerate(run):
        yield RawMessage(msg.topic, msg.stamp + k * step, msg.payload) if k else msg


def lowest_cap(ranges: NDArray[np.floating]) -> float | None:
    """The lowest of the log's caps: :func:`repeated_maximum`, again below each cap found (at most 3).

    Some logs write two no-return values (51.15 m and 50 m in one of the classic logs).
    """
    r = np.asarray(ranges, dtype=np.float64)
    found = None
    for _ in range(3):
        cap = repeated_maximum(r)
        if cap is None:
            break
        found = cap
        r = r[r < cap]
    return found


def _fov(value: str) -> float:
    fov = float(value)
    return fov if fov <= 2 * math.pi + 1e-6 else math.radians(fov)


class CarmenBackend:
    """One CARMEN log, streamed line by line."""

    format = "carmen"

    def __init__(self, path: Path, *, salvage: bool = False) -> None:
        self.paths = [path]
        self.path = path
        #: with ``salvage``, a cut-off or damaged (gzip) log is read up to the damage, said here
        self.salvage: list[Any] | None = None
        if salvage:
            from dynmap_cli.bags.salvage import SalvageReport  # noqa: PLC0415 (salvage imports the backends)

            self.salvage = [SalvageReport(str(path), bytes_total=path.stat().st_size)]
        with path.open("rb") as f:
            self.storage = "gzip text" if f.read(2) == b"\x1f\x8b" else "text"
        self.params: dict[str, str] = {}
        self.stamps_raised = 0
        self._counts: dict[str, int] | None = None
        self._cap: dict[str, float | None] | None = None
        self._quantised: bool | None = None

    def caps(self) -> dict[str, float | None]:
        """The repeated-maximum cap of each laser line type (one pass over the file, cached)."""
        if self._cap is None:
            values: dict[str, list[NDArray[np.float32]]] = {}
            for msg in self._lines({"FLASER", "RLASER", "ROBOTLASER1"}):
                _lineno, f = msg.payload
                assert isinstance(f, list)
                try:
                    if msg.topic == "ROBOTLASER1":
                        n = int(f[7])
                        r = np.array(f[8 : 8 + n], dtype=np.float32)
                    else:
                        n = int(f[0])
                        r = np.array(f[1 : 1 + n], dtype=np.float32)
                except (ValueError, IndexError):
                    continue  # a malformed line is reported when it is decoded
                values.setdefault(msg.topic, []).append(r)
            self._cap = {k: lowest_cap(np.concatenate(v)) for k, v in values.items()}
        return self._cap

    def range_max(self, kind: str, declared: float | None = None) -> float:
        """``range_max`` of a laser line type: the PARAM (or ``declared``, or 80 m), lowered to the log's cap."""
        key = _MAX_KEYS.get(kind)
        base = declared if declared is not None else CARMEN_RANGE_MAX
        if key is not None and key in self.params:
            try:
                value = float(self.params[key])
            except ValueError:
                value = math.nan
            if math.isfinite(value) and value > 0:
                base = value
        cap = self.caps().get(kind)
        return base if cap is None else min(base, cap)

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
        """Laser and odometry lines in file order, split into fields, on the log's clock.

        When the log's stamps are quantised (:meth:`quantised`), the lines of a run
        that share one stamp are spread evenly up to the next stamp.
        """
        if not self.quantised():
            yield from self._lines(topics)
            return
        run: list[RawMessage] = []
        for msg in self._lines(topics):
            if run and msg.stamp != run[0].stamp:
                yield from _spread(run, (msg.stamp - run[0].stamp) // len(run))  # within the run's interval
                run = []
            run.append(msg)
        yield from _spread(run, QUANTISED_STEP_NS)

    def quantised(self) -> bool:
        """Whether most laser lines share their stamp with the laser line before (a coarse clock, one pass, cached).

        Some classic logs print stamps with six significant digits (1.13486e+09):
        every 10 s of laser lines share one stamp, and all but the first of each
        would be dropped as duplicates.
        """
        if self._quantised is None:
            same = total = 0
            last = None
            for msg in self._lines({"FLASER", "RLASER", "ROBOTLASER1"}):
                total += 1
                same += int(msg.stamp == last)
                last = msg.stamp
            self._quantised = total > 10 and same > QUANTISED_SHARE * total
        return self._quantised

    def _lines(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Laser and odometry lines in file order, split into fields, with their stamps set in order.

        A stamp lower than the one before is raised to it. A line more than ``SPIKE_NS`` ahead
        of the line before waits for the next line that does not go back below that one (the
        zero-stamped ODOM lines of some logs do, and are raised either way): when that line
        comes back nearer to the line before than to it, the line was a lone bad stamp and
        takes the stamp of the line before; else the log goes on from it (a pause).
        """
        last = 0
        raised = 0
        lineno = 0
        seen = False  # a line was given out (the first line has none before it to be a spike against)
        # a line far ahead of ``last`` and the lines after it that go back below ``last``, waiting to be decided
        spike: tuple[str, int, tuple[int, list[str]]] | None = None
        after: list[tuple[str, int, tuple[int, list[str]]]] = []
        rep = self.salvage[0] if self.salvage else None
        if rep is not None:
            rep.stopped, rep.messages = None, 0

        def give(line: tuple[str, int, tuple[int, list[str]]]) -> Iterator[RawMessage]:
            nonlocal last, raised, seen
            head, stamp, item = line
            if stamp < last:
                stamp = last
                raised += 1
            last, seen = stamp, True
            if topics is None or head in topics:
                if rep is not None:
                    rep.messages += 1
                yield RawMessage(head, stamp, item)

        def decide(next_stamp: int | None) -> Iterator[RawMessage]:
            nonlocal spike, after, raised
            assert spike is not None
            head, stamp, item = spike
            if next_stamp is not None and next_stamp - last < stamp - next_stamp:  # back near the line before
                stamp = last
                raised += 1
            yield from give((head, stamp, item))
            for line in after:
                yield from give(line)
            spike, after = None, []

        try:
            with _open_text(self.path) as f:
                while line := read_line(f, self.path, lineno + 1, BagError):
                    if rep is not None and not line.endswith("\n"):
                        rep.stopped = f"line {lineno + 1} is cut off (no end of line); read up to line {lineno}"
                        break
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
                    if stamp > MAX_STAMP_NS:  # past the year 2116: garbage
                        stamp = -1
                    current = (head, stamp, (lineno, fields))
                    if spike is not None:
                        if stamp < last and len(after) < SPIKE_WAIT:
                            after.append(current)  # goes back below the line before the spike: raised anyway
                            continue
                        yield from decide(stamp if stamp >= last else None)
                    if seen and stamp - last > SPIKE_NS:
                        spike = current
                        continue
                    yield from give(current)
        except (OSError, EOFError, gzip.BadGzipFile, zlib.error, UnicodeDecodeError) as err:
            if rep is None:
                raise BagError(
                    f"{self.path}: cannot read the CARMEN log near line {lineno}: {err}; "
                    "--salvage reads a damaged log as far as it goes"
                ) from err
            rep.stopped = f"damaged or cut-off log after line {lineno}: {type(err).__name__}: {err}"
        if spike is not None:  # the log ends after it: nothing shows it was a lone bad stamp
            yield from decide(None)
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
            rmax = self.range_max(kind, rmax if math.isfinite(rmax) and rmax > 0 else None)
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
        return Scan(stamp, stamp, kind, frame, -fov / 2, inc, 0.0, self.range_max(kind), ranges, pose)

    def close(self) -> None:
        """Nothing to release: the file is opened per pass."""
