"""Static surfaces and the cells beside them (docs/markov.md, "A surface seen beside itself").

A wall is hit in nearly every scan that sees it. The cell in front of its face
is not, but now and then it is: a beam that meets the wall at a slant ends a
little short (range noise), or the segment between two neighbouring hits cuts
through it, and seen again after a gap from elsewhere it is confirmed occupied
where it was free before. Each such cell collects changed observation pairs and
watched flips and would become a strip of "dynamic" cells along every wall that
the robot passes more than once, although nothing there moved.

A *static surface* cell is one that

- was seen by at least :data:`MIN_SCANS` scans and hit in at least :data:`SHARE` of them,
- was seen changing fewer than ``min_events`` times while watched (``n_entry + n_exit``),
- changed fewer than ``min_events`` times watched and across gaps together (plus the changed
  observation pairs), or in at most :data:`NOISE_PAIR_SHARE` of its pairs across gaps: a
  wall under a localiser's pose errors shows a changed pair now and then, a door that is
  closed most of the time and changes while nobody watches far more often,
- and whose observation pairs across gaps changed in at most :data:`PAIR_SHARE` of them.

A static surface is no rate cell (its few changes are pose noise), and a cell within
:func:`reach_cells` of a static surface that is not one itself is *beside* it: its
changes are that surface seen a cell off, and it is no rate cell either. A door
leaf is hit only while the door is closed and changes, so its cells are no static
surface; only the leaf's end cells next to the frame lie beside one.

A wall's end, which its cell half covers, is hit in fewer of its scans: a cell that
is a static surface but for being hit in only :data:`EDGE_SHARE` of its scans is a
surface's *edge*, and a cell within reach of one that was hit in at most
:data:`RARE_SHARE` of its own scans lies beside it as well (a door leaf's end cell
next to its frame is hit whenever the door is closed, and keeps its changes).

The rule reads only additive statistics (hits, visits, the counted changes and the
pair counts), so a merged or resumed map has the cells of one run.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.core.grid import row_blocks
from dynmap_cli.core.markov.pairs import changed_pairs, total_pairs
from dynmap_cli.core.state import PAIR_COUNTS

#: a static surface was seen by at least this many scans ...
MIN_SCANS = 10
#: ... hit in at least this share of them ...
SHARE = 0.8
#: ... and at most this share of its observation pairs across gaps changed
PAIR_SHARE = 0.1
#: ... or, changed in at least ``min_events`` of them, in at most this share: a wall watched for an hour
#: under a localiser's pose errors shows a changed pair now and then (2 of 150 in ``drive-noise-3600s``), a
#: door closed most of the time that changes while nobody watches far more often (docs/markov.md)
NOISE_PAIR_SHARE = 0.02
#: a surface's edge (a wall's end, half of its cell covered) is hit in at least this share of its scans ...
EDGE_SHARE = 0.5
#: ... and the cells beside it that it explains were hit in at most this share of theirs
RARE_SHARE = 0.02
#: how far beside a surface a cell's changes are the surface seen a cell off (m; at least one cell)
REACH_M = 0.05
#: the report's note (``notes``) counting the cells the rule keeps from being dynamic
BESIDE_NOTE = (
    "cells not dynamic because they are a static surface or lie beside one (that surface seen a cell off: "
    "a wall, or the end of a door leaf next to a leaf cell hit nearly always)"
)
#: the layers the rule reads
SURFACE_READS = ("visits", "hits", "n_entry", "n_exit", *PAIR_COUNTS)


def reach_cells(resolution: float) -> int:
    """The radius (cells) of the disc around a static surface whose cells lie beside it: at least 1."""
    return max(1, int(REACH_M / resolution + 1e-9))


def _disc(radius: int) -> NDArray[np.bool_]:
    d = np.arange(-radius, radius + 1)
    return np.asarray(d[:, None] ** 2 + d[None, :] ** 2 <= radius * radius + radius)


def static_surface(layers: dict[str, NDArray[Any]], min_events: int = 2, share: float = SHARE) -> NDArray[np.bool_]:
    """The static surface cells (H, W) of the module docstring, ``BLOCK_ROWS`` rows at a time.

    ``share``: the least share of its scans a surface cell was hit in (:data:`EDGE_SHARE` for the edges).
    """
    shape = layers["visits"].shape
    out = np.zeros(shape, bool)
    have_pairs = PAIR_COUNTS[0] in layers
    for rows in row_blocks(shape):
        visits = layers["visits"][rows].astype(np.float64)
        ok = (visits >= MIN_SCANS) & (layers["hits"][rows] >= share * visits)
        changes = layers["n_entry"][rows].astype(np.float64) + layers["n_exit"][rows]
        ok &= changes < min_events
        if have_pairs and ok.any():
            block = {name: layers[name][rows] for name in PAIR_COUNTS}
            changed = changed_pairs(block)
            pairs = total_pairs(block)
            few = (changes + changed < min_events) | (changed <= NOISE_PAIR_SHARE * pairs)
            ok &= (changed <= PAIR_SHARE * pairs) & few
        out[rows] = ok
    return out


def beside_static_surface(layers: dict[str, NDArray[Any]], resolution: float, min_events: int = 2) -> NDArray[np.bool_]:
    """The static surfaces and the cells (H, W) within :func:`reach_cells` of one: none is a rate cell.

    Also the cells within reach of a surface's edge (hit in at least :data:`EDGE_SHARE` of its scans) that
    were hit in at most :data:`RARE_SHARE` of theirs: a wall's end, whose cell the wall half covers, seen a
    cell off now and then (a door leaf's end cell next to the frame is hit whenever the door is closed).
    """
    disc = _disc(reach_cells(resolution))
    static = static_surface(layers, min_events)
    near = ndimage.binary_dilation(static, structure=disc) if static.any() else np.zeros(static.shape, bool)
    edge = static_surface(layers, min_events, EDGE_SHARE)
    if edge.any():
        rare = np.empty(edge.shape, bool)
        for rows in row_blocks(edge.shape):
            visits = layers["visits"][rows].astype(np.float64)
            rare[rows] = layers["hits"][rows] <= RARE_SHARE * visits
        near |= ndimage.binary_dilation(edge, structure=disc) & rare & ~edge
    return np.asarray(near | static)
