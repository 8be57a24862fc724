"""Deterministic scenario simulator writing ROS 1, ROS 2 and MCAP logs with ground truth.

``make sample-bags`` calls :func:`write_samples`; ``dynmap simulate`` calls
:func:`simulate_to`.  Ranges are rounded to 1 mm and poses to 1 µm so that the
files come out byte for byte the same on every run.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.errors import DynmapError
from dynmap_cli.io.single_file import check_simulated_output
from dynmap_cli.replay import compose, inverse
from dynmap_cli.sim.localisation import MODELS, NoisyLocaliser
from dynmap_cli.sim.scenarios import Scenario, ground_truth, make_scenario
from dynmap_cli.sim.world import cast
from dynmap_cli.sim.writers import write_log

__all__ = ["SAMPLES", "Scenario", "make_scenario", "simulate_to", "write_samples"]

EPOCH_NS = 1_700_000_000 * 1_000_000_000

#: The bundled samples: file name, scenario, format.
SAMPLES: tuple[tuple[str, str, str], ...] = (
    ("box_removed.bag", "box-removed", "ros1"),
    ("box_placed", "box-placed", "ros2-sqlite3"),
    ("walking", "walking", "ros2-mcap"),
    ("doors.mcap", "doors", "mcap"),
)
#: beams of the samples' laser: 0.5 degree over its 270 degrees (a SICK LMS1xx, the thesis' laser). A
#: standing robot sees a wall only where its beams end; at 1.5 degree (the scenarios' default) the
#: beams end 10 cm apart on a wall 4 m away, two cells of 0.05 m, and the wall reads as dotted.
SAMPLE_BEAMS = 541


@dataclass(frozen=True)
class Emitted:
    """One message of a simulated log before serialisation."""

    t: float
    topic: str
    kind: str
    data: dict[str, Any]


def _rel(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """Pose of ``b`` in the frame of ``a``."""
    return compose(inverse(a), b)


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _r6(p: tuple[float, float, float]) -> tuple[float, float, float]:
    return (round(p[0], 6), round(p[1], 6), round(_wrap(p[2]), 6))


class _CountingMap:
    """The probabilistic 'slam map' of the thesis' modified gmapping: p = hits / visits."""

    def __init__(self, sc: Scenario) -> None:
        pts = [p for w in sc.world.walls for p in w]
        xs, ys = [p[0] for p in pts], [p[1] for p in pts]
        self.res = sc.slam_map_resolution
        self.x0, self.y0 = math.floor(min(xs)) - 1.0, math.floor(min(ys)) - 1.0
        self.w = math.ceil((max(xs) + 1.0 - self.x0) / self.res)
        self.h = math.ceil((max(ys) + 1.0 - self.y0) / self.res)
        self.visits = np.zeros((self.h, self.w), np.int64)
        self.hits = np.zeros((self.h, self.w), np.int64)
        self.steps = np.arange(0.0, sc.max_range, self.res / 2)

    def add(
        self, origin: tuple[float, float], angles: NDArray[np.float64], ranges: NDArray[np.float64], rmax: float
    ) -> None:
        r = np.where(np.isfinite(ranges), ranges, rmax)
        d = self.steps[None, :]
        mask = d < r[:, None]
        xs = origin[0] + d * np.cos(angles)[:, None]
        ys = origin[1] + d * np.sin(angles)[:, None]
        ix = np.floor((xs[mask] - self.x0) / self.res).astype(np.int64)
        iy = np.floor((ys[mask] - self.y0) / self.res).astype(np.int64)
        ok = (ix >= 0) & (ix < self.w) & (iy >= 0) & (iy < self.h)
        free = np.zeros((self.h, self.w), bool)
        free[iy[ok], ix[ok]] = True
        hit = np.isfinite(ranges)
        hx = np.floor((origin[0] + ranges[hit] * np.cos(angles[hit]) - self.x0) / self.res).astype(np.int64)
        hy = np.floor((origin[1] + ranges[hit] * np.sin(angles[hit]) - self.y0) / self.res).astype(np.int64)
        ok = (hx >= 0) & (hx < self.w) & (hy >= 0) & (hy < self.h)
        hits = np.zeros((self.h, self.w), bool)
        hits[hy[ok], hx[ok]] = True
        self.visits += free | hits
        self.hits += hits

    def grid(self) -> NDArray[np.int8]:
        with np.errstate(invalid="ignore", divide="ignore"):
            p = np.where(self.visits > 0, np.rint(100.0 * self.hits / np.maximum(self.visits, 1)), -1)
        return p.astype(np.int8)


def emit(sc: Scenario, *, seed: int = 0, pose_noise: str | None = None) -> Iterator[Emitted]:
    """The messages of a scenario in time order (scans, odometry, TF, static TF, slam map).

    ``pose_noise`` (a name of :data:`dynmap_cli.sim.localisation.MODELS`): ``map -> odom`` carries the
    errors of that localiser instead of the exact correction.
    """
    rng = np.random.default_rng(seed + 1)
    localiser = None if pose_noise is None else NoisyLocaliser(MODELS[pose_noise], sc.duration, seed)
    events: list[tuple[float, int, str]] = []
    n_scans = math.floor(sc.duration * sc.scan_rate)
    # each stream: its instants t(i), i < count (scans, odometry, TF, slam maps)
    streams: list[tuple[Callable[[int], float], float, int, int, str]] = [
        (lambda i: i / sc.scan_rate, sc.scan_rate, n_scans, 3, "scan"),
        (lambda i: i / sc.odom_rate, sc.odom_rate, int(sc.duration * sc.odom_rate), 1, "odom"),
        (lambda i: i / sc.tf_rate, sc.tf_rate, int(sc.duration * sc.tf_rate), 2, "tf"),
    ]
    if sc.slam_map:
        iv = sc.slam_map_interval
        streams.append((lambda i: (i + 1) * iv, 1.0 / iv, int(sc.duration / iv), 4, "map"))
    for at, rate, count, prio, kind in streams:
        if not sc.visits:
            events += [(at(i), prio, kind) for i in range(count)]
            continue
        # the robot watches the place only during its visits: only the instants near them are made
        for v0, v1 in sc.visits:
            lo = max(math.floor(v0 * rate) - 2, 0)
            hi = min(math.ceil(v1 * rate) + 2, count)
            events += [(at(i), prio, kind) for i in range(lo, hi) if v0 <= at(i) < v1]
    if sc.visits:
        events = sorted(set(events))
        starts = np.asarray([v[0] for v in sc.visits])
        k = np.searchsorted(starts, [e[0] for e in events], side="right") - 1
        ends = np.asarray([v[1] for v in sc.visits])
        events = [e for e, i in zip(events, k, strict=True) if i >= 0 and e[0] < ends[i]]
    events.sort()
    static = {"transforms": [("base_link", "laser", _r6(sc.laser_offset))]}
    yield Emitted(sc.visits[0][0] if sc.visits else 0.0, "/tf_static", "tf_static", static)
    angles = -sc.fov / 2 + np.arange(sc.beams) * (sc.fov / (sc.beams - 1))
    cmap = _CountingMap(sc) if sc.slam_map else None
    # odometry: integrate the true motion with a scale error and a yaw drift per metre
    last_true = sc.robot_pose(0.0)
    odom = (0.0, 0.0, 0.0)
    for t, _prio, kind in events:
        true = sc.robot_pose(t)
        inc = _rel(last_true, true)
        dist = math.hypot(inc[0], inc[1])
        odom = compose(odom, (inc[0] * sc.odom_scale, inc[1] * sc.odom_scale, inc[2] + sc.odom_yaw_drift * dist))
        last_true = true
        if kind == "odom":
            yield Emitted(t, "/odom", "odom", {"pose": _r6(odom)})
        elif kind == "tf":
            estimate = true if localiser is None else compose(true, localiser.at(t))
            map_to_odom = compose(estimate, inverse(odom))
            yield Emitted(
                t, "/tf", "tf", {"transforms": [("map", "odom", _r6(map_to_odom)), ("odom", "base_link", _r6(odom))]}
            )
        elif kind == "scan":
            laser = compose(true, sc.laser_offset)
            beam_angles = (angles + laser[2]).astype(np.float64)
            r = cast(sc.world, t, (laser[0], laser[1]), beam_angles, sc.max_range)
            noisy = r + rng.normal(0.0, sc.noise, r.shape)
            noisy = np.where(np.isfinite(r), np.clip(noisy, 0.05, sc.max_range), np.inf)
            ranges = np.round(noisy, 3).astype(np.float32)
            if cmap is not None:
                cmap.add((laser[0], laser[1]), beam_angles, r, sc.max_range)
            yield Emitted(
                t,
                "/scan",
                "scan",
                {
                    "angle_min": float(angles[0]),
                    "angle_increment": float(sc.fov / (sc.beams - 1)),
                    "range_min": 0.05,
                    "range_max": sc.max_range,
                    "scan_time": 1.0 / sc.scan_rate,
                    "ranges": ranges,
                },
            )
        elif kind == "map" and cmap is not None:
            yield Emitted(
                t,
                "/slam_map",
                "map",
                {
                    "resolution": cmap.res,
                    "origin": (cmap.x0, cmap.y0),
                    "width": cmap.w,
                    "height": cmap.h,
                    "data": cmap.grid(),
                },
            )


def simulate_to(
    scenario: str,
    output: str | Path,
    *,
    fmt: str | None = None,
    duration: float | None = None,
    scan_rate: float | None = None,
    beams: int | None = None,
    seed: int = 0,
    overwrite: bool = False,
    compression: str | None = None,
    time_offset: float = 0.0,
    split_visits: bool = False,
    pose_noise: str | None = None,
    solid_walls: bool = False,
    split_days: bool = False,
) -> dict[str, Any]:
    """Simulate ``scenario`` into ``output`` and write ``<output>.truth.json`` beside it.

    ``solid_walls``: walls with a thickness, off the cell boundaries (:func:`~dynmap_cli.sim.scenarios.solid`;
    the bundled samples have them).

    ``split_visits``: ``output`` is a folder with one log per visit of the robot
    (``visit_000.mcap``, ... in ``fmt``, default mcap), the same messages as the
    single log, each starting with the static transforms.

    ``split_days``: the same, one log per day of the scenario's clock (``day_000.mcap``, ...): the visits
    whose start falls in that day.

    ``time_offset`` (s) moves the log's clock: sessions of one place recorded one after the other.
    ``pose_noise`` (``amcl``): the ``map -> odom`` correction jitters and jumps as a localiser's does.

    Raises:
        DynmapError: the output exists (without ``overwrite``) or cannot be written.
    """
    out = Path(output)
    if fmt is None:
        fmt = "ros1" if out.suffix == ".bag" else "mcap" if out.suffix == ".mcap" else "ros2-mcap"
    check_simulated_output(out, overwrite=overwrite)
    if out.exists():
        shutil.rmtree(out) if out.is_dir() else out.unlink()
    try:
        sc = make_scenario(
            scenario, duration=duration, scan_rate=scan_rate, beams=beams, seed=seed, solid_walls=solid_walls
        )
    except ValueError as exc:
        raise DynmapError(f"{out}: {exc}") from None
    truth = ground_truth(sc)
    if split_visits or split_days:
        if split_visits and split_days:
            raise DynmapError(f"{out}: --split-visits and --split-days write different folders; give one of them")
        return _write_visits(
            sc,
            out,
            truth,
            fmt="mcap" if fmt == "ros2-mcap" and not out.suffix else fmt,
            seed=seed,
            time_offset=time_offset,
            per_day=split_days,
        )
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=".dynmap-sim-") as tmp:
        target = Path(tmp) / out.name
        epoch = EPOCH_NS + round((time_offset + sc.clock_offset) * 1e9)
        messages = emit(sc, seed=seed, pose_noise=pose_noise)
        scans = write_log(messages, target, fmt, epoch_ns=epoch, compression=compression)
        target.rename(out)
    truth.update({"format": fmt, "file": out.name, "scans": scans, "epoch_ns": epoch, "seed": seed})
    if pose_noise is not None:
        truth["pose_noise"] = {"model": pose_noise, **dataclasses.asdict(MODELS[pose_noise])}
    truth_file = out.parent / (out.name + ".truth.json")
    truth_file.write_text(json.dumps(truth, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    truth["truth_file"] = str(truth_file)
    return truth


def visit_streams(sc: Scenario, *, seed: int = 0) -> Iterator[list[Emitted]]:
    """The messages of a scenario with visits, one list per visit, each starting with the static transforms."""
    it = emit(sc, seed=seed)
    static = next(it)
    starts = np.asarray([v[0] for v in sc.visits])
    current: list[Emitted] = []
    k = -1
    for m in it:
        i = int(np.searchsorted(starts, m.t, side="right")) - 1
        if i != k:
            if current:
                yield current
            current = [Emitted(sc.visits[i][0], static.topic, static.kind, static.data)]
            k = i
        current.append(m)
    if current:
        yield current


def _write_visits(
    sc: Scenario, out: Path, truth: dict[str, Any], *, fmt: str, seed: int, time_offset: float, per_day: bool = False
) -> dict[str, Any]:
    """One log per visit into the folder ``out`` (see :func:`simulate_to`)."""
    if not sc.visits:
        raise DynmapError(
            f"{out}: scenario {sc.name!r} has no visits to split; --split-visits and --split-days are for "
            "'patrol' and 'office-days'"
        )
    suffix = {"ros1": ".bag", "mcap": ".mcap"}.get(fmt, "")
    out.parent.mkdir(parents=True, exist_ok=True)
    epoch = EPOCH_NS + round((time_offset + sc.clock_offset) * 1e9)
    scans = 0
    files = []
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=".dynmap-sim-") as tmp:
        folder = Path(tmp) / out.name
        folder.mkdir()
        if per_day:
            days: dict[int, list[Emitted]] = {}
            for msgs in visit_streams(sc, seed=seed):
                day = days.setdefault(int(msgs[0].t // 86400.0), [])
                day.extend(msgs if not day else msgs[1:])  # one static transform at the day's start
            groups = [(f"day_{d:03d}{suffix}", m) for d, m in sorted(days.items())]
        else:
            groups = [(f"visit_{i:03d}{suffix}", m) for i, m in enumerate(visit_streams(sc, seed=seed))]
        for name, msgs in groups:
            scans += write_log(iter(msgs), folder / name, fmt, epoch_ns=epoch)
            files.append(name)
        folder.rename(out)
    truth.update({"format": fmt, "file": out.name, "files": files, "scans": scans, "epoch_ns": epoch, "seed": seed})
    truth_file = out.parent / (out.name + ".truth.json")
    truth_file.write_text(json.dumps(truth, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    truth["truth_file"] = str(truth_file)
    return truth


def write_samples(folder: str | Path) -> list[Path]:
    """(Re)write the bundled sample logs into ``folder``.

    The samples are recorded as a building and an indoor laser give them (:data:`SAMPLE_BEAMS`,
    ``solid_walls``), so that a wall reads as a line in their maps; the MCAP samples have zstd
    chunks, which keeps each file under 2 MiB. ``make accuracy`` measures the scenarios as
    ``make_scenario`` builds them by default.
    """
    out = []
    for name, scenario, fmt in SAMPLES:
        path = Path(folder) / name
        simulate_to(
            scenario,
            path,
            fmt=fmt,
            overwrite=True,
            beams=SAMPLE_BEAMS,
            solid_walls=True,
            compression="zstd" if fmt in {"mcap", "ros2-mcap"} else None,
        )
        out.append(path)
    return out
