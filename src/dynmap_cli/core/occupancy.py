"""The occupancy layer navigation uses: ray traversal with a log-odds inverse sensor model.

Every beam with evidence (:mod:`dynmap_cli.core.beams`) is traced cell by cell
from the sensor to its end (grid units: cell ``(ix, iy)`` covers
``[ix, ix + 1) x [iy, iy + 1)``; :func:`trace_rays`).  Per scan and cell, once:
a cell a beam ends in is hit (``ray_logodds += L_OCC``, ``ray_visits`` and
``ray_hits`` counted), a cell a hit beam passes is free (``ray_logodds +=
L_FREE``, ``ray_visits``), a cell only beams without a return pass is cleared
(``ray_clear``), up to the first cell held occupied; log-odds are clamped to ``±L_CLAMP``, so the layer follows the
place as it is now (a door closed at the end of the log is closed), as
gmapping's, Cartographer's and slam_toolbox's grids do.  A wall seen at a slant
is hit by the beams that end in it and passed by none, so its cells stay
occupied; the thesis' update-area polygon (``visits``) counts them free
whenever an edge between two beam ends runs past them.

The map is occupied above p = 0.65 and free below p = 0.196 in the nav2
trinary export (:func:`nav_occupancy`).  The counters are additive; the
log-odds of merged sessions add (independent evidence) within the clamp.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.core.grid import row_blocks

#: log-odds steps of the inverse sensor model (Thrun, Burgard & Fox, *Probabilistic Robotics*, ch. 9) and clamp
L_OCC = 0.85
L_FREE = -0.4
L_CLAMP = 3.5
#: the pass counts (``ray_passes``, ``ray_near_passes``) saturate here: a cell beside a sensor that stands
#: for days is passed by many beams of every scan, and their share is what counts
PASS_MAX = 4_294_967_295


@numba.njit(cache=True, nogil=True)
def _line(
    x0: int,
    y0: int,
    x1: int,
    y1: int,
    skip: int,
    width: int,
    height: int,
    mark: NDArray[np.int32],
    since: int,
    code: int,
    count: NDArray[np.uint32],
    logodds: NDArray[np.float32],
    step: float,
    passes: NDArray[np.uint32],
    near_passes: NDArray[np.uint32],
    near_steps: int,
) -> bool:
    """Bresenham from (x0, y0) to (x1, y1), end cell and the last ``skip`` cells before it left out.

    A cell is counted (``count += 1``, ``mark = code``, ``logodds += step`` within
    ``±L_CLAMP``) when its mark is below ``since`` (not yet seen in this scan).
    With ``step == 0`` (a beam without a return) the line stops at the first
    cell the layer holds occupied (log-odds above 0); returns whether it stopped.
    A hit beam (``step != 0``) also counts its pass of every cell no beam of this scan
    hit (``passes += 1``; ``near_passes += 1`` when the end lies at most ``near_steps``
    steps beyond), once per beam.
    """
    dx = abs(x1 - x0)
    dy = abs(y1 - y0)
    sx = 1 if x1 > x0 else -1
    sy = 1 if y1 > y0 else -1
    x = x0
    y = y0
    n = max(dx, dy)
    err = n // 2
    for i in range(n - skip):
        if 0 <= x < width and 0 <= y < height:
            c = y * width + x
            if step == 0.0 and logodds[c] > 0.0:
                return True  # a beam without a return stops at a cell held occupied: what lies beyond is unseen
            if step != 0.0 and mark[c] != code + 1 and passes[c] < PASS_MAX:  # saturating counts
                passes[c] += 1
                if n - i <= near_steps:
                    near_passes[c] += 1
            if mark[c] < since:
                mark[c] = code
                count[c] += 1
                if step != 0.0:
                    logodds[c] = max(min(logodds[c] + step, L_CLAMP), -L_CLAMP)
        if dx >= dy:
            x += sx
            err -= dy
            if err < 0:
                y += sy
                err += dx
        else:
            y += sy
            err -= dx
            if err < 0:
                x += sx
                err += dy
    return False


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
    ray_logodds: NDArray[np.float32],
    mark: NDArray[np.int32],
    code: int,
    ray_passes: NDArray[np.uint32],
    ray_near_passes: NDArray[np.uint32],
    near_steps: int,
) -> None:
    """Count one scan's beams into the flat (H*W,) counters; coordinates in grid units.

    Each cell is counted at most once per scan, as in the textbook's inverse
    sensor model: hit when a beam ends in it (``ray_visits`` and ``ray_hits``),
    else visited when a hit beam passes through it (``ray_visits``), else cleared
    when a beam without a return passes (``ray_clear``).  The cells of a beam are
    those of the Bresenham line from the sensor's cell to the end cell (gmapping's
    ``GridLineTraversal``): one per step along the longer axis.  The cell just
    before a hit gets no evidence from that beam: the obstacle has a thickness
    (about a cell here), and with range noise of a centimetre a wall through the
    middle of a cell ends some beams in the cell before it.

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
        ray_logodds: float32 clamped log-odds, updated in place (``L_OCC`` at a hit, ``L_FREE`` where a
            hit beam passes; beams without a return leave it alone).
        mark: int32 (H*W,) scratch marks; every value must be below ``code``.
        code: this scan's code (a multiple of 3, larger than the last scan's + 2).
        ray_passes: uint32 counts, updated in place: passes of hit beams through a cell no beam of the
            scan hit, once per beam (core/nearhit.py).
        ray_near_passes: uint32 counts, updated in place: those of them whose beam ends at most
            ``near_steps`` steps beyond the cell.
        near_steps: see ``ray_near_passes`` (:func:`near_steps`).
    """
    x0 = math.floor(ox)
    y0 = math.floor(oy)
    nb = end_x.shape[0]
    for b in range(nb):  # hits first: a hit cell is hit in this scan whatever other beams do
        if hit[b]:
            x1 = math.floor(end_x[b])
            y1 = math.floor(end_y[b])
            if 0 <= x1 < width and 0 <= y1 < height and (x1 != x0 or y1 != y0):
                c = y1 * width + x1
                if mark[c] != code + 1:
                    mark[c] = code + 1
                    ray_visits[c] += 1
                    ray_hits[c] += 1
                    ray_logodds[c] = min(ray_logodds[c] + L_OCC, L_CLAMP)
    for b in range(nb):
        if hit[b]:
            _line(
                x0,
                y0,
                math.floor(end_x[b]),
                math.floor(end_y[b]),
                1,
                width,
                height,
                mark,
                code,
                code,
                ray_visits,
                ray_logodds,
                L_FREE,
                ray_passes,
                ray_near_passes,
                near_steps,
            )
    for b in range(nb):  # beams without a return: cells no hit beam saw in this scan
        if not hit[b]:
            x1 = math.floor(end_x[b])
            y1 = math.floor(end_y[b])
            if x1 == x0 and y1 == y0:
                continue
            if _line(
                x0,
                y0,
                x1,
                y1,
                0,
                width,
                height,
                mark,
                code,
                code + 2,
                ray_clear,
                ray_logodds,
                0.0,
                ray_passes,
                ray_near_passes,
                0,
            ):
                continue
            if (
                0 <= x1 < width
                and 0 <= y1 < height
                and mark[y1 * width + x1] < code
                and ray_logodds[y1 * width + x1] <= 0
            ):
                mark[y1 * width + x1] = code + 2
                ray_clear[y1 * width + x1] += 1


def nav_occupancy(
    ray_visits: NDArray[np.uint32],
    ray_clear: NDArray[np.uint32],
    ray_logodds: NDArray[np.float32],
    ray_hits: NDArray[np.uint32] | None = None,
) -> NDArray[np.int8]:
    """The navigation occupancy 0..100 / -1 of the ray layers, any shape.

    ``round(100 * p)`` with p = 1 - 1 / (1 + exp(l)) where a hit beam reached the
    cell (occupied from 65 in a trinary export, free up to 19); 0 (free) where only
    beams without a return passed; -1 where no beam reached.  On a 2-D grid a free cell
    next to an occupied one is unknown where no hit beam saw it, or where hit beams ended
    in it more than rarely (``ray_hits``, when given): :func:`_unknown_beside_walls`.  Beams without a
    return never lower a hit cell: such a beam through a wall is glass, a gap, or
    a pose error, and a planner must not drive through it.
    """
    if ray_logodds.ndim == 0:
        return _nav_occupancy(ray_visits, ray_clear, ray_logodds)
    out = np.empty(ray_logodds.shape, np.int8)
    for rows in row_blocks(out.shape):  # per cell: the float64 work arrays stay a few rows
        out[rows] = _nav_occupancy(ray_visits[rows], ray_clear[rows], ray_logodds[rows])
    if out.ndim == 2:
        _unknown_beside_walls(out, ray_visits, ray_hits)
    return out


#: the level (0..100) from which the trinary export calls a cell occupied (``io/outputs.OCCUPIED_THRESH``)
OCCUPIED_LEVEL = 65
#: the highest level the trinary export calls free (p below ``io/outputs.FREE_THRESH`` = 0.196)
FREE_LEVEL = 19
#: a free cell beside a wall hit by at least this share of the beams that reached it is in doubt
#: (:func:`_unknown_beside_walls`; the share below which ``core/markov/surface.py`` calls a hit rare)
HIT_SHARE = 0.02


def _unknown_beside_walls(
    out: NDArray[np.int8], ray_visits: NDArray[np.uint32], ray_hits: NDArray[np.uint32] | None = None
) -> None:
    """Free cells next to an occupied cell (8-neighbourhood) become unknown where the free is in doubt.

    Two kinds (``out`` changed in place):

    - only beams without a return passed the cell: no hit beam saw it free. A beam without a
      return that passes right beside a wall is that wall's edge seen at a slant, a line
      slipping between two diagonal wall cells, or a wall seen a cell off under a pose error;
    - beams ended in the cell with a hit (``ray_hits``) more than rarely, in at least
      ``HIT_SHARE`` of the beams that reached it, yet the beams that passed it outweigh
      that: the wall's surface seen a cell off under a pose error of about a cell, which
      puts the surface in this cell for some scans and in its neighbour for others. A
      stray hit among many beams (a person passing, a spurious reading) is no such doubt.

    Calling either free would open a gap in the wall or shave its surface.
    """
    occupied = out >= OCCUPIED_LEVEL
    if not occupied.any():
        return
    beside = ndimage.binary_dilation(occupied, structure=np.ones((3, 3), bool))
    beside &= (out >= 0) & (out <= FREE_LEVEL)
    ys, xs = np.nonzero(beside)  # the free cells beside walls: the counts are read for these only
    visits = ray_visits[ys, xs]
    doubt = visits == 0
    if ray_hits is not None:
        hits = ray_hits[ys, xs]
        doubt |= (hits > 0) & (hits >= HIT_SHARE * visits.astype(np.float64))
    out[ys[doubt], xs[doubt]] = -1


def _nav_occupancy(
    ray_visits: NDArray[np.uint32], ray_clear: NDArray[np.uint32], ray_logodds: NDArray[np.float32]
) -> NDArray[np.int8]:
    p = 1.0 - 1.0 / (1.0 + np.exp(ray_logodds.astype(np.float64)))
    out = np.floor(100.0 * p + 0.5)
    return np.where(ray_visits > 0, out, np.where(ray_clear > 0, 0, -1)).astype(np.int8)


#: the state layers :func:`shown_occupancy` reads
NAVIGATION_LAYERS = ("ray_visits", "ray_clear", "ray_logodds", "ray_hits")


def shown_occupancy(layers: Mapping[str, NDArray[Any]], data: NDArray[np.int8]) -> NDArray[np.int8]:
    """The occupancy people and planners see (``map.png``, the grey export).

    :func:`nav_occupancy` of the ray layers when ``layers`` has them and a beam reached
    some cell, else the thesis ``data``.
    """
    if "ray_visits" in layers and (layers["ray_visits"].any() or layers["ray_clear"].any()):
        return nav_occupancy(layers["ray_visits"], layers["ray_clear"], layers["ray_logodds"], layers.get("ray_hits"))
    return data


#: cells of ``data`` shown where the navigation layer has no beam, up to this many cells from a cell it has
GAP_CELLS = 2


def fill_beam_gaps(nav: NDArray[np.int8], data: NDArray[np.int8], cells: int = GAP_CELLS) -> NDArray[np.int8]:
    """``nav`` with its unknown cells within ``cells`` of a known one taken from ``data``.

    A ray-traced layer leaves the cells between diverging beams unseen; the thesis map
    (``data``) fills them from its update areas. Farther from every beam (no-return
    fans outside a building, the rooms a sensor never looked into) the cell stays as
    ``nav`` says: unknown. Within ``cells`` of a cell ``nav`` holds occupied only an
    occupied value of ``data`` is taken: the update area calls a wall's cells seen at a
    slant free, the cells :func:`nav_occupancy` leaves unknown beside walls stay unknown
    in the picture as in the export, and no line of free cells is drawn behind a wall
    one unknown cell off it. Both arrays (H, W) int8, 0..100 / -1; ``nav`` is not changed.
    """
    known = nav >= 0
    near = ndimage.binary_dilation(known, structure=np.ones((3, 3), dtype=bool), iterations=cells)
    fill = near & ~known & (data >= 0)
    walls = nav >= OCCUPIED_LEVEL
    if walls.any():
        near_walls = ndimage.binary_dilation(walls, structure=np.ones((3, 3), bool), iterations=cells)
        fill &= (data >= OCCUPIED_LEVEL) | ~near_walls
    out = nav.copy()
    out[fill] = data[fill]
    return out
