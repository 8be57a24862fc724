"""Cells seen free only just in front of a hit are no rate cells (docs/markov.md, "Free only just in front of ...")."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from dynmap_cli.core.mapper import Mapper, MapperParams
from dynmap_cli.core.markov import MarkovEstimator, MarkovParams
from dynmap_cli.core.merge import ADDITIVE, merge_states
from dynmap_cli.core.nearhit import MIN_PASSES, NEAR_NOTE, NEAR_SHARE, explained_by_hit, near_steps
from dynmap_cli.core.state import MapState
from dynmap_cli.sim.world import Door, World, cast

S = 1_000_000_000
RES = 0.05
WALL_Y = 1.0125
#: a room 6 m wide with a 1 m door in the wall at WALL_Y; the door opens or closes every 10 s
WORLD = World(
    walls=[
        ((-3.0, WALL_Y), (-0.5, WALL_Y)),
        ((0.5, WALL_Y), (3.0, WALL_Y)),
        ((-3.0, 3.0), (3.0, 3.0)),
        ((-3.0, -3.0), (-3.0, 3.0)),
        ((3.0, -3.0), (3.0, 3.0)),
        ((-3.0, -3.0), (3.0, -3.0)),
    ],
    doors=[Door("d", (-0.5, WALL_Y), (0.5, WALL_Y), tuple(float(t) for t in range(10, 120, 10)))],
)


def _jittered(seed: int = 1, scans: int = 1200) -> MapState:
    """A robot wandering slowly in the room, 10 scans a second, its poses off as a localiser's are.

    The error is new every 0.3 s: 3 cm per axis and 0.5 degrees (docs/accuracy.md, "Imperfect poses").
    """
    rng = np.random.default_rng(seed)
    mapper = Mapper(MapperParams(resolution=RES, extent=(-4.0, -4.0, 4.0, 4.0)), MarkovEstimator(MarkovParams()), None)
    angles = np.linspace(-math.pi, math.pi, 541, endpoint=False)
    err = (0.0, 0.0, 0.0)
    for i in range(scans):
        t = i / 10
        if i % 3 == 0:
            err = (rng.normal(0, 0.03), rng.normal(0, 0.03), rng.normal(0, math.radians(0.5)))
        x, y = 0.2 * math.sin(t / 20), -1.0 + 0.3 * math.cos(t / 15)
        r = cast(WORLD, t, (x, y), angles, 10.0)
        mapper.add_scan(round(t * S) + S, (x + err[0], y + err[1]), angles + err[2], r.astype(np.float32), 0.05, 10.0)
    assert mapper.state is not None
    return mapper.state


@pytest.fixture(scope="module")
def jittered() -> MapState:
    return _jittered()


def _cells(state: MapState) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Observed wall cells (within one cell of a wall's line, doors and corners left out) and door cells."""
    geo = state.geometry
    x = (np.arange(geo.width) + 0.5) * RES + geo.x0
    y = (np.arange(geo.height) + 0.5) * RES + geo.y0
    xx, yy = np.meshgrid(x, y)
    obs = state.layers["visits"] > 0

    def along(y0: float, xa: float, xb: float, d: float) -> NDArray[np.bool_]:
        return np.asarray((abs(yy - y0) <= d) & (xx >= xa) & (xx <= xb))

    d = RES + 1e-9
    wall = (along(WALL_Y, -2.9, -0.6, d) | along(WALL_Y, 0.6, 2.9, d) | along(-3.0, -2.9, 2.9, d)) & obs
    door = along(WALL_Y, -0.4, 0.4, RES / 2) & obs
    return wall, door


def _dynamic(state: MapState, near_hit: bool) -> tuple[NDArray[np.bool_], MarkovEstimator]:
    s = state.copy()
    est = MarkovEstimator(MarkovParams(near_hit=near_hit))
    est.finalize(s, int(s.last_scan_ns or 0))
    return s.layers["dynamic"] > 0, est


def test_walls_seen_a_cell_off_stay_static_and_the_door_stays_dynamic(jittered: MapState) -> None:
    wall, door = _cells(jittered)
    assert wall.sum() > 300
    assert door.sum() >= 15
    off, _ = _dynamic(jittered, near_hit=False)
    on, est = _dynamic(jittered, near_hit=True)
    assert (off & wall).sum() >= 20  # without the rule the pose error leaves dynamic cells along the walls
    assert (on & wall).sum() <= 2
    assert on[door].all()  # every cell of the leaf but its ends still changes
    assert on.sum() < off.sum() / 3
    assert est.near_hit_cells == np.count_nonzero(off & ~on)
    assert NEAR_NOTE in est.kept_notes()


def test_no_door_cell_is_explained_by_its_hit(jittered: MapState) -> None:
    # while the door is open, its cells are passed by beams into the room behind it, which end far beyond
    _wall, door = _cells(jittered)
    assert not (explained_by_hit(jittered.layers) & door).any()


def test_the_rule_reads_the_pass_counts_only() -> None:
    state = MapState.empty(_jittered(scans=1).geometry)
    lay = state.layers
    lay["visits"][5, 0:4] = 20
    lay["ray_passes"][5, 0:4] = [MIN_PASSES - 1, MIN_PASSES, 100, 100]
    lay["ray_near_passes"][5, 0:4] = [MIN_PASSES - 1, round(NEAR_SHARE * MIN_PASSES), 100 * NEAR_SHARE - 1, 100]
    assert explained_by_hit(lay)[5, 0:4].tolist() == [False, True, False, True]
    del lay["ray_passes"]  # statistics read without the pass counts: no cell is explained
    assert not explained_by_hit(lay).any()


def test_near_is_0_2_m_and_at_least_two_steps() -> None:
    assert near_steps(0.05) == 4
    assert near_steps(0.025) == 8
    assert near_steps(0.1) == 2
    assert near_steps(0.5) == 2


def test_merged_halves_have_the_pass_counts_of_one_run(jittered: MapState) -> None:
    assert "ray_passes" in ADDITIVE
    assert "ray_near_passes" in ADDITIVE
    a, b = jittered.copy(), jittered.copy()
    merged = merge_states([a, b])
    for name in ("ray_passes", "ray_near_passes"):
        np.testing.assert_array_equal(merged.layers[name], 2 * jittered.layers[name].astype(np.uint64))
    # twice the same evidence: the same shares, the same cells explained where one session had passes enough
    enough = jittered.layers["ray_passes"] >= MIN_PASSES
    np.testing.assert_array_equal(explained_by_hit(merged.layers)[enough], explained_by_hit(jittered.layers)[enough])


def test_merged_pass_counts_saturate_instead_of_refusing_the_merge() -> None:
    state = MapState.empty(_jittered(scans=1).geometry)
    top = np.iinfo(np.uint32).max
    state.layers["ray_passes"][3, 3] = top - 5
    state.layers["ray_near_passes"][3, 3] = top - 5
    merged = merge_states([state, state.copy()])
    assert merged.layers["ray_passes"][3, 3] == top
    assert merged.layers["ray_near_passes"][3, 3] == top
