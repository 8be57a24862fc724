"""The area posterior (core/area_posterior.py): it counts the area's changes once, its point lies in its interval."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from dynmap_cli.core.area_posterior import DISPERSION_RANGE, area_counts, dwell_dispersion, rate_posterior
from dynmap_cli.core.areas import Area, find_areas
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.plan import crossing, gate_from_area
from dynmap_cli.core.state import GAP_EDGES_S, PAIR_COUNTS, PAIR_GAPS

GEO = GridGeometry(0.05, 0.0, 0.0, 12, 10)


def _layers(
    dyn: NDArray[np.bool_], ne: NDArray[Any], nx: NDArray[Any], tf: NDArray[Any], to: NDArray[Any]
) -> dict[str, NDArray[Any]]:
    n = (ne + nx).astype(np.float64)
    t = tf + to
    mean_ms = np.where(n > 0, 1000.0 * t / np.maximum(n, 1), 0.0)
    return {
        "dynamic": np.where(dyn, np.maximum(mean_ms, 1.0), 0.0).astype(np.uint32),
        "events": n.astype(np.uint32),
        "data": np.full(dyn.shape, 50, np.int8),
        "n_entry": ne.astype(np.uint32),
        "n_exit": nx.astype(np.uint32),
        "t_free": tf.astype(np.float64),
        "t_occ": to.astype(np.float64),
    }


def _door(changes: int, seconds: float, cells: int = 33) -> Area:
    """One area of ``cells`` cells in a row, each with ``changes`` changes (half exits) in ``seconds``."""
    geo = GridGeometry(0.05, 0.0, 0.0, cells + 2, 3)
    dyn = np.zeros(geo.shape, bool)
    dyn[1, 1 : cells + 1] = True
    ne = np.where(dyn, changes - changes // 2, 0)
    nx = np.where(dyn, changes // 2, 0)
    tf = np.where(dyn, seconds / 2, 0.0)
    areas, _ = find_areas(_layers(dyn, ne, nx, tf, tf.copy()), geo, "markov", 86_400_000)
    assert len(areas) == 1
    return areas[0]


def test_a_door_seen_changing_4_times_has_the_interval_of_4_changes() -> None:
    """33 cells with the same 4 changes: the interval is that of 4 events (about x0.45 to x2.1), not 132."""
    a = _door(4, 300.0)
    assert a.posterior is not None
    assert a.posterior["changes"] == 4
    assert a.posterior["observed_s"] == 300.0
    lo, hi = a.time_until_change_interval_s or (math.nan, math.nan)
    mle = 300.0 / 4
    assert lo < 0.6 * mle
    assert hi > 1.9 * mle
    assert lo <= a.time_until_change_s <= hi
    # the same door seen 400 times is 10 times narrower (relative width)
    b = _door(400, 30_000.0)
    lo_b, hi_b = b.time_until_change_interval_s or (math.nan, math.nan)
    assert (hi_b - lo_b) / b.time_until_change_s < 0.1 * (hi - lo) / a.time_until_change_s


def test_the_area_counts_are_medians_over_its_cells() -> None:
    labels = np.array([[1, 1, 1, 2]], np.int32)
    ne = np.array([[1.0, 3.0, 9.0, 5.0]])
    c = area_counts(ne, ne * 10, ne, ne, labels, 2)
    assert c.n_entry.tolist() == [3.0, 5.0]
    assert c.t_free.tolist() == [30.0, 50.0]
    assert c.changes.tolist() == [6.0, 10.0]
    assert c.observed_s.tolist() == [33.0, 55.0]


def test_rate_posterior_median_and_quantiles() -> None:
    med, lo, hi = rate_posterior(np.array([4.0, 0.0, 3.0]), np.array([100.0, 10.0, 0.0]))
    # Gamma(4.5, 100): median 0.0417, 5% 0.0160, 95% 0.0817 (scipy.stats.gamma)
    assert math.isclose(med[0], 0.04170, rel_tol=1e-3)
    assert lo[0] < med[0] < hi[0]
    assert lo[1] < med[1] < hi[1]
    assert all(math.isnan(v[2]) for v in (med, lo, hi))


@settings(max_examples=60, deadline=None)
@given(
    mask=st.lists(st.booleans(), min_size=120, max_size=120),
    ne=st.lists(st.integers(0, 60), min_size=120, max_size=120),
    nx=st.lists(st.integers(0, 60), min_size=120, max_size=120),
    tf=st.lists(st.one_of(st.just(0.0), st.floats(0.01, 5000.0)), min_size=120, max_size=120),
    to=st.lists(st.one_of(st.just(0.0), st.floats(0.01, 5000.0)), min_size=120, max_size=120),
)
def test_no_area_reports_a_point_outside_its_interval(
    mask: list[bool], ne: list[int], nx: list[int], tf: list[float], to: list[float]
) -> None:
    """Random maps and change counts: every area's time until change, λe and λx lie inside their intervals."""

    def grid(v: list[Any]) -> NDArray[Any]:
        return np.array(v).reshape(GEO.shape)

    areas, _ = find_areas(
        _layers(grid(mask).astype(bool), grid(ne), grid(nx), grid(tf), grid(to)), GEO, "markov", 86_400_000
    )
    for a in areas:
        iv = a.time_until_change_interval_s
        if iv is None:
            assert math.isnan(a.time_until_change_s)
        else:
            assert iv[0] <= a.time_until_change_s <= iv[1]
        for rate in (a.lambda_e, a.lambda_x):
            assert rate is not None
            if math.isfinite(rate[0]):
                assert rate[1] <= rate[0] <= rate[2]
        d = a.as_dict()
        assert d["posterior"]["counts"] == "median cell"


def test_a_gate_with_4_exits_pays_more_wait_than_one_with_400() -> None:
    """The same point estimate of λx: the gate seen to clear 4 times waits longer in expectation (E[1/λx])."""
    few, many = _door(8, 400.0), _door(800, 40_000.0)
    gates = []
    for a in (few, many):
        p = a.posterior
        assert p is not None
        gates.append(gate_from_area(a, (p["n_entry"], p["t_free_s"], p["n_exit"], p["t_occ_s"])))
    g_few, g_many = gates
    assert math.isclose(g_few.rates.lambda_x, g_many.rates.lambda_x)
    assert math.isclose(g_few.rates.occupancy, g_many.rates.occupancy)
    # Gamma(4.5, 200): E[1/λx] = 200 / 3.5; Gamma(400.5, 20000): 20000 / 399.5
    assert math.isclose(g_few.rates.expected_wait, 200.0 / 3.5)
    assert math.isclose(g_many.rates.expected_wait, 20_000.0 / 399.5)
    assert crossing(g_few, 0.0).delay > crossing(g_many, 0.0).delay


def _with_pairs(
    layers: dict[str, NDArray[Any]], counts: NDArray[Any], gap_s: NDArray[Any], b: NDArray[Any]
) -> dict[str, NDArray[Any]]:
    """``layers`` plus pair statistics: per cell ``counts`` (..., 4) as (00, 01, 10, 11) in gap bin ``b``."""
    shape = layers["t_occ"].shape
    out = dict(layers)
    for name in PAIR_COUNTS:
        out[name] = np.zeros(shape, np.uint16)
    for name in PAIR_GAPS:
        out[name] = np.zeros(shape, np.uint32)
    for k in range(len(GAP_EDGES_S)):
        sel = b == k
        for j in range(4):
            out[PAIR_COUNTS[k * 4 + j]][sel] = counts[..., j][sel]
        out[PAIR_GAPS[k]][sel] = np.round(counts.sum(-1)[sel] * gap_s[sel] * 10).astype(np.uint32)
    return out


@settings(max_examples=25, deadline=None)
@given(
    mask=st.lists(st.booleans(), min_size=120, max_size=120),
    ne=st.lists(st.integers(0, 6), min_size=120, max_size=120),
    tf=st.lists(st.one_of(st.just(0.0), st.floats(0.01, 500.0)), min_size=120, max_size=120),
    to=st.lists(st.one_of(st.just(0.0), st.floats(0.01, 500.0)), min_size=120, max_size=120),
    pairs=st.lists(st.tuples(*[st.integers(0, 30)] * 4), min_size=120, max_size=120),
    gap=st.lists(st.floats(10.0, 5000.0), min_size=120, max_size=120),
)
def test_no_area_with_pairs_reports_a_point_outside_its_interval(
    mask: list[bool],
    ne: list[int],
    tf: list[float],
    to: list[float],
    pairs: list[tuple[int, int, int, int]],
    gap: list[float],
) -> None:
    """Random maps with changes across gaps: the points (posterior medians) lie inside their intervals."""

    def grid(v: list[Any]) -> NDArray[Any]:
        return np.array(v).reshape(GEO.shape)

    gaps = grid(gap)
    bins = np.searchsorted(np.asarray(GAP_EDGES_S), gaps, side="right") - 1
    counts = np.array(pairs).reshape((*GEO.shape, 4))
    layers = _with_pairs(_layers(grid(mask).astype(bool), grid(ne), grid(ne), grid(tf), grid(to)), counts, gaps, bins)
    areas, _ = find_areas(layers, GEO, "markov", 86_400_000)
    for a in areas:
        iv = a.time_until_change_interval_s
        if iv is None:
            assert math.isnan(a.time_until_change_s)
        else:
            assert iv[0] <= a.time_until_change_s <= iv[1]
        for rate in (a.lambda_e, a.lambda_x):
            assert rate is not None
            if math.isfinite(rate[0]):
                assert rate[1] <= rate[0] <= rate[2]
        p = a.posterior
        assert p is not None
        if "pairs" in p:  # the pair counts that drive the estimate are shown
            assert p["changed_pairs"] > 0
            assert p["pairs"] >= p["changed_pairs"]
            assert 0.0 < a.time_until_change_s < math.inf  # the posterior median of the mean time until change


def _door_seen_across_gaps(cells: int = 20) -> Area:
    """A door whose cells saw no change within small gaps but 4 of its 10 revisits (180 s apart) changed."""
    geo = GridGeometry(0.05, 0.0, 0.0, cells + 2, 3)
    dyn = np.zeros(geo.shape, bool)
    dyn[1, 1 : cells + 1] = True
    zero = np.zeros(geo.shape, np.int64)
    tf = np.where(dyn, 30.0, 0.0)
    layers = _layers(dyn, zero, zero, tf, tf.copy())
    counts = np.zeros((*geo.shape, 4), np.int64)
    counts[dyn] = (3, 2, 2, 3)
    gaps = np.full(geo.shape, 180.0)
    layers = _with_pairs(layers, counts, gaps, np.searchsorted(np.asarray(GAP_EDGES_S), gaps, side="right") - 1)
    areas, _ = find_areas(layers, geo, "markov", 86_400_000)
    assert len(areas) == 1
    return areas[0]


def test_a_door_seen_changing_across_gaps_is_door_like_not_a_moved_object() -> None:
    a = _door_seen_across_gaps()
    assert a.events == 0
    assert a.changes_per_cell == 4.0  # the changes seen across gaps count
    assert a.kind == "door-like"
    p = a.posterior
    assert p is not None
    assert p["changes"] == 0.0
    assert (p["pairs"], p["changed_pairs"]) == (10.0, 4.0)
    assert p["counts"] == "median cell, small gaps and pairs across gaps"


def test_the_gate_of_a_door_seen_across_gaps_takes_the_area_rates() -> None:
    """``plan`` uses the rates ``areas`` reports: the pooled pair estimate, its interval and E[1/λx]."""
    a = _door_seen_across_gaps()
    p = a.posterior
    assert p is not None
    assert a.lambda_e is not None
    assert a.lambda_x is not None
    g = gate_from_area(a, (p["n_entry"], p["t_free_s"], p["n_exit"], p["t_occ_s"]))
    assert g.rates.lambda_e == a.lambda_e[0] > 0
    assert g.rates.lambda_x == a.lambda_x[0] > 0
    assert g.rates_interval == ((a.lambda_e[1], a.lambda_e[2]), (a.lambda_x[1], a.lambda_x[2]))
    assert g.rates.expected_wait == p["expected_wait_s"]
    # E[1/λx] of the posterior exceeds 1 / (its median λx)'s lower bound 1 / λx_hi, and is finite
    assert 1.0 / a.lambda_x[2] < g.rates.expected_wait < math.inf
    assert 0.0 < g.rates.occupancy < 1.0
    assert crossing(g, 0.0).p_blocked > 0.0


def test_a_gate_never_seen_entered_has_the_prior_entry_rate() -> None:
    """No entry in T s free: λe is the prior's 0.5 / T, so the gate is not certain to be open."""
    geo = GridGeometry(0.05, 0.0, 0.0, 6, 3)
    dyn = np.zeros(geo.shape, bool)
    dyn[1, 1:5] = True
    ne = np.zeros(geo.shape, np.int64)
    nx = np.where(dyn, 1, 0)
    areas, _ = find_areas(
        _layers(dyn, ne, nx, np.where(dyn, 200.0, 0.0), np.where(dyn, 20.0, 0.0)), geo, "markov", 86_400_000
    )
    p = areas[0].posterior
    assert p is not None
    g = gate_from_area(areas[0], (p["n_entry"], p["t_free_s"], p["n_exit"], p["t_occ_s"]))
    assert math.isclose(g.rates.lambda_e, 0.5 / 200.0)
    assert math.isclose(g.rates.lambda_x, 1.0 / 20.0)


def test_the_report_table_shows_the_pairs_that_drive_the_estimate() -> None:
    from dynmap_cli.io.report import areas_table

    row = areas_table([_door_seen_across_gaps().as_dict()])[2]
    assert "0.0 / 60.0; 4.0 of 10.0 pairs across gaps changed" in row
    plain = areas_table([_door(4, 300.0).as_dict()])[2]
    assert "| 4.0 / 300.0 |" in plain


def _door_events(toggles: NDArray[np.float64], cells: int = 20) -> tuple[GridGeometry, dict[str, NDArray[Any]], Any]:
    """A door leaf of ``cells`` cells in a row that each saw a change at every toggle (s), and its event log."""
    geo = GridGeometry(0.05, 0.0, 0.0, cells + 2, 3)
    dyn = np.zeros(geo.shape, bool)
    dyn[1, 1 : cells + 1] = True
    n = len(toggles)
    seconds = float(toggles[-1]) + 6.0
    ne = np.where(dyn, n - n // 2, 0)
    nx = np.where(dyn, n // 2, 0)
    tf = np.where(dyn, seconds / 2, 0.0)
    xs, ys = geo.cell_center(np.arange(1, cells + 1), np.ones(cells, np.int64))
    t = np.repeat(np.round(np.asarray(toggles) * 1e9).astype(np.int64), cells)
    x = np.tile(np.asarray(xs, np.float32), n)
    y = np.tile(np.asarray(ys, np.float32), n)
    return geo, _layers(dyn, ne, nx, tf, tf.copy()), (t, x, y)


def _width(toggles: NDArray[np.float64], *, with_log: bool = True) -> tuple[Area, float]:
    geo, layers, events = _door_events(toggles)
    areas, _ = find_areas(layers, geo, "markov", 86_400_000, event_log=events if with_log else None)
    assert len(areas) == 1
    a = areas[0]
    lo, hi = a.time_until_change_interval_s or (math.nan, math.nan)
    assert lo <= a.time_until_change_s <= hi
    return a, (hi - lo) / a.time_until_change_s


def test_near_periodic_dwells_give_a_narrower_interval_than_exponential_ones() -> None:
    """Same changes, same observed time: dwells ±20% around 6 s are far more precise than exponential ones."""
    rng = np.random.default_rng(3)
    n = 30
    regular = np.cumsum(6.0 * rng.uniform(0.8, 1.2, n))
    expo = np.cumsum(rng.exponential(6.0, n))
    expo *= regular[-1] / expo[-1]  # the same span: the same n and T for the posterior
    a_reg, w_reg = _width(regular)
    a_exp, w_exp = _width(expo)
    assert a_reg.posterior is not None
    assert a_exp.posterior is not None
    assert a_reg.posterior["changes"] == a_exp.posterior["changes"] == n
    assert a_reg.posterior["observed_s"] == a_exp.posterior["observed_s"]
    assert a_reg.posterior["dispersion"] < 0.1
    assert 0.5 < a_exp.posterior["dispersion"] < 2.0
    assert w_reg < 0.4 * w_exp
    # without the event log the interval is the Poisson count's, for both
    _a, w_plain = _width(regular, with_log=False)
    assert math.isclose(w_plain, _width(expo, with_log=False)[1], rel_tol=1e-9)
    assert w_reg < 0.4 * w_plain


def test_few_dwell_times_keep_the_dispersion_near_one() -> None:
    """Five changes of a periodic door are too few to overrule the exponential prior much."""
    a, _w = _width(np.array([6.0, 12.1, 17.9, 24.0, 30.1]))
    assert a.posterior is not None
    assert 0.6 <= a.posterior["dispersion"] <= 1.0
    assert a.posterior["dwell_cycles"] == 2.0
    # two changes bound one dwell, no cycle: φ = 1 exactly
    b, _w = _width(np.array([6.0, 12.1]))
    assert b.posterior is not None
    assert b.posterior["dispersion"] == 1.0


def test_changes_of_cells_seen_across_a_gap_bound_no_dwells() -> None:
    """Two sessions of a regular door with 20 s unwatched between them (a merge's seam): the seam's
    'dwell' would make the door look irregular; the cells seen across the gap give no cycles, and the
    area keeps φ = 1 (the chain's), never a fake long dwell."""
    rng = np.random.default_rng(5)
    first = np.cumsum(6.0 * rng.uniform(0.8, 1.2, 15))
    second = first[-1] + 20.0 + np.cumsum(6.0 * rng.uniform(0.8, 1.2, 15))
    labels = np.zeros((3, 22), np.int32)
    labels[1, 1:21] = 1
    geo, _l, events = _door_events(first)
    alone = float(dwell_dispersion(events, geo, labels, 1).phi[0])
    assert alone < 0.1  # one session: regular
    geo, _l, events = _door_events(np.r_[first, second])
    seam = np.zeros(geo.shape, bool)
    assert dwell_dispersion(events, geo, labels, 1, unwatched=seam).phi[0] > 3 * alone  # the seam as a dwell
    seam[1, 1:21] = True
    assert dwell_dispersion(events, geo, labels, 1, unwatched=seam).phi[0] == 1.0


def test_dwell_dispersion_of_exponential_chains_is_about_one() -> None:
    """Over many simulated chains of 40 exponential dwells of equal means φ scatters around 1, not below it."""
    rng = np.random.default_rng(7)
    phis = []
    for _ in range(60):
        geo, _, events = _door_events(np.cumsum(rng.exponential(10.0, 40)), cells=3)
        labels = np.zeros(geo.shape, np.int32)
        labels[1, 1:4] = 1
        phis.append(float(dwell_dispersion(events, geo, labels, 1).phi[0]))
    assert 0.85 < float(np.median(phis)) < 1.15


@settings(max_examples=60, deadline=None)
@given(
    n=st.floats(0.0, 500.0),
    t=st.floats(0.01, 1e5),
    phi=st.floats(DISPERSION_RANGE[0], DISPERSION_RANGE[1]),
)
def test_the_point_lies_inside_its_interval_at_any_dispersion(n: float, t: float, phi: float) -> None:
    med, lo, hi = rate_posterior(np.array([n]), np.array([t]), phi=np.array([phi]))
    assert lo[0] <= med[0] <= hi[0]
