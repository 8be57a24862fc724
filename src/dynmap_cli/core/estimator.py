"""What every estimator shares: scan maps, the protocol the mapper calls, the event log, parameters.

The thesis' parameters live here with their defaults, free of YAML (config.py reads them from
files and flags); the Markov estimator's are in core/markov.py.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.state import MapState

#: the thesis' ``dynamic_remove_time`` default (ms): a cell changing less often than daily is not dynamic
DEFAULT_REMOVE_TIME_MS = 86_400_000


@dataclass(frozen=True)
class ThesisParams:
    """The parameters of thesis §5.5.6, with its defaults (times in ms)."""

    area_size: int = 10
    map_weight: float = 0.8
    dilate_size: int = 7
    dynamic_weight: float = 0.8
    dynamic_time_max: int = 600_000
    dynamic_remove_time: int = DEFAULT_REMOVE_TIME_MS
    time_period: int = 5000
    hysteresis: int = 0
    events: str = "laser"


@dataclass(frozen=True)
class LaserScanMaps:
    """The tri-state maps of the previous and the new scan, stamp-coded (see ``raycast.scan_update``).

    A cell is free in a map when its value equals the map's code, hit when it
    equals code + 1, unobserved otherwise.
    """

    prev: NDArray[np.int32]
    prev_code: int
    cur: NDArray[np.int32]
    cur_code: int
    prev_hits: NDArray[np.int64]
    cur_hits: NDArray[np.int64]
    spans: NDArray[np.int64]
    end_x: NDArray[np.float64] | None = None
    end_y: NDArray[np.float64] | None = None
    end_hit: NDArray[np.bool_] | None = None
    origin: tuple[float, float] = (0.0, 0.0)
    beam_spacing: float = 0.0  # rad between neighbouring beams (0: free evidence everywhere)


class Estimator(Protocol):
    """What the mapper calls; every method updates ``state`` in place."""

    name: str
    event_log: EventLog

    def on_scan(self, state: MapState, scan: LaserScanMaps, stamp_ns: int) -> None:
        """A new scan, already in the counting map; ``state.layers['laser_prev']`` is still the old map."""
        ...

    def on_map(self, state: MapState, slam: NDArray[np.int8], stamp_ns: int) -> None:
        """A new slam map S, shape (H, W), 0..100 or -1."""
        ...

    def on_tick(self, state: MapState, area: NDArray[np.int64], period_ms: int) -> None:
        """The clock: ``period_ms`` passed; ``area`` = flat cells in the latest scan's update area."""
        ...

    def finalize(self, state: MapState, end_ns: int) -> None:
        """Turn the statistics into the output layers (``dynamic``...) of a map as of ``end_ns``."""
        ...


class EventLog:
    """Where and when change events were counted: world coordinates (m) of the cells, stamps (ns)."""

    def __init__(self, parts: list[tuple[int, NDArray[np.float32], NDArray[np.float32]]] | None = None) -> None:
        """An empty log, or one holding ``parts`` (stamp ns, x, y) recorded before (a resumed run's)."""
        self.parts: list[tuple[int, NDArray[np.float32], NDArray[np.float32]]] = list(parts or [])

    def add(self, state: MapState, stamp_ns: int, cells: NDArray[np.int64]) -> None:
        """Record events at flat ``cells`` of the current grid."""
        if cells.size:
            geo = state.geometry
            iy, ix = np.divmod(cells, geo.width)
            x, y = geo.cell_center(ix, iy)
            self.parts.append((stamp_ns, x.astype(np.float32), y.astype(np.float32)))

    def prepend(self, parts: list[tuple[int, NDArray[np.float32], NDArray[np.float32]]]) -> None:
        """Put ``parts`` (stamp ns, x, y) recorded before, such as a resumed run's, ahead of this log's."""
        self.parts[:0] = parts

    def grouped(self) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]]:
        """(stamps, sizes, x, y): one stamp and event count per recorded group, then every event's place.

        What a checkpoint stores to give the same groups back (:meth:`prepend`).
        """
        t = np.array([p[0] for p in self.parts], np.int64)
        sizes = np.array([p[1].size for p in self.parts], np.int64)
        x = np.concatenate([p[1] for p in self.parts]) if self.parts else np.zeros(0, np.float32)
        y = np.concatenate([p[2] for p in self.parts]) if self.parts else np.zeros(0, np.float32)
        return t, sizes, x, y

    def arrays(
        self, extra: list[tuple[int, NDArray[np.float32], NDArray[np.float32]]] | None = None
    ) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]]:
        """(stamps, x, y), one entry per event (then those of ``extra``)."""
        parts = self.parts + (extra or [])
        if not parts:
            return np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32)
        t = np.concatenate([np.full(x.size, s, np.int64) for s, x, _ in parts])
        return t, np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts])


__all__ = ["DEFAULT_REMOVE_TIME_MS", "Estimator", "EventLog", "LaserScanMaps", "ThesisParams"]
