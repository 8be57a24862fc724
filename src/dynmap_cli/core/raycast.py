"""Per-scan tri-state laser maps and update areas (spec §2), as small numba kernels.

Coordinates here are *grid units*: ``(x - x0) / resolution``, so cell ``(ix, iy)``
covers ``[ix, ix + 1) x [iy, iy + 1)``.  Every kernel has a plain numpy/Python
reference in :mod:`tests` that it is tested against.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, nogil=True)
def trace_scan(
    gx: float,
    gy: float,
    ex: NDArray[np.float64],
    ey: NDArray[np.float64],
    is_hit: NDArray[np.bool_],
    width: int,
    height: int,
    mark: NDArray[np.int64],
    stamp: int,
    free_out: NDArray[np.int64],
    hit_out: NDArray[np.int64],
) -> tuple[int, int]:
    """Cells a scan saw free and hit, each cell once (a hit wins over free).

    Args:
        gx: sensor origin x, grid units.
        gy: sensor origin y, grid units.
        ex: beam end x (the hit, or the range limit for beams without a hit), grid units.
        ey: beam end y.
        is_hit: whether a beam's end cell is a hit.
        width: grid width (cells outside the grid are never written).
        height: grid height.
        mark: int64 (H*W,) scratch, values below ``stamp`` for cells not yet seen by this scan.
        stamp: even number larger than every value in ``mark`` (``stamp + 1`` marks hits).
        free_out: output, flat indices of free cells (large enough: see :func:`trace_capacity`).
        hit_out: output, flat indices of hit cells (at least ``len(ex)``).

    Returns:
        (number of free cells, number of hit cells) written to the outputs.
    """
    n = ex.shape[0]
    nhit = 0
    for b in range(n):
        if is_hit[b]:
            cx = int(math.floor(ex[b]))
            cy = int(math.floor(ey[b]))
            if 0 <= cx < width and 0 <= cy < height:
                c = cy * width + cx
                if mark[c] != stamp + 1:
                    mark[c] = stamp + 1
                    hit_out[nhit] = c
                    nhit += 1
    nfree = 0
    for b in range(n):
        x = gx
        y = gy
        cx = int(math.floor(x))
        cy = int(math.floor(y))
        tx = int(math.floor(ex[b]))
        ty = int(math.floor(ey[b]))
        dx = ex[b] - x
        dy = ey[b] - y
        if dx > 0:
            step_x = 1
            t_max_x = (cx + 1 - x) / dx
            t_dx = 1.0 / dx
        elif dx < 0:
            step_x = -1
            t_max_x = (x - cx) / -dx
            t_dx = -1.0 / dx
        else:
            step_x = 0
            t_max_x = math.inf
            t_dx = math.inf
        if dy > 0:
            step_y = 1
            t_max_y = (cy + 1 - y) / dy
            t_dy = 1.0 / dy
        elif dy < 0:
            step_y = -1
            t_max_y = (y - cy) / -dy
            t_dy = -1.0 / dy
        else:
            step_y = 0
            t_max_y = math.inf
            t_dy = math.inf
        steps = abs(tx - cx) + abs(ty - cy) + 1
        for _ in range(steps):
            at_end = cx == tx and cy == ty
            if at_end and is_hit[b]:
                break
            if 0 <= cx < width and 0 <= cy < height:
                c = cy * width + cx
                if mark[c] < stamp:
                    mark[c] = stamp
                    free_out[nfree] = c
                    nfree += 1
            if at_end:
                break
            if t_max_x < t_max_y:
                cx += step_x
                t_max_x += t_dx
            else:
                cy += step_y
                t_max_y += t_dy
    return nfree, nhit


def trace_capacity(beams: int, reach_cells: float) -> int:
    """Room ``free_out`` needs for ``beams`` beams of at most ``reach_cells`` cells."""
    return beams * (2 * int(math.ceil(reach_cells)) + 4)


@numba.njit(cache=True, nogil=True)
def fill_polygon(px: NDArray[np.float64], py: NDArray[np.float64], width: int, height: int) -> NDArray[np.int64]:
    """Flat indices of the cells whose centre lies inside a polygon (even-odd rule).

    Args:
        px: vertex x in grid units (the polygon closes itself).
        py: vertex y in grid units.
        width: grid width; cells outside the grid are left out.
        height: grid height.
    """
    n = px.shape[0]
    ymin = max(0, int(math.floor(py.min() - 0.5)))
    ymax = min(height - 1, int(math.ceil(py.max() - 0.5)))
    out = np.empty(max(0, ymax - ymin + 1) * width if ymax >= ymin else 0, dtype=np.int64)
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
            a = int(math.ceil(xs_k[m] - 0.5))
            b = int(math.ceil(xs_k[m + 1] - 0.5)) - 1
            a = max(a, 0)
            b = min(b, width - 1)
            for ix in range(a, b + 1):
                out[count] = iy * width + ix
                count += 1
    return out[:count]


@numba.njit(cache=True, nogil=True)
def polygon_free(
    px: NDArray[np.float64],
    py: NDArray[np.float64],
    width: int,
    height: int,
    mark: NDArray[np.int64],
    stamp: int,
    free_out: NDArray[np.int64],
    nfree: int,
) -> int:
    """Add the cells of the update area (centre inside the polygon) not yet seen by this scan to ``free_out``.

    Same conventions as :func:`trace_scan`; returns the new number of free cells.
    """
    cells = fill_polygon(px, py, width, height)
    for c in cells:
        if mark[c] < stamp:
            mark[c] = stamp
            free_out[nfree] = c
            nfree += 1
    return nfree
