"""Per-scan tri-state laser maps and update areas (spec §2), as small numba kernels.

Coordinates here are *grid units*: ``(x - x0) / resolution``, so cell ``(ix, iy)``
covers ``[ix, ix + 1) x [iy, iy + 1)``.  A scan observes the cells whose centre
lies inside its update area (the polygon of the sensor origin and the beam end
points); its hit cells are the end cells of valid beams; every other observed
cell is free.  Each kernel is tested against a plain reference in ``tests``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, nogil=True)
def polygon_spans(px: NDArray[np.float64], py: NDArray[np.float64], width: int, height: int) -> NDArray[np.int64]:
    """Row spans of the cells whose centre lies inside a polygon (even-odd rule), clipped to the grid.

    Edge-based scan conversion: each edge adds its crossings with the rows of
    cell centres it spans, so the work grows with the polygon's perimeter, not
    with rows x edges.

    Args:
        px: vertex x in grid units (the polygon closes itself).
        py: vertex y in grid units.
        width: grid width.
        height: grid height.

    Returns:
        int64 (k, 3): row ``iy``, first column, one past the last column.
    """
    n = px.shape[0]
    if n < 3 or height <= 0:
        return np.zeros((0, 3), np.int64)
    ymin = max(0, int(math.floor(py.min() - 0.5)))
    ymax = min(height - 1, int(math.ceil(py.max() - 0.5)))
    if ymax < ymin:
        return np.zeros((0, 3), np.int64)
    rows = ymax - ymin + 1
    counts = np.zeros(rows + 1, np.int64)
    j = n - 1
    for i in range(n):  # rows whose centre yc = iy + 0.5 satisfies min(y) <= yc < max(y)
        lo = min(py[i], py[j])
        hi = max(py[i], py[j])
        r0 = max(ymin, int(math.ceil(lo - 0.5)))
        r1 = min(ymax, int(math.ceil(hi - 0.5)) - 1)
        for iy in range(r0, r1 + 1):
            counts[iy - ymin + 1] += 1
        j = i
    for r in range(rows):
        counts[r + 1] += counts[r]
    xs = np.empty(counts[rows], np.float64)
    fill = counts[:rows].copy()
    j = n - 1
    for i in range(n):
        yi, yj = py[i], py[j]
        lo = min(yi, yj)
        hi = max(yi, yj)
        r0 = max(ymin, int(math.ceil(lo - 0.5)))
        r1 = min(ymax, int(math.ceil(hi - 0.5)) - 1)
        for iy in range(r0, r1 + 1):
            yc = iy + 0.5
            xs[fill[iy - ymin]] = px[j] + (yc - yj) * (px[i] - px[j]) / (yi - yj)
            fill[iy - ymin] += 1
        j = i
    out = np.empty((counts[rows] // 2 + 1, 3), dtype=np.int64)
    count = 0
    for r in range(rows):
        lo, hi = counts[r], counts[r + 1]
        for i in range(lo + 1, hi):  # insertion sort: a row has few crossings
            v = xs[i]
            k = i - 1
            while k >= lo and xs[k] > v:
                xs[k + 1] = xs[k]
                k -= 1
            xs[k + 1] = v
        row = xs[lo:hi]
        for m in range(0, row.shape[0] - 1, 2):
            # centre ix + 0.5 inside when xa <= ix + 0.5 < xb (half-open spans)
            a = max(int(math.ceil(row[m] - 0.5)), 0)
            b = min(int(math.ceil(row[m + 1] - 0.5)), width)
            if b > a:
                out[count, 0] = r + ymin
                out[count, 1] = a
                out[count, 2] = b
                count += 1
    return out[:count]


@numba.njit(cache=True, nogil=True)
def spans_to_cells(spans: NDArray[np.int64], width: int) -> NDArray[np.int64]:
    """Flat indices of the cells of row spans."""
    total = 0
    for s in range(spans.shape[0]):
        total += spans[s, 2] - spans[s, 1]
    out = np.empty(total, np.int64)
    k = 0
    for s in range(spans.shape[0]):
        base = spans[s, 0] * width
        for ix in range(spans[s, 1], spans[s, 2]):
            out[k] = base + ix
            k += 1
    return out


def fill_polygon(px: NDArray[np.float64], py: NDArray[np.float64], width: int, height: int) -> NDArray[np.int64]:
    """Flat indices of the cells whose centre lies inside a polygon (grid units), clipped to the grid."""
    return spans_to_cells(polygon_spans(px, py, width, height), width)


@numba.njit(cache=True, nogil=True)
def scan_update(
    spans: NDArray[np.int64],
    hit_x: NDArray[np.float64],
    hit_y: NDArray[np.float64],
    width: int,
    height: int,
    cur: NDArray[np.int32],
    code: int,
    visits: NDArray[np.uint32],
    hits: NDArray[np.uint32],
) -> NDArray[np.int64]:
    """Write one scan's tri-state map into ``cur`` and count it; returns its hit cells (each once).

    The map is stamp-coded, so it never needs clearing: a cell is free in this
    scan when ``cur == code``, hit when ``cur == code + 1``, and unobserved for any
    other value (``code`` is even and larger than every value already in ``cur``).
    Observed cells (the spans and the hit cells) get ``visits += 1``, hit cells
    ``hits += 1``.  Cells outside the grid are never written.

    Args:
        spans: update-area row spans from :func:`polygon_spans`.
        hit_x: end points of the beams with a hit, grid units.
        hit_y: likewise.
        width: grid width.
        height: grid height.
        cur: int64 (H*W,) stamp-coded tri-state map.
        code: this scan's even code.
        visits: uint32 (H*W,) counting map.
        hits: uint32 (H*W,) counting map.
    """
    for s in range(spans.shape[0]):
        base = spans[s, 0] * width
        for ix in range(spans[s, 1], spans[s, 2]):
            c = base + ix
            cur[c] = code
            visits[c] += 1
    out = np.empty(hit_x.shape[0], np.int64)
    n = 0
    for b in range(hit_x.shape[0]):
        cx = int(math.floor(hit_x[b]))
        cy = int(math.floor(hit_y[b]))
        if 0 <= cx < width and 0 <= cy < height:
            c = cy * width + cx
            if cur[c] == code + 1:
                continue
            if cur[c] != code:
                visits[c] += 1
            cur[c] = code + 1
            hits[c] += 1
            out[n] = c
            n += 1
    return out[:n]


def decode_tristate(arr: NDArray[np.int32], code: int) -> NDArray[np.int8]:
    """The int8 tri-state map (-1 unobserved, 0 free, 1 hit) of the scan with ``code``."""
    out = np.full(arr.shape, -1, np.int8)
    out[arr == code] = 0
    out[arr == code + 1] = 1
    return out


def encode_tristate(tri: NDArray[np.int8], code: int) -> NDArray[np.int32]:
    """The stamp-coded map (int32, 4 bytes a cell) of an int8 tri-state map (inverse of :func:`decode_tristate`)."""
    return np.where(tri == 0, code, np.where(tri == 1, code + 1, 0)).astype(np.int32)


@numba.njit(cache=True, nogil=True)
def counting_map(visits: NDArray[np.uint32], hits: NDArray[np.uint32], out: NDArray[np.int8]) -> None:
    """``out`` = round(100 * hits / visits) (halves up), -1 where never observed; flat arrays."""
    for i in range(visits.shape[0]):
        v = visits[i]
        if v == 0:
            out[i] = -1
        else:
            out[i] = np.int8(int(math.floor(100.0 * hits[i] / v + 0.5)))
