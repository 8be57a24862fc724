"""REP 117 beam rules, CARMEN no-return caps and the ray-traversal occupancy layer."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

import dynmap_cli.core.mapper as mapper_module
from dynmap_cli.bags import open_bag
from dynmap_cli.bags.carmen import repeated_maximum
from dynmap_cli.core.beams import BeamStats, classify
from dynmap_cli.core.estimator import ThesisParams
from dynmap_cli.core.mapper import Mapper, MapperParams
from dynmap_cli.core.markov import MarkovEstimator, MarkovParams
from dynmap_cli.core.occupancy import nav_occupancy, trace_rays
from dynmap_cli.core.thesis import ThesisEstimator
from dynmap_cli.records import Scan


def _one(r: float, *, range_min: float = 0.1, range_max: float = 30.0, **kw: float) -> tuple[float, bool, BeamStats]:
    st = BeamStats()
    b = classify(np.array([r], np.float32), range_min, range_max, stats=st, **kw)
    return float(b.dist[0]), bool(b.hit[0]), st


def test_nan_is_no_information() -> None:
    d, hit, st = _one(math.nan)
    assert (d, hit, st.nan, st.hits) == (0.0, False, 1, 0)


def test_a_reading_of_zero_or_less_is_invalid_whatever_range_min_says() -> None:
    for r in (0.0, -1.0):
        d, hit, st = _one(r, range_min=0.0)
        assert (d, hit, st.below_min, st.hits, st.no_return) == (0.0, False, 1, 0, 0)
    d, hit, st = _one(0.5, range_min=0.0)  # a short reading is a hit
    assert (d, hit, st.hits) == (0.5, True, 1)


def test_negative_inf_is_too_close_and_no_information() -> None:
    d, hit, st = _one(-math.inf)
    assert (d, hit, st.neg_inf, st.inf, st.no_return) == (0.0, False, 1, 1, 0)


def test_below_range_min_is_no_information() -> None:
    d, hit, st = _one(0.05)
    assert (d, hit, st.below_min) == (0.0, False, 1)


def test_positive_inf_is_no_return_free_up_to_the_no_return_range() -> None:
    d, hit, st = _one(math.inf, no_return_range=7.0)
    assert (d, hit, st.no_return, st.inf) == (7.0, False, 1, 1)


def test_at_or_above_range_max_is_no_return_not_a_hit() -> None:
    for r in (30.0, 45.0):
        d, hit, st = _one(r, no_return_range=10.0)
        assert (d, hit, st.no_return, st.hits) == (10.0, False, 1, 0)


def test_no_return_never_reaches_beyond_range_max() -> None:
    d, hit, _ = _one(math.inf, range_max=4.0, no_return_range=10.0)
    assert (d, hit) == (4.0, False)


def test_hit_in_range_and_beyond_max_range_only_clears() -> None:
    d, hit, st = _one(12.5)
    assert (d, hit, st.hits) == (12.5, True, 1)
    d, hit, st = _one(25.0, max_range=20.0, no_return_range=10.0)
    assert (d, hit, st.beyond_max, st.hits) == (10.0, False, 1, 0)


def test_classify_does_not_change_its_input() -> None:
    r = np.array([math.nan, 1.0, math.inf], np.float32)
    r.flags.writeable = False
    classify(r, 0.1, 30.0)


# -- CARMEN caps --------------------------------------------------------------------------------


def _log(tmp_path: Path, ranges: list[list[float]], params: str = "") -> Path:
    lines = [params] if params else []
    for i, rs in enumerate(ranges):
        body = " ".join(f"{r:.2f}" for r in rs)
        lines.append(f"FLASER {len(rs)} {body} 0 0 0 0 0 0 {i}.0 host {i}.0")
    path = tmp_path / "cap.log.gz"
    with gzip.open(path, "wt") as f:
        f.write("\n".join(lines) + "\n")
    return path


def _scans(path: Path) -> list[Scan]:
    with open_bag(path) as bag:
        return [r for r in bag.records() if isinstance(r, Scan)]


def test_repeated_maximum_is_a_cap(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    scans = [[*rng.uniform(0.5, 20.0, 170).tolist(), *([51.15] * 10)] for _ in range(30)]
    s = _scans(_log(tmp_path, scans))
    assert s[0].range_max == pytest.approx(50.65)  # below 80 m: 51.15 m is the logger's no-return value
    st = BeamStats()
    b = classify(s[0].ranges, s[0].range_min, s[0].range_max, stats=st)
    assert st.no_return == 10
    assert not b.hit[-10:].any()


def test_a_cap_that_jitters_is_found() -> None:
    rng = np.random.default_rng(1)
    real = rng.uniform(0.5, 45.0, 50_000)
    cap = np.concatenate([np.full(900, 51.15), np.full(300, 51.14), [51.25]])
    assert repeated_maximum(np.concatenate([real, cap])) == pytest.approx(50.75)


def test_real_far_readings_are_not_a_cap() -> None:
    rng = np.random.default_rng(2)
    r = 30.0 * np.sqrt(rng.uniform(0, 1, 50_000))  # densest far out, but no spike at the end
    assert repeated_maximum(r) is None
    assert repeated_maximum(np.array([1.0, 2.0, 3.0])) is None
    assert repeated_maximum(np.array([math.nan])) is None


def test_param_line_sets_range_max(tmp_path: Path) -> None:
    scans = [[1.0, 2.0, 60.0, 3.0, 2.0]]
    s = _scans(_log(tmp_path, scans, params="PARAM robot_front_laser_max 50 nohost 0"))
    assert s[0].range_max == 50.0
    b = classify(s[0].ranges, s[0].range_min, s[0].range_max, no_return_range=10.0)
    assert not b.hit[2]
    assert b.dist[2] == 10.0
    assert b.hit[[0, 1, 3, 4]].all()


# -- the mapper and the occupancy layer ---------------------------------------------------------


def _mapper(estimator: str) -> Mapper:
    est = ThesisEstimator(ThesisParams()) if estimator == "thesis" else MarkovEstimator(MarkovParams())
    return Mapper(MapperParams(resolution=0.1), est)


@pytest.mark.parametrize("estimator", ["markov", "thesis"])
def test_a_scan_of_nans_changes_nothing(estimator: str) -> None:
    angles = np.linspace(-1.5, 1.5, 61)
    good = np.full(61, 3.0, np.float32)
    m = _mapper(estimator)
    m.add_scan(0, (0.0, 0.0), angles, good, 0.1, 10.0)
    m.add_scan(100_000_000, (0.0, 0.0), angles, good, 0.1, 10.0)
    assert m.state is not None
    before = {k: v.copy() for k, v in m.state.layers.items()}
    scans, poly = m.state.scans, m.state.polygon.copy()
    m.add_scan(200_000_000, (0.5, 0.5), angles, np.full(61, np.nan, np.float32), 0.1, 10.0)
    m.add_scan(300_000_000, (0.5, 0.5), angles, np.full(61, -np.inf, np.float32), 0.1, 10.0)
    assert m.state.scans == scans
    assert m.skipped_scans == 2
    np.testing.assert_array_equal(m.state.polygon, poly)
    for k, v in before.items():
        np.testing.assert_array_equal(m.state.layers[k], v, err_msg=k)
    assert m.beam_stats.nan == 61
    assert m.beam_stats.neg_inf == 61


def test_grid_reaches_no_farther_than_the_no_return_range() -> None:
    m = Mapper(MapperParams(resolution=0.05, no_return_range=2.0), MarkovEstimator(MarkovParams()))
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    r = np.full(360, np.inf, np.float32)
    r[:10] = 1.0
    m.add_scan(0, (0.0, 0.0), angles, r, 0.1, 80.0)
    assert m.state is not None
    g = m.state.geometry
    pad = 64 * 0.05  # one block of growth
    assert g.x0 >= -2.0 - pad
    assert g.y0 >= -2.0 - pad
    assert g.x1 <= 2.0 + pad
    assert g.y1 <= 2.0 + pad
    known = nav_occupancy(m.state.layers["ray_visits"], m.state.layers["ray_clear"], m.state.layers["ray_logodds"])
    assert (known >= 65).sum() >= 1
    assert (known == 0).any()


def test_trace_rays_counts_passes_of_hit_beams_and_the_near_ones() -> None:
    w, h = 8, 3
    visits, hits, clear = (np.zeros(w * h, np.uint32) for _ in range(3))
    mark = np.zeros(w * h, np.int32)
    lo = np.zeros(w * h, np.float32)
    passes, near, steps = np.zeros(w * h, np.uint32), np.zeros(w * h, np.uint32), 3
    # two hit beams end in cell 6, one in cell 2; one beam without a return runs to cell 7
    ends = np.array([6.5, 6.2, 2.5, 7.5]), np.array([1.5, 1.5, 1.5, 1.5])
    hit = np.array([True, True, True, False])
    trace_rays(0.5, 1.5, *ends, hit, w, h, visits, hits, clear, lo, mark, 3, passes, near, steps)
    row_p, row_n = passes.reshape(h, w)[1].tolist(), near.reshape(h, w)[1].tolist()
    # once per hit beam; not cell 2 (hit in this scan), not the cell just before a hit (1 and 5), not
    # the no-return beam; near: the end at most 3 steps beyond (cell 0 of the beam to cell 2, cells 3
    # and 4 of those to cell 6)
    assert row_p == [3, 2, 0, 2, 2, 0, 0, 0]
    assert row_n == [1, 0, 0, 2, 2, 0, 0, 0]
    assert passes.reshape(h, w)[[0, 2]].sum() == 0


def test_trace_rays_counts_the_line_and_its_end() -> None:
    w, h = 6, 3
    visits = np.zeros(w * h, np.uint32)
    hits = np.zeros(w * h, np.uint32)
    clear = np.zeros(w * h, np.uint32)
    mark = np.zeros(w * h, np.int32)
    lo = np.zeros(w * h, np.float32)
    pa, na = np.zeros(w * h, np.uint32), np.zeros(w * h, np.uint32)  # pass counts
    ends = np.array([4.5, 5.5, 4.2]), np.array([1.5, 1.5, 1.5])
    trace_rays(0.5, 1.5, *ends, np.array([True, False, True]), w, h, visits, hits, clear, lo, mark, 3, pa, na, 4)
    assert visits.reshape(h, w)[1].tolist() == [1, 1, 1, 0, 1, 0]  # once per scan; no evidence just before the hit
    assert hits.reshape(h, w)[1].tolist() == [0, 0, 0, 0, 1, 0]  # two beams end in one cell: one hit this scan
    # only cells no hit beam saw in this scan, and not beyond the hit cell: a no-return beam stops at it
    assert clear.reshape(h, w)[1].tolist() == [0, 0, 0, 1, 0, 0]
    np.testing.assert_allclose(lo.reshape(h, w)[1], [-0.4, -0.4, -0.4, 0, 0.85, 0])
    for k in range(2, 11):
        trace_rays(
            0.5, 1.5, *ends, np.array([True, False, True]), w, h, visits, hits, clear, lo, mark, 3 * k, pa, na, 4
        )
    assert visits.reshape(h, w)[1].tolist() == [10, 10, 10, 0, 10, 0]
    np.testing.assert_allclose(lo.reshape(h, w)[1], [-3.5, -3.5, -3.5, 0, 3.5, 0])  # clamped
    assert visits.reshape(h, w)[[0, 2]].sum() == 0


def test_trace_rays_diagonal_is_bresenham() -> None:
    w = h = 5
    visits = np.zeros(w * h, np.uint32)
    hits = np.zeros(w * h, np.uint32)
    clear = np.zeros(w * h, np.uint32)
    mark = np.zeros(w * h, np.int32)
    lo = np.zeros(w * h, np.float32)
    pa, na = np.zeros(w * h, np.uint32), np.zeros(w * h, np.uint32)  # pass counts
    trace_rays(
        0.5,
        0.5,
        np.array([4.5]),
        np.array([2.5]),
        np.array([True]),
        w,
        h,
        visits,
        hits,
        clear,
        lo,
        mark,
        3,
        pa,
        na,
        4,
    )
    cells = sorted((int(c) // w, int(c) % w) for c in np.flatnonzero(visits))  # (iy, ix)
    assert cells == [(0, 0), (0, 1), (1, 2), (2, 4)]  # one cell per x step, y steps at half way; (1, 3) skipped
    assert hits.reshape(h, w)[2, 4] == 1


def test_nav_occupancy_rules() -> None:
    visits = np.array([0, 0, 4, 4, 10], np.uint32)
    clear = np.array([0, 3, 9, 0, 0], np.uint32)
    lo = np.array([0.0, 0.0, 0.85, -0.4, 0.0], np.float32)
    # never reached, cleared only, hit once (p 0.70; beams without a return do not lower it), passed once, even
    assert nav_occupancy(visits, clear, lo).tolist() == [-1, 0, 70, 40, 50]


def test_a_cell_only_beams_without_a_return_passed_is_unknown_beside_an_occupied_cell() -> None:
    # row 0: a wall cell hit (p 0.70), a cell cleared only beside it, one no beam reached, one cleared far off;
    # row 1: cells passed by hit beams beside the wall stay free
    visits = np.array([[4, 0, 0, 0], [1, 1, 0, 0]], np.uint32)
    clear = np.array([[0, 2, 0, 2], [0, 0, 0, 2]], np.uint32)
    lo = np.array([[0.85, 0.0, 0.0, 0.0], [-3.0, -3.0, 0.0, 0.0]], np.float32)
    assert nav_occupancy(visits, clear, lo).tolist() == [[70, -1, -1, 0], [5, 5, -1, 0]]


def test_a_free_cell_hit_more_than_rarely_is_unknown_beside_an_occupied_cell() -> None:
    # row 0: a wall cell (p 0.70), a cell beside it hit once among 9 beams (p 0.08: free by its log-odds),
    # a cell beside the first that no beam hit (free), one hit once far from the wall (free);
    # row 1, beside the wall: hit 2 times among 60 beams (over 2 %: unknown), hit once among 60 (under 2 %: a
    # stray hit, free); then passed only, away from the wall (free)
    visits = np.array([[4, 9, 6, 0, 9], [60, 60, 5, 0, 0]], np.uint32)
    hits = np.array([[3, 1, 0, 0, 1], [2, 1, 0, 0, 0]], np.uint32)
    clear = np.zeros((2, 5), np.uint32)
    lo = np.array([[0.85, -2.4, -2.4, 0.0, -2.4], [-3.0, -3.0, -3.0, 0.0, 0.0]], np.float32)
    assert nav_occupancy(visits, clear, lo).tolist() == [[70, 8, 8, -1, 8], [5, 5, 5, -1, -1]]
    assert nav_occupancy(visits, clear, lo, hits).tolist() == [[70, -1, 8, -1, 8], [-1, 5, 5, -1, -1]]


def test_the_markov_estimator_takes_the_rep117_evidence() -> None:
    # one scan per 0.1 s from a still sensor: beams to the east hit a wall at 4 m, beams to the north
    # are NaN, to the west below range_min, to the south +Inf (no return)
    m = Mapper(MapperParams(resolution=0.1, no_return_range=3.0), MarkovEstimator(MarkovParams()))
    angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    r = np.full(720, 0.01, np.float32)  # west
    r[np.abs(angles) < math.pi / 4] = 4.0
    r[(angles >= math.pi / 4) & (angles <= 3 * math.pi / 4)] = np.nan
    r[(angles <= -math.pi / 4) & (angles >= -3 * math.pi / 4)] = np.inf
    for k in range(5):
        m.add_scan(k * 100_000_000, (0.05, 0.05), angles, r, 0.1, 30.0)
    assert m.state is not None
    g = m.state.geometry
    seen = m.state.layers["m_last_obs_ns"] >= 0
    occupied = m.state.layers["m_state"] == 1
    iy, ix = np.nonzero(seen)
    x, y = g.cell_center(ix, iy)
    d, a = np.hypot(x - 0.05, y - 0.05), np.arctan2(y - 0.05, x - 0.05)
    margin = 0.3  # half a beam spacing and a cell at the sector edges

    def inside(lo: float, hi: float) -> NDArray[np.bool_]:
        return np.asarray((a > lo + margin) & (a < hi - margin) & (d > 0.5))

    assert not inside(math.pi / 4, 3 * math.pi / 4).any()  # NaN: no evidence
    assert not (((a > 3 * math.pi / 4 + margin) | (a < -3 * math.pi / 4 - margin)) & (d > 0.5)).any()  # < range_min
    south_seen = inside(-3 * math.pi / 4, -math.pi / 4)
    assert south_seen.any()  # no return: free ...
    assert d[south_seen].max() <= 3.0 + 0.15  # ... up to --no-return-range only
    assert not occupied[iy[south_seen], ix[south_seen]].any()  # and never a hit
    oy, ox = np.nonzero(occupied)
    xo, yo = g.cell_center(ox, oy)
    assert len(ox) > 10
    assert np.all(np.abs(np.hypot(xo - 0.05, yo - 0.05) - 4.0) < 0.2)  # hits only at the wall's returns
    east = np.abs(np.arctan2(yo - 0.05, xo - 0.05)) < math.pi / 4 + margin
    assert east.all()


@pytest.mark.parametrize("estimator", ["markov", "thesis"])
def test_restarting_the_tristate_codes_changes_no_layer(estimator: str, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(3)
    angles = np.linspace(-1.5, 1.5, 91)
    scans = [(k * 100_000_000, (0.1 * k, 0.05 * k), rng.uniform(1.0, 5.0, 91).astype(np.float32)) for k in range(12)]

    def run() -> dict[str, NDArray[np.generic]]:
        m = _mapper(estimator)
        for t, pose, r in scans:
            m.add_scan(t, pose, angles, r, 0.1, 10.0)
        assert m.state is not None
        return m.result(scans[-1][0]).layers

    plain = run()
    monkeypatch.setattr(mapper_module, "TRISTATE_CODE_MAX", 9)  # restart every few scans
    restarted = run()
    for k, v in plain.items():
        np.testing.assert_array_equal(restarted[k], v, err_msg=k)
