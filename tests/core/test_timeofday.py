"""Time-of-day profiles: slots, per-slot statistics that merge exactly, pooling, the periodic model."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.merge import merge_states
from dynmap_cli.core.state import MapState
from dynmap_cli.core.timeofday import (
    BYTES_PER_SLOT,
    PROFILES,
    SLOT_STATS,
    Fold,
    SlotEstimates,
    add_slot_pairs,
    ensure_layers,
    fit_periodic,
    layer_name,
    n_slots,
    pooled,
    relax,
    slot_layer_specs,
    slot_names,
    week_slots,
)
from dynmap_cli.errors import DynmapError
from dynmap_cli.localtime import LocalClock

HOUR_NS = 3600 * 10**9


def test_profiles_slots_and_names() -> None:
    assert [n_slots(p) for p in PROFILES] == [0, 4, 24, 48]
    assert slot_names("day-parts") == ["night", "morning", "afternoon", "evening"]
    assert slot_names("weekday-hours")[24] == "weekend 00"
    ws = week_slots("weekday-hours")
    assert ws[4 * 24 + 9] == 9  # Friday 09
    assert ws[5 * 24 + 9] == 33  # Saturday 09
    assert BYTES_PER_SLOT == 40
    assert len(slot_layer_specs("hours")) == 24 * len(SLOT_STATS)
    with pytest.raises(ValueError, match="unknown time profile"):
        n_slots("minutes")


def test_cli_names_the_core_profiles() -> None:
    from dynmap_cli.cli import TIME_PROFILES

    assert TIME_PROFILES == PROFILES


def _stats(occ_s: list[float], free_s: list[float], pairs: list[tuple[int, int, int, int]]) -> dict[str, np.ndarray]:
    """Per-slot statistics of one cell/area from seconds and pair counts (00, 01, 10, 11) per slot."""
    s = len(occ_s)
    out = {k: np.zeros((1, s)) for k in SLOT_STATS}
    out["occ_ms"][0] = np.asarray(occ_s) * 1000
    out["free_ms"][0] = np.asarray(free_s) * 1000
    for i, (a, b, c, d) in enumerate(pairs):
        out["p00"][0, i], out["p01"][0, i], out["p10"][0, i], out["p11"][0, i] = a, b, c, d
        out["gap_ds"][0, i] = (a + b + c + d) * 6000  # 600 s gaps
    return out


def test_pooling_keeps_a_thin_slot_near_the_whole_day() -> None:
    # slot 0: three looks, all occupied; slot 1: no data; the whole day: occupancy 0.3
    st_ = _stats([8.0, 0.0], [0.0, 0.0], [(0, 1, 0, 2), (0, 0, 0, 0)])
    est = pooled(st_, np.asarray([0.3]), np.asarray([1e-3]))
    assert est.occupancy[0, 1] == pytest.approx(0.3)  # no data: the whole-day value
    assert est.kappa[0, 1] == pytest.approx(1e-3)  # its rate too (not the Gamma prior's median)
    assert est.lambda_e[0, 1] == pytest.approx(0.3e-3)
    assert 0.3 < est.occupancy[0, 0] < 0.8  # pulled toward 1 by three looks, not to 1
    # κ of the thin slot stays within a factor of a few of the whole day's, never wild
    assert 0.1 < est.kappa[0, 0] / 1e-3 < 10
    assert est.occupancy_lo[0, 0] < est.occupancy[0, 0] < est.occupancy_hi[0, 0]


def test_periodic_model_finds_a_daily_pattern_and_not_in_a_flat_one() -> None:
    hours = np.arange(24)
    closed = (hours < 8) | (hours >= 18)
    n = 30  # looks per slot
    office = _stats(
        [4.0 * n if c else 1.0 * n for c in closed],
        [0.0 if c else 3.0 * n for c in closed],
        [(0, 0, 0, n) if c else (int(0.8 * n), int(0.2 * n), 0, 0) for c in closed],
    )
    est = pooled(office, np.asarray([0.6]), np.asarray([1e-3]))
    # two folds of days with the same pattern: half of the looks each
    half = Fold(est.looks[0] / 2, est.occupied[0] / 2)
    model = fit_periodic("hours", est, (half, half), 0.6)
    assert model.kind == "steps"  # office hours: two runs of hours beat the harmonics' rounded edges
    assert model.name == "2 steps"
    assert model.at(np.asarray([3.5]))[0] > 0.8
    assert model.at(np.asarray([12.5]))[0] < 0.4
    rng = np.random.default_rng(3)
    k = rng.binomial(n, 0.5, 24)
    halves = [(int(n - v) // 2, int(n - v) - int(n - v) // 2, int(v) // 2, int(v) - int(v) // 2) for v in k]
    flat = _stats([2.0] * 24, [2.0] * 24, halves)
    est = pooled(flat, np.asarray([0.5]), np.asarray([1e-3]))
    # the other days' looks: independent draws of the same flat occupancy
    other = rng.binomial(n, 0.5, 24).astype(np.float64)
    folds = (Fold(est.looks[0], est.occupied[0]), Fold(np.full(24, float(n)), other))
    assert fit_periodic("hours", est, folds, 0.5).kind == "flat"
    assert fit_periodic("hours", est, None, 0.5).kind == "flat"  # one day: nothing to hold out, flat


def test_a_smooth_daily_pattern_chooses_harmonics() -> None:
    hours = np.arange(24) + 0.5
    p = 0.5 + 0.4 * np.cos(2 * np.pi * (hours - 14) / 24)
    n = 200.0  # pairs per slot of a fast chain: independent looks, the pair's ends independent
    pairs = [tuple(round(n * x) for x in ((1 - q) ** 2, (1 - q) * q, q * (1 - q), q**2)) for q in p]
    occ = _stats(list(4.0 * p), list(4.0 * (1 - p)), pairs)
    est = pooled(occ, np.asarray([0.5]), np.asarray([1.0]))  # a fast chain: independent looks
    half = Fold(est.looks[0] / 2, est.occupied[0] / 2)
    model = fit_periodic("hours", est, (half, half), 0.5)
    assert model.kind == "harmonics"
    assert model.periods_h[0] == 24.0
    assert abs(float(model.at(np.asarray([14.0]))[0]) - 0.9) < 0.05


def test_fit_steps_finds_the_runs_on_a_circle() -> None:
    from dynmap_cli.core.timeofday import fit_steps

    n = np.full(24, 10.0)
    k = np.where((np.arange(24) >= 8) & (np.arange(24) < 18), 2.0, 10.0)
    lab = fit_steps(k, n, 2)
    assert len(set(lab[8:18])) == 1
    assert len(set(np.r_[lab[:8], lab[18:]])) == 1  # the night wraps around midnight: one run
    assert lab[12] != lab[3]
    assert (fit_steps(k, n, 1) == 0).all()


def test_effective_looks_shrink_with_correlated_visits() -> None:
    from dynmap_cli.core.timeofday import looks

    st_ = _stats([0.0], [4.0], [(24, 0, 0, 0)])  # 24 pairs 600 s apart
    n_fast, _ = looks(st_, np.asarray([0.1]))
    n_slow, _ = looks(st_, np.asarray([1.0 / 1800.0]))
    assert n_fast[0, 0] == pytest.approx(25.0)  # independent looks, plus one for watching
    rho = np.exp(-600.0 / 1800.0)
    assert n_slow[0, 0] == pytest.approx(24 * (1 - rho) / (1 + rho) + 1.0)


def test_relax_goes_from_the_last_state_to_the_model() -> None:
    a = np.asarray
    p = relax(a([0.2, 0.2, 0.2]), a([1.0, 1.0, np.nan]), a([1e-3] * 3), a([0.0, 1e5, 10.0]))
    assert p[0] == pytest.approx(1.0)
    assert p[1] == pytest.approx(0.2, abs=1e-6)
    assert p[2] == pytest.approx(0.2)  # unknown last state: the model


def _random_state(rng: np.random.Generator, geo: GridGeometry, t0: int, clock: LocalClock) -> MapState:
    s = MapState.empty(geo)
    s.time_profile, s.timezone = clock.profile, clock.timezone
    ensure_layers(s.layers, clock.profile, geo.shape)
    for name in s.layers:
        if name.startswith("tod_"):
            s.layers[name][:] = rng.integers(0, 50, geo.shape).astype(s.layers[name].dtype)
    seen = rng.random(geo.shape) < 0.7
    s.layers["m_head_state"] = np.where(seen, rng.integers(0, 2, geo.shape), -1).astype(np.int8)
    s.layers["m_head_ns"] = np.where(seen, t0 + rng.integers(0, HOUR_NS, geo.shape), -1).astype(np.int64)
    s.layers["m_tail_state"] = np.where(seen, rng.integers(0, 2, geo.shape), -1).astype(np.int8)
    s.layers["m_tail_ns"] = np.where(seen, t0 + HOUR_NS + rng.integers(0, HOUR_NS, geo.shape), -1).astype(np.int64)
    s.layers["m_last_obs_ns"] = s.layers["m_tail_ns"].copy()
    s.last_scan_ns = int(s.layers["m_tail_ns"].max())
    return s


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), order=st.permutations([0, 1, 2]))
def test_per_slot_statistics_merge_exactly_in_any_order(seed: int, order: list[int]) -> None:
    """Sums plus the joining pairs, each at its gap's midpoint slot, whatever the order and grouping."""
    rng = np.random.default_rng(seed)
    geo = GridGeometry(0.05, 0.0, 0.0, 6, 5)
    clock = LocalClock("hours", "Europe/Berlin")
    t0 = 1_700_000_000 * 10**9
    states = [_random_state(rng, geo, t0 + k * 5 * HOUR_NS, clock) for k in range(3)]
    shuffled = [states[i] for i in order]
    one = merge_states(shuffled, clock=clock)
    # grouped: two sessions next to each other in time first (a session between two merged ones cannot be
    # exact, docs/markov.md), in the order given
    pair = [s for s in shuffled if s is not states[0]]
    two = merge_states([merge_states(pair, clock=clock), states[0]][:: 1 if order[0] else -1], clock=clock)
    # expected: the sums, plus each session's tail joined to the next one's head at the midpoint's slot
    want = {k: sum(s.layers[k].astype(np.int64) for s in states) for k in one.layers if k.startswith("tod_")}
    # per cell, the sessions that saw it in time order; each one's tail joins the next one's head
    extra = {k: np.zeros(geo.cells, np.int64) for k in want}
    for cell in range(geo.cells):
        seen = [s for s in states if s.layers["m_head_state"].reshape(-1)[cell] >= 0]
        for a, b in itertools.pairwise(seen):
            end = int(b.layers["m_head_ns"].reshape(-1)[cell])
            gap = end - int(a.layers["m_tail_ns"].reshape(-1)[cell])
            slot = int(clock.slots(np.asarray([end - gap // 2]))[0])
            d, x = int(a.layers["m_tail_state"].reshape(-1)[cell]), int(b.layers["m_head_state"].reshape(-1)[cell])
            extra[layer_name(slot, f"p{d}{x}")][cell] += 1
            if clock.even_days(np.asarray([end - gap // 2]))[0]:
                extra[layer_name(slot, f"e_p{d}{x}")][cell] += 1
            extra[layer_name(slot, "gap_ds")][cell] += (gap + 50_000_000) // 100_000_000
    want = {k: v + extra[k].reshape(geo.shape) for k, v in want.items()}
    for k, v in want.items():
        assert np.array_equal(one.layers[k].astype(np.int64), v), k
        assert np.array_equal(two.layers[k], one.layers[k]), k


def test_merge_refuses_other_profiles_and_time_zones() -> None:
    geo = GridGeometry(0.05, 0.0, 0.0, 3, 3)
    a, b = MapState.empty(geo), MapState.empty(geo)
    a.time_profile, b.time_profile = "hours", "day-parts"
    ensure_layers(a.layers, "hours", geo.shape)
    ensure_layers(b.layers, "day-parts", geo.shape)
    with pytest.raises(DynmapError, match=r"map 2: time profile day-parts \(UTC\) differs from hours"):
        merge_states([a, b], clock=LocalClock("hours", "UTC"))
    b = MapState.empty(geo)
    b.time_profile, b.timezone = "hours", "Europe/Berlin"
    with pytest.raises(DynmapError, match="differs"):
        merge_states([a, b], clock=LocalClock("hours", "UTC"))


def test_add_slot_pairs_uses_the_midpoint() -> None:
    geo = GridGeometry(0.05, 0.0, 0.0, 2, 1)
    lay: dict[str, np.ndarray] = {}
    ensure_layers(lay, "hours", geo.shape)
    clock = LocalClock("hours", "UTC")
    midnight = 1_700_006_400 * 10**9  # 2023-11-15 00:00 UTC
    # a 2 h gap ending at 01:00 has its midpoint at 00:00 -> slot 0; one ending at 04:30 with 1 h -> 04
    add_slot_pairs(
        lay,
        clock,
        np.asarray([0, 1]),
        np.asarray([0, 1]),
        np.asarray([1, 1]),
        np.asarray([2 * HOUR_NS, HOUR_NS]),
        np.asarray([midnight + HOUR_NS, midnight + 4 * HOUR_NS + HOUR_NS // 2]),
    )
    assert lay[layer_name(0, "p01")].reshape(-1)[0] == 1
    assert lay[layer_name(4, "p11")].reshape(-1)[1] == 1
    assert lay[layer_name(0, "gap_ds")].reshape(-1)[0] == 72_000
    whole = [v for k, v in lay.items() if k.endswith(("_p01", "_p11")) and "_e_" not in k]
    assert math.isclose(sum(int(v.sum()) for v in whole), 2)
    # 2023-11-15 is day 19 676 since 1970-01-01: an even date, so both pairs are in the even-date fold too
    assert sum(int(v.sum()) for k, v in lay.items() if k.endswith(("e_p01", "e_p11"))) == 2


def test_one_standard_error_prefers_fewer_harmonics() -> None:
    from dynmap_cli.core.timeofday import one_standard_error

    rng = np.random.default_rng(0)
    base = rng.normal(-10, 1, 24)
    noisy = base + np.tile([1.1, -1.0], 12)  # better on average by far less than its spread
    clear = base + 3.0  # better in every slot
    assert one_standard_error([float(base.sum()), float(noisy.sum())], [base, noisy]) == 0
    assert one_standard_error([float(base.sum()), float(clear.sum())], [base, clear]) == 1
    assert one_standard_error([], []) == 0


def _chain_looks(seed: int, days: int = 4, every: float = 600.0, mean_s: float = 1800.0) -> dict[str, np.ndarray]:
    """Per-hour statistics of a stationary chain (mean closed = mean open = ``mean_s``) seen every ``every`` s."""
    rng = np.random.default_rng(seed)
    end = days * 86400.0
    toggles = np.cumsum(rng.exponential(mean_s, int(3 * end / mean_s)))
    at = np.arange(0.0, end, every)
    first = int(rng.random() < 0.5)
    state = (np.searchsorted(toggles, at, side="right") + first) % 2
    out = {k: np.zeros((1, 24)) for k in SLOT_STATS}
    hour = ((at // 3600) % 24).astype(int)
    np.add.at(out["occ_ms"][0], hour[state == 1], 4000.0)
    np.add.at(out["free_ms"][0], hour[state == 0], 4000.0)
    mid = (((at[1:] - every / 2) // 3600) % 24).astype(int)
    for a in (0, 1):
        for b in (0, 1):
            np.add.at(out[f"p{a}{b}"][0], mid[(state[:-1] == a) & (state[1:] == b)], 1.0)
    np.add.at(out["gap_ds"][0], mid, every * 10)
    return out


def test_slot_intervals_of_a_stationary_chain_hold_its_occupancy_at_about_their_level() -> None:
    # four days of looks every 10 min at a chain changing every 30 min: successive looks are correlated;
    # the 90% intervals of the 24 hourly slots should hold the whole-day occupancy about 90% of the time
    inside = []
    for seed in range(16):
        st_ = _chain_looks(seed)
        t = st_["occ_ms"].sum() + st_["free_ms"].sum()
        day = float(st_["occ_ms"].sum() / t)
        est = pooled(st_, np.asarray([day]), np.asarray([2 / 1800.0]))
        inside.append(float(((est.occupancy_lo[0] <= day) & (day <= est.occupancy_hi[0])).mean()))
    assert 0.85 <= float(np.mean(inside)) <= 0.98, inside


def test_weekday_data_alone_cannot_choose_weekly_harmonics_nor_leave_zero_to_one() -> None:
    # two weekdays of a door with a mild daily pattern, no weekend: the week's periods are not identifiable
    hours = np.arange(24) + 0.5
    for seed in range(4):
        rng = np.random.default_rng(seed)
        p = 0.5 + 0.2 * np.cos(2 * np.pi * (hours - 14) / 24)
        looks = np.r_[np.full(24, 20.0), np.zeros(24)]
        folds = tuple(Fold(looks, np.r_[rng.binomial(20, p).astype(np.float64), np.zeros(24)]) for _ in range(2))
        n = folds[0].looks + folds[1].looks
        k = folds[0].occupied + folds[1].occupied
        y = (k + 4 * 0.5) / (n + 4)
        z = np.zeros((1, 48))
        est = SlotEstimates(n[None], k[None], y[None], z, z, z, z, z, z, z)
        model = fit_periodic("weekday-hours", est, (folds[0], folds[1]), 0.5)
        assert all(period <= 24.0 for period in model.periods_h)
        assert all(abs(c) <= 1.0 for c in model.coef)
        # the model before clipping stays a probability over the whole week
        h = np.arange(0, 168, 0.25)
        v = np.full(h.shape, model.coef[0])
        for i, period in enumerate(model.periods_h):
            v = v + model.coef[1 + 2 * i] * np.cos(2 * np.pi * h / period)
            v = v + model.coef[2 + 2 * i] * np.sin(2 * np.pi * h / period)
        assert v.min() >= 0.0
        assert v.max() <= 1.0
