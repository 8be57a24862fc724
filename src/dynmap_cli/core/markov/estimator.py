"""The Markov estimator: drives :func:`~dynmap_cli.core.markov.kernel.markov_scan` and writes the map layers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.markov.kernel import FREE_SPACING_CELLS, cells_of, markov_scan, shadow_polygon
from dynmap_cli.core.markov.moved import moved_layer
from dynmap_cli.core.markov.pairs import add_pairs, changed_pairs
from dynmap_cli.core.markov.posterior import combined_estimates, mean_time_until_change
from dynmap_cli.core.raycast import polygon_spans
from dynmap_cli.core.state import MapState
from dynmap_cli.core.thesis import EventLog, LaserScanMaps, area_ok
from dynmap_cli.core.traffic import TrafficCells, traffic_pass, walking_dynamic_ms, walking_path


@dataclass(frozen=True)
class MarkovParams:
    """Parameters of the Markov estimator.

    ``max_gap_ns``: the longest gap between two observations of a cell that still
    counts as watched time, in the integer nanoseconds of the replay clock (the
    configuration's ``max_gap`` seconds are converted where the run starts).
    """

    max_gap_ns: int = 1_000_000_000
    min_events: int = 2
    area_size: int = 3


class MarkovEstimator:
    """Entry and exit rates of a two-state Markov chain per cell (spec §4)."""

    name = "markov"

    def __init__(self, params: MarkovParams) -> None:
        self.p = params
        self._near: NDArray[np.int32] = np.zeros(0, np.int32)
        self._far: NDArray[np.int32] = np.zeros(0, np.int32)
        self.event_log = EventLog()
        self._traffic = TrafficCells()

    def on_scan(self, state: MapState, scan: LaserScanMaps, stamp_ns: int) -> None:
        """Evidence of one scan: filtered state, observed time and changes."""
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
            (FREE_SPACING_CELLS / max(scan.beam_spacing, 1e-6)) ** 2,
        )
        if pairs.size:
            add_pairs(lay, pairs[:, 0], pairs[:, 1], pairs[:, 2], pairs[:, 3])
        if changed.size:
            lay["events"].reshape(-1)[changed] += 1
            self.event_log.add(state, stamp_ns, changed)
        traffic_pass(self._traffic, state, scan, stamp_ns, self.p.max_gap_ns)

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

    def finalize(self, state: MapState, end_ns: int) -> None:
        """Write ``dynamic``, ``dynamic_time`` and ``dynamic_trend`` with their Markov meanings (spec §4)."""
        lay = state.layers
        n = lay["n_entry"].astype(np.float64) + lay["n_exit"]
        total = lay["t_occ"] + lay["t_free"]
        known = (lay["visits"] > 0) | (lay["data"] >= 0)
        # changes seen across gaps count as changes; such cells take the estimate of both kinds of evidence
        idx, est = combined_estimates(lay)
        n_all = n.copy()
        n_all.reshape(-1)[idx] += changed_pairs(lay).reshape(-1)[idx]
        evidence = total > 0
        evidence.reshape(-1)[idx] = True
        dyn = (n_all >= self.p.min_events) & area_ok(known, self.p.area_size) & evidence
        with np.errstate(divide="ignore", invalid="ignore"):
            mean_ms = np.where(dyn, np.floor(1000.0 * total / np.maximum(n, 1) + 0.5), 0)
            both = np.floor(1000.0 * mean_time_until_change(est[:, 0], est[:, 1]) + 0.5)
        flat = mean_ms.reshape(-1)
        flat[idx] = np.where(dyn.reshape(-1)[idx], np.nan_to_num(both, nan=0.0, posinf=np.inf), 0)
        lay["dynamic"] = np.clip(mean_ms, 0, np.iinfo(np.uint32).max).astype(np.uint32)
        walk = walking_path(lay, state.geometry.resolution)  # brief passes (traffic): dynamic where Markov is not
        lay["dynamic"] = np.where(walk & (lay["dynamic"] == 0), walking_dynamic_ms(lay, walk), lay["dynamic"])
        # a cell that changed once and held its new state is a moved object, not a rate (core/markov/moved.py)
        lay["dynamic"][moved_layer(lay, state.geometry.resolution) != 0] = 0
        flip = lay["m_last_flip_ns"]
        since = np.where(flip >= 0, np.floor((end_ns - flip) / 1e6 + 0.5), 0)
        lay["dynamic_time"] = np.clip(since, 0, np.iinfo(np.uint32).max).astype(np.uint32)
        lay["dynamic_trend"] = lay["m_state"].copy()
