"""The traffic layer of the Markov estimator: brief passes of moving things over free cells.

A leg crosses a cell in one or two scans; the filtered state's hysteresis
(core/markov.py) treats that as noise, as it should for a door. This module
counts such brief occupancies separately (docs/markov.md, "Traffic"):

- a *cluster* is a run of neighbouring beams of one scan that end in hits, each
  end point at most ``CLUSTER_GAP_CELLS`` from the previous one;
- it is *moving* when it is small (its end points span at most
  ``CLUSTER_MAX_M``), at least half of its hit cells are *fresh* (free in the
  filtered state, or turned occupied at most ``PASS_MAX_S`` ago), and none of
  its hit cells touches a *static* cell (8-neighbourhood; held occupied by the
  filter for longer than ``PASS_MAX_S``): a wall seen a cell off by a pose
  error touches the wall, a leg in the open does not;
- a *pass* on a cell begins when a moving cluster hits it while it is fresh and
  ends at the first later scan that sees the cell free (the scan's tri-state
  map) and gives the filter evidence there; it counts when it lasted at most
  ``min(PASS_MAX_S, max_gap)``. A longer episode (a door that closed) is no
  pass: the Markov statistics describe it.

Per cell the count of passes ``n_pass`` is additive, like the Markov
statistics; the observed time is the Markov filter's ``t_occ + t_free``. The
only other state is ``tr_start_ns`` (when the open episode began; -1 none; ``LONG``
an episode too long for a pass, which ends when the cell is seen free: until then
the cell starts no new episode).
:func:`walking_path` turns the counts into walking-path cells; it uses only
additive layers, so merged and imported maps give the same cells as one run.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.core.grid import row_blocks
from dynmap_cli.core.nearhit import explained_by_hit
from dynmap_cli.core.state import MapState
from dynmap_cli.core.thesis import LaserScanMaps

#: neighbouring hits at most this many cells apart belong to one cluster
CLUSTER_GAP_CELLS = 3.0
#: a moving cluster spans at most this (m): one or two legs, not a wall or a door leaf
CLUSTER_MAX_M = 0.5
#: an occupancy episode of at most this many seconds is a pass (a leg stands on a cell well under 1 s)
PASS_MAX_S = 1.0
#: a cell with at least this many passes is a traffic cell
MIN_PASSES = 1
#: traffic cells within this distance (m) are joined into one walking path (morphological closing)
CLOSE_M = 0.3
#: the joined cells grow by this much (m) to cover the far side of the legs, which the laser never sees
GROW_M = 0.1
#: a walking-path area has at least this many passes in all (a single stray cluster is not a path)
MIN_AREA_PASSES = 5
#: ``tr_start_ns`` of a cell whose episode lasted too long for a pass and has not been seen free since
LONG = -2
#: cells hit in more than this share of the scans that saw them are static, never part of a path
MAX_HIT_SHARE = 0.3


@numba.njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _fresh(st: int, flip: int, t: int, short_ns: int) -> bool:
    return st == 0 or (st == 1 and flip >= 0 and t - flip <= short_ns)


@numba.njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _touches_static(
    c: int, width: int, height: int, mstate: NDArray[np.int8], last_flip: NDArray[np.int64], t: int, short_ns: int
) -> bool:
    iy = c // width
    ix = c % width
    for y in range(max(iy - 1, 0), min(iy + 2, height)):
        for x in range(max(ix - 1, 0), min(ix + 2, width)):
            k = y * width + x
            if mstate[k] == 1 and (last_flip[k] < 0 or t - last_flip[k] > short_ns):
                return True
    return False


@numba.njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def traffic_scan(
    open_cells: NDArray[np.int64],
    cur: NDArray[np.int32],
    code: int,
    end_x: NDArray[np.float64],
    end_y: NDArray[np.float64],
    end_hit: NDArray[np.bool_],
    width: int,
    height: int,
    t: int,
    short_ns: int,
    max_extent_cells: float,
    mstate: NDArray[np.int8],
    last_obs: NDArray[np.int64],
    last_flip: NDArray[np.int64],
    tr_start: NDArray[np.int64],
    n_pass: NDArray[np.uint32],
) -> NDArray[np.int64]:
    """One scan's passes; call after the Markov update of the same scan. Returns the cells still open.

    Args:
        open_cells: flat cells whose ``tr_start`` is set (each once).
        cur: stamp-coded tri-state map of this scan (free ``code``, hit ``code + 1``).
        code: this scan's code.
        end_x: beam end points in angle order, grid units (shape (B,)).
        end_y: likewise.
        end_hit: whether each beam ended in a hit.
        width: grid width.
        height: grid height.
        t: scan stamp (ns).
        short_ns: the longest episode that is a pass (ns).
        max_extent_cells: the largest extent of a moving cluster (cells).
        mstate: the Markov filtered state (read only).
        last_obs: when the filter last observed each cell (read only).
        last_flip: when its state last changed (read only).
        tr_start: when each cell's open episode began, -1 none, ``LONG`` too long (updated).
        n_pass: passes per cell (updated).
    """
    # end the open episodes the scan sees free; drop those that lasted too long
    keep = np.empty(open_cells.shape[0] + end_x.shape[0], np.int64)
    m = 0
    for c in open_cells:
        start = tr_start[c]
        if start == -1:
            continue
        if cur[c] == code and last_obs[c] == t:  # seen free: the episode ends
            if start >= 0 and t - start <= short_ns:
                n_pass[c] += 1
            tr_start[c] = -1
            continue
        if start >= 0 and t - start > short_ns:  # too long for a pass: no new episode until it is seen free
            tr_start[c] = LONG
        keep[m] = c
        m += 1
    # clusters of neighbouring hits; the moving ones open episodes on their fresh cells
    nb = end_x.shape[0]
    cells = np.empty(nb, np.int64)
    b = 0
    while b < nb:
        if not end_hit[b]:
            b += 1
            continue
        e = b
        while (
            e + 1 < nb
            and end_hit[e + 1]
            and math.hypot(end_x[e + 1] - end_x[e], end_y[e + 1] - end_y[e]) <= CLUSTER_GAP_CELLS
        ):
            e += 1
        extent = math.hypot(end_x[e] - end_x[b], end_y[e] - end_y[b])
        k = 0
        for i in range(b, e + 1):
            cx = int(math.floor(end_x[i]))
            cy = int(math.floor(end_y[i]))
            if 0 <= cx < width and 0 <= cy < height:
                c = cy * width + cx
                if cur[c] == code + 1 and (k == 0 or cells[k - 1] != c):
                    cells[k] = c
                    k += 1
        b = e + 1
        if extent > max_extent_cells or k == 0:
            continue
        fresh = 0
        static = False
        for i in range(k):
            c = cells[i]
            if _fresh(mstate[c], last_flip[c], t, short_ns):
                fresh += 1
            if _touches_static(c, width, height, mstate, last_flip, t, short_ns):
                static = True
        if static or 2 * fresh < k:
            continue
        for i in range(k):
            c = cells[i]
            if tr_start[c] == -1 and _fresh(mstate[c], last_flip[c], t, short_ns):
                tr_start[c] = t
                keep[m] = c
                m += 1
    return keep[:m]


def open_episodes(tr_start: NDArray[np.int64]) -> NDArray[np.int64]:
    """The flat cells with an open episode, shape (N,), from the ``tr_start_ns`` layer."""
    return np.flatnonzero(tr_start.reshape(-1) != -1).astype(np.int64)


def passes_per_hour(layers: dict[str, NDArray[Any]]) -> NDArray[np.float32]:
    """Passes per observed hour, float32 (H, W); NaN where the cell has no observed time."""
    out = np.empty(layers["t_occ"].shape, np.float32)
    for rows in row_blocks(out.shape):  # per cell: the same values as one whole-grid expression
        total = layers["t_occ"][rows] + layers["t_free"][rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            rate = np.where(total > 0, 3600.0 * layers["n_pass"][rows] / np.where(total > 0, total, 1.0), np.nan)
        out[rows] = rate.astype(np.float32)
    return out


def _disk(radius_cells: int) -> NDArray[np.bool_]:
    r = max(radius_cells, 0)
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return np.asarray(x * x + y * y <= r * r + r)


def walking_path(
    layers: dict[str, NDArray[Any]],
    resolution: float,
    near_hit: bool = True,
    surface: bool = True,
    min_events: int = 2,
    excluded: NDArray[np.bool_] | None = None,
) -> NDArray[np.bool_]:
    """Walking-path cells (H, W): traffic cells joined by a closing, grown over the legs' far side.

    Traffic cells have at least ``MIN_PASSES`` passes; they are closed with a
    disk of radius ``CLOSE_M`` and grown by ``GROW_M``, keeping only observed
    cells hit in at most ``MAX_HIT_SHARE`` of the scans that saw them (never a
    wall) and not explained by their hit (seen free only just in front of one,
    core/nearhit.py: a wall seen a cell off); connected parts
    (8-neighbourhood) with fewer than ``MIN_AREA_PASSES`` passes in all are dropped.
    ``near_hit=False`` keeps the explained cells (only to measure what that rule removes). The cells
    that lie beside a static surface (core/markov/surface.py, with ``min_events``) are left out as
    well: a brief occupancy there is that surface seen a cell off (``surface=False`` keeps them).
    ``excluded``: those two masks together, when the caller has them already (``near_hit`` and
    ``surface`` are then not read).
    """
    passes = layers["n_pass"]
    seed = passes >= MIN_PASSES
    if not seed.any():
        return np.zeros(passes.shape, bool)
    allowed = np.empty(passes.shape, np.bool_)
    for rows in row_blocks(passes.shape):  # no whole-grid float64 work array
        visits = layers["visits"][rows].astype(np.float64)
        allowed[rows] = (visits > 0) & (layers["hits"][rows] <= MAX_HIT_SHARE * visits)
    if excluded is not None:
        allowed &= ~excluded
    elif near_hit:
        allowed &= ~explained_by_hit(layers)
    if excluded is None and surface and allowed.any():
        from dynmap_cli.core.markov.surface import beside_static_surface  # noqa: PLC0415 - markov imports traffic

        allowed &= ~beside_static_surface(layers, resolution, min_events)
    close = round(CLOSE_M / resolution)
    pad = close + 1
    padded = np.pad(seed, pad)
    joined = ndimage.binary_closing(padded, structure=_disk(close))[pad:-pad, pad:-pad] if close > 0 else seed
    grown = ndimage.binary_dilation(joined, structure=_disk(round(GROW_M / resolution)))
    mask = (grown & allowed) | (seed & allowed)
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), bool))
    if n == 0:
        return np.asarray(mask, bool)
    total = ndimage.sum_labels(passes.astype(np.float64), labels, np.arange(1, n + 1))
    good = np.concatenate([[False], total >= MIN_AREA_PASSES])
    return np.asarray(good[labels])


def walking_dynamic_ms(layers: dict[str, NDArray[Any]], path: NDArray[np.bool_]) -> NDArray[np.uint32]:
    """The mean time until change (ms) of each walking-path cell, pooled over its connected part; 0 elsewhere.

    A pass is two changes (on and off), so the time is the part's observed
    seconds over twice its passes.
    """
    out = np.zeros(path.shape, np.uint32)
    labels, n = ndimage.label(path, structure=np.ones((3, 3), bool))
    if n == 0:
        return out
    idx = np.arange(1, n + 1)
    t = ndimage.sum_labels(layers["t_occ"] + layers["t_free"], labels, idx)
    p = ndimage.sum_labels(layers["n_pass"].astype(np.float64), labels, idx)
    ms = np.where(p > 0, np.floor(1000.0 * t / np.maximum(2.0 * p, 1.0) + 0.5), 0.0)
    per = np.concatenate([[0.0], np.clip(ms, 1, np.iinfo(np.uint32).max)])
    out[:] = per[labels].astype(np.uint32)
    return out


def traffic_layers(layers: dict[str, NDArray[Any]], resolution: float) -> dict[str, NDArray[np.float32]]:
    """The traffic layers stored in ``map.stats.npz`` as ``layer_*`` (float32, (H, W)).

    ``traffic_passes`` (passes counted), ``traffic_per_hour`` (passes per
    observed hour, NaN where not observed), ``walking_path`` (1 on walking-path
    cells, else 0).
    """
    return {
        "traffic_passes": layers["n_pass"].astype(np.float32),
        "traffic_per_hour": passes_per_hour(layers),
        "walking_path": walking_path(layers, resolution).astype(np.float32),
    }


def traffic_yaml(layers: dict[str, NDArray[Any]]) -> NDArray[np.uint32]:
    """``dynamic_traffic`` of ``map.yaml``: passes per observed hour, rounded, 0 where none or not observed."""
    per_hour = passes_per_hour(layers)
    out = np.empty(per_hour.shape, np.uint32)
    for rows in row_blocks(out.shape):
        rate = per_hour[rows].astype(np.float64)
        rounded = np.where(np.isfinite(rate), np.floor(rate + 0.5), 0)
        out[rows] = rounded.clip(0, np.iinfo(np.uint32).max).astype(np.uint32)
    return out


class TrafficCells:
    """The open episodes of one estimator as a list of flat cells, rebuilt when the grid changes."""

    def __init__(self) -> None:
        self.cells: NDArray[np.int64] | None = None
        self.shape: tuple[int, int] = (0, 0)


def traffic_pass(cells: TrafficCells, state: MapState, scan: LaserScanMaps, stamp_ns: int, max_gap_ns: int) -> None:
    """The traffic update of one scan, after the Markov update (which it reads, never changes)."""
    if scan.end_x is None or scan.end_y is None or scan.end_hit is None:
        return
    lay = state.layers
    h, w = state.geometry.shape
    if cells.cells is None or cells.shape != (h, w):  # new estimator, imported map or a grown grid
        cells.cells = open_episodes(lay["tr_start_ns"])
        cells.shape = (h, w)
    cells.cells = traffic_scan(
        cells.cells,
        scan.cur,
        scan.cur_code,
        scan.end_x,
        scan.end_y,
        scan.end_hit,
        w,
        h,
        stamp_ns,
        min(round(PASS_MAX_S * 1e9), max_gap_ns),
        CLUSTER_MAX_M / state.geometry.resolution,
        lay["m_state"].reshape(-1),
        lay["m_last_obs_ns"].reshape(-1),
        lay["m_last_flip_ns"].reshape(-1),
        lay["tr_start_ns"].reshape(-1),
        lay["n_pass"].reshape(-1),
    )
