"""The thesis estimator's rules (spec §3) on hand-made sequences."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from dynmap_cli.core.estimator import ThesisParams
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.raycast import encode_tristate
from dynmap_cli.core.state import MapState
from dynmap_cli.core.thesis import LaserScanMaps, ThesisEstimator, area_ok, area_ok_at, laser_events


def _state(h: int = 20, w: int = 20, *, known: bool = True) -> MapState:
    st = MapState.empty(GridGeometry(0.1, 0.0, 0.0, w, h))
    if known:
        st.layers["data"][:] = 0
    return st


def _scan(st: MapState, free: NDArray[np.int64], hits: NDArray[np.int64]) -> LaserScanMaps:
    prev = st.layers["laser_prev"].reshape(-1)
    cur = np.full(prev.size, -1, np.int8)
    cur[free] = 0
    cur[hits] = 1
    return LaserScanMaps(
        encode_tristate(prev, 2),
        2,
        encode_tristate(cur, 4),
        4,
        np.flatnonzero(prev == 1),
        hits.astype(np.int64),
        np.zeros((0, 3), np.int64),
    )


def _events(
    prev: NDArray[np.int8], cur: NDArray[np.int8], ph: NDArray[np.int64], ch: NDArray[np.int64], w: int, h: int
) -> list[int]:
    out = laser_events(encode_tristate(prev, 2), 2, encode_tristate(cur, 4), 4, ph, ch, w, h)
    return [int(c) for c in out]


def test_eq_5_17_trend_with_hysteresis() -> None:
    est = ThesisEstimator(ThesisParams(hysteresis=5, dilate_size=1))
    st = _state(1, 5)
    st.layers["data"][0] = [50, 50, 50, -1, 50]
    st.layers["dynamic_trend"][0] = [0, 1, 0, -1, 1]
    slam = np.array([[56, 44, 53, 30, -1]], np.int8)
    est.on_map(st, slam, 0)
    # > D + h rises, < D - h falls, within h unchanged, S unknown -> -1; D unknown and S known -> rises
    assert st.layers["dynamic_trend"][0].tolist() == [1, 0, 0, 1, -1]


def test_merge_weights_known_cells() -> None:
    est = ThesisEstimator(ThesisParams(map_weight=0.8, dilate_size=1))
    st = _state(1, 4)
    st.layers["data"][0] = [100, 0, -1, 40]
    est.on_map(st, np.array([[0, 100, 70, -1]], np.int8), 0)
    # round(0.8 D + 0.2 S); only S -> S; only D -> D
    assert st.layers["data"][0].tolist() == [80, 20, 70, 40]


def test_extrema_events_update_dynamic_by_eq_5_18() -> None:
    p = ThesisParams(events="extrema", dynamic_weight=0.8, area_size=1, dilate_size=1)
    est = ThesisEstimator(p)
    st = _state(1, 1)
    st.layers["data"][0, 0] = 50
    cell = np.array([0], np.int64)
    est.on_map(st, np.array([[80]], np.int8), 0)  # trend -1 -> 1: not an extremum
    assert st.layers["dynamic"][0, 0] == 0
    est.on_tick(st, cell, 5000)
    est.on_tick(st, cell, 5000)
    d_before = int(st.layers["data"][0, 0])
    est.on_map(st, np.array([[d_before - 30]], np.int8), 0)  # falling: extremum after 10 s
    assert st.layers["dynamic"][0, 0] == 10_000  # first value: dynamic_time
    assert st.layers["dynamic_time"][0, 0] == 0
    for _ in range(4):
        est.on_tick(st, cell, 5000)
    est.on_map(st, np.array([[100]], np.int8), 0)  # rising again after 20 s
    assert st.layers["dynamic"][0, 0] == round(0.8 * 10_000 + 0.2 * 20_000)
    assert st.layers["events"][0, 0] == 2


def test_laser_events_need_the_neighbourhood_free() -> None:
    w = h = 5
    prev = np.zeros(25, np.int8)
    prev[2 * w + 2] = 1  # hit before
    cur = np.zeros(25, np.int8)
    none = np.zeros(0, np.int64)
    # now all free: disappearance at (2, 2)
    assert _events(prev, cur, np.array([2 * w + 2]), none, w, h) == [2 * w + 2]
    # a neighbour not observed now: no event
    cur[1 * w + 1] = -1
    assert _events(prev, cur, np.array([2 * w + 2]), none, w, h) == []
    # appearance: all free before, now hit at (1, 3)
    prev[2 * w + 2] = 0
    cur[:] = 0
    cur[1 * w + 3] = 1
    assert _events(prev, cur, none, np.array([1 * w + 3]), w, h) == [1 * w + 3]
    # on the border a neighbour is outside the grid: no event
    cur[0] = 1
    assert _events(prev, cur, none, np.array([0]), w, h) == []
    # hit in both maps: no event
    prev[1 * w + 3] = 1
    assert _events(prev, cur, np.array([1 * w + 3]), np.array([1 * w + 3]), w, h) == []


def test_area_rule_window() -> None:
    known = np.ones((12, 12), bool)
    known[5, 5] = False
    ok = area_ok(known, 4)  # even side: window -2..+1 around the cell
    bad = {(y, x) for y in range(12) for x in range(12) if not ok[y, x]}
    inside_window = {(y, x) for y in range(4, 8) for x in range(4, 8)}  # cells whose window holds (5, 5)
    border = {(y, x) for y in range(12) for x in range(12) if y < 2 or x < 2 or y > 10 or x > 10}
    assert bad == inside_window | border


def test_area_rule_at_cells_agrees_with_the_whole_grid_rule() -> None:
    rng = np.random.default_rng(3)
    st = _state(30, 40, known=False)
    st.layers["data"][rng.random((30, 40)) < 0.95] = 0
    cells = np.arange(30 * 40, dtype=np.int64)
    for size in (1, 3, 4, 10):
        np.testing.assert_array_equal(area_ok_at(st, cells, size), area_ok(st.known(), size).reshape(-1))


def test_area_rule_rejects_events_near_unknown_cells() -> None:
    est = ThesisEstimator(ThesisParams(area_size=3, dilate_size=1))
    st = _state(6, 6)
    st.layers["data"][0, :] = -1  # top row unknown in D
    st.layers["visits"][:] = 0
    st.layers["dynamic_time"][:] = 7000
    prev = st.layers["laser_prev"]
    prev[:] = 0
    w = 6
    free = np.array([c for c in range(36) if c not in (1 * w + 2, 3 * w + 3)], np.int64)
    est.on_scan(st, _scan(st, free, np.array([1 * w + 2, 3 * w + 3], np.int64)), 0)
    # (1, 2) touches the unknown row; (3, 3) does not
    assert st.layers["dynamic"][1, 2] == 0
    assert st.layers["dynamic"][3, 3] == 7000
    # once the top row has been observed by a scan it counts as known
    st.layers["visits"][0, :] = 1
    prev[:] = 0
    est.on_scan(st, _scan(st, free, np.array([1 * w + 2], np.int64)), 0)
    assert st.layers["dynamic"][1, 2] == 7000


def test_tick_only_in_area_and_only_known_cells_and_remove_rule() -> None:
    est = ThesisEstimator(ThesisParams(dynamic_remove_time=12_000))
    st = _state(1, 4)
    st.layers["data"][0] = [10, 10, -1, 10]
    st.layers["dynamic"][0] = [5000, 5000, 0, 5000]
    area = np.array([0, 2, 3], np.int64)
    for _ in range(2):
        est.on_tick(st, area, 5000)
    assert st.layers["dynamic_time"][0].tolist() == [10_000, 0, 0, 10_000]
    est.on_tick(st, area, 5000)
    # quiet for longer than dynamic_remove_time: no longer dynamic
    assert st.layers["dynamic"][0].tolist() == [0, 5000, 0, 0]


def test_remove_rule_at_event() -> None:
    est = ThesisEstimator(ThesisParams(dynamic_remove_time=8000, area_size=1, dilate_size=1))
    st = _state(3, 3)
    st.layers["laser_prev"][:] = 0
    st.layers["dynamic_time"][:] = 9000
    free = np.array([c for c in range(9) if c != 4], np.int64)
    est.on_scan(st, _scan(st, free, np.array([4], np.int64)), 0)
    assert st.layers["dynamic"][1, 1] == 0  # 9000 > remove time
    assert st.layers["events"][1, 1] == 1


@pytest.mark.parametrize("events", ["laser", "extrema"])
def test_events_modes_are_exclusive(events: str) -> None:
    est = ThesisEstimator(ThesisParams(events=events, area_size=1, dilate_size=1))
    st = _state(3, 3)
    st.layers["laser_prev"][:] = 0
    st.layers["dynamic_time"][:] = 3000
    free = np.array([c for c in range(9) if c != 4], np.int64)
    est.on_scan(st, _scan(st, free, np.array([4], np.int64)), 0)
    assert (st.layers["dynamic"][1, 1] == 3000) == (events == "laser")
