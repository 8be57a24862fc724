"""A surface seen beside itself is no change (core/markov/surface.py), on layers built by hand."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.markov.estimator import MarkovEstimator, MarkovParams
from dynmap_cli.core.markov.surface import (
    EDGE_SHARE,
    MIN_SCANS,
    RARE_SHARE,
    SHARE,
    SURFACE_READS,
    beside_static_surface,
    reach_cells,
    static_surface,
)
from dynmap_cli.core.merge import ADDITIVE
from dynmap_cli.core.state import PAIR_COUNTS, MapState

S = 1_000_000_000
GEO = GridGeometry(0.05, 0.0, 0.0, 30, 20)
WALL = 10  # the wall's row
FRONT = 9  # the row in front of its face


def _room() -> MapState:
    """Every cell seen free by 200 scans for 100 s, a wall along row WALL hit by nearly all of them."""
    state = MapState.empty(GEO)
    lay = state.layers
    lay["visits"][:] = 200
    lay["t_free"][:] = 100.0
    lay["hits"][WALL, :] = 196
    lay["t_free"][WALL, :] = 0.0
    lay["t_occ"][WALL, :] = 100.0
    return state


def _changed_pairs(lay: dict[str, NDArray[Any]], rows: Any, cols: Any, n: int) -> None:
    """``n`` changed and ``n`` unchanged pairs across 60 s gaps at the cells."""
    lay["pair_3_01"][rows, cols] = n // 2
    lay["pair_3_10"][rows, cols] = n - n // 2
    lay["pair_3_00"][rows, cols] = n
    lay["pair_3_gap_ds"][rows, cols] = 3 * n * 600


def _dynamic(state: MapState) -> NDArray[np.bool_]:
    MarkovEstimator(MarkovParams(area_size=1)).finalize(state, 100 * S)
    return np.asarray(state.layers["dynamic"] > 0)


def test_the_cells_in_front_of_a_wall_that_change_across_gaps_are_not_dynamic() -> None:
    state = _room()
    _changed_pairs(state.layers, FRONT, slice(5, 25), 6)
    assert static_surface(state.layers)[WALL].all()
    beside = beside_static_surface(state.layers, GEO.resolution)
    assert beside[FRONT].all()
    assert beside[WALL + 1].all()
    assert beside[WALL].all()  # the surface itself is no rate cell either
    assert not beside[: FRONT - 1].any()
    assert not beside[WALL + 2 :].any()
    assert not _dynamic(state)[FRONT].any()


def test_the_same_changes_away_from_any_surface_are_dynamic() -> None:
    state = _room()
    _changed_pairs(state.layers, 3, slice(5, 25), 6)
    assert _dynamic(state)[3, 5:25].all()


def test_watched_flips_beside_a_wall_are_not_dynamic_either() -> None:
    state = _room()
    state.layers["n_entry"][FRONT, 5:25] = 4
    state.layers["n_exit"][FRONT, 5:25] = 4
    assert not _dynamic(state)[FRONT].any()
    state = _room()
    state.layers["n_entry"][3, 5:25] = 4
    state.layers["n_exit"][3, 5:25] = 4
    assert _dynamic(state)[3, 5:25].all()


def test_a_door_leaf_is_no_static_surface() -> None:
    """A leaf hit while closed (half the time) and changing: its cells stay dynamic, its ends next to a frame not."""
    state = _room()
    lay = state.layers
    lay["hits"][WALL, 10:20] = 100  # the doorway in the wall: a leaf closed half of the time
    lay["n_entry"][WALL, 10:20] = 5
    lay["n_exit"][WALL, 10:20] = 5
    lay["t_occ"][WALL, 10:20] = 50.0
    lay["t_free"][WALL, 10:20] = 50.0
    static = static_surface(lay)
    assert not static[WALL, 10:20].any()
    dyn = _dynamic(state)
    assert dyn[WALL, 11:19].all()  # the leaf, but for its ends beside the frame
    assert not dyn[WALL, 10]
    assert not dyn[WALL, 19]


def test_a_surface_needs_enough_scans_a_high_share_and_no_changes() -> None:
    lay = _room().layers
    lay["visits"][WALL, 0] = MIN_SCANS - 1
    lay["hits"][WALL, 0] = MIN_SCANS - 1
    lay["hits"][WALL, 1] = int(SHARE * 200) - 1
    lay["n_exit"][WALL, 2] = 2  # as many changes as a dynamic cell needs (--min-events 2)
    _changed_pairs(lay, WALL, 3, 4)  # half of its pairs changed
    static = static_surface(lay)
    assert not static[WALL, :4].any()
    assert static[WALL, 4:].all()


def test_a_door_closed_most_of_the_time_that_changes_while_nobody_watches_is_no_surface() -> None:
    """Hit in 94% of its scans and no change watched, but its pairs across gaps changed: it is dynamic, not a wall."""
    state = _room()
    lay = state.layers
    lay["hits"][WALL, 10:20] = 188
    lay["pair_3_11"][WALL, 10:20] = 250
    lay["pair_3_10"][WALL, 10:20] = 7
    lay["pair_3_01"][WALL, 10:20] = 7
    lay["pair_3_gap_ds"][WALL, 10:20] = 264 * 600
    assert not static_surface(lay)[WALL, 10:20].any()
    dyn = _dynamic(state)
    assert dyn[WALL, 11:19].all()


def test_the_estimator_counts_the_cells_it_keeps_from_being_dynamic() -> None:
    state = _room()
    _changed_pairs(state.layers, FRONT, slice(5, 25), 6)
    est = MarkovEstimator(MarkovParams(area_size=1))
    est.finalize(state, 100 * S)
    assert est.beside_surface_cells == 20
    off = _room()
    _changed_pairs(off.layers, FRONT, slice(5, 25), 6)
    MarkovEstimator(MarkovParams(area_size=1, beside_surface=False)).finalize(off, 100 * S)
    assert np.count_nonzero(off.layers["dynamic"][FRONT]) == 20


def test_the_reach_is_at_least_a_cell() -> None:
    assert reach_cells(0.05) == 1
    assert reach_cells(0.1) == 1
    assert reach_cells(0.02) == 2
    assert reach_cells(0.01) == 5


def test_the_rule_reads_additive_layers_only() -> None:
    """What the rule reads merges by adding (the pair counts: adding, plus the pair that joins two sessions,
    which one log of the same sessions counts too), so merged sessions judge it as one log of them does."""
    assert set(SURFACE_READS) <= set(ADDITIVE) | set(PAIR_COUNTS)


def _wall_end() -> MapState:
    """The wall of :func:`_room` ending at column 15: its end cell, half covered, hit in 60% of its scans.

    The cells past the end were seen as the room's; the cell just past the end was hit by 3 of its 200 scans
    (the wall's end seen a cell off) and changed twice, watched.
    """
    state = _room()
    lay = state.layers
    lay["hits"][WALL, 16:] = 0
    lay["t_free"][WALL, 16:] = 100.0
    lay["t_occ"][WALL, 16:] = 0.0
    lay["hits"][WALL, 15] = 120
    lay["hits"][WALL, 16] = 3
    lay["n_entry"][WALL, 16] = 1
    lay["n_exit"][WALL, 16] = 1
    return state


def test_a_cell_beside_a_walls_end_hit_now_and_then_is_not_dynamic() -> None:
    state = _wall_end()
    assert not static_surface(state.layers)[WALL, 15]  # under SHARE: no surface of the strict rule
    assert static_surface(state.layers, share=EDGE_SHARE)[WALL, 15]
    assert beside_static_surface(state.layers, GEO.resolution)[WALL, 16]
    assert not _dynamic(state)[WALL, 16]


def test_a_cell_beside_a_walls_end_hit_more_often_keeps_its_changes() -> None:
    """A door leaf's end next to its frame is hit whenever the door is closed: well above RARE_SHARE."""
    state = _wall_end()
    state.layers["hits"][WALL, 16] = int(RARE_SHARE * 200) + 1
    assert not beside_static_surface(state.layers, GEO.resolution)[WALL, 16]
    assert _dynamic(state)[WALL, 16]


def test_a_wall_with_a_changed_pair_now_and_then_is_a_static_surface() -> None:
    """Two changed pairs of 150 on a wall hit in 92% of its scans: pose noise, not a door (that one: 5%)."""
    state = _room()
    lay = state.layers
    lay["hits"][WALL, :] = 184
    lay["pair_3_11"][WALL, :] = 148
    lay["pair_3_10"][WALL, :] = 1
    lay["pair_3_01"][WALL, :] = 1
    lay["pair_3_gap_ds"][WALL, :] = 150 * 600
    assert static_surface(lay)[WALL].all()
    assert not _dynamic(state)[WALL].any()
    lay["pair_3_10"][WALL, :] = 3  # 4 of 152: more than NOISE_PAIR_SHARE
    lay["pair_3_01"][WALL, :] = 1
    assert not static_surface(lay)[WALL].any()
