"""The Markov change-rate estimator (spec §4), dynmap's default.

Each cell is a two-state continuous-time Markov chain, free <-> occupied, with
entry rate λe (free -> occupied) and exit rate λx (occupied -> free) in 1/s,
learned from the time the cell is actually observed in each state.

Filtered state (constants justified by ``tests/core/test_markov.py``):

- evidence per scan, only at cells the scan observes: *occupied* when the cell
  or one of its 8 neighbours is hit by this scan, *free* otherwise.  Taking the
  neighbourhood as the unit of evidence is the thesis' own rule for laser-map
  changes (§3.3); it keeps the two cell rows that a wall on a cell boundary is
  hit in, and the edge of a wall, from flickering;
- log-odds L += ``L_HIT`` (0.9) on occupied evidence, += ``L_FREE`` (-0.5) on
  free evidence, clamped to ±``L_CLAMP`` (1.5);
- the state is first set when L reaches a clamp (not counted as a change), then
  flips to occupied when L >= ``L_FLIP`` (0.5) and to free when L <= -``L_FLIP``.
  A door that closes flips after 2 hit scans, one that opens after 4 free scans;
  a cell hit in one scan of three stays free.

Sufficient statistics, all additive: T_occ and T_free (s observed in each state:
the time between consecutive scans that observe the cell, gaps longer than
``max_gap`` not counted), n_entry and n_exit (changes; a change seen after an
uncounted gap, or within ``max_gap`` after it while the filter settles, is not
counted either: it may have happened while the cell was not observed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import stats as sps

from dynmap_cli.core.state import MapState
from dynmap_cli.core.thesis import EventLog, LaserScanMaps, area_ok

L_HIT = 0.9
L_FREE = -0.5
L_CLAMP = 1.2
L_FLIP = 0.5
#: free evidence only where neighbouring beams are at most this many cells apart
FREE_SPACING_CELLS = 3.0
#: Gamma prior shape for the rates (Jeffreys-like), prior rate 0
PRIOR_SHAPE = 0.5


@dataclass(frozen=True)
class MarkovParams:
    """Parameters of the Markov estimator."""

    max_gap: float = 1.0
    min_events: int = 2
    area_size: int = 3


@numba.njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _observe_spans(
    spans: NDArray[np.int64],
    near: NDArray[np.int32],
    far: NDArray[np.int32],
    code: int,
    width: int,
    gx: float,
    gy: float,
    free_reach2: float,
    t: int,
    max_gap_ns: int,
    logodds: NDArray[np.float32],
    mstate: NDArray[np.int8],
    last_obs: NDArray[np.int64],
    last_flip: NDArray[np.int64],
    reacq: NDArray[np.int64],
    t_occ: NDArray[np.float64],
    t_free: NDArray[np.float64],
    n_entry: NDArray[np.uint32],
    n_exit: NDArray[np.uint32],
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
            if near[c] == code:
                step = L_HIT
            elif far[c] == code:  # a hit two cells away, or the edge between hits: observed, no evidence
                step = 0.0
            else:
                ddx = ix + 0.5 - gx
                step = L_FREE if ddx * ddx + ddy * ddy <= free_reach2 else 0.0
            prev_t = last_obs[c]
            counted = prev_t >= 0 and t - prev_t <= max_gap_ns
            if not counted:
                reacq[c] = t
            # a change the filter shows soon after a gap may have happened during the gap: not counted
            settled = counted and t - reacq[c] > max_gap_ns
            st = mstate[c]
            if counted and st >= 0:
                dt = (t - prev_t) * 1e-9
                if st == 1:
                    t_occ[c] += dt
                else:
                    t_free[c] += dt
            last_obs[c] = t
            if step == 0.0:
                continue
            lo = min(max(logodds[c] + step, -L_CLAMP), L_CLAMP)
            logodds[c] = lo
            flipped = False
            if st < 0:
                if lo >= L_CLAMP:
                    mstate[c] = 1
                elif lo <= -L_CLAMP:
                    mstate[c] = 0
            elif st == 0 and lo >= L_FLIP:
                mstate[c] = 1
                last_flip[c] = t
                if settled:
                    n_entry[c] += 1
                    flipped = True
            elif st == 1 and lo <= -L_FLIP:
                mstate[c] = 0
                last_flip[c] = t
                if settled:
                    n_exit[c] += 1
                    flipped = True
            if flipped:
                events[n] = c
                n += 1
    return n


@numba.njit(cache=True, nogil=True)
def markov_scan(
    spans: NDArray[np.int64],
    cur: NDArray[np.int64],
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
    reacq: NDArray[np.int64],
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
    for b in range(end_x.shape[0] - 1):  # the update area's edge between two hits is not free space
        if not (end_hit[b] and end_hit[b + 1]):
            continue
        dx = end_x[b + 1] - end_x[b]
        dy = end_y[b + 1] - end_y[b]
        steps = int(2.0 * max(abs(dx), abs(dy))) + 1
        for k in range(steps + 1):
            f = k / steps
            cx = int(math.floor(end_x[b] + f * dx))
            cy = int(math.floor(end_y[b] + f * dy))
            for y in range(max(cy - 1, 0), min(cy + 2, height)):
                for x in range(max(cx - 1, 0), min(cx + 2, width)):
                    far[y * width + x] = code
    for c in cur_hits:  # mark the 3x3 and 5x5 neighbourhoods of every hit with this scan's code
        iy = c // width
        ix = c % width
        for y in range(max(iy - 2, 0), min(iy + 3, height)):
            for x in range(max(ix - 2, 0), min(ix + 3, width)):
                far[y * width + x] = code
                if abs(y - iy) <= 1 and abs(x - ix) <= 1:
                    near[y * width + x] = code
    total = cur_hits.shape[0]
    for s in range(spans.shape[0]):
        total += spans[s, 2] - spans[s, 1]
    events = np.empty(total, np.int64)
    n = _observe_spans(
        spans,
        near,
        far,
        code,
        width,
        gx,
        gy,
        free_reach2,
        t,
        max_gap_ns,
        logodds,
        mstate,
        last_obs,
        last_flip,
        reacq,
        t_occ,
        t_free,
        n_entry,
        n_exit,
        events,
        0,
    )
    # hit cells outside the update area: one-cell spans (their own hit gives occupied evidence)
    extra = np.empty((cur_hits.shape[0], 3), np.int64)
    k = 0
    for c in cur_hits:
        if last_obs[c] != t:
            extra[k, 0] = c // width
            extra[k, 1] = c % width
            extra[k, 2] = c % width + 1
            k += 1
    n = _observe_spans(
        extra[:k],
        near,
        far,
        code,
        width,
        gx,
        gy,
        free_reach2,
        t,
        max_gap_ns,
        logodds,
        mstate,
        last_obs,
        last_flip,
        reacq,
        t_occ,
        t_free,
        n_entry,
        n_exit,
        events,
        n,
    )
    return events[:n]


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
        changed = markov_scan(
            scan.spans,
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
            lay["m_reacq_ns"].reshape(-1),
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
