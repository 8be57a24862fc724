"""The Markov estimator's per-scan kernel (spec §4): evidence, filtered state and additive statistics.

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
from typing import Any, NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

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


class Cells(NamedTuple):
    """The Markov layers of every cell, flattened (one entry per cell, row-major), that a scan updates.

    Filtered state: ``logodds`` (clamped), ``state`` (1 occupied, 0 free, -1
    unknown), ``last_obs`` / ``last_flip`` / ``agree`` / ``contra`` (ns, -1
    none); additive statistics: ``t_occ`` / ``t_free`` (s observed in each
    state), ``n_entry`` / ``n_exit`` (counted changes); the ends of what a session
    saw of the cell: ``tail_state`` / ``tail_t`` (the confirmed state at its latest
    observation and when) and ``head_state`` / ``head_t`` (the first confirmed
    state of the session and when; -1 while the cell has a tail from before); ``moved_from`` /
    ``moved_to``: the cell's latest change, counted or seen across a gap, lies between them (the
    last time the old state was seen, the time the new one was; docs/markov.md, "Moved objects").  Views of the
    :class:`~dynmap_cli.core.state.MapState` layers of the same names
    (``m_logodds``, ``m_state``, ``m_last_obs_ns``, ...), written in place.
    """

    logodds: NDArray[np.float32]
    state: NDArray[np.int8]
    last_obs: NDArray[np.int64]
    last_flip: NDArray[np.int64]
    agree: NDArray[np.int64]
    contra: NDArray[np.int64]
    t_occ: NDArray[np.float64]
    t_free: NDArray[np.float64]
    n_entry: NDArray[np.uint32]
    n_exit: NDArray[np.uint32]
    tail_state: NDArray[np.int8]
    tail_t: NDArray[np.int64]
    head_state: NDArray[np.int8]
    head_t: NDArray[np.int64]
    moved_from: NDArray[np.int64]
    moved_to: NDArray[np.int64]


#: the :class:`Cells` field and the ``MapState`` layer it views
CELL_LAYERS = (
    ("logodds", "m_logodds"),
    ("state", "m_state"),
    ("last_obs", "m_last_obs_ns"),
    ("last_flip", "m_last_flip_ns"),
    ("agree", "m_agree_ns"),
    ("contra", "m_contra_ns"),
    ("t_occ", "t_occ"),
    ("t_free", "t_free"),
    ("n_entry", "n_entry"),
    ("n_exit", "n_exit"),
    ("tail_state", "m_tail_state"),
    ("tail_t", "m_tail_ns"),
    ("head_state", "m_head_state"),
    ("head_t", "m_head_ns"),
    ("moved_from", "m_moved_from_ns"),
    ("moved_to", "m_moved_to_ns"),
)


def cells_of(layers: dict[str, NDArray[Any]]) -> Cells:
    """The flat views of a map's Markov layers (written in place by :func:`markov_scan`)."""
    return Cells(*(layers[name].reshape(-1) for _field, name in CELL_LAYERS))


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
    cells: Cells,
    beams: NDArray[np.float64],
    events: NDArray[np.int64],
    n: int,
    pairs: NDArray[np.int64],
    m: int,
) -> tuple[int, int]:
    """Evidence, observed time and changes for the cells of row spans.

    Counted changes go to ``events`` (from ``n`` on), observation pairs across a
    gap to ``pairs`` (from ``m`` on; rows: cell, state before, state after, gap ns).
    Returns the new (n, m).
    """
    logodds, mstate, last_obs, last_flip = cells.logodds, cells.state, cells.last_obs, cells.last_flip
    agree, contra, t_occ, t_free, n_entry, n_exit = (
        cells.agree,
        cells.contra,
        cells.t_occ,
        cells.t_free,
        cells.n_entry,
        cells.n_exit,
    )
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
                    # the first state confirmed after a gap: with the confirmed state last seen before it, a
                    # pair of observations however far apart (the small-gap statistics do not see it)
                    if cells.tail_state[c] >= 0:
                        if t > cells.tail_t[c]:
                            pairs[m, 0] = c
                            pairs[m, 1] = cells.tail_state[c]
                            pairs[m, 2] = mstate[c]
                            pairs[m, 3] = t - cells.tail_t[c]
                            m += 1
                            if cells.tail_state[c] != mstate[c]:  # a change across the gap: when, at most
                                cells.moved_from[c] = cells.tail_t[c]
                                cells.moved_to[c] = t
                    elif cells.head_state[c] < 0:
                        cells.head_state[c] = mstate[c]
                        cells.head_t[c] = t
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
                    cells.moved_from[c] = agree[c]  # the old state was last seen then; the new one now
                    cells.moved_to[c] = t
                agree[c] = t
                contra[c] = -1
            # the tail is a state the evidence holds at the clamp: a flip that a gap cuts short (one contrary
            # reading of a wall cell before a person hides it) is no state to pair with what is seen after
            if (mstate[c] == 1 and lo >= L_CLAMP) or (mstate[c] == 0 and lo <= -L_CLAMP):
                cells.tail_state[c] = mstate[c]
                cells.tail_t[c] = t
            if flipped:
                events[n] = c
                n += 1
    return n, m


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
    cells: Cells,
    end_x: NDArray[np.float64],
    end_y: NDArray[np.float64],
    end_hit: NDArray[np.bool_],
    gx: float,
    gy: float,
    free_reach2: float,
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """One scan's evidence for every observed cell.

    Returns the cells whose state changed (counted), and the observation pairs
    across a gap (rows: cell, state before, state after, gap ns).
    """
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
    pairs = np.empty((total, 4), np.int64)
    n, npairs = _observe_spans(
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
        cells,
        beams,
        events,
        0,
        pairs,
        0,
    )
    # hit cells and surface cells outside the update area (a surface hides the cells just behind it; when it
    # moves one cell toward the sensor the hidden cell is still seen occupied): one-cell spans
    cand = np.empty(cur_hits.shape[0] + ne, np.int64)
    m = 0
    last_obs = cells.last_obs
    for c in cur_hits:
        if last_obs[c] != t:
            cand[m] = c
            m += 1
    for i in range(ne):
        if last_obs[edge[i]] != t:
            cand[m] = edge[i]
            m += 1
    outside = np.unique(cand[:m])
    extra = np.empty((outside.shape[0], 3), np.int64)
    k = 0
    for c in outside:
        extra[k, 0] = c // width
        extra[k, 1] = c % width
        extra[k, 2] = c % width + 1
        k += 1
    n, npairs = _observe_spans(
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
        cells,
        beams,
        events,
        n,
        pairs,
        npairs,
    )
    return events[:n], pairs[:npairs]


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
