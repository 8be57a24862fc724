"""Replay: the clock, the TF buffer and pose lookup, feeding the core.

Records arrive in log-time order.  A scan is resolved (given its pose) once the
replay clock has passed its stamp by ``tf_tolerance``, so that transforms
recorded just after it are in the buffer; then it goes to the mapper.
"""

from __future__ import annotations

import bisect
import math
from collections import Counter, deque
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, field

import numpy as np

from dynmap_cli.bounds import short
from dynmap_cli.poses import IN_GAP, OUTSIDE, Trajectory
from dynmap_cli.records import Grid, Odometry, Pose2D, Record, Scan, Transform

#: consecutive odometry poses farther apart than this, faster than ODOM_JUMP_SPEED, are counted as jumps
ODOM_JUMP_M = 0.5
ODOM_JUMP_SPEED = 20.0

Pose = tuple[float, float, float]


def compose(a: Pose, b: Pose) -> Pose:
    """``a`` then ``b`` (b expressed in a's frame)."""
    x, y, th = a
    c, s = math.cos(th), math.sin(th)
    return (x + c * b[0] - s * b[1], y + s * b[0] + c * b[1], th + b[2])


def inverse(a: Pose) -> Pose:
    """The inverse transform."""
    x, y, th = a
    c, s = math.cos(th), math.sin(th)
    return (-(c * x + s * y), -(-s * x + c * y), -th)


#: the reason counted for a scan before --start or after --end
OUTSIDE_WINDOW = "outside --start/--end"


def _interp(t: int, t0: int, p0: Pose, t1: int, p1: Pose) -> Pose:
    f = (t - t0) / (t1 - t0) if t1 != t0 else 0.0
    dyaw = math.atan2(math.sin(p1[2] - p0[2]), math.cos(p1[2] - p0[2]))
    return (p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1]), p0[2] + f * dyaw)


@dataclass
class _Track:
    """Time-stamped poses of one edge (or of odometry), sorted by stamp."""

    stamps: list[int] = field(default_factory=list)
    poses: list[Pose] = field(default_factory=list)

    def add(self, t: int, pose: Pose) -> None:
        if self.stamps and t < self.stamps[-1]:
            i = bisect.bisect_right(self.stamps, t)
            self.stamps.insert(i, t)
            self.poses.insert(i, pose)
        else:
            self.stamps.append(t)
            self.poses.append(pose)

    def at(self, t: int, tolerance: int) -> Pose | None:
        """Interpolated between neighbours, or the nearest sample within ``tolerance``."""
        if not self.stamps:
            return None
        i = bisect.bisect_left(self.stamps, t)
        if i < len(self.stamps) and self.stamps[i] == t:
            return self.poses[i]
        if 0 < i < len(self.stamps):
            return _interp(t, self.stamps[i - 1], self.poses[i - 1], self.stamps[i], self.poses[i])
        j = 0 if i == 0 else len(self.stamps) - 1
        return self.poses[j] if abs(self.stamps[j] - t) <= tolerance else None

    def prune(self, before: int) -> None:
        """Forget samples older than ``before`` (keeping one for interpolation)."""
        i = bisect.bisect_left(self.stamps, before) - 1
        if i > 0:
            del self.stamps[:i]
            del self.poses[:i]


#: TF chains are followed up to this many frames; a deeper chain is reported as such
TF_DEPTH = 64


class TfBuffer:
    """Static and dynamic transforms of a TF tree (each child has one parent)."""

    def __init__(self, tolerance_ns: int) -> None:
        self.tolerance = tolerance_ns
        self.parent: dict[str, str] = {}
        self.static: dict[str, Pose] = {}
        self.dynamic: dict[str, _Track] = {}
        self.conflicts: Counter[str] = Counter()

    def add(self, tr: Transform, stamp: int) -> None:
        """Add one transform at ``stamp`` (on the replay clock)."""
        if tr.parent == tr.child:
            self.conflicts["transform from a frame to itself"] += 1
            return
        known = self.parent.get(tr.child)
        if known is not None and known != tr.parent:
            self.conflicts[f"frame {short(tr.child)} has two parents ({short(known)}, {short(tr.parent)})"] += 1
            return
        if known is None and self._ancestor(tr.parent, tr.child):
            self.conflicts[f"transform {short(tr.parent)} -> {short(tr.child)} would make a cycle"] += 1
            return
        self.parent[tr.child] = tr.parent
        pose = (tr.x, tr.y, tr.yaw)
        if tr.static:
            self.static[tr.child] = pose
        else:
            self.dynamic.setdefault(tr.child, _Track()).add(stamp, pose)

    def _ancestor(self, frame: str, candidate: str) -> bool:
        seen = set()
        while frame in self.parent and frame not in seen:
            seen.add(frame)
            frame = self.parent[frame]
            if frame == candidate:
                return True
        return frame == candidate

    def _chain(self, frame: str) -> list[str]:
        out = [frame]
        while out[-1] in self.parent and len(out) < TF_DEPTH:
            out.append(self.parent[out[-1]])
        return out

    def too_deep(self, frame: str) -> bool:
        """Whether the chain of parents above ``frame`` is longer than :data:`TF_DEPTH` frames."""
        chain = self._chain(frame)
        return len(chain) >= TF_DEPTH and chain[-1] in self.parent

    def _edge(self, child: str, t: int) -> Pose | None:
        if child in self.static:
            return self.static[child]
        track = self.dynamic.get(child)
        return None if track is None else track.at(t, self.tolerance)

    def lookup(self, fixed: str, frame: str, t: int) -> Pose | None:
        """Pose of ``frame`` in ``fixed`` at ``t``, or ``None`` when the tree does not connect them then."""
        if fixed == frame:
            return (0.0, 0.0, 0.0)
        up = self._chain(frame)
        if fixed not in up:
            down = self._chain(fixed)
            common = next((f for f in up if f in down), None)
            if common is None:
                return None
            a = self._to_ancestor(frame, common, t)
            b = self._to_ancestor(fixed, common, t)
            return None if a is None or b is None else compose(inverse(b), a)
        return self._to_ancestor(frame, fixed, t)

    def _to_ancestor(self, frame: str, ancestor: str, t: int) -> Pose | None:
        pose: Pose = (0.0, 0.0, 0.0)
        f = frame
        while f != ancestor:
            edge = self._edge(f, t)
            if edge is None:
                return None
            pose = compose(edge, pose)
            f = self.parent[f]
        return pose

    def connected(self, fixed: str, frame: str) -> bool:
        """Whether the tree links the two frames (at any time)."""
        up = self._chain(frame)
        down = self._chain(fixed)
        return any(f in down for f in up)

    def frames(self) -> set[str]:
        """Every frame seen."""
        return set(self.parent) | set(self.parent.values())

    def prune(self, before: int) -> None:
        """Forget dynamic samples older than ``before``."""
        for track in self.dynamic.values():
            track.prune(before)


@dataclass
class PosedScan:
    """A scan with the pose of its sensor in the map frame."""

    scan: Scan
    stamp: int
    pose: Pose

    def beam_angles(self) -> np.ndarray:
        """World-frame beam directions."""
        s = self.scan
        return self.pose[2] + s.angle_min + s.angle_increment * np.arange(s.beams, dtype=np.float64)


@dataclass
class ReplayStats:
    """Counts for the report."""

    records: Counter[str] = field(default_factory=Counter)
    scans_used: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    notes: Counter[str] = field(default_factory=Counter)  # used, but worth knowing
    grids: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


def choose_pose_source(
    *,
    fixed_frame: str | None,
    frames: Collection[str],
    scan: Scan,
    connected: Callable[[str, str], bool],
    has_odometry: bool,
    odom_frame: str | None,
) -> tuple[str, str | None]:
    """Where the poses of a log come from, and the fixed frame: the one rule of ``process`` and ``info``.

    ``fixed_frame`` is ``--fixed-frame`` (None: ``map`` if a TF frame, else ``odom``), ``frames`` the
    TF frames known, ``scan`` the first scan, ``connected(parent, child)`` whether a chain of
    transforms leads from one frame to the other. Returns (``log``, ``tf``, ``odometry`` or
    ``none``; the fixed frame).
    """
    fixed = fixed_frame
    if fixed is None:
        fixed = "map" if "map" in frames else "odom" if "odom" in frames else None
    if scan.pose is not None and fixed_frame is None:
        return "log", fixed  # CARMEN: the laser line's own (corrected) pose beats raw odometry
    if fixed is not None and (fixed == scan.frame or connected(fixed, scan.frame)):
        return "tf", fixed
    if has_odometry and (fixed_frame is None or fixed_frame == odom_frame):
        return "odometry", odom_frame
    if fixed is not None and fixed_frame is not None:
        return "tf", fixed  # asked for; scans are skipped until the tree connects
    return "none", fixed


class Replay:
    """Gives scans their pose and passes them (and grids) on, in time order.

    Pose sources, in order: a ``trajectory`` (``--poses``) when given; TF from ``fixed_frame`` to the scan frame; else
    odometry plus ``laser_offset``; else the pose in the log (CARMEN).  A scan
    without a pose is skipped and counted by reason.  ``initial_pose`` (the pose
    of this log's fixed frame in an imported map) is applied to every pose.
    """

    def __init__(
        self,
        *,
        fixed_frame: str | None,
        tf_tolerance_ns: int,
        laser_offset: Pose,
        clock: str,
        start_ns: int | None,
        end_ns: int | None,
        initial_pose: Pose | None,
        trajectory: Trajectory | None = None,
    ) -> None:
        self.trajectory = trajectory
        self.fixed_frame = fixed_frame
        self.tf = TfBuffer(tf_tolerance_ns)
        self.tolerance = tf_tolerance_ns
        self.laser_offset = laser_offset
        self.clock = clock
        self.start_ns = start_ns
        self.end_ns = end_ns
        self.initial_pose = initial_pose
        self.odom = _Track()
        self.odom_frame: str | None = None
        self.pending: deque[tuple[int, Scan]] = deque()
        self.stats = ReplayStats()
        self.source: str | None = None
        self._last_scan_stamp: int | None = None
        self._last_odom: tuple[int, float, float] | None = None

    def _time(self, rec: Record) -> int:
        return rec.header_stamp if self.clock == "header" else rec.stamp

    def feed(self, records: Iterable[Record]) -> Iterable[PosedScan | tuple[int, Grid]]:
        """Posed scans and (stamp, grid) pairs in time order; the rest goes into the buffers."""
        for rec in records:
            t = self._time(rec)
            st = self.stats
            st.records[type(rec).__name__] += 1
            if st.first_ns is None:
                st.first_ns = t
            st.last_ns = t if st.last_ns is None else max(st.last_ns, t)
            if isinstance(rec, Transform):
                self.tf.add(rec, t)
            elif isinstance(rec, Odometry):
                self._check_odometry(t, rec)
                self.odom.add(t, (rec.x, rec.y, rec.yaw))
                self.odom_frame = rec.frame
            elif isinstance(rec, Scan):
                if self._in_window(t):
                    self.pending.append((t, rec))
                else:
                    st.skipped[OUTSIDE_WINDOW] += 1
            elif isinstance(rec, Grid):
                yield from self._resolve(t - self.tolerance - 1)
                if self._in_window(t):
                    st.grids += 1
                    yield (t, rec)
            yield from self._resolve(t - self.tolerance - 1)
        yield from self._resolve(None)

    def _check_odometry(self, t: int, rec: Odometry) -> None:
        last = self._last_odom
        if last is not None and t > last[0]:
            dist = math.hypot(rec.x - last[1], rec.y - last[2])
            if dist > ODOM_JUMP_M and dist / ((t - last[0]) / 1e9) > ODOM_JUMP_SPEED:
                self.stats.notes[f"odometry jumps (more than {ODOM_JUMP_M:g} m at over {ODOM_JUMP_SPEED:g} m/s)"] += 1
        self._last_odom = (t, rec.x, rec.y)

    def _bad_scan(self, scan: Scan) -> str | None:
        """Why a scan cannot be mapped, or None."""
        n = scan.beams
        if n == 0:
            return "empty scan (no ranges)"
        inc, amin = scan.angle_increment, scan.angle_min
        if not (math.isfinite(inc) and math.isfinite(amin)) or inc == 0.0:
            return "angle_increment is 0 or angle_min / angle_increment not finite"
        if abs(inc) * (n - 1) > 2 * math.pi + 1e-6:
            return "beams cover more than a full turn (angle_increment x ranges)"
        if not (math.isfinite(scan.range_max) and scan.range_max > 0) or not math.isfinite(scan.range_min):
            return "range_max not positive or range_min / range_max not finite"
        amax = scan.angle_max_msg
        if math.isfinite(amax) and abs(amin + inc * (n - 1) - amax) > abs(inc) * 1.01:
            self.stats.notes["ranges length disagrees with angle_min..angle_max (beams at angle_min + i * inc)"] += 1
        return None

    def _in_window(self, t: int) -> bool:
        return (self.start_ns is None or t >= self.start_ns) and (self.end_ns is None or t < self.end_ns)

    def _resolve(self, upto: int | None) -> Iterable[PosedScan]:
        while self.pending and (upto is None or self.pending[0][0] <= upto):
            t, scan = self.pending.popleft()
            posed = self._pose(t, scan)
            if posed is not None:
                self.stats.scans_used += 1
                yield posed
        if upto is not None and not self.pending:
            self.tf.prune(upto - 10 * self.tolerance - 1_000_000_000)

    def _choose_source(self, scan: Scan) -> None:
        """Decide, at the first scan, where poses come from (and the fixed frame)."""
        if self.trajectory is not None:
            self.source = "poses"  # --poses: the trajectory's frame is the map frame
            self.fixed_frame = self.fixed_frame or "map"
            return
        self.source, self.fixed_frame = choose_pose_source(
            fixed_frame=self.fixed_frame,
            frames=self.tf.frames(),
            scan=scan,
            connected=self.tf.connected,
            has_odometry=bool(self.odom.stamps),
            odom_frame=self.odom_frame,
        )

    def _pose(self, t: int, scan: Scan) -> PosedScan | None:
        skipped = self.stats.skipped
        if self.source is None:
            self._choose_source(scan)
        if self._last_scan_stamp is not None and t == self._last_scan_stamp:
            skipped["duplicate stamp"] += 1
            return None
        if self._last_scan_stamp is not None and t < self._last_scan_stamp:
            skipped["stamp earlier than the scan before (the clock went back)"] += 1
            return None
        bad = self._bad_scan(scan)
        if bad is not None:
            skipped[bad] += 1
            return None
        pose: Pose | None = None
        if self.source == "poses":
            assert self.trajectory is not None
            pose = self.trajectory.at(t, self.tolerance)
            if pose is None:
                skipped[IN_GAP if self.trajectory.in_gap(t, self.tolerance) else OUTSIDE] += 1
                return None
            pose = compose(pose, self.laser_offset)
        elif self.source == "tf":
            assert self.fixed_frame is not None
            pose = self.tf.lookup(self.fixed_frame, scan.frame, t)
            if pose is None:
                if self.tf.too_deep(scan.frame) or self.tf.too_deep(self.fixed_frame):
                    skipped[f"TF chain deeper than {TF_DEPTH} frames"] += 1
                    return None
                skipped[f"no transform {self.fixed_frame} -> {scan.frame} within --tf-tolerance"] += 1
                return None
        elif self.source == "odometry":
            base = self.odom.at(t, self.tolerance)
            if base is None:
                skipped["no odometry within --tf-tolerance"] += 1
                return None
            pose = compose(base, self.laser_offset)
        elif self.source == "log":
            if scan.pose is None:
                skipped["no pose in the log line"] += 1
                return None
            p: Pose2D = scan.pose
            pose = (p.x, p.y, p.yaw)
        elif self.tf.too_deep(scan.frame):
            skipped[f"TF chain deeper than {TF_DEPTH} frames"] += 1
            return None
        else:
            skipped[
                f"no pose source (no TF to the scan frame {scan.frame!r}, no odometry, no pose in the log; "
                f"for a sensor that does not move use --fixed-frame {scan.frame})"
            ] += 1
            return None
        if not all(math.isfinite(v) for v in pose):
            skipped["pose is not finite"] += 1
            return None
        if self.initial_pose is not None:
            pose = compose(self.initial_pose, pose)
        self._last_scan_stamp = t
        return PosedScan(scan, t, pose)
