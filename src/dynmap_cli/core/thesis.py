"""The thesis estimator (spec §3), exactly.

All times are ms of the replay clock.  The estimator sees three things from the
mapper: each scan's tri-state laser map, each new slam map S, and the clock tick
every ``time_period``.  A second estimator plugs in beside it by providing the
same methods (:class:`Estimator`).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.core.dilation import dilate
from dynmap_cli.core.estimator import EventLog, LaserScanMaps, ThesisParams
from dynmap_cli.core.state import MapState

U32_MAX = np.iinfo(np.uint32).max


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


@numba.njit(cache=True, nogil=True)
def _area_ok_at(
    data: NDArray[np.int8], visits: NDArray[np.uint32], cells: NDArray[np.int64], lo: int, hi: int
) -> NDArray[np.bool_]:
    h, w = data.shape
    out = np.empty(cells.shape[0], np.bool_)
    for k in range(cells.shape[0]):
        iy = cells[k] // w
        ix = cells[k] % w
        ok = iy + lo >= 0 and iy + hi < h and ix + lo >= 0 and ix + hi < w
        y = iy + lo
        while ok and y <= iy + hi:
            for x in range(ix + lo, ix + hi + 1):
                if data[y, x] < 0 and visits[y, x] == 0:
                    ok = False
                    break
            y += 1
        out[k] = ok
    return out


def area_ok_at(state: MapState, cells: NDArray[np.int64], area_size: int) -> NDArray[np.bool_]:
    """The area rule at some cells, with "known" = known in D or already observed by a scan.

    D is only updated at each slam-map merge; counting the cells the scans have
    already observed as known keeps the rule from rejecting a change seen in the
    very scan that first uncovers the area behind it (a box taken away).  Same
    window as :func:`area_ok`.
    """
    lo = -(area_size // 2)
    hi = area_size - area_size // 2 - 1
    data, visits = state.layers["data"], state.layers["visits"]
    return _area_ok_at(data, visits, np.ascontiguousarray(cells, dtype=np.int64), lo, hi)


@numba.njit(cache=True, nogil=True)
def _all_free(arr: NDArray[np.int32], code: int, c: int, width: int, height: int) -> bool:
    iy = c // width
    ix = c % width
    if iy < 1 or ix < 1 or iy >= height - 1 or ix >= width - 1:
        return False
    for y in range(iy - 1, iy + 2):
        base = y * width
        for x in range(ix - 1, ix + 2):
            if arr[base + x] != code:
                return False
    return True


@numba.njit(cache=True, nogil=True)
def laser_events(
    prev: NDArray[np.int32],
    prev_code: int,
    cur: NDArray[np.int32],
    cur_code: int,
    prev_hits: NDArray[np.int64],
    cur_hits: NDArray[np.int64],
    width: int,
    height: int,
) -> NDArray[np.int64]:
    """Flat indices where the laser maps show a change (spec §3.3).

    An event at i when i was hit before and now i and its 8 neighbours are free,
    or i and its 8 neighbours were free before and now i is hit.  Cells beyond the
    grid are not free (a cell on the border never has an event).

    Args:
        prev: the previous stamp-coded tri-state map (H*W,).
        prev_code: its code (free = code, hit = code + 1).
        cur: the new map.
        cur_code: its code.
        prev_hits: the hit cells of ``prev``, each once.
        cur_hits: the hit cells of ``cur``, each once.
        width: grid width.
        height: grid height.
    """
    out = np.empty(prev_hits.shape[0] + cur_hits.shape[0], np.int64)
    n = 0
    for c in prev_hits:
        if prev[c] == prev_code + 1 and _all_free(cur, cur_code, c, width, height):
            out[n] = c
            n += 1
    for c in cur_hits:
        if cur[c] == cur_code + 1 and _all_free(prev, prev_code, c, width, height):
            out[n] = c
            n += 1
    return out[:n]


@numba.njit(cache=True, nogil=True)
def _merge_kernel(
    slam: NDArray[np.int8],
    data: NDArray[np.int8],
    trend: NDArray[np.int8],
    hysteresis: int,
    map_weight: float,
    new_data: NDArray[np.int8],
    extremum: NDArray[np.bool_],
) -> None:
    """Eq. 5.17 (``trend`` in place), extrema, and the §5.5.4 merge into ``new_data``; flat arrays."""
    for i in range(slam.shape[0]):
        s = np.int16(slam[i])
        d = np.int16(data[i])
        t = trend[i]
        if s < 0:
            nt = np.int8(-1)
        elif s > d + hysteresis:
            nt = np.int8(1)
        elif s < d - hysteresis:
            nt = np.int8(0)
        else:
            nt = t
        extremum[i] = (t == 0 and nt == 1) or (t == 1 and nt == 0)
        trend[i] = nt
        if d >= 0 and s >= 0:
            new_data[i] = np.int8(int(math.floor(map_weight * d + (1.0 - map_weight) * s + 0.5)))
        elif s >= 0:
            new_data[i] = np.int8(s)
        else:
            new_data[i] = np.int8(d)


class ThesisEstimator:
    """Exponential moving average time until change, as in the thesis (spec §3)."""

    name = "thesis"

    def __init__(self, params: ThesisParams) -> None:
        self.p = params
        self.event_log = EventLog()
        self._now = 0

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
        self.event_log.add(state, self._now, cells)

    def on_scan(self, state: MapState, scan: LaserScanMaps, stamp_ns: int) -> None:
        """Laser-map events (``events: laser``); the counting map already includes this scan."""
        if self.p.events != "laser":
            return
        self._now = stamp_ns
        h, w = state.geometry.shape
        cells = laser_events(scan.prev, scan.prev_code, scan.cur, scan.cur_code, scan.prev_hits, scan.cur_hits, w, h)
        self._count_events(state, cells)

    def on_map(self, state: MapState, slam: NDArray[np.int8], stamp_ns: int) -> None:
        """Trend (Eq. 5.17), extrema events (``events: extrema``), merge (§5.5.4), dilation (§5.5.5)."""
        new_data = np.empty(state.geometry.shape, np.int8)
        extremum = np.empty(state.geometry.shape, np.bool_)
        _merge_kernel(
            np.ascontiguousarray(slam).reshape(-1),
            state.layers["data"].reshape(-1),
            state.layers["dynamic_trend"].reshape(-1),
            self.p.hysteresis,
            self.p.map_weight,
            new_data.reshape(-1),
            extremum.reshape(-1),
        )
        if self.p.events == "extrema":
            self._now = stamp_ns
            self._count_events(state, np.flatnonzero(extremum))  # area rule on D before the merge
        state.layers["data"] = new_data
        state.layers["dynamic"] = dilate(
            state.layers["dynamic"], new_data >= 0, self.p.dilate_size, self.p.dynamic_remove_time
        )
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

    def finalize(self, state: MapState, end_ns: int) -> None:
        """The thesis layers are the output as they are."""


def dynamic_mask(dynamic: NDArray[np.uint32], remove_time: int) -> NDArray[np.bool_]:
    """Cells that are dynamic: 0 < dynamic <= dynamic_remove_time (spec §3.8)."""
    return np.asarray((dynamic > 0) & (dynamic <= remove_time))


#: the shared estimator types live in core/estimator.py; imported from here too
__all__ = [
    "EventLog",
    "LaserScanMaps",
    "ThesisEstimator",
    "ThesisParams",
    "area_ok",
    "area_ok_at",
    "dynamic_mask",
    "laser_events",
    "round_half_up",
]
