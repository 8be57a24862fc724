"""Grid geometry: world <-> grid, growth, the size guard."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dynmap_cli.core.grid import GROW_BLOCK, GridGeometry, embed
from dynmap_cli.errors import DynmapError

coords = st.floats(min_value=-500, max_value=500, allow_nan=False)


@given(x=coords, y=coords, res=st.sampled_from([0.01, 0.02, 0.05, 0.1, 0.25]))
def test_world_grid_round_trip_within_half_a_cell(x: float, y: float, res: float) -> None:
    geo = GridGeometry(res, -512.0, -512.0, 10, 10)
    ix, iy = geo.world_to_cell(x, y)
    cx, cy = geo.cell_center(ix, iy)
    assert abs(float(cx) - x) <= res / 2 + 1e-9
    assert abs(float(cy) - y) <= res / 2 + 1e-9


@given(x0=coords, y0=coords, w=st.floats(0, 30), h=st.floats(0, 30))
def test_around_covers_the_box(x0: float, y0: float, w: float, h: float) -> None:
    geo = GridGeometry.around(0.05, x0, y0, x0 + w, y0 + h, max_cells=10**9)
    assert geo.contains(x0, y0, x0 + w, y0 + h)
    assert geo.width % GROW_BLOCK == 0
    assert geo.height % GROW_BLOCK == 0


@given(dx0=st.floats(-20, 20), dy0=st.floats(-20, 20), dx1=st.floats(-20, 20), dy1=st.floats(-20, 20))
def test_union_keeps_cells_in_place(dx0: float, dy0: float, dx1: float, dy1: float) -> None:
    geo = GridGeometry(0.05, -1.6, -3.2, 64, 128)
    x0, x1 = sorted((dx0, dx1))
    y0, y1 = sorted((dy0, dy1))
    big, ox, oy = geo.union(x0, y0, x1, y1, max_cells=10**9)
    assert big.contains(x0, y0, x1, y1)
    assert big.contains(geo.x0, geo.y0, geo.x1, geo.y1)
    # cell (0, 0) of the old grid is cell (ox, oy) of the new one: same centre
    a = geo.cell_center(0, 0)
    b = big.cell_center(ox, oy)
    assert float(a[0]) == pytest.approx(float(b[0]), abs=1e-9)
    assert float(a[1]) == pytest.approx(float(b[1]), abs=1e-9)


def test_embed_places_the_array() -> None:
    geo = GridGeometry(0.1, 0, 0, 4, 3)
    out = embed(np.array([[1, 2]], np.int8), geo, 1, 2, -1)
    assert out.tolist() == [[-1, -1, -1, -1], [-1, -1, -1, -1], [-1, 1, 2, -1]]


def test_max_cells_guard_names_the_size() -> None:
    with pytest.raises(DynmapError, match=r"would need .* cells .* --max-cells 1,000"):
        GridGeometry.around(0.05, 0, 0, 100, 100, max_cells=1000)
