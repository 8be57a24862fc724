"""The Markov estimator: drives :func:`~dynmap_cli.core.markov.kernel.markov_scan` and writes the map layers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.grid import row_blocks
from dynmap_cli.core.markov.kernel import FREE_SPACING_CELLS, cells_of, markov_scan, shadow_polygon
from dynmap_cli.core.markov.moved import moved_layer
from dynmap_cli.core.markov.pairs import add_pairs, changed_pairs
from dynmap_cli.core.markov.posterior import combined_estimates, mean_time_until_change
from dynmap_cli.core.markov.surface import BESIDE_NOTE, beside_static_surface
from dynmap_cli.core.nearhit import NEAR_NOTE, explained_by_hit
from dynmap_cli.core.raycast import polygon_spans
from dynmap_cli.core.state import MapState
from dynmap_cli.core.thesis import EventLog, LaserScanMaps, area_ok
from dynmap_cli.core.timeofday import SlotClock, add_changes, add_slot_pairs, add_time, ensure_layers
from dynmap_cli.core.traffic import TrafficCells, traffic_pass, walking_dynamic_ms, walking_path


@dataclass(frozen=True)
class MarkovParams:
    """Parameters of the Markov estimator.

    ``max_gap_ns``: the longest gap between two observations of a cell that still
    counts as watched time, in the integer nanoseconds of the replay clock (the
    configuration's ``max_gap`` seconds are converted where the run starts).
    ``beside_surface``: cells beside a static surface are no rate cells (core/markov/surface.py; off only to
    measure what the rule removes).
    ``near_hit``: cells seen free only just in front of a hit are no rate cells (core/nearhit.py;
    off only to measure what the rule removes).
    """

    max_gap_ns: int = 1_000_000_000
    min_events: int = 2
    area_size: int = 3
    beside_surface: bool = True
    near_hit: bool = True


class MarkovEstimator:
    """Entry and exit rates of a two-state Markov chain per cell (spec §4)."""

    name = "markov"

    def __init__(self, params: MarkovParams, clock: SlotClock | None = None) -> None:
        self.p = params
        #: with a time-of-day profile: the slot of each scan's time (the statistics are also kept per slot)
        self.clock = clock
        self._near: NDArray[np.int32] = np.zeros(0, np.int32)
        self._far: NDArray[np.int32] = np.zeros(0, np.int32)
        self.event_log = EventLog()
        self._traffic = TrafficCells()
        #: scan intervals in all, and those longer than ``max_gap`` (the filter starts afresh after each)
        self.intervals = 0
        self.long_intervals = 0
        self._last_stamp: int | None = None
        #: hits in all, and those beyond the free reach (where the estimator observes no cell)
        self.hits = 0
        self.hits_beyond_reach = 0
        #: cells that the last :meth:`finalize` kept from being dynamic because they lie beside a static surface
        self.beside_surface_cells = 0
        #: ... and those it kept from being dynamic because they were seen free only just in front of a hit
        self.near_hit_cells = 0

    #: the counts of the report's notes a checkpoint keeps (:meth:`counts`, :meth:`restore_counts`)
    COUNTS = ("intervals", "long_intervals", "hits", "hits_beyond_reach")

    def counts(self) -> dict[str, int | None]:
        """The counts so far of the report's notes, and the latest scan's stamp (for a checkpoint)."""
        return {**{k: int(getattr(self, k)) for k in self.COUNTS}, "last_stamp": self._last_stamp}

    def restore_counts(self, counts: dict[str, int | None]) -> None:
        """Continue the counts of :meth:`counts` (a resumed run); a count missing from ``counts`` stays 0."""
        for k in self.COUNTS:
            setattr(self, k, int(counts.get(k) or 0))
        last = counts.get("last_stamp")
        self._last_stamp = None if last is None else int(last)

    def on_scan(self, state: MapState, scan: LaserScanMaps, stamp_ns: int) -> None:
        """Evidence of one scan: filtered state, observed time and changes."""
        if self._last_stamp is not None:
            self.intervals += 1
            self.long_intervals += int(stamp_ns - self._last_stamp > self.p.max_gap_ns)
        self._last_stamp = stamp_ns
        h, w = state.geometry.shape
        if self._near.size != h * w:
            self._near = np.zeros(h * w, np.int32)
            self._far = np.zeros(h * w, np.int32)
        lay = state.layers
        empty = np.zeros(0, np.float64)
        ex = scan.end_x if scan.end_x is not None else empty
        ey = scan.end_y if scan.end_y is not None else empty
        eh = scan.end_hit if scan.end_hit is not None else np.zeros(0, np.bool_)
        spans = scan.spans
        if scan.end_x is not None and scan.end_y is not None and scan.end_x.size > 1:
            px, py = shadow_polygon(scan.origin, scan.end_x, scan.end_y)
            spans = polygon_spans(px, py, w, h)
        reach2 = (FREE_SPACING_CELLS / max(scan.beam_spacing, 1e-6)) ** 2
        if eh.size:
            hx, hy = ex[eh] - scan.origin[0], ey[eh] - scan.origin[1]
            self.hits += int(hx.size)
            self.hits_beyond_reach += int(np.count_nonzero(hx * hx + hy * hy > reach2))
        before = self._slot_window(state, spans, scan.cur_hits) if self.clock is not None else None
        changed, pairs = markov_scan(
            spans,
            scan.cur,
            scan.cur_code,
            scan.cur_hits,
            self._near,
            self._far,
            w,
            h,
            stamp_ns,
            self.p.max_gap_ns,
            cells_of(lay),
            ex,
            ey,
            eh,
            scan.origin[0],
            scan.origin[1],
            reach2,
        )
        if pairs.size:
            add_pairs(lay, pairs[:, 0], pairs[:, 1], pairs[:, 2], pairs[:, 3])
        if before is not None:
            self._add_slots(state, before, stamp_ns, changed, pairs)
        if changed.size:
            lay["events"].reshape(-1)[changed] += 1
            self.event_log.add(state, stamp_ns, changed)
        traffic_pass(self._traffic, state, scan, stamp_ns, self.p.max_gap_ns)

    def _slot_window(
        self, state: MapState, spans: NDArray[np.int64], hits: NDArray[np.int64]
    ) -> tuple[tuple[slice, slice], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]] | None:
        """The rows and columns a scan can touch, with their observed times and last observation before it."""
        assert self.clock is not None
        lay = state.layers
        if state.time_profile != self.clock.profile or state.timezone != self.clock.timezone:
            state.time_profile, state.timezone = self.clock.profile, self.clock.timezone
        ensure_layers(lay, self.clock.profile, state.geometry.shape)
        w = state.geometry.width
        rows = [spans[:, 0]] if spans.size else []
        cols_lo = [spans[:, 1]] if spans.size else []
        cols_hi = [spans[:, 2]] if spans.size else []
        if hits.size:
            rows.append(hits // w)
            cols_lo.append(hits % w)
            cols_hi.append(hits % w + 1)
        if not rows:
            return None
        r = np.concatenate(rows)
        win = (
            slice(int(r.min()), int(r.max()) + 1),
            slice(int(np.concatenate(cols_lo).min()), int(np.concatenate(cols_hi).max())),
        )
        return win, lay["t_occ"][win].copy(), lay["t_free"][win].copy(), lay["m_last_obs_ns"][win].copy()

    def _add_slots(
        self,
        state: MapState,
        before: tuple[tuple[slice, slice], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]],
        stamp_ns: int,
        changed: NDArray[np.int64],
        pairs: NDArray[np.int64],
    ) -> None:
        """This scan's observed time, changes and pairs into the slots (the same additions as the whole day's)."""
        assert self.clock is not None
        lay = state.layers
        win, occ0, free0, last0 = before
        now = np.asarray([stamp_ns], np.int64)
        slot = int(self.clock.slots(now)[0])
        w = state.geometry.width
        rr, cc = np.indices(occ0.shape)
        flat = (rr + win[0].start) * w + (cc + win[1].start)
        # the kernel adds (t - last observation) to t_occ or t_free: the cells whose time grew, in integer ms
        ms = np.floor((stamp_ns - last0) / 1e6 + 0.5).astype(np.int64)
        occ = lay["t_occ"][win] > occ0
        free = lay["t_free"][win] > free0
        even = bool(self.clock.even_days(now)[0])
        add_time(lay, slot, flat[occ], flat[free], np.concatenate([ms[occ], ms[free]]), even=even)
        if changed.size:
            add_changes(lay, slot, changed, lay["m_state"].reshape(-1)[changed] == 1)
        if pairs.size:
            add_slot_pairs(
                lay, self.clock, pairs[:, 0], pairs[:, 1], pairs[:, 2], pairs[:, 3], np.full(len(pairs), stamp_ns)
            )

    def release(self) -> None:
        """Free the per-scan work arrays (rebuilt by the next scan)."""
        self._near = np.zeros(0, np.int32)
        self._far = np.zeros(0, np.int32)

    def on_map(self, state: MapState, slam: NDArray[np.int8], stamp_ns: int) -> None:
        """Occupancy D follows the slam map where it is known (the imported map elsewhere)."""
        state.layers["data"] = np.where(slam >= 0, slam, state.layers["data"]).astype(np.int8)
        state.merges += 1

    def on_tick(self, state: MapState, area: NDArray[np.int64], period_ms: int) -> None:
        """The Markov estimator has no clock of its own."""

    def kept_notes(self) -> dict[str, int]:
        """The report's notes of the cells the last :meth:`finalize` kept from being dynamic (non-zero counts)."""
        counts = {BESIDE_NOTE: self.beside_surface_cells, NEAR_NOTE: self.near_hit_cells}
        return {why: n for why, n in counts.items() if n}

    def finalize(self, state: MapState, end_ns: int) -> None:
        """Write ``dynamic``, ``dynamic_time`` and ``dynamic_trend`` with their Markov meanings (spec §4).

        The per-cell arithmetic runs ``BLOCK_ROWS`` rows at a time (the values are per cell, so they
        equal one pass over the whole grid); only the neighbourhood rules see whole-grid masks.
        """
        lay = state.layers
        shape = state.geometry.shape
        known = (lay["visits"] > 0) | (lay["data"] >= 0)
        ok_area = area_ok(known, self.p.area_size)
        del known
        # a cell beside a static surface is that surface seen a cell off, no rate cell (core/markov/surface.py)
        beside = (
            beside_static_surface(lay, state.geometry.resolution, self.p.min_events)
            if self.p.beside_surface
            else np.zeros(shape, bool)
        )
        self.beside_surface_cells = 0  # cells the rule keeps from being dynamic (a count for the report)
        # a cell seen free only by beams that end just behind it is a surface seen a cell off (core/nearhit.py)
        near = explained_by_hit(lay) if self.p.near_hit else np.zeros(shape, bool)
        near &= ~beside
        self.near_hit_cells = 0
        # changes seen across gaps count as changes; such cells take the estimate of both kinds of evidence
        idx, est = combined_estimates(lay)
        extra = changed_pairs(lay).reshape(-1)[idx]
        with np.errstate(divide="ignore", invalid="ignore"):
            both = np.floor(1000.0 * mean_time_until_change(est[:, 0], est[:, 1]) + 0.5)
        dynamic = np.empty(shape, np.uint32)
        dyn_time = np.empty(shape, np.uint32)
        width = shape[1]
        flip_all = lay["m_last_flip_ns"]
        for rows in row_blocks(shape):
            r0, r1 = rows.start, min(rows.stop, shape[0])
            n = lay["n_entry"][rows].astype(np.float64) + lay["n_exit"][rows]
            total = lay["t_occ"][rows] + lay["t_free"][rows]
            lo, hi = np.searchsorted(idx, (r0 * width, r1 * width))
            local = idx[lo:hi] - r0 * width
            n_all = n.copy()
            n_all.reshape(-1)[local] += extra[lo:hi]
            evidence = total > 0
            evidence.reshape(-1)[local] = True
            dyn = (n_all >= self.p.min_events) & ok_area[rows] & evidence
            self.beside_surface_cells += int(np.count_nonzero(dyn & beside[rows]))
            dyn &= ~beside[rows]
            self.near_hit_cells += int(np.count_nonzero(dyn & near[rows]))
            dyn &= ~near[rows]
            with np.errstate(divide="ignore", invalid="ignore"):
                mean_ms = np.where(dyn, np.floor(1000.0 * total / np.maximum(n, 1) + 0.5), 0)
            mean_ms.reshape(-1)[local] = np.where(
                dyn.reshape(-1)[local], np.nan_to_num(both[lo:hi], nan=0.0, posinf=np.inf), 0
            )
            dynamic[rows] = np.clip(mean_ms, 0, np.iinfo(np.uint32).max).astype(np.uint32)
            flip = flip_all[rows]
            since = np.where(flip >= 0, np.floor((end_ns - flip) / 1e6 + 0.5), 0)
            dyn_time[rows] = np.clip(since, 0, np.iinfo(np.uint32).max).astype(np.uint32)
        del ok_area
        lay["dynamic"] = dynamic
        # brief passes (traffic): dynamic where Markov is not, never where a pose error explains the free evidence:
        # no cell explained by its hit, none beside a static surface (core/traffic.py)
        near |= beside
        del beside
        walk = walking_path(lay, state.geometry.resolution, excluded=near)
        if walk.any():
            fill = walk & (dynamic == 0)
            dynamic[fill] = walking_dynamic_ms(lay, walk)[fill]
        del near
        lay["dynamic_time"] = dyn_time
        # a cell that changed once and held its new state is a moved object, not a rate (core/markov/moved.py)
        dynamic[moved_layer(lay, state.geometry.resolution) != 0] = 0
        lay["dynamic_trend"] = lay["m_state"].copy()
