"""The four sample experiments (thesis §6.3) against their ground truth."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.io.mapfile import LoadedMap, load_map
from tests.conftest import SAMPLES

REMOVE = 86_400_000


def _load(out: Path) -> tuple[LoadedMap, NDArray[np.uint32]]:
    m = load_map(out / "map.yaml")
    assert m.output is not None
    return m, m.output["dynamic"]


def _moved(out: Path) -> NDArray[np.uint32]:
    """The moved-object cells of a Markov map (1 where the layer says removed or appeared, else 0)."""
    with np.load(out / "map.stats.npz") as z:
        moved: NDArray[np.uint32] = (z["layer_moved"] != 0).astype(np.uint32)
    return moved


def _cells_along(geo: GridGeometry, a: list[float], b: list[float], pad: int = 1) -> set[tuple[int, int]]:
    n = int(math.dist(a, b) / geo.resolution * 4) + 2
    out = set()
    for t in np.linspace(0, 1, n):
        x, y = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
        ix, iy = int((x - geo.x0) // geo.resolution), int((y - geo.y0) // geo.resolution)
        for dy in range(-pad, pad + 1):
            for dx in range(-pad, pad + 1):
                out.add((iy + dy, ix + dx))
    return out


def _dyn(dyn: NDArray[np.uint32], cells: set[tuple[int, int]]) -> NDArray[np.uint32]:
    vals = np.array([dyn[c] for c in cells])
    return vals[(vals > 0) & (vals <= REMOVE)]


def _truth(name: str) -> dict:  # type: ignore[type-arg]
    return json.loads((SAMPLES / name).read_text())  # type: ignore[no-any-return]


@pytest.mark.parametrize("run", ["doors", "doors_thesis"])
def test_doors_become_dynamic_and_walls_do_not(processed: dict[str, Path], run: str) -> None:
    m, dyn = _load(processed[run])
    truth = _truth("doors.mcap.truth.json")
    medians = {}
    for door in truth["doors"]:
        vals = _dyn(dyn, _cells_along(m.geometry, door["a"], door["b"]))
        # the leaf is one cell thick (it runs through the middle of a row of cells): 40% of its cells dynamic
        assert vals.size >= 0.4 * math.dist(door["a"], door["b"]) / m.geometry.resolution, door["name"]
        medians[door["name"]] = float(np.median(vals))
    # thesis experiment 4: the more often toggled door gets the lower time until change
    assert medians["door_a"] < medians["door_b"]
    door_cells = set().union(*(_cells_along(m.geometry, d["a"], d["b"], pad=3) for d in truth["doors"]))
    wall_cells = set().union(*(_cells_along(m.geometry, a, b) for a, b in truth["walls"])) - door_cells
    assert _dyn(dyn, wall_cells).size == 0
    ys, xs = np.nonzero((dyn > 0) & (dyn <= REMOVE))
    assert set(zip(ys.tolist(), xs.tolist(), strict=True)) <= door_cells


@pytest.mark.parametrize("run", ["box_removed_moved", "box_removed_thesis"])
def test_removed_box_edge_becomes_dynamic(processed: dict[str, Path], run: str) -> None:
    m, dyn = _load(processed[run])
    x0, y0, x1, y1 = _truth("box_removed.bag.truth.json")["boxes"][0]["rect"]
    front = _cells_along(m.geometry, [x0, y0], [x0, y1])  # the face the robot saw
    if run.endswith("_moved"):  # Markov, --min-events 1: a change held since is a moved object, never a rate
        assert _dyn(_moved(processed[run]), front).size >= 3
    else:
        assert _dyn(dyn, front).size >= 3
    ys, xs = np.nonzero((dyn > 0) & (dyn <= REMOVE))
    box = _cells_along(m.geometry, [x0, y0], [x1, y0], pad=2) | _cells_along(m.geometry, [x0, y0], [x0, y1], pad=2)
    box |= _cells_along(m.geometry, [x0, y1], [x1, y1], pad=2)
    assert set(zip(ys.tolist(), xs.tolist(), strict=True)) <= box


@pytest.mark.parametrize("run", ["box_placed_moved", "box_placed_thesis"])
def test_placed_box_edge_becomes_dynamic(processed: dict[str, Path], run: str) -> None:
    m, dyn = _load(processed[run])
    x0, y0, _x1, y1 = _truth("box_placed.truth.json")["boxes"][0]["rect"]
    face = _cells_along(m.geometry, [x0, y0], [x0, y1])
    assert _dyn(_moved(processed[run]) if run.endswith("_moved") else dyn, face).size >= 5


@pytest.mark.parametrize("run", ["walking", "walking_thesis"])
def test_walked_path_is_dynamic(processed: dict[str, Path], run: str) -> None:
    m, dyn = _load(processed[run])
    person = _truth("walking.truth.json")["people"][0]
    (ax, ay), (bx, by) = person["path"]
    # the legs walk 0.125 m either side of the path line
    path = _cells_along(m.geometry, [ax, ay], [bx, by], pad=3)
    line = _cells_along(m.geometry, [ax, ay], [bx, by], pad=0)
    hits = _dyn(dyn, path)
    assert hits.size >= 0.5 * len(line)
    ys, xs = np.nonzero((dyn > 0) & (dyn <= REMOVE))
    # legs: 0.125 m either side, 0.06 m radius, a 0.15 m swing: nothing dynamic farther than 0.35 m
    assert set(zip(ys.tolist(), xs.tolist(), strict=True)) <= _cells_along(m.geometry, [ax, ay], [bx, by], pad=7)
    walls = set().union(*(_cells_along(m.geometry, a, b) for a, b in _truth("walking.truth.json")["walls"]))
    assert _dyn(dyn, walls).size == 0


@pytest.mark.parametrize("run", ["doors", "doors_thesis"])
def test_walls_are_occupied_and_free_space_is_free(processed: dict[str, Path], run: str) -> None:
    m, _dyn_layer = _load(processed[run])
    assert m.output is not None
    data = m.output["data"]
    geo = m.geometry
    # the bottom corridor wall: centre line y = -2.0 moved by wall_shift, its inner face half a thickness above,
    # in the middle of a row of cells (sim/scenarios.py: solid)
    truth = _truth("doors.mcap.truth.json")
    face = -2.0 + truth["wall_shift"] + truth["wall_thickness"] / 2
    iy = int((face - geo.y0) // geo.resolution)
    cols = [int((x - geo.x0) // geo.resolution) for x in np.arange(-3.5, -1.5, geo.resolution)]
    assert np.mean(data[iy, cols] >= 50) >= 0.75
    assert (data[iy - 1, cols] == -1).all()  # nothing is seen inside or through the wall
    assert (data[iy - 2, cols] == -1).all()
    free = _cells_along(geo, [-3.0, 0.0], [3.0, 0.0], pad=2)
    assert all(0 <= data[c] <= 19 for c in free)
