"""A room seen at slant angles by a moving robot has closed walls in the nav2 export."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.mapper import Mapper, MapperParams
from dynmap_cli.core.markov import MarkovEstimator, MarkovParams
from dynmap_cli.core.occupancy import nav_occupancy
from dynmap_cli.io.outputs import write_grey_map

RES = 0.05
YAW = math.radians(23.0)  # the room is turned: every wall is seen at a slant


def _room() -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    c, s = math.cos(YAW), math.sin(YAW)
    corners = [(-4.0, -3.0), (4.0, -3.0), (4.0, 3.0), (-4.0, 3.0)]
    pts = [np.array([c * x - s * y, s * x + c * y]) for x, y in corners]
    return [(pts[i], pts[(i + 1) % 4]) for i in range(4)]


def _cast(origin: NDArray[np.float64], angles: NDArray[np.float64], walls: list[Any]) -> NDArray[np.float32]:
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    best = np.full(angles.size, np.inf)
    for a, b in walls:
        e = b - a
        den = d[:, 0] * (-e[1]) - d[:, 1] * (-e[0])
        rel = a - origin
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (rel[0] * (-e[1]) - rel[1] * (-e[0])) / den
            u = (d[:, 0] * rel[1] - d[:, 1] * rel[0]) / den
        ok = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
        best = np.where(ok & (t < best), t, best)
    return best.astype(np.float32)


def _wall_cells(geo: GridGeometry, walls: list[Any], within: float) -> set[tuple[int, int]]:
    """Cells whose centre lies within ``within`` m of a wall (RES / 2: the wall runs through the cell's middle)."""
    cells = set()
    for a, b in walls:
        e = (b - a) / np.linalg.norm(b - a)
        for f in np.linspace(0.0, 1.0, int(np.linalg.norm(b - a) / RES * 10) + 2):
            x, y = a + f * (b - a)
            ix, iy = geo.world_to_cell(x, y)
            cx, cy = geo.cell_center(ix, iy)
            if abs((cx - a[0]) * e[1] - (cy - a[1]) * e[0]) <= within:
                cells.add((int(iy), int(ix)))
    return cells


def test_slanted_room_has_closed_walls_in_the_nav2_export(tmp_path: Path) -> None:
    walls = _room()
    rng = np.random.default_rng(3)
    mapper = Mapper(MapperParams(resolution=RES), MarkovEstimator(MarkovParams()))
    beams = np.linspace(-math.pi / 2, math.pi / 2, 181)
    for i in range(120):  # a loop around the room's middle, turning as it goes
        phi = 2 * math.pi * i / 120
        pos = np.array([1.8 * math.cos(phi), 1.2 * math.sin(phi)])
        heading = phi + math.pi / 2 + 0.3 * math.sin(3 * phi)
        angles = heading + beams
        ranges = _cast(pos, angles, walls) + rng.normal(0, 0.01, beams.size).astype(np.float32)
        mapper.add_scan(i * 100_000_000, (float(pos[0]), float(pos[1])), angles, ranges, 0.05, 8.0)
    state = mapper.result()
    geo = state.geometry
    nav = nav_occupancy(state.layers["ray_visits"], state.layers["ray_clear"], state.layers["ray_logodds"])
    write_grey_map(tmp_path, geo, nav, {}, mode="trinary", extra={})
    with Image.open(tmp_path / "map.pgm") as img:
        px = np.asarray(img)[::-1]  # row 0 = lowest y
    cells = _wall_cells(geo, walls, RES / 2)
    values = np.array([px[c] for c in cells])
    seen = values != 205
    assert seen.mean() > 0.95
    assert not (values == 254).any(), f"{int((values == 254).sum())} wall cells are free in the export"
    # every cell the wall touches has an occupied cell within one cell: the wall is a closed line
    occ = px == 0
    near = [occ[max(iy - 1, 0) : iy + 2, max(ix - 1, 0) : ix + 2].any() for iy, ix in _wall_cells(geo, walls, RES)]
    assert all(near)
    # the thesis' counting map (update-area polygon) does call wall cells free: the reason for the layer
    data = mapper.slam_map(state)
    assert any(0 <= data[c] <= 19 for c in cells)
