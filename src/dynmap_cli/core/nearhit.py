"""Cells seen free only just in front of a hit (docs/markov.md, "Free only just in front of a hit").

Under a pose error of a few centimetres and a fraction of a degree, a wall seen
from a few metres lands a cell or two off from scan to scan. The cells in front of
its face are then hit in some scans and passed by beams that end on the wall a
cell or two behind them in the others: their contrary evidence is the wall seen a
little off, and they would collect changes although nothing there moved.

A door's cells are different: while it is open, beams pass through them into the
room behind and end far beyond; while it is closed they are hit. A walking
person's cells are passed by beams that end at the far walls.

Per beam that ends in a hit, :func:`~dynmap_cli.core.occupancy.trace_rays` counts
every cell it passes that no beam of the scan hit (``ray_passes``), and among
those the passes whose beam ends at most :func:`near_steps` steps beyond the cell
(``ray_near_passes``, :data:`NEAR_M` metres). A cell is *explained by its hit*
when it was passed at least :data:`MIN_PASSES` times and at least
:data:`NEAR_SHARE` of its passes were near ones: a pose error of about a cell
explains what made it free, and it is no rate cell.

Both counts are additive, so merge, ``batch --merge`` and ``--import`` give the
cells of one run.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.grid import row_blocks

#: a pass is near when its beam ends at most this far (m) beyond the cell (at least 2 steps: the cell
#: just before a hit gets no evidence from that beam, core/occupancy.trace_rays)
NEAR_M = 0.2
#: a cell explained by its hit was passed by at least this many hit beams ...
MIN_PASSES = 10
#: ... and at least this share of those passes were near ones
NEAR_SHARE = 0.6
#: the layers the rule reads
NEAR_READS = ("ray_passes", "ray_near_passes")
#: the report's note (``notes``) counting the cells the rule keeps from being dynamic
NEAR_NOTE = (
    "cells not dynamic because they were seen free only just in front of a hit (beams ending within "
    f"{NEAR_M:g} m behind them: a wall seen a cell off by a pose error)"
)


def near_steps(resolution: float) -> int:
    """The steps (cells along a beam's longer axis) of :data:`NEAR_M` at ``resolution``: at least 2."""
    return max(2, round(NEAR_M / resolution))


def explained_by_hit(layers: dict[str, NDArray[Any]]) -> NDArray[np.bool_]:
    """The cells (H, W) explained by their hit (module docstring), ``BLOCK_ROWS`` rows at a time.

    Maps whose statistics have no pass counts (written before them) have no such cells.
    """
    shape = layers["visits"].shape
    out = np.zeros(shape, bool)
    if not all(name in layers for name in NEAR_READS):
        return out
    for rows in row_blocks(shape):
        passes = layers["ray_passes"][rows].astype(np.float64)
        out[rows] = (passes >= MIN_PASSES) & (layers["ray_near_passes"][rows] >= NEAR_SHARE * passes)
    return out
