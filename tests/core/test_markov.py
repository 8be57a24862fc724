"""The Markov estimator's filter and statistics (spec §4), with the constants' justification."""

from __future__ import annotations

import numpy as np
import pytest

from dynmap_cli.core.estimator import LaserScanMaps
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.markov import L_CLAMP, MarkovEstimator, MarkovParams, pooled_rate, rate_layers
from dynmap_cli.core.state import MapState

W = H = 9
C = 4 * W + 4  # the cell under test, in the middle
SPANS = np.array([[y, 0, W] for y in range(H)], np.int64)  # every cell observed
S = 1_000_000_000


class Cell:
    """Feeds hand-made scans to a Markov estimator on a 9 x 9 grid."""

    def __init__(self, max_gap: float = 1.0) -> None:
        self.state = MapState.empty(GridGeometry(0.05, 0.0, 0.0, W, H))
        self.est = MarkovEstimator(MarkovParams(max_gap_ns=round(max_gap * 1e9)))
        self.code = 2
        self.t = 0

    def scan(self, hits: list[int], *, dt: float = 0.2, observed: bool = True) -> None:
        self.t += round(dt * S)
        self.code += 2
        cur = np.full(W * H, self.code if observed else 0, np.int32)
        cur[hits] = self.code + 1
        h = np.array(hits, np.int64)
        maps = LaserScanMaps(cur, 0, cur, self.code, h, h, SPANS if observed else np.zeros((0, 3), np.int64))
        self.est.on_scan(self.state, maps, self.t)

    def layer(self, name: str) -> float:
        return float(self.state.layers[name].reshape(-1)[C])

    @property
    def changes(self) -> int:
        return int(self.layer("n_entry") + self.layer("n_exit"))


def test_an_isolated_cell_hit_in_a_third_of_the_scans_never_flips() -> None:
    cell = Cell()
    for i in range(300):
        cell.scan([C] if i % 3 == 0 else [])
    assert cell.changes == 0
    assert cell.layer("m_state") == 0  # it settles as free


def test_a_wall_edge_hit_in_a_third_of_the_scans_never_flips() -> None:
    wall = [4 * W + x for x in range(5, 9)]  # the wall ends next to the cell
    cell = Cell()
    for i in range(300):
        cell.scan(wall + ([C] if i % 3 == 0 else []))
    assert cell.changes == 0
    assert cell.layer("m_state") == 1


def test_a_door_that_closes_flips_within_two_scans_and_opens_within_four() -> None:
    cell = Cell()
    for _ in range(10):
        cell.scan([])
    assert cell.layer("m_state") == 0
    cell.scan([C])
    assert cell.layer("m_state") == 0
    cell.scan([C])
    assert cell.layer("m_state") == 1  # closed after 2 scans
    for _ in range(5):
        cell.scan([C])
    assert cell.layer("m_logodds") == pytest.approx(L_CLAMP)
    for k in range(1, 5):
        cell.scan([])
        assert cell.layer("m_state") == (0 if k == 4 else 1)  # open after 4 scans
    assert (cell.layer("n_entry"), cell.layer("n_exit")) == (1, 1)


def test_observed_time_per_state() -> None:
    cell = Cell()
    for _ in range(5):  # first scan: no previous observation; state confirmed at the 3rd
        cell.scan([])
    free_before = cell.layer("t_free")
    assert free_before == pytest.approx(0.4)  # counted from the confirmation on: 2 intervals of 0.2 s
    for _ in range(10):
        cell.scan([C])
    assert cell.layer("t_free") == pytest.approx(free_before + 0.4)  # until the flip at the 2nd hit
    assert cell.layer("t_occ") == pytest.approx(8 * 0.2)


def test_gaps_longer_than_max_gap_count_neither_time_nor_change() -> None:
    cell = Cell(max_gap=1.0)
    for _ in range(5):
        cell.scan([])
    t_free = cell.layer("t_free")
    cell.scan([C], dt=5.0)  # seen again after 5 s, now hit
    assert cell.layer("t_free") == t_free
    cell.scan([C])
    assert cell.layer("m_state") == 1
    # the flip shows 0.2 s after the gap: it may have happened during the gap, so it is not counted
    assert cell.layer("n_entry") == 0
    for _ in range(10):  # 2 s later: settled
        cell.scan([C])
    for _ in range(4):
        cell.scan([])
    assert cell.layer("m_state") == 0
    assert cell.layer("n_exit") == 1  # a change seen while observed without a gap is counted


def test_unobserved_scans_change_nothing() -> None:
    cell = Cell()
    for _ in range(5):
        cell.scan([])
    before = {k: cell.layer(k) for k in ("t_free", "t_occ", "m_logodds", "m_state")}
    cell.scan([], observed=False)
    assert {k: cell.layer(k) for k in before} == before


def test_finalize_layers_and_rates() -> None:
    cell = Cell()
    for cycle in range(10):  # a door toggling every 2 s at 5 Hz
        for _ in range(10):
            cell.scan([C] if cycle % 2 else [])
    cell.est.finalize(cell.state, cell.t)
    n = cell.changes
    assert n == 9
    total = cell.layer("t_occ") + cell.layer("t_free")
    # the area rule needs the whole 10 x 10 square known: the middle of a 9 x 9 grid is too near the border
    assert cell.layer("dynamic") == 0
    lay = cell.state.layers
    rates = rate_layers(lay)
    mean = float(rates["mean_time_until_change"].reshape(-1)[C])
    assert mean == pytest.approx(total / n, rel=1e-6)
    assert mean == pytest.approx(2.0, rel=0.1)
    le = float(rates["lambda_e"].reshape(-1)[C])
    assert float(rates["lambda_e_lo"].reshape(-1)[C]) < le < float(rates["lambda_e_hi"].reshape(-1)[C])
    pi = float(rates["occupancy_long_run"].reshape(-1)[C])
    assert 0.3 < pi < 0.7
    assert cell.layer("dynamic_trend") == cell.layer("m_state")
    est = MarkovEstimator(MarkovParams(area_size=1))
    est.finalize(cell.state, cell.t)
    assert cell.layer("dynamic") == 0  # area rule: never observed by the counting map here
    cell.state.layers["visits"][:] = 1
    est.finalize(cell.state, cell.t)
    assert cell.layer("dynamic") == pytest.approx(1000 * total / n, abs=1)


def test_pooled_rate_interval() -> None:
    rate, lo, hi = pooled_rate(20, 100.0)
    assert rate == pytest.approx(0.2)
    assert lo < 0.2 < hi
    assert hi - lo < pooled_rate(2, 10.0)[2] - pooled_rate(2, 10.0)[1]
