"""The Markov change-rate estimator (spec §4), dynmap's default.

Each cell is a two-state continuous-time Markov chain, free <-> occupied, with
entry rate λe (free -> occupied) and exit rate λx (occupied -> free) in 1/s,
learned from the time the cell is actually observed in each state.

Evidence a scan gives a cell (docs/markov.md has the reasons, ``tests/core/test_markov.py``
the tests), only within the *free reach* (where neighbouring beams are at most
``FREE_SPACING_CELLS`` apart: farther out a cell could be seen occupied but never
free, so it is not observed at all):

- *occupied* (``L_HIT``): the cell is hit, or lies on the edge between two
  neighbouring hits at most ``EDGE_CELLS`` apart with no depth jump (the surface
  between them), unless a beam passes through it and on beyond;
- *none*: within two cells of a hit or one cell of such an edge, unless a beam
  passes through it and ends more than ``CROSS_MARGIN_CELLS`` beyond; and a
  cell the filter holds occupied whose surface a beam meets at less than
  ``GRAZING_DEG`` (a beam along a wall crosses the free part of its cells);
- *free* (``L_FREE``): any other cell of the update area, which leaves out the
  wedge behind a depth discontinuity (:func:`shadow_polygon`).

The log-odds are clamped to ±``L_CLAMP``; the state is first set at a clamp (not
a change), then flips to occupied at ``L_FLIP`` and to free at -``L_FLIP``.

Sufficient statistics, all additive: T_occ and T_free (s observed in each state:
the time between consecutive scans that give the cell evidence, gaps longer than
``max_gap`` not counted), n_entry and n_exit.  A change is counted when the cell
was seen in its old state at most ``max_gap`` before the contrary evidence
began, so that it happened while the cell was observed.  After a gap longer than
``max_gap`` the filter starts afresh (state unknown, log-odds 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import stats as sps

from dynmap_cli.core.raycast import polygon_spans
from dynmap_cli.core.state import MapState
from dynmap_cli.core.thesis import EventLog, LaserScanMaps, area_ok

L_HIT = 0.9
L_FREE = -0.5
L_CLAMP = 1.2
L_FLIP = 0.5
#: free evidence only where neighbouring beams are at most this many cells apart
FREE_SPACING_CELLS = 3.0
#: neighbouring beams whose ranges differ by more than this (cells) see a depth discontinuity
DISCONTINUITY_CELLS = 2.0
#: neighbouring hits at most this many cells apart lie on one surface: the cells between them are occupied
EDGE_CELLS = 3.0
#: a beam crosses a cell next to a hit when it passes within half a cell of its centre and ends this far beyond
CROSS_MARGIN_CELLS = 5.0
#: free evidence at an occupied cell is ignored when the beam meets the cell's surface at less than this angle
GRAZING_DEG = 20.0
#: a surface is trusted where that gradient is at least this (3.8 to 7.6 at a straight face, 3.6 one cell
#: inside a face with occupied cells behind, 1 where a row of cells is half flipped)
SURFACE_GRADIENT = 2.5
#: Gamma prior shape for the rates (Jeffreys-like), prior rate 0
PRIOR_SHAPE = 0.5


@dataclass(frozen=True)
class MarkovParams:
    """Parameters of the Markov estimator."""

    max_gap: float = 1.0
    min_events: int = 2
    area_size: int = 3


@numba.njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _grazing(
    mstate: NDArray[np.int8],
    last_obs: NDArray[np.int64],
    since: int,
    ix: int,
    iy: int,
    width: int,
    height: int,
    bx: float,
    by: float,
) -> bool:
    """Whether a beam along (bx, by) meets the surface at occupied cell (ix, iy) at a grazing angle.

    The surface normal is the gradient of the filtered state over the 5x5
    neighbours (occupied +1, free -1, unknown 0; a state not observed since
    ``since`` is unknown), each offset weighted by 1/distance²: it points from
    the free side into the obstacle, and is also found one cell inside a
    surface.  A cell with the same state all round has no surface.
    """
    gx = 0.0
    gy = 0.0
    for dy in range(-2, 3):
        for dx in range(-2, 3):
            x = ix + dx
            y = iy + dy
            if (dx == 0 and dy == 0) or x < 0 or y < 0 or x >= width or y >= height:
                continue
            st = mstate[y * width + x]
            if st >= 0 and last_obs[y * width + x] >= since:
                w = (2.0 * st - 1.0) / (dx * dx + dy * dy)
                gx += w * dx
                gy += w * dy
    g = math.hypot(gx, gy)
    norm = math.hypot(bx, by)
    if g < SURFACE_GRADIENT or norm == 0.0:
        return False
    return abs(gx * bx + gy * by) / (g * norm) < math.sin(math.radians(GRAZING_DEG))


@numba.njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _crossed(beams: NDArray[np.float64], dx: float, dy: float) -> bool:
    """Whether a beam passes through the cell centred at (dx, dy) from the origin and on beyond it.

    Through: within half a cell of the centre; beyond: ending more than
    ``CROSS_MARGIN_CELLS`` past it along the beam.  ``beams`` rows: direction
    (rad, unwrapped), length (cells), unit vector x, y; in angle order, evenly
    spaced, as in a LaserScan.
    """
    nb = beams.shape[0]
    if nb < 2 or dx * dx + dy * dy < 1.0:
        return False
    t0 = beams[0, 0]
    inc = (beams[nb - 1, 0] - t0) / (nb - 1)
    if inc == 0.0:
        return False
    th = math.atan2(dy, dx)
    mid = 0.5 * (t0 + beams[nb - 1, 0])  # bring the cell's angle next to the scan's middle
    while th - mid > math.pi:
        th -= 2 * math.pi
    while th - mid < -math.pi:
        th += 2 * math.pi
    k = int(math.floor((th - t0) / inc))
    for b in range(max(k - 1, 0), min(k + 3, nb)):
        ux = beams[b, 2]
        uy = beams[b, 3]
        along = dx * ux + dy * uy
        if beams[b, 1] > along + CROSS_MARGIN_CELLS and abs(dx * uy - dy * ux) <= 0.5 and along > 0.0:
            return True
    return False


@numba.njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _observe_spans(
    spans: NDArray[np.int64],
    cur: NDArray[np.int32],
    near: NDArray[np.int32],
    far: NDArray[np.int32],
    code: int,
    width: int,
    height: int,
    gx: float,
    gy: float,
    free_reach2: float,
    t: int,
    max_gap_ns: int,
    logodds: NDArray[np.float32],
    mstate: NDArray[np.int8],
    last_obs: NDArray[np.int64],
    last_flip: NDArray[np.int64],
    agree: NDArray[np.int64],
    contra: NDArray[np.int64],
    t_occ: NDArray[np.float64],
    t_free: NDArray[np.float64],
    n_entry: NDArray[np.uint32],
    n_exit: NDArray[np.uint32],
    beams: NDArray[np.float64],
    events: NDArray[np.int64],
    n: int,
) -> int:
    """Evidence, observed time and changes for the cells of row spans; counted changes go to ``events``."""
    for s in range(spans.shape[0]):  # the cells of the update area, row span by row span
        iy = spans[s, 0]
        base = iy * width
        ddy = iy + 0.5 - gy
        for ix in range(spans[s, 1], spans[s, 2]):
            c = base + ix
            ddx = ix + 0.5 - gx
            if ddx * ddx + ddy * ddy > free_reach2:
                # beyond the free reach a cell could be seen occupied but never free: observing it there
                # would make what is observed depend on the state, so it is not observed at all
                continue
            if cur[c] == code + 1:
                step = L_HIT
            elif (near[c] == code or far[c] == code) and not _crossed(beams, ddx, ddy):
                # on the surface between two neighbouring hits: occupied; next to one: no evidence
                step = L_HIT if near[c] == code else 0.0
            # free: inside the update area away from hits, or next to them but crossed by a beam that goes on;
            # a beam along a surface crosses the free part of its cells, which is no evidence that it went
            elif mstate[c] == 1 and _grazing(mstate, last_obs, t - max_gap_ns, ix, iy, width, height, ddx, ddy):
                step = 0.0
            else:
                step = L_FREE
            if step == 0.0:  # in the update area, but this scan tells nothing about the cell
                continue
            prev_t = last_obs[c]
            if prev_t >= 0 and t - prev_t > max_gap_ns:
                # after a gap the filter starts afresh: what it held is stale, and a session that starts
                # later then adds exactly the statistics it would add as a separate run (merge is exact)
                logodds[c] = 0.0
                mstate[c] = -1
                agree[c] = -1
                contra[c] = -1
            st = mstate[c]
            if st >= 0 and prev_t >= 0 and t - prev_t <= max_gap_ns:
                dt = (t - prev_t) * 1e-9
                if st == 1:
                    t_occ[c] += dt
                else:
                    t_free[c] += dt
            last_obs[c] = t
            if st >= 0:
                if (step > 0.0) == (st == 1):
                    agree[c] = t
                    contra[c] = -1
                elif contra[c] < 0:
                    contra[c] = t
            lo = min(max(logodds[c] + step, -L_CLAMP), L_CLAMP)
            logodds[c] = lo
            flipped = False
            if st < 0:
                if lo >= L_CLAMP:
                    mstate[c] = 1
                elif lo <= -L_CLAMP:
                    mstate[c] = 0
                if mstate[c] >= 0:
                    agree[c] = t
                    contra[c] = -1
            elif (st == 0 and lo >= L_FLIP) or (st == 1 and lo <= -L_FLIP):
                mstate[c] = 1 - st
                last_flip[c] = t
                # counted when the cell was seen in its old state at most max_gap before the contrary
                # evidence began: the change happened while the cell was observed
                if agree[c] >= 0 and contra[c] - agree[c] <= max_gap_ns:
                    if st == 0:
                        n_entry[c] += 1
                    else:
                        n_exit[c] += 1
                    flipped = True
                agree[c] = t
                contra[c] = -1
            if flipped:
                events[n] = c
                n += 1
    return n


@numba.njit(cache=True, nogil=True)
def markov_scan(
    spans: NDArray[np.int64],
    cur: NDArray[np.int32],
    code: int,
    cur_hits: NDArray[np.int64],
    near: NDArray[np.int32],
    far: NDArray[np.int32],
    width: int,
    height: int,
    t: int,
    max_gap_ns: int,
    logodds: NDArray[np.float32],
    mstate: NDArray[np.int8],
    last_obs: NDArray[np.int64],
    last_flip: NDArray[np.int64],
    agree: NDArray[np.int64],
    contra: NDArray[np.int64],
    t_occ: NDArray[np.float64],
    t_free: NDArray[np.float64],
    n_entry: NDArray[np.uint32],
    n_exit: NDArray[np.uint32],
    end_x: NDArray[np.float64],
    end_y: NDArray[np.float64],
    end_hit: NDArray[np.bool_],
    gx: float,
    gy: float,
    free_reach2: float,
) -> NDArray[np.int64]:
    """One scan's evidence for every observed cell; returns the cells whose state changed (counted)."""
    # the edge between two neighbouring hits on one surface: the cells it passes through are that surface
    # (occupied evidence, when the hits are at most EDGE_CELLS apart), the cells next to it get no evidence
    bound = 0
    for b in range(end_x.shape[0] - 1):
        if end_hit[b] and end_hit[b + 1]:
            bound += int(2.0 * max(abs(end_x[b + 1] - end_x[b]), abs(end_y[b + 1] - end_y[b]))) + 2
    edge = np.empty(bound, np.int64)
    ne = 0
    for b in range(end_x.shape[0] - 1):
        if not (end_hit[b] and end_hit[b + 1]):
            continue
        rb = math.hypot(end_x[b] - gx, end_y[b] - gy)
        rn = math.hypot(end_x[b + 1] - gx, end_y[b + 1] - gy)
        if abs(rb - rn) > DISCONTINUITY_CELLS:  # a depth discontinuity: the shadow polygon leaves it out
            continue
        dx = end_x[b + 1] - end_x[b]
        dy = end_y[b + 1] - end_y[b]
        surface = dx * dx + dy * dy <= EDGE_CELLS * EDGE_CELLS
        steps = int(2.0 * max(abs(dx), abs(dy))) + 1
        for k in range(steps + 1):
            f = k / steps
            cx = int(math.floor(end_x[b] + f * dx))
            cy = int(math.floor(end_y[b] + f * dy))
            if surface and 0 <= cx < width and 0 <= cy < height and near[cy * width + cx] != code:
                near[cy * width + cx] = code
                edge[ne] = cy * width + cx
                ne += 1
            for y in range(max(cy - 1, 0), min(cy + 2, height)):
                for x in range(max(cx - 1, 0), min(cx + 2, width)):
                    far[y * width + x] = code
    for c in cur_hits:  # the 5x5 neighbourhood of every hit gets no evidence (unless a beam crosses it)
        iy = c // width
        ix = c % width
        for y in range(max(iy - 2, 0), min(iy + 3, height)):
            for x in range(max(ix - 2, 0), min(ix + 3, width)):
                far[y * width + x] = code
    nb = end_x.shape[0]
    beams = np.empty((nb, 4), np.float64)  # direction (rad, unwrapped), length (cells), unit x, unit y
    for b in range(nb):
        ddx = end_x[b] - gx
        ddy = end_y[b] - gy
        r = math.hypot(ddx, ddy)
        beams[b, 0] = math.atan2(ddy, ddx)
        beams[b, 1] = r
        beams[b, 2] = ddx / r if r > 0 else 0.0
        beams[b, 3] = ddy / r if r > 0 else 0.0
        if b > 0:
            while beams[b, 0] - beams[b - 1, 0] > math.pi:
                beams[b, 0] -= 2 * math.pi
            while beams[b, 0] - beams[b - 1, 0] < -math.pi:
                beams[b, 0] += 2 * math.pi
    total = cur_hits.shape[0]
    for s in range(spans.shape[0]):
        total += spans[s, 2] - spans[s, 1]
    events = np.empty(total, np.int64)
    n = _observe_spans(
        spans,
        cur,
        near,
        far,
        code,
        width,
        height,
        gx,
        gy,
        free_reach2,
        t,
        max_gap_ns,
        logodds,
        mstate,
        last_obs,
        last_flip,
        agree,
        contra,
        t_occ,
        t_free,
        n_entry,
        n_exit,
        beams,
        events,
        0,
    )
    # hit cells and surface cells outside the update area (a surface hides the cells just behind it; when it
    # moves one cell toward the sensor the hidden cell is still seen occupied): one-cell spans
    cand = np.empty(cur_hits.shape[0] + ne, np.int64)
    m = 0
    for c in cur_hits:
        if last_obs[c] != t:
            cand[m] = c
            m += 1
    for i in range(ne):
        if last_obs[edge[i]] != t:
            cand[m] = edge[i]
            m += 1
    cells = np.unique(cand[:m])
    extra = np.empty((cells.shape[0], 3), np.int64)
    k = 0
    for c in cells:
        extra[k, 0] = c // width
        extra[k, 1] = c % width
        extra[k, 2] = c % width + 1
        k += 1
    n = _observe_spans(
        extra[:k],
        cur,
        near,
        far,
        code,
        width,
        height,
        gx,
        gy,
        free_reach2,
        t,
        max_gap_ns,
        logodds,
        mstate,
        last_obs,
        last_flip,
        agree,
        contra,
        t_occ,
        t_free,
        n_entry,
        n_exit,
        beams,
        events,
        n,
    )
    return events[:n]


def shadow_polygon(
    origin: tuple[float, float], end_x: NDArray[np.float64], end_y: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The update polygon without the space behind range discontinuities (grid units).

    Between two neighbouring beams the straight edge from a near end point to a
    far one cuts through the space behind the near obstacle's edge, which neither
    beam saw.  A vertex on the longer beam at the shorter beam's range keeps that
    wedge out: the area between two beams is observed up to the nearer end.
    Only where the ranges differ by more than ``DISCONTINUITY_CELLS``: along a
    surface seen head-on the straight edge is the surface itself.
    """
    ox, oy = origin
    n = end_x.shape[0]
    if n < 2:
        return np.concatenate([[ox], end_x]), np.concatenate([[oy], end_y])
    dx, dy = end_x - ox, end_y - oy
    r = np.hypot(dx, dy)
    with np.errstate(invalid="ignore", divide="ignore"):
        ux, uy = np.where(r > 0, dx / r, 0.0), np.where(r > 0, dy / r, 0.0)
    near_first = r[:-1] <= r[1:]
    short = np.minimum(r[:-1], r[1:])
    jump = np.abs(r[1:] - r[:-1]) > DISCONTINUITY_CELLS
    qx = np.where(jump, ox + short * np.where(near_first, ux[1:], ux[:-1]), end_x[1:])
    qy = np.where(jump, oy + short * np.where(near_first, uy[1:], uy[:-1]), end_y[1:])
    px = np.empty(2 * n, np.float64)
    py = np.empty(2 * n, np.float64)
    px[0], py[0] = ox, oy
    px[1::2], py[1::2] = end_x, end_y
    px[2::2], py[2::2] = qx, qy
    return px, py


class MarkovEstimator:
    """Entry and exit rates of a two-state Markov chain per cell (spec §4)."""

    name = "markov"

    def __init__(self, params: MarkovParams) -> None:
        self.p = params
        self._near: NDArray[np.int32] = np.zeros(0, np.int32)
        self._far: NDArray[np.int32] = np.zeros(0, np.int32)
        self.event_log = EventLog()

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
        changed = markov_scan(
            spans,
            scan.cur,
            scan.cur_code,
            scan.cur_hits,
            self._near,
            self._far,
            w,
            h,
            stamp_ns,
            round(self.p.max_gap * 1e9),
            lay["m_logodds"].reshape(-1),
            lay["m_state"].reshape(-1),
            lay["m_last_obs_ns"].reshape(-1),
            lay["m_last_flip_ns"].reshape(-1),
            lay["m_agree_ns"].reshape(-1),
            lay["m_contra_ns"].reshape(-1),
            lay["t_occ"].reshape(-1),
            lay["t_free"].reshape(-1),
            lay["n_entry"].reshape(-1),
            lay["n_exit"].reshape(-1),
            ex,
            ey,
            eh,
            scan.origin[0],
            scan.origin[1],
            (FREE_SPACING_CELLS / max(scan.beam_spacing, 1e-6)) ** 2,
        )
        if changed.size:
            lay["events"].reshape(-1)[changed] += 1
            self.event_log.add(state, stamp_ns, changed)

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
        dyn = (n >= self.p.min_events) & area_ok(known, self.p.area_size) & (total > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            mean_ms = np.where(dyn, np.floor(1000.0 * total / np.maximum(n, 1) + 0.5), 0)
        lay["dynamic"] = np.clip(mean_ms, 0, np.iinfo(np.uint32).max).astype(np.uint32)
        flip = lay["m_last_flip_ns"]
        since = np.where(flip >= 0, np.floor((end_ns - flip) / 1e6 + 0.5), 0)
        lay["dynamic_time"] = np.clip(since, 0, np.iinfo(np.uint32).max).astype(np.uint32)
        lay["dynamic_trend"] = lay["m_state"].copy()


def _gamma_ppf(q: float, shape: NDArray[np.float64]) -> NDArray[np.float64]:
    """Gamma quantiles of unit scale, computed once per distinct shape (counts are integers: few of them)."""
    values, inverse = np.unique(shape, return_inverse=True)
    return np.asarray(sps.gamma.ppf(q, values)[inverse].reshape(shape.shape), dtype=np.float64)


def rate_layers(layers: dict[str, NDArray[Any]], *, level: float = 0.9) -> dict[str, NDArray[np.float32]]:
    """The per-cell Markov layers, NaN where a cell has no observed time in a state.

    λe and λx (1/s) with their Gamma-posterior interval (``_lo``, ``_hi``), mean
    time until change (s), long-run occupancy, expected wait for a blocked cell to
    clear (s).
    """
    t_occ, t_free = layers["t_occ"], layers["t_free"]
    ne, nx = layers["n_entry"].astype(np.float64), layers["n_exit"].astype(np.float64)
    lo, hi = (1 - level) / 2, 1 - (1 - level) / 2
    out: dict[str, NDArray[np.float32]] = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        for key, n, t in (("lambda_e", ne, t_free), ("lambda_x", nx, t_occ)):
            ok = t > 0
            out[key] = np.where(ok, n / np.where(ok, t, 1), np.nan).astype(np.float32)
            a = n + PRIOR_SHAPE
            scale = 1.0 / np.where(ok, t, 1)
            out[f"{key}_lo"] = np.where(ok, _gamma_ppf(lo, a) * scale, np.nan).astype(np.float32)
            out[f"{key}_hi"] = np.where(ok, _gamma_ppf(hi, a) * scale, np.nan).astype(np.float32)
        total = t_occ + t_free
        n = ne + nx
        out["mean_time_until_change"] = np.where(n > 0, total / np.where(n > 0, n, 1), np.nan).astype(np.float32)
        le, lx = out["lambda_e"].astype(np.float64), out["lambda_x"].astype(np.float64)
        out["occupancy_long_run"] = np.where((le + lx) > 0, le / (le + lx), np.nan).astype(np.float32)
        out["wait_to_clear"] = np.where(lx > 0, 1.0 / lx, np.nan).astype(np.float32)
    return out


def pooled_rates(
    n: NDArray[np.float64], t: NDArray[np.float64], *, level: float = 0.9
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Rates n / t (1/s) and their Gamma-posterior intervals, for many (n, t) at once; NaN where t <= 0."""
    lo, hi = (1 - level) / 2, 1 - (1 - level) / 2
    ok = t > 0
    scale = 1.0 / np.where(ok, t, 1.0)
    a = n + PRIOR_SHAPE
    rate = np.where(ok, n * scale, np.nan)
    low = np.where(ok, _gamma_ppf(lo, a) * scale, np.nan)
    return rate, low, np.where(ok, _gamma_ppf(hi, a) * scale, np.nan)


def pooled_rate(n: float, t: float, *, level: float = 0.9) -> tuple[float, float, float]:
    """Rate n / t (1/s) and its Gamma-posterior interval."""
    if t <= 0:
        return (math.nan, math.nan, math.nan)
    lo, hi = (1 - level) / 2, 1 - (1 - level) / 2
    a = n + PRIOR_SHAPE
    return (n / t, float(sps.gamma.ppf(lo, a, scale=1 / t)), float(sps.gamma.ppf(hi, a, scale=1 / t)))
