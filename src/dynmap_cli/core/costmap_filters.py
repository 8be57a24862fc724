"""nav2 costmap filter masks from a map's gates (docs/plan.md, "nav2 costmap filters").

- Speed mask: each dynamic area, grown by :data:`SPEED_MARGIN_M`, limits the speed to
  ``round(100 / (1 + π))`` percent of the maximum, the inverse of the slow-down
  ``dynmap plan`` assumes with its default ``--slowdown 1`` (π = P(blocked) of the area:
  50 % for an area always blocked, 99 % for one blocked 1 % of the time).  The mask
  value is ``100 - percent`` (the nav2 speed filter with ``type: 1``, ``base: 100``,
  ``multiplier: -1`` turns it back into the percentage; 0 is "no limit").  Where grown
  areas overlap the slower limit holds.
- Keepout mask: the cells of areas blocked most of the time (π at least
  :data:`KEEPOUT_OCCUPANCY`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.core.plan import Gate

SPEED_MARGIN_M = 0.25
KEEPOUT_OCCUPANCY = 0.5


def speed_percent(occupancy: float) -> int:
    """The speed limit (percent of the maximum) in an area blocked with probability ``occupancy``."""
    pi = min(max(occupancy, 0.0), 1.0) if math.isfinite(occupancy) else 1.0
    return round(100.0 / (1.0 + pi))


def filter_masks(
    labels: NDArray[np.int32], gates: Sequence[Gate], resolution: float
) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """The speed mask values (0 = no limit, else 100 - percent) and the keepout cells.

    ``labels``: area id per cell (0 none), shape (H, W), row 0 = lowest y; both outputs have its shape.
    """
    speed = np.zeros(labels.shape, np.uint8)
    keepout = np.zeros(labels.shape, bool)
    r = math.ceil(SPEED_MARGIN_M / resolution - 1e-9)
    disk = np.hypot(*np.mgrid[-r : r + 1, -r : r + 1]) <= r + 1e-9
    for g in gates:
        cells = labels == g.id
        if not cells.any():
            continue
        pi = g.rates.occupancy
        value = 100 - speed_percent(pi)
        grown = ndimage.binary_dilation(cells, structure=disk) if r > 0 else cells
        speed[grown] = np.maximum(speed[grown], value)
        if pi >= KEEPOUT_OCCUPANCY:
            keepout |= cells
    return speed, keepout
