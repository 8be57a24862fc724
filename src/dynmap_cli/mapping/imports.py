"""Inputs that enter a run besides the log: an imported map (thesis §5.5.3) and OccupancyGrid messages.

Both are brought onto the run's grid here, once: :func:`state_from_import` (resampled with
:func:`~dynmap_cli.core.grid.resample_nearest` when asked) and :func:`regrid`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.grid import GridGeometry, resample_nearest
from dynmap_cli.core.state import MapState
from dynmap_cli.errors import MapFileError
from dynmap_cli.io.mapfile import LoadedMap
from dynmap_cli.records import Grid


def state_from_import(loaded: LoadedMap, resolution: float | None, *, resample: bool) -> MapState:
    """The starting state of a run that imports a map (thesis §5.5.3)."""
    if loaded.state is not None:
        state = loaded.state
    else:
        state = MapState.empty(loaded.geometry)
        state.layers["data"] = loaded.data.copy()
        state.layers["dynamic"] = loaded.dynamic.copy()
        if loaded.dynamic_trend is not None:
            state.layers["dynamic_trend"] = loaded.dynamic_trend.copy()
        if loaded.dynamic_time is not None:
            state.layers["dynamic_time"] = loaded.dynamic_time.copy()
    if abs(loaded.origin_yaw) > 1e-9:
        raise MapFileError(
            f"{loaded.path}: maps with a rotated origin (yaw {loaded.origin_yaw}) cannot be imported; "
            "rotate the map or give its pose with --initial-pose"
        )
    if resolution is not None and not math.isclose(resolution, state.geometry.resolution, rel_tol=1e-9):
        if not resample:
            raise MapFileError(
                f"{loaded.path}: resolution {state.geometry.resolution} differs from --resolution {resolution}; "
                "use --resample to resample the imported map (nearest neighbour)"
            )
        src = state.geometry
        layers = {}
        geo = src
        for name, arr in state.layers.items():
            layers[name], geo = resample_nearest(arr, src, resolution)
        fresh = MapState(geo, layers, merges=state.merges, time_profile=state.time_profile, timezone=state.timezone)
        fresh.layers["visits"][:] = 0
        fresh.layers["hits"][:] = 0
        fresh.layers["laser_prev"][:] = -1
        state = fresh
    return state


def regrid(grid: Grid, geo: GridGeometry) -> NDArray[np.int8]:
    """An OccupancyGrid message on this grid's cells (nearest cell centre), -1 outside it."""
    out = np.full(geo.shape, -1, np.int8)
    c, s = math.cos(grid.origin.yaw), math.sin(grid.origin.yaw)
    wx, wy = _corners(grid)
    ix0 = max(0, math.floor((wx.min() - geo.x0) / geo.resolution))
    ix1 = min(geo.width, math.ceil((wx.max() - geo.x0) / geo.resolution))
    iy0 = max(0, math.floor((wy.min() - geo.y0) / geo.resolution))
    iy1 = min(geo.height, math.ceil((wy.max() - geo.y0) / geo.resolution))
    if ix1 <= ix0 or iy1 <= iy0:
        return out
    xs = geo.x0 + (np.arange(ix0, ix1) + 0.5) * geo.resolution - grid.origin.x
    ys = geo.y0 + (np.arange(iy0, iy1) + 0.5) * geo.resolution - grid.origin.y
    gx, gy = np.meshgrid(xs, ys)
    u = (c * gx + s * gy) / grid.resolution
    v = (-s * gx + c * gy) / grid.resolution
    iu = np.floor(u).astype(np.int64)
    iv = np.floor(v).astype(np.int64)
    inside = (iu >= 0) & (iu < grid.width) & (iv >= 0) & (iv < grid.height)
    data = grid.data.reshape(grid.height, grid.width)
    window = np.full(iu.shape, -1, np.int8)
    window[inside] = data[iv[inside], iu[inside]]
    window[(window < -1) | (window > 100)] = -1
    out[iy0:iy1, ix0:ix1] = window
    return out


def grid_problem(grid: Grid) -> str | None:
    """Why an OccupancyGrid message cannot be used (the report's reason), or None."""
    if grid.data.size != grid.width * grid.height:
        return "data length differs from width x height"
    if not grid.resolution > 0:
        return "resolution not positive"
    if not all(map(math.isfinite, (grid.resolution, grid.origin.x, grid.origin.y, grid.origin.yaw))):
        return "origin or resolution not finite"
    return None


def _corners(grid: Grid) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The world x and y of the four corners of an OccupancyGrid message (its origin may be rotated)."""
    c, s = math.cos(grid.origin.yaw), math.sin(grid.origin.yaw)
    u = np.array([0.0, grid.width, 0.0, grid.width]) * grid.resolution
    v = np.array([0.0, 0.0, grid.height, grid.height]) * grid.resolution
    return grid.origin.x + c * u - s * v, grid.origin.y + s * u + c * v


def grid_bounds(grid: Grid) -> tuple[float, float, float, float]:
    """The box (x0, y0, x1, y1) in the fixed frame an OccupancyGrid message covers."""
    wx, wy = _corners(grid)
    return float(wx.min()), float(wy.min()), float(wx.max()), float(wy.max())


__all__ = ["grid_bounds", "grid_problem", "regrid", "state_from_import"]
