"""The occupancy layer navigation uses: ray-traversal counting, as gmapping does.

Every beam with evidence (:mod:`dynmap_cli.core.beams`) is traced cell by cell
from the sensor to its end (grid units: cell ``(ix, iy)`` covers
``[ix, ix + 1) x [iy, iy + 1)``; :func:`trace_rays`).  A hit beam adds
``ray_visits`` to the cells it passes and ``ray_visits`` and ``ray_hits`` to its
end cell; a beam without a return adds ``ray_clear`` to every cell it passes.
A wall seen at a slant is hit by the beams that end in it and passed by none,
so its cells keep a high hit fraction; the update-area polygon of the thesis
(``visits``) counts them free whenever an edge between two beam ends runs past
them.

A cell is published occupied when ``ray_hits / ray_visits >= OCC_THRESH``
(0.25, gmapping's ``occ_thresh``), free otherwise (:func:`nav_occupancy`).
The counters are additive, so merging sessions stays exact.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

#: hit fraction from which a cell is occupied (gmapping's occ_thresh)
OCC_THRESH = 0.25


@numba.njit(cache=True, nogil=True)
def trace_rays(
    ox: float,
    oy: float,
    end_x: NDArray[np.float64],
    end_y: NDArray[np.float64],
    hit: NDArray[np.bool_],
    width: int,
    height: int,
    ray_visits: NDArray[np.uint32],
    ray_hits: NDArray[np.uint32],
    ray_clear: NDArray[np.uint32],
) -> None:
    """Count one scan's beams into the flat (H*W,) counters; coordinates in grid units.

    The cells of a beam are those of the Bresenham line from the sensor's cell to
    the end cell (gmapping's ``GridLineTraversal``): one cell per step along the
    longer axis, so a beam ending on a wall at a slant does not brush the wall
    cells beside its end cell.  A hit beam adds ``ray_visits`` to the cells before
    its end cell but the last one and ``ray_visits`` and ``ray_hits`` to the end
    cell; a beam without a return adds ``ray_clear`` to all its cells.  The cell
    just before a hit gets no evidence, as the textbook inverse sensor model
    gives the obstacle a thickness (about one cell here): with range noise of a
    centimetre a wall through the middle of a cell ends some beams in the cell
    before it, which must not clear it.

    Args:
        ox: sensor position x, grid units.
        oy: sensor position y.
        end_x: beam end points x, grid units (a beam ending in the sensor's cell tells nothing).
        end_y: likewise.
        hit: whether each beam ends in a hit.
        width: grid width.
        height: grid height.
        ray_visits: uint32 counts, updated in place.
        ray_hits: uint32 counts, updated in place.
        ray_clear: uint32 counts, updated in place.
    """
    x0 = math.floor(ox)
    y0 = math.floor(oy)
    for b in range(end_x.shape[0]):
        x1 = math.floor(end_x[b])
        y1 = math.floor(end_y[b])
        if x1 == x0 and y1 == y0:
            continue
        target = ray_visits if hit[b] else ray_clear
        skip = 1 if hit[b] else 0  # the cell just before a hit: the surface's own thickness, no free evidence
        dx = abs(x1 - x0)
        dy = abs(y1 - y0)
        sx = 1 if x1 > x0 else -1
        sy = 1 if y1 > y0 else -1
        x = x0
        y = y0
        if dx >= dy:
            err = dx // 2
            for k in range(dx):
                if 0 <= x < width and 0 <= y < height and k < dx - skip:
                    target[y * width + x] += 1
                x += sx
                err -= dy
                if err < 0:
                    y += sy
                    err += dx
        else:
            err = dy // 2
            for k in range(dy):
                if 0 <= x < width and 0 <= y < height and k < dy - skip:
                    target[y * width + x] += 1
                y += sy
                err -= dx
                if err < 0:
                    x += sx
                    err += dy
        if 0 <= x1 < width and 0 <= y1 < height:
            c = y1 * width + x1
            target[c] += 1
            if hit[b]:
                ray_hits[c] += 1


def nav_occupancy(
    ray_visits: NDArray[np.uint32], ray_hits: NDArray[np.uint32], ray_clear: NDArray[np.uint32]
) -> NDArray[np.int8]:
    """The navigation occupancy 0..100 / -1 of the ray counts, any shape.

    100 where ``hits / visits >= OCC_THRESH`` (occupied), ``round(100 * hits / visits)``
    (below 25: free in a trinary export) elsewhere; a cell never hit but crossed
    by a beam without a return is 0 (free); -1 where no beam reached.  Beams
    without a return never lower a hit cell: such a beam through a wall is glass,
    a gap, or a pose error, and a planner must not drive through it.
    """
    v = ray_visits.astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(v > 0, ray_hits / np.maximum(v, 1.0), 0.0)
    out = np.where(p >= OCC_THRESH, 100, np.floor(100.0 * p + 0.5))
    return np.where(v > 0, out, np.where(ray_clear > 0, 0, -1)).astype(np.int8)
