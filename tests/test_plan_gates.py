"""A gate covers its whole passage: no path between the two sides of a door avoids it (docs/plan.md, "Gates").

The rooms map is the ``rooms_map`` fixture (thesis Figure 4.6: room A below y = 3.5, B left of
x = 4 and C right of it above); the doors sample has two doors in the wall y = 2; the walking
sample has one person walking from (-2, -2) to (2.5, 1.8) in an open room.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from scipy import ndimage

from dynmap_cli.cli import main
from dynmap_cli.core.plan import Graph, build_graph
from dynmap_cli.gates import GATE_MARGIN_M, grow_gates, map_gates
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.nav2_filters import write_nav2_filters
from dynmap_cli.sim.scenarios import ROOMS_DOORS

CLEARANCES = (0.0, 0.1, 0.2, 0.3)
ROOM = {"A": (4.0, 1.5), "B": (2.0, 5.5), "C": (6.0, 5.5)}


def _graph(y: Path, clearance: float) -> tuple[LoadedMap, Graph]:
    m = load_map(y)
    data = m.output["data"].astype(np.int8) if m.output is not None else m.data
    gates, core, _ = map_gates(m, margin=0.0, data=data)
    res = m.geometry.resolution
    labels = grow_gates(core, data, max(clearance, GATE_MARGIN_M), res)
    cells = math.ceil(clearance / res - 1e-9)
    graph = build_graph(data, labels, gates, resolution=res, speed=0.5, clearance_cells=cells, core=core > 0)
    return m, graph


def _cell(m: LoadedMap, xy: tuple[float, float]) -> tuple[int, int]:
    ix, iy = m.geometry.world_to_cell(*xy)
    return int(iy), int(ix)


def _separated(y: Path, clearance: float, a: tuple[float, float], b: tuple[float, float]) -> None:
    """With every gate cell closed, ``a`` and ``b`` are not connected (8-neighbours)."""
    m, g = _graph(y, clearance)
    ra, rb = _cell(m, a), _cell(m, b)
    assert g.passable[ra]
    assert g.passable[rb]
    assert g.labels[ra] == 0
    assert g.labels[rb] == 0
    comp, _ = ndimage.label(g.passable & (g.labels == 0), structure=np.ones((3, 3), bool))
    assert comp[ra] != comp[rb], f"a path from {a} to {b} avoids every gate (clearance {clearance})"


@pytest.mark.parametrize("clearance", CLEARANCES)
@pytest.mark.parametrize(("a", "b"), [("A", "C"), ("A", "B"), ("B", "C")])
def test_rooms_no_way_around_a_door(rooms_map: Path, clearance: float, a: str, b: str) -> None:
    _separated(rooms_map, clearance, ROOM[a], ROOM[b])


@pytest.mark.parametrize("clearance", CLEARANCES)
@pytest.mark.parametrize("key", ["doors", "doors_thesis"])
def test_doors_sample_no_way_around_a_door(processed: dict[str, Path], key: str, clearance: float) -> None:
    _separated(processed[key] / "map.yaml", clearance, (0.0, 0.5), (-3.0, 4.0))


@pytest.mark.parametrize("clearance", [0.0, 0.1])
def test_doors_plan_pays_the_door_it_passes(processed: dict[str, Path], tmp_path: Path, clearance: float) -> None:
    """The user's example: door_b seen closed at departure; the plan goes through door_a and counts it."""
    y = processed["doors"] / "map.yaml"
    args = ["plan", str(y), "--start", "0,0.5", "--goal", "-3,4", "--observe", "1=closed@0"]
    result = CliRunner().invoke(main, [*args, "--clearance", str(clearance), "-o", str(tmp_path / "p")])
    assert result.exit_code == 0, result.output
    plan: dict[str, Any] = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert plan["crossings"]
    assert plan["p_all_open"] < 1.0


@pytest.mark.parametrize("clearance", [0.0, 0.2])
def test_walking_path_cannot_be_threaded(processed: dict[str, Path], clearance: float) -> None:
    """Every cell of the middle of the walkway is a gate cell or not passable."""
    m, g = _graph(processed["walking"] / "map.yaml", clearance)
    (x0, y0), (x1, y1) = (-2.0, -2.0), (2.5, 1.8)
    for t in np.linspace(0.15, 0.85, 800):
        rc = _cell(m, (x0 + t * (x1 - x0), y0 + t * (y1 - y0)))
        assert g.labels[rc] > 0 or not g.passable[rc], f"walkway cell {rc} is passable outside every gate"


def test_walking_probability_plan_goes_around(processed: dict[str, Path], tmp_path: Path) -> None:
    y = processed["walking"] / "map.yaml"
    args = ["plan", str(y), "--start", "-0.72,1.05", "--goal", "1.22,-1.25", "--criterion", "probability"]
    result = CliRunner().invoke(main, [*args, "-o", str(tmp_path / "w")])
    assert result.exit_code == 0, result.output
    plan: dict[str, Any] = json.loads((tmp_path / "w" / "plan.json").read_text())
    if not plan["crossings"]:
        assert plan["length_m"] > 5.0  # around an end of the walkway, not between its areas


def test_keepout_covers_the_whole_doorway(rooms_map: Path, tmp_path: Path) -> None:
    """The door A-C (closed 70 % of the time) is kept out from frame to frame: no free cell on its line."""
    m = load_map(rooms_map)
    data = m.output["data"].astype(np.int8) if m.output is not None else m.data
    gates, labels, _ = map_gates(m)
    write_nav2_filters(tmp_path, tmp_path, m.geometry, data, labels, gates)
    from tests.test_export import nav2_load

    keep = nav2_load(tmp_path / "keepout_mask.yaml") == 100
    _name, (xa, ya), (xb, _yb), _p, _tau = ROOMS_DOORS[2]
    for x in np.linspace(xa, xb, 101):
        rc = _cell(m, (float(x), ya))
        assert keep[rc] or data[rc] > 65, f"door A-C cell at x={x:.2f} is neither kept out nor an obstacle"


@pytest.fixture(scope="module")
def rooms_thesis(rooms_map: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``rooms`` log (robot in room A) processed with the thesis estimator."""
    from dynmap_cli.commands.process import process
    from dynmap_cli.config import build_config

    out = tmp_path_factory.mktemp("rooms_thesis") / "m"
    process([rooms_map.parent.parent / "rooms.mcap"], out, build_config(estimator="thesis"))
    return out / "map.yaml"


@pytest.mark.parametrize("clearance", CLEARANCES)
def test_thesis_rooms_gates_span_the_doorways(rooms_thesis: Path, clearance: float) -> None:
    """Room A sees doors A-B and A-C: every free cell of each door line is a gate cell."""
    m, g = _graph(rooms_thesis, clearance)
    data = m.output["data"] if m.output is not None else m.data
    for _name, (xa, ya), (xb, _yb), _p, _tau in (ROOMS_DOORS[0], ROOMS_DOORS[2]):
        cells = {_cell(m, (float(x), ya)) for x in np.linspace(xa, xb, 200)}
        free = [rc for rc in cells if data[rc] <= 65]
        assert len(free) >= len(cells) // 2
        assert all(g.labels[rc] > 0 for rc in free), f"door at y={ya} has free cells outside its gate"
