"""Scan poses from a trajectory file (``dynmap process --poses FILE``).

The file is in the TUM format as evo reads and writes it: one pose a line,
``timestamp tx ty tz qx qy qz qw`` separated by spaces (or tabs), the stamp in
seconds, lines starting with ``#`` and blank lines ignored.  The trajectory is
taken as the pose of the scan's sensor in the map frame (``--laser-offset``
moves it from the robot to the sensor); the map is 2D, so ``tz`` and roll and
pitch are ignored and the yaw is read from the quaternion.  Between two rows the
position is interpolated linearly and the yaw along the shorter arc (the slerp
of two rotations about the z axis); a scan more than ``--tf-tolerance`` before
the first row or after the last is skipped and counted, and so is a scan in a gap
of more than ``MAX_GAP_S`` between two rows farther than ``--tf-tolerance`` from
both (a straight line across a dropout of the SLAM is no pose).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from pathlib import Path

from dynmap_cli.bounds import read_line, require_regular_file, short
from dynmap_cli.errors import DynmapError

#: Rows a trajectory file may hold (a 100 Hz trajectory of 24 h is 8.6 M rows).
MAX_POSE_ROWS = 10_000_000
#: A quaternion whose norm is farther from 1 than this is refused (evo writes unit quaternions).
QUATERNION_NORM_TOLERANCE = 0.01
#: The reason a scan outside the trajectory is skipped, as counted in report.json.
OUTSIDE = "outside the --poses trajectory (more than --tf-tolerance before its first or after its last pose)"

#: The reason a scan in a gap of the trajectory is skipped.
IN_GAP = "in a gap of more than 1 s of the --poses trajectory (more than --tf-tolerance from both rows)"
#: Rows farther apart than this (s) are not interpolated between (beyond --tf-tolerance of each).
MAX_GAP_S = 1.0

Pose = tuple[float, float, float]


class PosesError(DynmapError):
    """A trajectory file cannot be read."""


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """The rotation about z of a unit quaternion (ZYX Euler yaw, REP 103)."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


@dataclass(frozen=True)
class Trajectory:
    """Poses (x, y, yaw) at increasing stamps (ns, on the scans' clock)."""

    path: Path
    stamps: list[int]
    poses: list[Pose]

    def at(self, t: int, tolerance: int) -> Pose | None:
        """The pose at ``t``: interpolated inside, the end pose within ``tolerance`` outside, else None."""
        i = bisect.bisect_left(self.stamps, t)
        n = len(self.stamps)
        if i < n and self.stamps[i] == t:
            return self.poses[i]
        if 0 < i < n:
            t0, t1 = self.stamps[i - 1], self.stamps[i]
            if self.in_gap(t, tolerance):
                return None
            p0, p1 = self.poses[i - 1], self.poses[i]
            f = (t - t0) / (t1 - t0)
            dyaw = math.atan2(math.sin(p1[2] - p0[2]), math.cos(p1[2] - p0[2]))
            return (p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1]), p0[2] + f * dyaw)
        j = 0 if i == 0 else n - 1
        return self.poses[j] if abs(self.stamps[j] - t) <= tolerance else None

    def in_gap(self, t: int, tolerance: int) -> bool:
        """Whether ``t`` lies between two rows more than ``MAX_GAP_S`` apart, farther than ``tolerance`` from both."""
        i = bisect.bisect_left(self.stamps, t)
        if not 0 < i < len(self.stamps):
            return False
        t0, t1 = self.stamps[i - 1], self.stamps[i]
        return t1 - t0 > MAX_GAP_S * 1e9 and min(t - t0, t1 - t) > tolerance

    def summary(self) -> dict[str, object]:
        """What the report says about the trajectory."""
        return {
            "file": str(self.path),
            "format": "tum",
            "poses": len(self.stamps),
            "first_s": self.stamps[0] / 1e9,
            "last_s": self.stamps[-1] / 1e9,
        }


def _number(text: str, path: Path, lineno: int, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise PosesError(f"{path}: line {lineno}: {what} {short(text)} is not a number") from None
    if not math.isfinite(value):
        raise PosesError(f"{path}: line {lineno}: {what} {short(text)} is not finite")
    return value


_FIELDS = ("timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw")


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory file (see the module docstring).

    Raises:
        PosesError: not a regular file, unreadable, a row that is not 8 finite numbers, a quaternion that is
            not a unit one, stamps that do not increase, more than :data:`MAX_POSE_ROWS` rows, no row at all.
    """
    path = Path(path)
    require_regular_file(path, "trajectory file", PosesError)
    stamps: list[int] = []
    poses: list[Pose] = []
    try:
        with path.open("r", encoding="utf-8", newline="") as f:
            lineno = 0
            while True:
                lineno += 1
                line = read_line(f, path, lineno, PosesError)
                if not line:
                    break
                text = line.strip()
                if not text or text.startswith("#"):
                    continue
                parts = text.split()
                if len(parts) != len(_FIELDS):
                    raise PosesError(
                        f"{path}: line {lineno}: {len(parts)} values, a TUM row has 8 (timestamp tx ty tz qx qy qz qw)"
                    )
                v = [_number(p, path, lineno, name) for p, name in zip(parts, _FIELDS, strict=True)]
                norm = math.sqrt(v[4] ** 2 + v[5] ** 2 + v[6] ** 2 + v[7] ** 2)
                if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
                    raise PosesError(f"{path}: line {lineno}: the quaternion's norm is {norm:.6g}, not 1")
                if abs(v[0]) > 1e10:
                    raise PosesError(f"{path}: line {lineno}: timestamp {parts[0]} is not a time in seconds")
                stamp = round(v[0] * 1e9)
                if stamps and stamp <= stamps[-1]:
                    raise PosesError(
                        f"{path}: line {lineno}: timestamp {parts[0]} is not later than the row before "
                        f"({stamps[-1] / 1e9:.9f}); the stamps must increase"
                    )
                if len(stamps) >= MAX_POSE_ROWS:
                    raise PosesError(f"{path}: more than {MAX_POSE_ROWS:,} poses; not a trajectory dynmap reads")
                stamps.append(stamp)
                poses.append((v[1], v[2], yaw_of(v[4] / norm, v[5] / norm, v[6] / norm, v[7] / norm)))
    except UnicodeDecodeError as err:
        raise PosesError(f"{path}: not a text file ({err.reason} at byte {err.start})") from err
    except OSError as err:
        raise PosesError(f"{path}: cannot read the trajectory file ({err.strerror or err})") from err
    if not stamps:
        raise PosesError(f"{path}: no pose in the trajectory file (TUM: timestamp tx ty tz qx qy qz qw a line)")
    return Trajectory(path, stamps, poses)


def write_tum(path: str | Path, stamps_ns: list[int], poses: list[Pose]) -> None:
    """Write poses as a TUM trajectory (z 0, rotation about z), as evo writes them."""
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for t, (x, y, yaw) in zip(stamps_ns, poses, strict=True):
        lines.append(
            f"{t // 1_000_000_000}.{t % 1_000_000_000:09d} {x:.9f} {y:.9f} 0 0 0 "
            f"{math.sin(yaw / 2):.12f} {math.cos(yaw / 2):.12f}"
        )
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


__all__ = [
    "IN_GAP",
    "MAX_GAP_S",
    "MAX_POSE_ROWS",
    "OUTSIDE",
    "PosesError",
    "Trajectory",
    "read_tum",
    "write_tum",
    "yaw_of",
]
