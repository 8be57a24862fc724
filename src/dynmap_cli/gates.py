"""The gates of a map for planning and the nav2 filters: its dynamic areas with their per-cell statistics.

An area's cells are where the map saw change; the cells of a doorway next to its frames
often saw none (the door leaf or the people passing did not reach them).  A gate therefore
covers its area grown over the free (not occupied) cells within a margin
(:data:`GATE_MARGIN_M` by default), so that a path through the doorway cannot slip past the
gate at its edge.  The growth follows free cells only (it does not pass through walls);
the areas grow largest first, and then each gate closes the gap of up to twice the margin
to the obstacles beside it (docs/plan.md, "A gate covers its whole passage").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import ndimage

from dynmap_cli.core.areas import Area, find_areas
from dynmap_cli.core.estimator import DEFAULT_REMOVE_TIME_MS
from dynmap_cli.core.plan import OCCUPIED_THRESH, Gate, gate_from_area
from dynmap_cli.io.mapfile import LoadedMap

#: how far (m) a gate grows over free cells beyond its area's cells by default
GATE_MARGIN_M = 0.25


def map_gates(
    m: LoadedMap, *, margin: float = GATE_MARGIN_M, data: np.ndarray[Any, Any] | None = None
) -> tuple[list[Gate], np.ndarray[Any, np.dtype[np.int32]], list[Area]]:
    """The gates of a map (one per dynamic area), the gate label image and the areas.

    ``margin``: metres each gate grows over the cells that are not occupied in ``data``
    (occupancy 0..100, -1 unknown; by default the map's), see :func:`grow`.  The gates'
    rates are the area's posterior (:mod:`dynmap_cli.core.area_posterior`: the counts of its
    median cell), the same the report and ``dynmap areas`` show.
    """
    layers = m.layers()
    remove = int(m.meta.get("dynamic_remove_time", DEFAULT_REMOVE_TIME_MS))
    areas, labels = find_areas(layers, m.geometry, m.made_by, remove, event_log=m.events)
    gates = []
    for a in areas:
        p = a.posterior
        if p is not None:
            gates.append(gate_from_area(a, (p["n_entry"], p["t_free_s"], p["n_exit"], p["t_occ_s"])))
        else:
            gates.append(gate_from_area(a))
    if data is None:
        data = m.output["data"] if m.output is not None else m.data
    return gates, grow_gates(labels, data, margin, m.geometry.resolution), areas


def grow_gates(
    labels: np.ndarray[Any, np.dtype[np.int32]], data: np.ndarray[Any, Any], margin: float, resolution: float
) -> np.ndarray[Any, np.dtype[np.int32]]:
    """``labels`` grown by ``margin`` metres over the cells not occupied in ``data``, holes filled."""
    cells = math.ceil(margin / resolution - 1e-9) if margin > 0 else 0
    blocked = (data >= 0) & (data.astype(np.float64) > OCCUPIED_THRESH * 100)
    return fill_holes(grow(labels, ~blocked, cells))


def grow(
    labels: np.ndarray[Any, np.dtype[np.int32]], free: np.ndarray[Any, np.dtype[np.bool_]], cells: int
) -> np.ndarray[Any, np.dtype[np.int32]]:
    """``labels`` grown by up to ``cells`` cells (Euclidean) over ``free`` cells, reached through free cells only.

    Areas grow in the order of their ids (the largest first, :func:`dynmap_cli.core.areas.find_areas`),
    each into the cells no area holds yet: a door's own area takes its doorway before a
    one-cell speck beside it does.
    """
    out = labels.copy()
    if cells <= 0 or not labels.any():
        return out
    h, w = labels.shape
    r = np.hypot(*np.mgrid[-cells : cells + 1, -cells : cells + 1]) <= cells + 1e-9
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        rows = slice(max(sl[0].start - cells, 0), min(sl[0].stop + cells, h))
        cols = slice(max(sl[1].start - cells, 0), min(sl[1].stop + cells, w))
        block = out[rows, cols]
        own = block == k
        near = ndimage.binary_dilation(own, structure=r)
        room = free[rows, cols] & (block == 0) & near
        reach = ndimage.binary_dilation(own, structure=np.ones((3, 3), bool), iterations=cells, mask=room | own)
        block[reach & (block == 0)] = k
    return _bridge(out, labels, free, 2 * cells)


def _bridge(
    out: np.ndarray[Any, np.dtype[np.int32]],
    labels: np.ndarray[Any, np.dtype[np.int32]],
    free: np.ndarray[Any, np.dtype[np.bool_]],
    gap: int,
) -> np.ndarray[Any, np.dtype[np.int32]]:
    """Close the gaps of up to ``gap`` cells between each gate and the obstacles beside it.

    A free cell joins gate k when it lies between k and an obstacle (not a dynamic cell): its
    distance to k plus its distance to the obstacle is at most ``gap``, and it is reached from k
    through free cells.  A doorway wider than the area plus twice the margin is closed too.
    """
    h, w = out.shape
    wall = ~free & (labels == 0)
    for k, sl in enumerate(ndimage.find_objects(out), start=1):
        if sl is None:
            continue
        rows = slice(max(sl[0].start - gap - 1, 0), min(sl[0].stop + gap + 1, h))
        cols = slice(max(sl[1].start - gap - 1, 0), min(sl[1].stop + gap + 1, w))
        block = out[rows, cols]
        own = block == k
        obstacle = wall[rows, cols]
        if not obstacle.any():
            continue
        d_gate = ndimage.distance_transform_edt(~own)
        d_wall = ndimage.distance_transform_edt(~obstacle)
        room = free[rows, cols] & (block == 0) & (d_gate + d_wall <= gap + 1e-9)
        reach = ndimage.binary_dilation(own, structure=np.ones((3, 3), bool), iterations=gap, mask=room | own)
        block[reach & (block == 0)] = k
    return out


def fill_holes(labels: np.ndarray[Any, np.dtype[np.int32]]) -> np.ndarray[Any, np.dtype[np.int32]]:
    """The area labels with the holes of each area filled (cells of no area inside it join it).

    A path through an area with holes would leave and re-enter it and pay its gate
    again; one crossing of an area is one payment.
    """
    out = labels.copy()
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        inside = ndimage.binary_fill_holes(labels[sl] == k)
        block = out[sl]
        block[inside & (block == 0)] = k
    return out
