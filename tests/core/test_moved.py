"""Moved objects (docs/markov.md, "Moved objects"): the rule, on layers built by hand."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.markov.moved import (
    APPEARED,
    HOLD_S,
    REMOVED,
    find_moved_areas,
    moved_layer,
    moved_static,
)
from dynmap_cli.core.state import MapState

S = 1_000_000_000
GEO = GridGeometry(0.05, 0.0, 0.0, 40, 30)
CHANGE = 30 * S  # when the object moved
END = 60 * S


def _free_room() -> dict[str, NDArray[Any]]:
    """Every cell seen free from 0 to 60 s, no change."""
    lay = MapState.empty(GEO).layers
    lay["m_head_state"][:] = 0
    lay["m_head_ns"][:] = 0
    lay["m_tail_state"][:] = 0
    lay["m_tail_ns"][:] = END
    lay["t_free"][:] = 60.0
    lay["visits"][:] = 300
    return lay


def _change(lay: dict[str, NDArray[Any]], rows: slice, cols: slice, old: int, *, across_gap: bool = False) -> None:
    """The cells ``rows, cols`` were ``old`` until 29.8 s and the other state from 30 s to the end."""
    new = 1 - old
    lay["m_head_state"][rows, cols] = old
    lay["m_tail_state"][rows, cols] = new
    lay["t_occ"][rows, cols] = 30.0 if old == 1 else 29.8
    lay["t_free"][rows, cols] = 29.8 if old == 1 else 30.0
    if across_gap:  # not seen happening: a pair across a gap (gap bin 0) whose states differ
        lay[f"pair_0_{old}{new}"][rows, cols] = 1
    else:
        lay["n_exit" if old == 1 else "n_entry"][rows, cols] = 1
    lay["m_moved_from_ns"][rows, cols] = CHANGE - S // 5
    lay["m_moved_to_ns"][rows, cols] = CHANGE


def _wall(lay: dict[str, NDArray[Any]], rows: slice, cols: slice) -> None:
    """A static wall: seen occupied from the start, never changed."""
    lay["m_head_state"][rows, cols] = 1
    lay["m_tail_state"][rows, cols] = 1
    lay["t_occ"][rows, cols] = 60.0
    lay["t_free"][rows, cols] = 0.0


def test_a_box_taken_away_is_a_removed_object() -> None:
    lay = _free_room()
    _change(lay, slice(10, 12), slice(10, 26), old=1)  # the face of a box the sensor saw, 2 x 16 cells
    code = moved_layer(lay, GEO.resolution)
    assert (code[10:12, 10:26] == REMOVED).all()
    assert int((code != 0).sum()) == 32
    areas, labels = find_moved_areas(lay, GEO)
    assert [(a.direction, a.cells) for a in areas] == [("removed", 32)]
    assert areas[0].changed_by_s == pytest.approx(30.0)
    assert areas[0].changed_after_s == pytest.approx(29.8)
    assert areas[0].held_s == pytest.approx(30.0)
    assert int((labels == areas[0].id).sum()) == 32


def test_a_box_put_down_is_an_appeared_object() -> None:
    lay = _free_room()
    _change(lay, slice(10, 12), slice(10, 26), old=0)
    code = moved_layer(lay, GEO.resolution)
    assert (code[10:12, 10:26] == APPEARED).all()
    assert int((code != 0).sum()) == 32
    data = np.zeros(GEO.shape, np.int8)
    assert (moved_static(data, code)[10:12, 10:26] == 100).all()  # the planner's new static state


def test_a_box_gone_while_nobody_watched_is_removed() -> None:
    """The change seen only across a gap (a patrol's next visit finds the box gone)."""
    lay = _free_room()
    _change(lay, slice(10, 12), slice(10, 26), old=1, across_gap=True)
    assert (moved_layer(lay, GEO.resolution)[10:12, 10:26] == REMOVED).all()


@pytest.mark.parametrize("toward_sensor", [True, False])
def test_a_wall_seen_one_cell_off_is_no_move(toward_sensor: bool) -> None:
    """A pose error moves a wall's cells by one: "removed here, appeared next to it" is no moved object."""
    lay = _free_room()
    _wall(lay, slice(20, 21), slice(0, 40))  # the wall's far row, occupied all the time
    # the wall's face row 19 seen occupied, then free (the wall seen one cell farther away) ...
    _change(lay, slice(19, 20), slice(0, 40), old=1)
    if toward_sensor:  # ... or row 18 in front of it seen free, then occupied (one cell nearer)
        _change(lay, slice(19, 20), slice(0, 40), old=1)
        _change(lay, slice(18, 19), slice(0, 40), old=0)
    assert not moved_layer(lay, GEO.resolution).any()


def test_a_change_beside_a_wall_whose_state_was_never_confirmed_is_no_move() -> None:
    """Sparse scans: the wall's filter never held a state, but the scans hit it; the row beside it that
    was seen occupied once and then free is the wall seen one cell off, not a removed object."""
    lay = _free_room()
    wall = (slice(20, 21), slice(0, 40))
    lay["m_head_state"][wall] = -1
    lay["m_tail_state"][wall] = -1
    lay["t_free"][wall] = 0.0
    lay["hits"][wall] = 200  # of 300 scans that saw it
    _change(lay, slice(19, 20), slice(0, 40), old=1)
    assert not moved_layer(lay, GEO.resolution).any()
    lay["hits"][wall] = 30  # hit in a tenth of the scans: no surface, the change stands
    assert (moved_layer(lay, GEO.resolution)[19] == REMOVED).all()


def test_a_wall_shifted_by_one_cell_is_no_move() -> None:
    """The whole wall one cell over: its old row removed, the new row next to it appeared."""
    lay = _free_room()
    _change(lay, slice(20, 21), slice(0, 40), old=1)
    _change(lay, slice(21, 22), slice(0, 40), old=0)
    assert not moved_layer(lay, GEO.resolution).any()


def test_a_new_state_held_too_briefly_is_no_move() -> None:
    lay = _free_room()
    _change(lay, slice(10, 12), slice(10, 26), old=1)
    lay["m_tail_ns"][10:12, 10:26] = CHANGE + round((HOLD_S - 1) * S)
    assert not moved_layer(lay, GEO.resolution).any()


def test_a_cell_that_changed_twice_is_no_move() -> None:
    lay = _free_room()
    _change(lay, slice(10, 12), slice(10, 26), old=1)
    lay["n_entry"][10:12, 10:26] = 1
    assert not moved_layer(lay, GEO.resolution).any()


def test_a_speckle_is_no_object() -> None:
    lay = _free_room()
    _change(lay, slice(10, 11), slice(10, 13), old=1)  # three cells: fewer than MIN_CELLS
    assert not moved_layer(lay, GEO.resolution).any()


def test_a_statistics_file_without_the_change_times_has_no_moved_object() -> None:
    lay = _free_room()
    _change(lay, slice(10, 12), slice(10, 26), old=1)
    del lay["m_moved_to_ns"]
    assert not moved_layer(lay, GEO.resolution).any()
