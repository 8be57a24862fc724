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

    Args:
        px: vertex x in grid units (the polygon closes itself).
        py: vertex y in grid units.
        width: grid width.
        height: grid height.

    Returns:
        int64 (k, 3): row ``iy``, first column, one past the last column.
    """
    n = px.shape[0]
    if n < 3:
        return np.zeros((0, 3), np.int64)
    ymin = max(0, int(math.floor(py.min() - 0.5)))
    ymax = min(height - 1, int(math.ceil(py.max() - 0.5)))
    rows = max(0, ymax - ymin + 1)
    out = np.empty((rows * (n // 2 + 1), 3), dtype=np.int64)
    xs = np.empty(n, dtype=np.float64)
    count = 0
    for iy in range(ymin, ymax + 1):
        yc = iy + 0.5
        k = 0
        j = n - 1
        for i in range(n):
            yi = py[i]
            yj = py[j]
            if (yi > yc) != (yj > yc):
                xs[k] = px[j] + (yc - yj) * (px[i] - px[j]) / (yi - yj)
                k += 1
            j = i
        xs_k = np.sort(xs[:k])
        for m in range(0, k - 1, 2):
            # centre ix + 0.5 inside when xa <= ix + 0.5 < xb (half-open spans)
            a = max(int(math.ceil(xs_k[m] - 0.5)), 0)
            b = min(int(math.ceil(xs_k[m + 1] - 0.5)), width)
            if b > a:
                out[count, 0] = iy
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
    cur: NDArray[np.int8],
    visits: NDArray[np.uint32],
    hits: NDArray[np.uint32],
) -> NDArray[np.int64]:
    """Write one scan's tri-state map into ``cur`` and count it; returns its hit cells (each once).

    ``cur`` (flat, H*W) must be -1 everywhere on entry.  Observed cells (the spans
    and the hit cells) get ``visits += 1``, hit cells ``hits += 1``; ``cur`` becomes
    0 on free and 1 on hit cells.  Cells outside the grid are never written.

    Args:
        spans: update-area row spans from :func:`polygon_spans`.
        hit_x: end points of the beams with a hit, grid units.
        hit_y: likewise.
        width: grid width.
        height: grid height.
        cur: int8 (H*W,) tri-state output.
        visits: uint32 (H*W,) counting map.
        hits: uint32 (H*W,) counting map.
    """
    for s in range(spans.shape[0]):
        base = spans[s, 0] * width
        for ix in range(spans[s, 1], spans[s, 2]):
            c = base + ix
            cur[c] = 0
            visits[c] += 1
    out = np.empty(hit_x.shape[0], np.int64)
    n = 0
    for b in range(hit_x.shape[0]):
        cx = int(math.floor(hit_x[b]))
        cy = int(math.floor(hit_y[b]))
        if 0 <= cx < width and 0 <= cy < height:
            c = cy * width + cx
            if cur[c] == 1:
                continue
            if cur[c] == -1:
                visits[c] += 1
            cur[c] = 1
            hits[c] += 1
            out[n] = c
            n += 1
    return out[:n]


@numba.njit(cache=True, nogil=True)
def clear_scan(spans: NDArray[np.int64], hit_cells: NDArray[np.int64], width: int, cur: NDArray[np.int8]) -> None:
    """Set the cells a scan wrote back to -1 (unobserved)."""
    for s in range(spans.shape[0]):
        base = spans[s, 0] * width
        for ix in range(spans[s, 1], spans[s, 2]):
            cur[base + ix] = -1
    for c in hit_cells:
        cur[c] = -1


@numba.njit(cache=True, nogil=True)
def counting_map(visits: NDArray[np.uint32], hits: NDArray[np.uint32], out: NDArray[np.int8]) -> None:
    """``out`` = round(100 * hits / visits) (halves up), -1 where never observed; flat arrays."""
    for i in range(visits.shape[0]):
        v = visits[i]
        if v == 0:
            out[i] = -1
        else:
            out[i] = np.int8(int(math.floor(100.0 * hits[i] / v + 0.5)))
