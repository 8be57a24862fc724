"""Grid geometry: the one place where world and grid coordinates meet.

A grid has width W, height H, resolution r (m per cell) and an origin (x0, y0):
the lower-left corner of cell (0, 0) in the fixed frame, as in
``nav_msgs/OccupancyGrid``.  Per-cell arrays have shape (H, W), index
``[iy, ix]``, row 0 = lowest y; flattened, ``i = iy * W + ix``.  The grid yaw is
always 0 here (maps with a rotated origin are rotated into this frame on import).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.errors import DynmapError

#: how far beyond a scan's reach a growing grid is padded (cells are allocated in blocks)
GROW_BLOCK = 64


@dataclass(frozen=True)
class GridGeometry:
    """Size and placement of a grid."""

    resolution: float
    x0: float
    y0: float
    width: int
    height: int

    @property
    def cells(self) -> int:
        """W * H."""
        return self.width * self.height

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of every per-cell array."""
        return (self.height, self.width)

    @property
    def x1(self) -> float:
        """Right edge in metres."""
        return self.x0 + self.width * self.resolution

    @property
    def y1(self) -> float:
        """Top edge in metres."""
        return self.y0 + self.height * self.resolution

    def world_to_cell(
        self, x: NDArray[np.float64] | float, y: NDArray[np.float64] | float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Cell indices (ix, iy) containing world points (may lie outside the grid)."""
        ix = np.floor((np.asarray(x, dtype=np.float64) - self.x0) / self.resolution).astype(np.int64)
        iy = np.floor((np.asarray(y, dtype=np.float64) - self.y0) / self.resolution).astype(np.int64)
        return ix, iy

    def cell_center(
        self, ix: NDArray[np.int64] | int, iy: NDArray[np.int64] | int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World coordinates of cell centres."""
        x = self.x0 + (np.asarray(ix, dtype=np.float64) + 0.5) * self.resolution
        y = self.y0 + (np.asarray(iy, dtype=np.float64) + 0.5) * self.resolution
        return x, y

    def contains(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        """Whether the box lies inside the grid (to within 1e-9 m)."""
        eps = 1e-9
        return x0 >= self.x0 - eps and y0 >= self.y0 - eps and x1 <= self.x1 + eps and y1 <= self.y1 + eps

    @staticmethod
    def around(
        resolution: float,
        x0: float,
        y0: float,
        x1: float,
        y1: float,
        *,
        max_cells: int,
        memory: tuple[int, int] | None = None,
    ) -> GridGeometry:
        """The smallest block-aligned grid (origin on a multiple of the resolution) covering the box."""
        block = GROW_BLOCK * resolution
        gx0 = math.floor(x0 / block) * block
        gy0 = math.floor(y0 / block) * block
        w = max(1, math.ceil((x1 - gx0) / block)) * GROW_BLOCK
        h = max(1, math.ceil((y1 - gy0) / block)) * GROW_BLOCK
        geo = GridGeometry(resolution, round(gx0, 9), round(gy0, 9), w, h)
        geo.check(max_cells, memory)
        return geo

    def union(
        self, x0: float, y0: float, x1: float, y1: float, *, max_cells: int, memory: tuple[int, int] | None = None
    ) -> tuple[GridGeometry, int, int]:
        """A grid covering this one and the box, and the (ix, iy) offset of this grid's cell (0, 0) in it.

        Growth is in whole blocks of cells, so existing cells keep their positions exactly.
        """
        block = GROW_BLOCK * self.resolution
        add_left = max(0, math.ceil((self.x0 - x0) / block)) * GROW_BLOCK
        add_down = max(0, math.ceil((self.y0 - y0) / block)) * GROW_BLOCK
        add_right = max(0, math.ceil((x1 - self.x1) / block)) * GROW_BLOCK
        add_up = max(0, math.ceil((y1 - self.y1) / block)) * GROW_BLOCK
        geo = GridGeometry(
            self.resolution,
            self.x0 - add_left * self.resolution,
            self.y0 - add_down * self.resolution,
            self.width + add_left + add_right,
            self.height + add_down + add_up,
        )
        geo.check(max_cells, memory)
        return geo, add_left, add_down

    def check(self, max_cells: int, memory: tuple[int, int] | None = None) -> None:
        """Refuse a grid larger than ``max_cells``, or costing more than ``memory`` = (MB, bytes per cell) at peak.

        Raises:
            DynmapError: the grid would be too large (a bad pose, or a map much larger than expected).
        """
        where = (
            f"the map would need {_count(self.width)} x {_count(self.height)} = {_count(self.cells)} cells at "
            f"{self.resolution:g} m (x {_metres(self.x0)}..{_metres(self.x1)} m, "
            f"y {_metres(self.y0)}..{_metres(self.y1)} m)"
        )
        hint = "check the poses, or set --extent, --max-urange"
        if self.cells > max_cells:
            raise DynmapError(f"{where}, more than --max-cells {_count(max_cells)}; {hint} or --max-cells")
        if memory is not None and self.cells * memory[1] > memory[0] << 20:
            need = self.cells * memory[1] / (1 << 20)
            raise DynmapError(
                f"{where}, about {_count(math.ceil(need))} MB at peak ({memory[1]} bytes per cell), "
                f"more than the memory budget of {memory[0]:,} MB (--max-memory, at most ulimit -v); "
                f"{hint} or --max-memory"
            )


def _count(n: int) -> str:
    """A cell count for a message: with thousands separators, or rounded when absurdly large."""
    return f"{n:,}" if n < 10**15 else f"about 10^{len(str(n)) - 1}"


def _metres(v: float) -> str:
    """A coordinate for a message: one decimal, or three digits when absurdly large."""
    return f"{v:.1f}" if abs(v) < 1e9 else f"{v:.3g}"


#: rows of a grid that whole-grid, per-cell arithmetic handles at a time (its float64 work arrays stay small)
BLOCK_ROWS = 256


def row_blocks(shape: tuple[int, ...], rows: int | None = None) -> Iterator[slice]:
    """Slices of ``rows`` rows (default ``BLOCK_ROWS``) of the first axis covering an array of ``shape``, in order."""
    step = BLOCK_ROWS if rows is None else rows
    n = shape[0] if shape else 0
    for r0 in range(0, n, step):
        yield slice(r0, r0 + step)


def embed(array: NDArray[Any], geo: GridGeometry, dx: int, dy: int, fill: float) -> NDArray[Any]:
    """``array`` (H, W) placed at offset (dx, dy) in a new array of ``geo.shape`` filled with ``fill``."""
    out = np.full(geo.shape, fill, dtype=array.dtype)
    h, w = array.shape
    out[dy : dy + h, dx : dx + w] = array
    return out


def place(arr: NDArray[Any], src: GridGeometry, dst: GridGeometry, fill: float) -> NDArray[Any]:
    """``arr`` of grid ``src`` placed into the (larger, aligned) grid ``dst``, ``fill`` elsewhere."""
    dx = round((src.x0 - dst.x0) / dst.resolution)
    dy = round((src.y0 - dst.y0) / dst.resolution)
    return embed(arr, dst, dx, dy, fill)


def resample_onto(
    arr: NDArray[Any], src: GridGeometry, dst: GridGeometry, fill: float, *, clip: bool = False
) -> NDArray[Any]:
    """Nearest-neighbour values of ``arr`` (grid ``src``) at the cell centres of ``dst``.

    Cell centres of ``dst`` outside ``src`` get ``fill``, or with ``clip`` the value of the
    nearest edge cell (a grid resampled over its own extent, whose last centre can fall just
    beyond it).
    """
    ix = np.floor(((dst.x0 - src.x0) + (np.arange(dst.width) + 0.5) * dst.resolution) / src.resolution)
    iy = np.floor(((dst.y0 - src.y0) + (np.arange(dst.height) + 0.5) * dst.resolution) / src.resolution)
    ix, iy = ix.astype(np.int64), iy.astype(np.int64)
    if clip:
        return np.asarray(arr[np.ix_(np.clip(iy, 0, src.height - 1), np.clip(ix, 0, src.width - 1))])
    okx = (ix >= 0) & (ix < src.width)
    oky = (iy >= 0) & (iy < src.height)
    out = np.full(dst.shape, fill, dtype=arr.dtype)
    out[np.ix_(np.flatnonzero(oky), np.flatnonzero(okx))] = arr[np.ix_(iy[oky], ix[okx])]
    return out


def resample_nearest(arr: NDArray[Any], src: GridGeometry, dst_res: float) -> tuple[NDArray[Any], GridGeometry]:
    """Nearest-neighbour resampling of a layer to another resolution over the same extent.

    Returns the layer and its new geometry (same origin, ``round(extent / dst_res)`` cells a side).
    """
    w = max(1, round(src.width * src.resolution / dst_res))
    h = max(1, round(src.height * src.resolution / dst_res))
    geo = GridGeometry(dst_res, src.x0, src.y0, w, h)
    return resample_onto(arr, src, geo, 0, clip=True), geo


def labelled_median(values: Any, labels: NDArray[Any], index: Any) -> Any:
    """``scipy.ndimage.median(values, labels, index)``, sorting only the cells that carry one of the labels.

    The median of each label is over the same cells, so it is the same; ndimage sorts the whole
    grid per call, which on a large grid with small areas is nearly all of the time. A label
    without a cell has no median: NaN (ndimage returns some cell's value there). Integer labels
    and positive ``index`` only; anything else goes to ndimage as it is.
    """
    idx = np.asarray(index)
    lab = np.asarray(labels)
    vals = np.asarray(values)
    if not (idx.size and lab.shape == vals.shape and np.issubdtype(lab.dtype, np.integer) and idx.min() > 0):
        return ndimage.median(values, labels, index)
    keep = lab > 0
    kept = lab[keep]
    flat = idx.reshape(-1)
    present = np.isin(flat, kept)
    out = np.full(flat.shape, np.nan)
    if present.any():
        out[present] = np.asarray(ndimage.median(vals[keep], kept, flat[present]), np.float64).reshape(-1)
    return out.reshape(idx.shape) if idx.ndim else np.float64(out[0])
