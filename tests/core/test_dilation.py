"""The dilation rule of spec §3.7 on hand-made grids."""

from __future__ import annotations

import numpy as np

from dynmap_cli.core.dilation import dilate

LIMIT = 86_400_000


def _grid(rows: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """'.' known 0, '#' unknown, digits: dynamic value in seconds * 1000."""
    dyn = np.zeros((len(rows), len(rows[0])), np.uint32)
    known = np.ones(dyn.shape, bool)
    for y, row in enumerate(rows):
        for x, ch in enumerate(row):
            if ch == "#":
                known[y, x] = False
            elif ch.isdigit():
                dyn[y, x] = int(ch) * 1000
    return dyn, known


def test_vertical_gap_within_k_is_filled_with_the_mean() -> None:
    dyn, known = _grid(["2", ".", ".", "4"])  # A at 0, B at 3: gap 3 <= 2k for k = 3
    out = dilate(dyn, known, 7, LIMIT)
    assert out[:, 0].tolist() == [2000, 3000, 3000, 4000]


def test_gap_longer_than_2k_is_not_filled() -> None:
    dyn, known = _grid(["2", ".", ".", ".", ".", ".", ".", "4"])  # gap 7 > 2k = 6
    out = dilate(dyn, known, 7, LIMIT)
    assert out[:, 0].tolist() == [2000, 0, 0, 0, 0, 0, 0, 4000]


def test_unknown_cells_are_not_filled_and_need_a_known_cell_with_both_in_reach() -> None:
    dyn, known = _grid(["2", "#", ".", "4"])
    out = dilate(dyn, known, 7, LIMIT)
    assert out[:, 0].tolist() == [2000, 0, 3000, 4000]
    dyn, known = _grid(["2", "#", "#", "#", "#", ".", "4"])  # the only known cell has A at 5 > k
    out = dilate(dyn, known, 7, LIMIT)
    assert out[:, 0].tolist() == [2000, 0, 0, 0, 0, 0, 4000]


def test_horizontal_pass_runs_on_the_vertical_result() -> None:
    dyn, known = _grid(
        [
            "2..",
            "...",
            "2.4",
        ]
    )
    out = dilate(dyn, known, 3, LIMIT)  # k = 1: gaps of at most 2
    # vertical: column 0 fills (1,0) with 2000; horizontal: row 2 fills (2,1) with 3000,
    # row 1 has only (1,0) dynamic, row 0 only (0,0)
    assert out.tolist() == [[2000, 0, 0], [2000, 0, 0], [2000, 3000, 4000]]


def test_input_is_not_modified_and_order_does_not_matter() -> None:
    rng = np.random.default_rng(1)
    dyn = np.where(rng.random((40, 50)) < 0.1, rng.integers(1, 10**6, (40, 50)), 0).astype(np.uint32)
    known = rng.random((40, 50)) < 0.9
    before = dyn.copy()
    out = dilate(dyn, known, 7, LIMIT)
    np.testing.assert_array_equal(dyn, before)
    # flipping the grid flips the result: no dependence on scan order
    flipped = dilate(dyn[::-1, ::-1].copy(), known[::-1, ::-1].copy(), 7, LIMIT)
    np.testing.assert_array_equal(flipped[::-1, ::-1], out)
    assert (out >= dyn).all()
    assert ((out > 0) <= ((dyn > 0) | known)).all()


def test_values_above_the_remove_time_are_not_dynamic() -> None:
    dyn, known = _grid(["2", ".", "4"])
    dyn[2, 0] = LIMIT + 1
    out = dilate(dyn, known, 7, LIMIT)
    assert out[1, 0] == 0
