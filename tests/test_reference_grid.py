"""The textbook reference grid of ``make realmaps`` (benchmarks/reference_grid.py) on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from benchmarks.realmaps import common, compare
from benchmarks.reference_grid import L_CLAMP, ReferenceGrid, no_return_cap


def _grid() -> ReferenceGrid:
    return ReferenceGrid(0.0, 0.0, np.zeros((5, 5), np.float64), resolution=1.0)


def test_hand_computed_5x5() -> None:
    g = _grid()
    # sensor in cell (ix 0, iy 2); beam east ends in cell (4, 2); beam north-east ends in cell (2, 4)
    angles = np.array([0.0, math.atan2(2.0, 2.0)])
    ranges = np.array([4.0, math.hypot(2.0, 2.0)], np.float32)
    g.add_scan(0.5, 2.5, angles, ranges)
    expect = np.zeros((5, 5))
    expect[2, 0:4] = -0.4  # the sensor's cell and those before the east end cell (counted once this scan)
    expect[2, 4] = 0.85
    expect[3, 1] = -0.4  # the diagonal: (0, 2) (1, 3) then the end (2, 4)
    expect[4, 2] = 0.85
    np.testing.assert_allclose(g.logodds, expect)
    g.add_scan(0.5, 2.5, angles, ranges)
    np.testing.assert_allclose(g.logodds, 2 * expect)
    tri = g.trinary()
    # p(1.7) = 0.846 > 0.65: occupied; p(-0.8) = 0.31: neither free (< 0.196) nor occupied
    assert tri[2, 4] == 100
    assert tri[4, 2] == 100
    assert tri[2, 1] == -1
    assert tri[0, 0] == -1
    for _ in range(3):
        g.add_scan(0.5, 2.5, angles, ranges)
    tri = g.trinary()
    assert tri[2, 1] == 0  # p(-2.0) = 0.12 < 0.196
    for _ in range(10):
        g.add_scan(0.5, 2.5, angles, ranges)
    assert g.logodds.max() == pytest.approx(L_CLAMP)
    assert g.logodds.min() == pytest.approx(-L_CLAMP)


def test_beams_of_40_m_and_invalid_ones_are_ignored() -> None:
    g = ReferenceGrid(0.0, 0.0, np.zeros((5, 100), np.float64), resolution=0.5)
    g.add_scan(0.25, 2.25, np.zeros(4), np.array([40.0, math.nan, math.inf, 0.0], np.float32))
    assert not g.logodds.any()


def test_compare_counts_within_one_cell() -> None:
    ref = np.full((5, 5), 0, np.int8)
    ref[2, :] = 100
    exp = np.full((5, 5), 0, np.int8)
    exp[3, :4] = 100  # one row off: within one cell; the last reference cell is free in the export
    f = compare(ref, exp)
    assert f["wall_recall"] == 1.0
    assert f["wall_precision"] == 1.0
    assert f["leaks"] == 1.0  # every reference wall cell is itself free in the export
    a, b = common(ref, 0.0, 0.0, exp[:, 1:], 0.05, 0.0, 0.05)
    assert a.shape == (5, 5)
    assert (b[:, 0] == -1).all()


def test_a_logs_no_return_cap_is_found_and_not_taken_as_a_hit() -> None:
    rng = np.random.default_rng(1)
    hits = rng.uniform(0.5, 20.0, 5000)
    cap = np.full(300, 32.767)  # the no-return value of a 16-bit millimetre logger
    cap[::2] -= 0.01  # written with jitter
    ranges = np.concatenate([hits, cap, [30.2, 31.0]])  # and two real far hits below it
    lo = no_return_cap(ranges)
    assert lo is not None
    assert 31.0 < lo < 32.757
    g = ReferenceGrid(0.0, 0.0, np.zeros((3, 800), np.float64), resolution=0.05, cap=lo)
    g.add_scan(0.025, 0.075, np.zeros(2), np.array([32.767, 31.0], np.float32))
    row = g.logodds[1]
    assert row[round(31.0 / 0.05)] == pytest.approx(0.85)  # the far hit below the cap is a hit
    assert not (row[round(31.0 / 0.05) + 1 :] != 0).any()  # the capped beam gave nothing beyond it


def test_far_hits_that_thin_out_are_no_cap() -> None:
    rng = np.random.default_rng(2)
    ranges = np.concatenate([rng.uniform(0.5, 20.0, 5000), rng.exponential(3.0, 500) + 20.0])
    assert no_return_cap(ranges) is None
    assert no_return_cap(np.array([math.nan, math.inf, 0.0])) is None
    # two no-return values (81.91 m and 81.83 m in one log, 51.25 m and 50 m in another): the lowest is the cap
    two = np.concatenate([rng.uniform(0.5, 20.0, 5000), np.full(200, 51.25), np.full(200, 50.0)])
    lo = no_return_cap(two)
    assert lo is not None
    assert 49.0 < lo < 50.0
