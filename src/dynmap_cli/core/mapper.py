"""The mapper: turns posed scans (and optional external slam maps) into a dynamic map.

It owns the clock (ticks every ``time_period``, own slam maps every
``map_update_interval``), the counting map (visits and hits, p = b / v), the
growth of the grid and the per-scan tri-state maps; the estimator does the rest.
"""

from __future__ import annotations

import math
from collections import deque
from concurrent.futures import Future
from dataclasses import InitVar, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core import sidework
from dynmap_cli.core.beams import NO_RETURN_RANGE, BeamStats, classify
from dynmap_cli.core.estimator import Estimator, LaserScanMaps
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.nearhit import near_steps
from dynmap_cli.core.occupancy import trace_rays
from dynmap_cli.core.raycast import (
    counting_map,
    decode_tristate,
    encode_tristate,
    fill_polygon,
    polygon_spans,
    scan_update,
)
from dynmap_cli.core.state import OUTPUT_WRITTEN, MapState
from dynmap_cli.errors import DynmapError

NS_PER_MS = 1_000_000
#: the ray-traversal marks restart below this (int32)
RAY_CODE_MAX = 2**31 - 8
#: the stamp-coded tri-state maps (int32) are rebuilt from ``laser_prev`` before their code passes this
TRISTATE_CODE_MAX = 2**31 - 8
#: a gap between two scans longer than this (10 min) pauses the thesis clock (counted as a clock jump)
CLOCK_JUMP_NS = 600 * 1_000_000_000
#: ray traversals queued or running on the second thread at most (a scan waits for the oldest beyond)
RAYS_QUEUED = 8


@dataclass(frozen=True)
class MapperParams:
    """Parameters of the mapper itself (the estimator has its own)."""

    resolution: float = 0.05
    max_urange: float | None = None
    no_return_range: float = NO_RETURN_RANGE
    map_update_interval_ns: int = 2_000_000_000
    time_period_ms: int = 5000
    extent: tuple[float, float, float, float] | None = None
    max_cells: int = 50_000_000
    own_slam_map: bool = True
    memory: tuple[int, int] | None = None  # (MB, peak bytes per cell) a grid may cost
    source: str = ""  # the log(s), named in the message of a grid that is too large


@dataclass
class Mapper:
    """Feeds one estimator; :meth:`result` gives the map as of a time."""

    params: MapperParams
    estimator: Estimator
    initial: InitVar[MapState | None] = None
    beam_stats: BeamStats = field(default_factory=BeamStats)
    final_events: list[Any] = field(default_factory=list)
    external_maps: int = 0
    _maps: list[NDArray[np.int32]] | None = None
    _last: tuple[NDArray[np.int32], int] | None = None
    _prev_hits: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    _ray_mark: NDArray[np.int32] = field(default_factory=lambda: np.zeros(0, np.int32))
    _ray_code: int = 3
    _state: MapState | None = field(default=None, init=False)
    #: ray traversals of the latest scans queued or running on the second thread, oldest first (core/sidework.py)
    _rays: deque[Future[Any]] = field(default_factory=deque, init=False, repr=False)

    def __post_init__(self, initial: MapState | None) -> None:
        self._state = initial

    @property
    def state(self) -> MapState | None:
        """The live state, every scan's rays in it (waits for the queued traversals)."""
        self.settle()
        return self._state

    @state.setter
    def state(self, value: MapState | None) -> None:
        self.settle()
        self._state = value

    def settle(self) -> None:
        """Wait until the ray traversal of every scan is in the ``ray_*`` layers (raising the first error)."""
        while self._rays:
            self._rays.popleft().result()

    def restore(
        self, beams: BeamStats, external_maps: int, events: list[Any], counts: dict[str, Any] | None = None
    ) -> None:
        """Continue a run interrupted at a checkpoint: its beam counts, slam maps, events and notes' counts."""
        self.beam_stats = beams
        self.external_maps = external_maps
        self.estimator.event_log.prepend(events)
        counts = counts or {}
        self.clock_jumps = int(counts.get("clock_jumps") or 0)
        self.skipped_scans = int(counts.get("skipped_scans") or 0)
        restore = getattr(self.estimator, "restore_counts", None)
        if restore is not None:
            restore(counts.get("estimator") or {})

    def counts(self) -> dict[str, Any]:
        """The counts so far of the report's notes, the mapper's and the estimator's (for a checkpoint)."""
        own = getattr(self.estimator, "counts", None)
        return {
            "clock_jumps": self.clock_jumps,
            "skipped_scans": self.skipped_scans,
            "estimator": own() if own is not None else {},
        }

    # -- grid ---------------------------------------------------------------------------------
    def _ensure(self, x0: float, y0: float, x1: float, y1: float) -> MapState:
        """The state, grown (unless ``extent`` is fixed) to cover the box.

        Raises:
            DynmapError: the grid would exceed ``max_cells`` or ``memory`` (naming ``source``).
        """
        try:
            return self._grow(x0, y0, x1, y1)
        except DynmapError as err:
            if self.params.source:
                raise DynmapError(f"{self.params.source}: {err}") from err
            raise

    def _grow(self, x0: float, y0: float, x1: float, y1: float) -> MapState:
        p = self.params
        if self._state is None:
            if p.extent is not None:
                ex0, ey0, ex1, ey1 = p.extent
                geo = GridGeometry(
                    p.resolution,
                    ex0,
                    ey0,
                    # a tolerance as in mapping/diff.py: (-2.0 - -2.7) / 0.05 is 14.000000000000004, 14 cells
                    max(1, math.ceil((ex1 - ex0) / p.resolution - 1e-9)),
                    max(1, math.ceil((ey1 - ey0) / p.resolution - 1e-9)),
                )
                geo.check(p.max_cells, p.memory)
            else:
                geo = GridGeometry.around(p.resolution, x0, y0, x1, y1, max_cells=p.max_cells, memory=p.memory)
            self._state = MapState.empty(geo)
        elif p.extent is None and not self._state.geometry.contains(x0, y0, x1, y1):
            geo, dx, dy = self._state.geometry.union(x0, y0, x1, y1, max_cells=p.max_cells, memory=p.memory)
            # the per-scan work arrays are rebuilt at the new size anyway: freed before the layers are
            # re-embedded, the old and the new ones never exist at once
            self.release()
            self._state.grow(geo, dx, dy)
        return self._state

    def sync(self) -> None:
        """Write the latest tri-state map into ``state.layers['laser_prev']`` (int8)."""
        state = self.state  # settled
        if state is not None and self._maps is not None and self._last is not None:
            arr, code = self._last
            state.layers["laser_prev"] = decode_tristate(arr, code).reshape(state.geometry.shape)

    def _tristate_maps(self, state: MapState) -> None:
        """(Re)build the two stamp-coded maps from ``laser_prev`` (a new, resumed or grown grid)."""
        code = 2
        prev = encode_tristate(state.layers["laser_prev"].reshape(-1), code)
        self._maps = [prev, np.zeros(state.geometry.cells, np.int32)]
        self._last = (prev, code)
        self._prev_hits = np.flatnonzero(prev == code + 1)

    # -- time ---------------------------------------------------------------------------------
    clock_jumps = 0
    #: scans without a single beam of evidence (all invalid), not mapped
    skipped_scans = 0
    #: scans whose ray traversal ran on the second thread (core/sidework.py)
    side_scans = 0

    def _advance(self, state: MapState, t_ns: int) -> None:
        """Run the clock ticks and own slam-map merges due up to ``t_ns``, in time order."""
        if state.next_tick_ns is None:
            state.next_tick_ns = t_ns + self.params.time_period_ms * NS_PER_MS
        if state.next_map_ns is None:
            state.next_map_ns = t_ns + self.params.map_update_interval_ns
        last = state.last_scan_ns
        if last is not None and t_ns - last > CLOCK_JUMP_NS:
            # a recording paused for long, or the clock jumped: the thesis clock and the slam-map merges
            # pause too, instead of running through the gap one period at a time
            gap = t_ns - last
            state.next_tick_ns += gap
            state.next_map_ns += gap
            self.clock_jumps += 1
        while True:
            tick, merge = state.next_tick_ns, state.next_map_ns
            own = self.params.own_slam_map
            due_tick = tick <= t_ns
            due_merge = own and merge <= t_ns
            if not due_tick and not due_merge:
                return
            if due_tick and (not due_merge or tick <= merge):
                self.estimator.on_tick(state, self._area(state), self.params.time_period_ms)
                state.next_tick_ns = tick + self.params.time_period_ms * NS_PER_MS
            else:
                self.estimator.on_map(state, self.slam_map(state), merge)
                state.next_map_ns = merge + self.params.map_update_interval_ns

    def _area(self, state: MapState) -> NDArray[np.int64]:
        """Cells in the latest scan's update area."""
        if state.polygon.shape[1] < 3:
            return np.zeros(0, np.int64)
        geo = state.geometry
        px = (state.polygon[0] - geo.x0) / geo.resolution
        py = (state.polygon[1] - geo.y0) / geo.resolution
        return fill_polygon(px, py, geo.width, geo.height)

    @staticmethod
    def slam_map(state: MapState) -> NDArray[np.int8]:
        """The counting map as an occupancy grid: round(100 * hits / visits), -1 where never observed."""
        out = np.empty(state.geometry.shape, np.int8)
        counting_map(state.layers["visits"].reshape(-1), state.layers["hits"].reshape(-1), out.reshape(-1))
        return out

    # -- input --------------------------------------------------------------------------------
    def add_scan(
        self,
        t_ns: int,
        origin: tuple[float, float],
        angles: NDArray[np.float64],
        ranges: NDArray[np.float32],
        range_min: float,
        range_max: float,
    ) -> None:
        """One scan at its pose: ``angles`` are world-frame beam directions (rad)."""
        beams = classify(
            ranges,
            range_min,
            range_max,
            max_range=self.params.max_urange,
            no_return_range=self.params.no_return_range,
            stats=self.beam_stats,
        )
        hit, dist = beams.hit, beams.dist
        if not (dist > 0).any():  # NaN, -Inf or below range_min only: the scan tells nothing (REP 117)
            self.skipped_scans += 1
            return
        ox, oy = origin
        ex = ox + dist * np.cos(angles)
        ey = oy + dist * np.sin(angles)
        x0 = min(ox, float(ex.min())) if ex.size else ox
        x1 = max(ox, float(ex.max())) if ex.size else ox
        y0 = min(oy, float(ey.min())) if ey.size else oy
        y1 = max(oy, float(ey.max())) if ey.size else oy
        state = self._ensure(x0, y0, x1, y1)
        self._advance(state, t_ns)
        geo = state.geometry
        px = (np.concatenate([[ox], ex]) - geo.x0) / geo.resolution
        py = (np.concatenate([[oy], ey]) - geo.y0) / geo.resolution
        spans = polygon_spans(px, py, geo.width, geo.height)
        if self._last is not None and self._last[1] + 2 > TRISTATE_CODE_MAX:
            self.sync()  # the codes would pass int32: restart them from the latest map
            self._maps = None
            release = getattr(self.estimator, "release", None)
            if release is not None:
                release()  # its marks hold codes of the old maps
        if self._maps is None or self._last is None:
            self._tristate_maps(state)
        assert self._maps is not None
        assert self._last is not None
        prev, prev_code = self._last
        cur = self._maps[1] if prev is self._maps[0] else self._maps[0]
        code = prev_code + 2
        cur_hits = scan_update(
            spans,
            px[1:][hit],
            py[1:][hit],
            geo.width,
            geo.height,
            cur,
            code,
            state.layers["visits"].reshape(-1),
            state.layers["hits"].reshape(-1),
        )
        spacing = float(np.median(np.abs(np.diff(angles)))) if angles.size > 1 else 0.0
        maps = LaserScanMaps(
            prev,
            prev_code,
            cur,
            code,
            self._prev_hits,
            cur_hits,
            spans,
            px[1:],
            py[1:],
            hit,
            (float(px[0]), float(py[0])),
            spacing,
        )
        if self._ray_mark.size != geo.cells or self._ray_code > RAY_CODE_MAX:
            self._ray_mark = np.zeros(geo.cells, np.int32)  # a new or grown grid: no cell seen in this scan yet
            self._ray_code = 3
        rays = (
            float(px[0]),
            float(py[0]),
            px[1:],
            py[1:],
            hit,
            geo.width,
            geo.height,
            state.layers["ray_visits"].reshape(-1),
            state.layers["ray_hits"].reshape(-1),
            state.layers["ray_clear"].reshape(-1),
            state.layers["ray_logodds"].reshape(-1),
            self._ray_mark,
            self._ray_code,
            state.layers["ray_passes"].reshape(-1),
            state.layers["ray_near_passes"].reshape(-1),
            near_steps(geo.resolution),
        )
        # the rays' layers and marks are the mapper's own: traced on a second core, in scan order, while
        # the estimator takes this scan and the replay reads the next ones; ``state`` and every method
        # that reads or regrows the layers wait for them (:meth:`settle`)
        while len(self._rays) >= RAYS_QUEUED:  # the queue, and the scans' arrays it holds, stays bounded
            self._rays.popleft().result()
        job = sidework.submit(trace_rays, *rays)
        if job is None:
            self.settle()  # the traversals of the scans before come first
            trace_rays(*rays)
        else:
            self._rays.append(job)
            self.side_scans += 1
        self._ray_code += 3
        self.estimator.on_scan(state, maps, t_ns)
        self._last = (cur, code)
        self._prev_hits = cur_hits
        state.polygon = np.vstack([np.concatenate([[ox], ex]), np.concatenate([[oy], ey])])
        state.last_scan_ns = t_ns
        state.scans += 1

    def add_slam_map(self, t_ns: int, slam: NDArray[np.int8]) -> None:
        """An external slam map (``--map-topic``) on this grid's cells; call :meth:`ensure_bounds` first."""
        if self.state is None:
            msg = "ensure_bounds() must come first"
            raise ValueError(msg)
        state = self.state
        self._advance(state, t_ns)
        if slam.shape != state.geometry.shape:
            msg = "external slam map does not match the grid"
            raise ValueError(msg)
        self.estimator.on_map(state, slam, t_ns)
        self.external_maps += 1

    def ensure_bounds(self, bounds: tuple[float, float, float, float]) -> GridGeometry:
        """Grow the grid to cover ``bounds`` and return its geometry."""
        return self._ensure(*bounds).geometry

    def release(self) -> None:
        """Free the per-scan work arrays (the stamp-coded maps, the ray marks, the estimator's own) after the last scan.

        The live state keeps everything a resume or merge needs (``laser_prev`` is written back first);
        a scan added later rebuilds them.
        """
        self.sync()
        self._maps = None
        self._last = None
        self._ray_mark = np.zeros(0, np.int32)
        release = getattr(self.estimator, "release", None)
        if release is not None:
            release()

    def result(self, t_ns: int | None = None, *, share: bool = False) -> MapState:
        """A copy of the state with a final merge of the counting map (the map as of ``t_ns``).

        The live state is not changed, so processing can go on (and a saved live
        state resumes exactly).  With ``share`` the statistics layers are shared
        with the live state instead of copied (half the memory): only for the last
        result of a run, after which no scan is added.
        """
        if self.state is None:
            msg = "no scan was mapped"
            raise ValueError(msg)
        self.sync()
        out = self.state.copy(OUTPUT_WRITTEN if share else None)
        end = t_ns if t_ns is not None else out.last_scan_ns or 0
        log = getattr(self.estimator, "event_log", None)
        kept = len(log.parts) if log is not None else 0
        if self.params.own_slam_map and out.scans:
            self.estimator.on_map(out, self.slam_map(out), end)
        self.estimator.finalize(out, end)
        if log is not None:  # events of the final merge belong to the output, not to the live state
            self.final_events = log.parts[kept:]
            del log.parts[kept:]
        return out
