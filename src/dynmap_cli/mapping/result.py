"""What a run hands on: :class:`RunResult`, typed and frozen (docs/architecture.md).

``process`` makes one from a log (:mod:`dynmap_cli.mapping.run`), ``merge`` from sessions
(:mod:`dynmap_cli.mapping.sessions`), ``report`` from a map on disk; the map folder and the
reports are written from it (:mod:`dynmap_cli.mapping.folder`, :mod:`dynmap_cli.mapping.report`).
The areas are found here, once, in the core (:func:`~dynmap_cli.core.areas.find_areas`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.config import ProcessConfig
from dynmap_cli.core.areas import Area, find_areas
from dynmap_cli.core.beams import BeamStats
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.markov.moved import MovedArea, find_moved_areas
from dynmap_cli.core.state import MapState

#: change events: (stamps ns int64, x m float32, y m float32), one entry per event
Events = tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]]


def no_events() -> Events:
    """An empty event log."""
    return np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32)


def concat_events(a: Events, b: Events) -> Events:
    """``a`` then ``b``."""
    return (np.concatenate([a[0], b[0]]), np.concatenate([a[1], b[1]]), np.concatenate([a[2], b[2]]))


@dataclass(frozen=True)
class Topics:
    """The topics read (None: not in the log, or not a log)."""

    scan: str | None = None
    odom: str | None = None
    tf: tuple[str, ...] = ()
    map: str | None = None


@dataclass(frozen=True)
class ScanCounts:
    """Scans in the log, used and skipped (why: how many)."""

    in_log: int | None = None
    used: int = 0
    skipped: Mapping[str, int] = field(default_factory=dict)

    @property
    def skipped_total(self) -> int:
        """All skipped scans."""
        return sum(self.skipped.values())


@dataclass(frozen=True)
class MapInputs:
    """OccupancyGrid messages used and skipped, and the slam-map merges of the state."""

    used: int = 0
    skipped: Mapping[str, int] = field(default_factory=dict)
    merges: int = 0


@dataclass(frozen=True)
class TimeSpan:
    """The log time processed (s since the epoch) and its length (s)."""

    log_start: float | None = None
    processed_from: float | None = None
    processed_to: float | None = None
    duration_s: float = 0.0


@dataclass(frozen=True)
class Timing:
    """Wall-clock time of the run (the only fields that differ between two identical runs)."""

    wall_s: float = 0.0
    scans_per_s: float | None = None
    realtime_factor: float | None = None
    #: threads the replay used: 2 with the ray traversal on a second thread (core/sidework.py), None unknown
    threads: int | None = None

    @classmethod
    def of(cls, wall: float, scans: int, duration_s: float, threads: int | None = None) -> Timing:
        """The timing of a run of ``wall`` s that mapped ``scans`` scans of ``duration_s`` s of log."""
        return cls(
            round(wall, 3),
            round(scans / wall, 1) if wall > 0 else None,
            round(duration_s / wall, 1) if wall > 0 else None,
            threads,
        )


@dataclass(frozen=True)
class ImportInfo:
    """The map a run started from (``--import``)."""

    path: str
    encoding: str
    with_stats: bool


@dataclass(frozen=True)
class Session:
    """One session of a merged map."""

    map: str
    inputs: list[str]
    keys: list[str]
    scans: int
    processed_from: float | None
    processed_to: float | None


@dataclass(frozen=True)
class MapSummary:
    """Size and content of the map as written."""

    geometry: GridGeometry
    known_cells: int
    occupied_cells: int
    dynamic_cells: int
    events: int
    #: the navigation layer's counts (map.png, ``export --grey``): known, occupied (>= 65), free (<= 19); None
    #: for a map without its ray layers (or a report written before them)
    navigation: tuple[int, int, int] | None = None

    @classmethod
    def of(
        cls,
        geo: GridGeometry,
        data: NDArray[np.int8],
        dynamic: NDArray[np.bool_],
        events: int,
        navigation: NDArray[np.int8] | None = None,
    ) -> MapSummary:
        """Counted from the occupancy ``data`` (H, W), the ``dynamic`` mask (H, W) and the ``navigation`` layer."""
        nav = (
            None
            if navigation is None or navigation is data
            else (
                int((navigation >= 0).sum()),
                int((navigation >= 65).sum()),
                int(((navigation >= 0) & (navigation <= 19)).sum()),
            )
        )
        return cls(geo, int((data >= 0).sum()), int((data >= 65).sum()), int(dynamic.sum()), events, nav)


@dataclass(frozen=True)
class Analysis:
    """The dynamic areas of a map and its label image (0 = none, else the area id), found once.

    ``moved`` are the moved-object areas (Markov; :mod:`dynmap_cli.core.markov.moved`), counted apart
    from the rate areas, with their own label image ``moved_labels`` (ids after the rate areas').
    """

    areas: tuple[Area, ...]
    labels: NDArray[np.int32]
    moved: tuple[MovedArea, ...] = ()
    moved_labels: NDArray[np.int32] | None = None

    @classmethod
    def of(
        cls,
        layers: dict[str, NDArray[Any]],
        geo: GridGeometry,
        estimator: str,
        remove_time: int,
        *,
        time_profile: str = "none",
        event_log: Events | None = None,
    ) -> Analysis:
        """Areas of the output layers (:func:`~dynmap_cli.core.areas.find_areas`) and the moved objects.

        ``event_log``: the map's change events, from which an area's dwell-time dispersion is estimated.
        """
        areas, labels = find_areas(layers, geo, estimator, remove_time, time_profile=time_profile, event_log=event_log)
        if estimator != "markov" or "m_moved_to_ns" not in layers:
            return cls(tuple(areas), labels)
        moved, moved_labels = find_moved_areas(layers, geo, first_id=len(areas) + 1)
        return cls(tuple(areas), labels, tuple(moved), moved_labels)


@dataclass(frozen=True)
class RunResult:
    """Everything a run produced: the state layers, events, statistics, configuration and timing.

    ``state`` is the map as written (finalized; its ``layers``), ``live`` the state to resume or
    merge from (both None for a map read back from disk), ``shown_events`` the events the figures show.
    Fields that only one command has (``notes``, ``sessions``, ``salvage`` ...) are None elsewhere
    and absent from its ``report.json``. A new section: a field here and one line in
    :func:`dynmap_cli.mapping.report.build_report`.
    """

    command: str
    inputs: tuple[str, ...]
    estimator: str
    config: ProcessConfig
    geometry: GridGeometry
    layers: dict[str, NDArray[Any]]
    state: MapState | None
    live: MapState | None
    live_events: Events
    shown_events: Events
    summary: MapSummary
    analysis: Analysis
    format: str = "map"
    storage: str = "dynmap"
    topics: Topics = Topics()
    fixed_frame: str | None = None
    pose_source: str | None = None
    messages: Mapping[str, int] = field(default_factory=dict)
    scans: ScanCounts = ScanCounts()
    beams: BeamStats = field(default_factory=BeamStats)
    maps: MapInputs = MapInputs()
    tf_problems: Mapping[str, int] = field(default_factory=dict)
    notes: Mapping[str, int] | None = None
    time: TimeSpan = TimeSpan()
    imported: ImportInfo | None = None
    timing: Timing = Timing()
    sessions: tuple[Session, ...] | None = None
    salvage: list[dict[str, Any]] | None = None
    input_files: list[dict[str, Any]] | None = None
    resumed_from_s: float | None = None
    timeline: Mapping[str, Any] | None = None
    poses: Mapping[str, Any] | None = None  # report sections of --poses / --refine-poses (``poses``, ``refine_poses``)


__all__ = [
    "Analysis",
    "Events",
    "ImportInfo",
    "MapInputs",
    "MapSummary",
    "RunResult",
    "ScanCounts",
    "Session",
    "TimeSpan",
    "Timing",
    "Topics",
    "concat_events",
    "no_events",
]
