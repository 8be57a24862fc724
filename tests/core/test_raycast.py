"""Update areas and per-scan tri-state maps against plain reference implementations."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from dynmap_cli.core.raycast import (
    counting_map,
    decode_tristate,
    encode_tristate,
    fill_polygon,
    polygon_spans,
    scan_update,
)

W, H = 40, 30


def _inside(px: NDArray[np.float64], py: NDArray[np.float64], x: float, y: float) -> bool:
    inside = False
    j = len(px) - 1
    for i in range(len(px)):
        if (py[i] > y) != (py[j] > y) and x < px[j] + (y - py[j]) * (px[i] - px[j]) / (py[i] - py[j]):
            inside = not inside
        j = i
    return inside


coord = st.tuples(st.floats(-15, 55), st.floats(-15, 45))


@settings(max_examples=200, deadline=None)
@given(st.lists(coord, min_size=3, max_size=12))
def test_fill_polygon_matches_point_in_polygon(vertices: list[tuple[float, float]]) -> None:
    px = np.array([v[0] for v in vertices])
    py = np.array([v[1] for v in vertices])
    got = fill_polygon(px, py, W, H).tolist()
    expect = {iy * W + ix for iy in range(H) for ix in range(W) if _inside(px, py, ix + 0.5, iy + 0.5)}
    assert len(got) == len(set(got))  # each cell once
    assert set(got) == expect


@settings(max_examples=200, deadline=None)
@given(origin=coord, ends=st.lists(coord, min_size=2, max_size=20), data=st.data())
def test_scan_update_never_writes_outside_the_grid_and_counts_each_cell_once(
    origin: tuple[float, float], ends: list[tuple[float, float]], data: st.DataObject
) -> None:
    hit = np.array(data.draw(st.lists(st.booleans(), min_size=len(ends), max_size=len(ends))))
    px = np.array([origin[0]] + [e[0] for e in ends])
    py = np.array([origin[1]] + [e[1] for e in ends])
    old = encode_tristate(np.where(np.arange(W * H) % 3 == 0, 1, 0).astype(np.int8), 2)  # an older scan's map
    cur = old.copy()
    visits = np.zeros(W * H, np.uint32)
    hits = np.zeros(W * H, np.uint32)
    spans = polygon_spans(px, py, W, H)
    got_hits = scan_update(spans, px[1:][hit], py[1:][hit], W, H, cur, 4, visits, hits)
    tri = decode_tristate(cur, 4)
    assert len(set(got_hits.tolist())) == got_hits.size
    assert set(got_hits.tolist()) == set(np.flatnonzero(tri == 1).tolist())
    np.testing.assert_array_equal(visits, (tri >= 0).astype(np.uint32))
    np.testing.assert_array_equal(hits, (tri == 1).astype(np.uint32))
    inside = [
        int(np.floor(y)) * W + int(np.floor(x))
        for x, y in zip(px[1:][hit], py[1:][hit], strict=True)
        if 0 <= x < W and 0 <= y < H
    ]
    assert set(inside) == set(got_hits.tolist())
    # the free cells are exactly the update area, less the hits
    area = set(fill_polygon(px, py, W, H).tolist())
    assert set(np.flatnonzero(tri == 0).tolist()) == area - set(got_hits.tolist())
    # cells the scan did not observe keep the older map's values (and read as unobserved)
    untouched = tri == -1
    np.testing.assert_array_equal(cur[untouched], old[untouched])


def test_hit_inside_the_area_is_a_hit_not_free() -> None:
    px = np.array([0.5, 20.5, 20.5])
    py = np.array([5.5, 0.5, 20.5])
    cur = np.zeros(W * H, np.int32)
    visits = np.zeros(W * H, np.uint32)
    hits = np.zeros(W * H, np.uint32)
    spans = polygon_spans(px, py, W, H)
    got = scan_update(spans, np.array([10.5, 10.7]), np.array([5.5, 5.2]), W, H, cur, 2, visits, hits)
    assert got.tolist() == [5 * W + 10]  # two beams ending in one cell: one hit
    assert cur[5 * W + 10] == 3
    assert visits[5 * W + 10] == 1
    assert hits[5 * W + 10] == 1


def test_tristate_codes_round_trip() -> None:
    tri = np.array([-1, 0, 1, 0, -1], np.int8)
    np.testing.assert_array_equal(decode_tristate(encode_tristate(tri, 6), 6), tri)


def test_counting_map() -> None:
    visits = np.array([0, 3, 3, 2, 200], np.uint32)
    hits = np.array([0, 0, 1, 1, 200], np.uint32)
    out = np.empty(5, np.int8)
    counting_map(visits, hits, out)
    assert out.tolist() == [-1, 0, 33, 50, 100]
