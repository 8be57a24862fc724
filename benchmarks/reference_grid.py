"""The textbook occupancy grid (Thrun, Burgard & Fox, ch. 9), the reference of ``make realmaps``.

Log-odds per cell, one update per cell and scan (the inverse sensor model):
the end cell of a beam is hit (``L_OCC``), the cells the beam passes before it
are free (``L_FREE``); a cell both hit and passed in one scan counts as hit.
Only beams with a finite range in ``(0, MAX_RANGE)`` are used; log-odds are
clamped to ``±L_CLAMP`` after each update.  Occupied above p = 0.65, free below
p = 0.196 (the nav2 trinary thresholds).  Plain numpy, independent of dynmap's
own kernels: the cells of a beam are those of the line from the sensor's cell
to the end cell, one per step of the longer axis (Bresenham).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

L_OCC = 0.85
L_FREE = -0.4
L_CLAMP = 3.5
P_OCC = 0.65
P_FREE = 0.196
MAX_RANGE = 40.0
RESOLUTION = 0.05


@dataclass
class ReferenceGrid:
    """Log-odds on a grid whose cell (0, 0) has its lower-left corner at (x0, y0), shape (H, W), row 0 = lowest y."""

    x0: float
    y0: float
    logodds: NDArray[np.float64]
    resolution: float = RESOLUTION

    def add_scan(self, ox: float, oy: float, angles: NDArray[np.float64], ranges: NDArray[np.floating]) -> None:
        """One scan from the sensor at (ox, oy) m; ``angles`` world-frame beam directions (rad)."""
        r = np.asarray(ranges, dtype=np.float64)
        ok = np.isfinite(r) & (r > 0) & (r < MAX_RANGE)
        if not ok.any():
            return
        res = self.resolution
        h, w = self.logodds.shape
        sx = math.floor((ox - self.x0) / res)
        sy = math.floor((oy - self.y0) / res)
        ex = np.floor((ox + r[ok] * np.cos(angles[ok]) - self.x0) / res).astype(np.int64)
        ey = np.floor((oy + r[ok] * np.sin(angles[ok]) - self.y0) / res).astype(np.int64)
        n = np.maximum(np.abs(ex - sx), np.abs(ey - sy))
        beam = np.repeat(np.arange(ex.size), n)  # the n cells before each end cell: steps 0 .. n-1
        step = np.arange(beam.size) - np.repeat(np.cumsum(n) - n, n)
        frac = step / np.maximum(n[beam], 1)
        fx = np.floor(sx + frac * (ex[beam] - sx) + 0.5).astype(np.int64)
        fy = np.floor(sy + frac * (ey[beam] - sy) + 0.5).astype(np.int64)
        inside = (ex >= 0) & (ex < w) & (ey >= 0) & (ey < h)
        hit = np.unique(ey[inside] * w + ex[inside])
        inside = (fx >= 0) & (fx < w) & (fy >= 0) & (fy < h)
        free = np.setdiff1d(np.unique(fy[inside] * w + fx[inside]), hit)
        flat = self.logodds.reshape(-1)
        flat[hit] = np.minimum(flat[hit] + L_OCC, L_CLAMP)
        flat[free] = np.maximum(flat[free] + L_FREE, -L_CLAMP)

    def probability(self) -> NDArray[np.float64]:
        """p = 1 - 1 / (1 + exp(l))."""
        return 1.0 - 1.0 / (1.0 + np.exp(self.logodds))

    def trinary(self) -> NDArray[np.int8]:
        """100 occupied, 0 free, -1 unknown (never updated, or between the thresholds)."""
        p = self.probability()
        seen = self.logodds != 0
        return np.where(seen & (p > P_OCC), 100, np.where(seen & (p < P_FREE), 0, -1)).astype(np.int8)


def grid_for(points_x: NDArray[np.float64], points_y: NDArray[np.float64], x0: float, y0: float) -> ReferenceGrid:
    """An empty reference grid on the lattice through (x0, y0) covering the points (m), with a cell to spare."""
    res = RESOLUTION
    ix0 = math.floor((float(points_x.min()) - x0) / res) - 1
    iy0 = math.floor((float(points_y.min()) - y0) / res) - 1
    ix1 = math.floor((float(points_x.max()) - x0) / res) + 2
    iy1 = math.floor((float(points_y.max()) - y0) / res) + 2
    return ReferenceGrid(x0 + ix0 * res, y0 + iy0 * res, np.zeros((iy1 - iy0, ix1 - ix0), np.float64))
