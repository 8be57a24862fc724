"""The textbook occupancy grid (Thrun, Burgard & Fox, ch. 9), the reference of ``make realmaps``.

Log-odds per cell, one update per cell and scan (the inverse sensor model):
the end cell of a beam is hit (``L_OCC``), the cells the beam passes before it
are free (``L_FREE``); a cell both hit and passed in one scan counts as hit.
Only beams with a finite range in ``(0, MAX_RANGE)`` are used, and no beam at
the sensor's maximum: a reading at the log's no-return cap (:func:`no_return_cap`)
saw nothing, and the textbook model takes max-range readings as no hit
(Thrun et al., *Probabilistic Robotics*, 6.3 and 9.2).  Log-odds are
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
#: readings this close below a log's maximum are the same no-return value (loggers jitter it by about 0.1 m)
CAP_JITTER = 0.2
#: ... a cap is a spike: this many times the readings of the median CAP_JITTER bin of the 3 m below it
CAP_SPIKE = 20.0
#: ... and at least this share of all readings
CAP_MIN_SHARE = 0.002


def no_return_cap(ranges: NDArray[np.floating]) -> float | None:
    """The range from which a log's readings are its no-return value, or None when it has none.

    The no-return value is the log's largest reading, written again and again: at
    least ``CAP_MIN_SHARE`` of the finite positive readings (and 10) lie within
    ``CAP_JITTER`` below the maximum, ``CAP_SPIKE`` times as many as in the
    median ``CAP_JITTER`` bin of the 3 m below that (the median, so that a second
    no-return value just below does not hide the first).  A log may have more
    than one such value (81.91 and 81.83 m, 51.25 and 50 m): the search repeats
    below each found, and the lowest is returned.
    """
    r = np.asarray(ranges, dtype=np.float64)
    r = r[np.isfinite(r) & (r > 0)]
    total = r.size
    found = None
    for _ in range(3):
        if r.size == 0:
            break
        lo = float(r.max()) - CAP_JITTER
        at = int(np.count_nonzero(r >= lo))
        bins = np.histogram(r, bins=15, range=(lo - 3.0, lo))[0]
        below = float(np.median(bins))
        if at < max(10, CAP_MIN_SHARE * total) or at < CAP_SPIKE * (below + 1.0):
            break
        found = lo
        r = r[r < lo]
    return found


@dataclass
class ReferenceGrid:
    """Log-odds on a grid whose cell (0, 0) has its lower-left corner at (x0, y0), shape (H, W), row 0 = lowest y."""

    x0: float
    y0: float
    logodds: NDArray[np.float64]
    resolution: float = RESOLUTION
    #: readings at or above this are no-return (the log's cap, :func:`no_return_cap`) and are not used
    cap: float | None = None

    def add_scan(self, ox: float, oy: float, angles: NDArray[np.float64], ranges: NDArray[np.floating]) -> None:
        """One scan from the sensor at (ox, oy) m; ``angles`` world-frame beam directions (rad)."""
        r = np.asarray(ranges, dtype=np.float64)
        ok = np.isfinite(r) & (r > 0) & (r < MAX_RANGE)
        if self.cap is not None:
            ok &= r < self.cap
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


def grid_for(
    points_x: NDArray[np.float64], points_y: NDArray[np.float64], x0: float, y0: float, cap: float | None = None
) -> ReferenceGrid:
    """An empty reference grid on the lattice through (x0, y0) covering the points (m), with a cell to spare."""
    res = RESOLUTION
    ix0 = math.floor((float(points_x.min()) - x0) / res) - 1
    iy0 = math.floor((float(points_y.min()) - y0) / res) - 1
    ix1 = math.floor((float(points_x.max()) - x0) / res) + 2
    iy1 = math.floor((float(points_y.max()) - y0) / res) + 2
    return ReferenceGrid(x0 + ix0 * res, y0 + iy0 * res, np.zeros((iy1 - iy0, ix1 - ix0), np.float64), cap=cap)
