"""The thesis estimator (spec §3), exactly.

All times are ms of the replay clock.  The estimator sees three things from the
mapper: each scan's tri-state laser map, each new slam map S, and the clock tick
every ``time_period``.  A second estimator plugs in beside it by providing the
same methods (:class:`Estimator`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.config import ThesisParams
from dynmap_cli.core.dilation import dilate
from dynmap_cli.core.state import MapState

U32_MAX = np.iinfo(np.uint32).max


class Estimator(Protocol):
    """What the mapper calls; every method updates ``state`` in place."""

    name: str

    def on_scan(self, state: MapState, free: NDArray[np.int64], hit: NDArray[np.int64], stamp_ns: int) -> None:
        """A scan's tri-state map (flat indices of free and hit cells), before ``laser_prev`` is replaced."""
        ...

    def on_map(self, state: MapState, slam: NDArray[np.int8], stamp_ns: int) -> None:
        """A new slam map S, shape (H, W), 0..100 or -1."""
        ...

    def on_tick(self, state: MapState, area: NDArray[np.int64], period_ms: int) -> None:
        """The clock: ``period_ms`` passed; ``area`` = flat cells in the latest scan's update area."""
        ...


def round_half_up(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Round halves up (the thesis' ``round`` on non-negative values)."""
    return np.floor(x + 0.5)


def area_ok(known: NDArray[np.bool_], area_size: int) -> NDArray[np.bool_]:
    """Area rule (spec §3.4) for every cell: no unknown cell in the square of side ``area_size`` centred on it.

    For an even side the square spans ``-s//2 .. s - s//2 - 1`` cells (scipy's
    centring); cells beyond the grid count as unknown.
    """
    unknown = (~known).astype(np.uint8)
    near = ndimage.maximum_filter(unknown, size=area_size, mode="constant", cval=1)
    return np.asarray(near == 0)


def area_ok_at(state: MapState, cells: NDArray[np.int64], area_size: int) -> NDArray[np.bool_]:
    """The area rule at some cells, with "known" = known in D or already observed by a scan.

    D is only updated at each slam-map merge; counting the cells the scans have
    already observed as known keeps the rule from rejecting a change seen in the
    very scan that first uncovers the area behind it (a box taken away).  Same
    window as :func:`area_ok`.
    """
    h, w = state.geometry.shape
    known = (state.layers["data"] >= 0) | (state.layers["visits"] > 0)
    lo = -(area_size // 2)
    hi = area_size - area_size // 2 - 1
    iy, ix = np.divmod(cells, w)
    ok = (iy + lo >= 0) & (iy + hi < h) & (ix + lo >= 0) & (ix + hi < w)
    for dy in range(lo, hi + 1):
        yy = np.clip(iy + dy, 0, h - 1)
        for dx in range(lo, hi + 1):
            ok &= known[yy, np.clip(ix + dx, 0, w - 1)]
    return np.asarray(ok)


_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 0), (0, 1), (1, -1), (1, 0), (1, 1)]


def _neighbourhood(idx: NDArray[np.int64], shape: tuple[int, ...]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Flat indices of each cell's 3x3 neighbourhood, shape (9, n), and which of them lie inside."""
    h, w = shape
    iy, ix = np.divmod(idx, w)
    cells = np.empty((9, idx.size), dtype=np.int64)
    inside = np.empty((9, idx.size), dtype=bool)
    for k, (oy, ox) in enumerate(_NEIGHBOURS):
        ny, nx = iy + oy, ix + ox
        ok = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)
        cells[k] = np.where(ok, ny * w + nx, 0)
        inside[k] = ok
    return cells, inside


def laser_events(
    prev: NDArray[np.int8], free: NDArray[np.int64], hit: NDArray[np.int64], free_now: NDArray[np.bool_]
) -> NDArray[np.int64]:
    """Flat indices where the laser maps show a change (spec §3.3).

    An event at i when i was hit before and now i and its 8 neighbours are free,
    or i and its 8 neighbours were free before and now i is hit.  Cells beyond the
    grid are not free.

    Args:
        prev: int8 (H, W), the previous tri-state map (-1 unobserved, 0 free, 1 hit).
        free: flat indices free in the new map.
        hit: flat indices hit in the new map.
        free_now: bool (H*W,) scratch, all False; it is all False again on return.
    """
    flat_prev = prev.reshape(-1)
    out = []
    free_now[free] = True
    try:
        was_hit = np.flatnonzero(flat_prev == 1)
        if was_hit.size and free.size:
            cells, inside = _neighbourhood(was_hit, prev.shape)
            gone = np.all(inside & free_now[cells], axis=0)
            out.append(was_hit[gone])
    finally:
        free_now[free] = False
    if hit.size:
        cells, inside = _neighbourhood(hit, prev.shape)
        came = np.all(inside & (flat_prev[cells] == 0), axis=0)
        out.append(hit[came])
    return np.unique(np.concatenate(out)) if out else np.zeros(0, np.int64)


class ThesisEstimator:
    """Exponential moving average time until change, as in the thesis (spec §3)."""

    name = "thesis"

    def __init__(self, params: ThesisParams) -> None:
        self.p = params
        self._free_now: NDArray[np.bool_] = np.zeros(0, dtype=bool)

    def _count_events(self, state: MapState, cells: NDArray[np.int64]) -> None:
        """Area rule, then Eq. 5.18 and the remove rule at the event cells."""
        if cells.size == 0:
            return
        cells = cells[area_ok_at(state, cells, self.p.area_size)]
        if cells.size == 0:
            return
        dyn = state.layers["dynamic"].reshape(-1)
        dtime = state.layers["dynamic_time"].reshape(-1)
        old = dyn[cells].astype(np.float64)
        elapsed = dtime[cells].astype(np.float64)
        w = self.p.dynamic_weight
        new = np.where(old == 0, elapsed, round_half_up(w * old + (1.0 - w) * elapsed))
        new[new > self.p.dynamic_remove_time] = 0
        dyn[cells] = np.minimum(new, U32_MAX).astype(np.uint32)
        dtime[cells] = 0
        state.layers["events"].reshape(-1)[cells] += 1

    def on_scan(self, state: MapState, free: NDArray[np.int64], hit: NDArray[np.int64], stamp_ns: int) -> None:
        """Laser-map events (``events: laser``); the counting map already includes this scan."""
        if self.p.events != "laser":
            return
        if self._free_now.size != state.geometry.cells:
            self._free_now = np.zeros(state.geometry.cells, dtype=bool)
        prev: NDArray[np.int8] = state.layers["laser_prev"]
        self._count_events(state, laser_events(prev, free, hit, self._free_now))

    def on_map(self, state: MapState, slam: NDArray[np.int8], stamp_ns: int) -> None:
        """Trend (Eq. 5.17), extrema events (``events: extrema``), merge (§5.5.4), dilation (§5.5.5)."""
        d = state.layers["data"]
        trend = state.layers["dynamic_trend"]
        s16 = slam.astype(np.int16)
        d16 = d.astype(np.int16)
        h = self.p.hysteresis
        new_trend = np.where(slam < 0, -1, np.where(s16 > d16 + h, 1, np.where(s16 < d16 - h, 0, trend))).astype(
            np.int8
        )
        if self.p.events == "extrema":
            extremum = ((trend == 0) & (new_trend == 1)) | ((trend == 1) & (new_trend == 0))
            self._count_events(state, np.flatnonzero(extremum))
        state.layers["dynamic_trend"] = new_trend
        w = self.p.map_weight
        both = (d >= 0) & (slam >= 0)
        merged = np.where(slam >= 0, slam, d).astype(np.int8)
        merged[both] = round_half_up(w * d16[both] + (1.0 - w) * s16[both]).astype(np.int8)
        state.layers["data"] = merged
        dyn: NDArray[np.uint32] = state.layers["dynamic"]
        state.layers["dynamic"] = dilate(dyn, merged >= 0, self.p.dilate_size, self.p.dynamic_remove_time)
        state.merges += 1

    def on_tick(self, state: MapState, area: NDArray[np.int64], period_ms: int) -> None:
        """Add ``period_ms`` to ``dynamic_time`` of known cells in the update area; clear quiet cells."""
        if area.size == 0:
            return
        cells = area[state.layers["data"].reshape(-1)[area] >= 0]
        dtime = state.layers["dynamic_time"].reshape(-1)
        t = dtime[cells].astype(np.uint64) + np.uint64(period_ms)
        dtime[cells] = np.minimum(t, U32_MAX).astype(np.uint32)
        quiet = cells[dtime[cells] > self.p.dynamic_remove_time]
        state.layers["dynamic"].reshape(-1)[quiet] = 0


def dynamic_mask(dynamic: NDArray[np.uint32], remove_time: int) -> NDArray[np.bool_]:
    """Cells that are dynamic: 0 < dynamic <= dynamic_remove_time (spec §3.8)."""
    return np.asarray((dynamic > 0) & (dynamic <= remove_time))
