"""The Markov estimator's evidence rules on scans of a simulated world (docs/markov.md, "Filtered state")."""

from __future__ import annotations

import math

import numpy as np

from dynmap_cli.core.mapper import Mapper, MapperParams
from dynmap_cli.core.markov import MarkovEstimator, MarkovParams, shadow_polygon
from dynmap_cli.core.raycast import polygon_spans, spans_to_cells
from dynmap_cli.sim.world import Door, World, cast, thick_wall

S = 1_000_000_000
RES = 0.05


def run(world: World, poses: list[tuple[float, float]], *, beams: int = 541, rate: float = 10.0) -> Mapper:
    """Scans of ``world`` from each pose in turn (a 360-degree laser, noise-free), at ``rate`` Hz."""
    mapper = Mapper(MapperParams(resolution=RES, extent=(-6.0, -6.0, 6.0, 6.0)), MarkovEstimator(MarkovParams()), None)
    angles = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    for i, (x, y) in enumerate(poses):
        t = i / rate
        r = cast(world, t, (x, y), angles, 10.0)
        mapper.add_scan(round(t * S) + S, (x, y), angles, r.astype(np.float32), 0.05, 10.0)
    return mapper


def cell(mapper: Mapper, x: float, y: float, layer: str) -> float:
    assert mapper.state is not None
    geo = mapper.state.geometry
    ix, iy = geo.world_to_cell(x, y)
    return float(mapper.state.layers[layer][int(iy), int(ix)])


def changes(mapper: Mapper, x: float, y: float) -> int:
    return int(cell(mapper, x, y, "n_entry") + cell(mapper, x, y, "n_exit"))


def test_shadow_polygon_leaves_out_the_wedge_behind_a_corner() -> None:
    # origin (0, 0); beam 0 ends near at (10, 0), beam 1 far at (0, 40): the straight edge between them
    # crosses (5, 5), which neither beam saw
    ex, ey = np.array([10.0, 0.0]), np.array([0.0, 40.0])
    plain = set(spans_to_cells(polygon_spans(np.array([0.0, 10.0, 0.0]), np.array([0.0, 0.0, 40.0]), 64, 64), 64))
    px, py = shadow_polygon((0.0, 0.0), ex, ey)
    shadow = set(spans_to_cells(polygon_spans(px, py, 64, 64), 64))
    behind = 5 * 64 + 5
    assert behind in plain
    assert behind not in shadow
    assert shadow <= plain
    # without a jump the polygon is unchanged
    px2, py2 = shadow_polygon((0.0, 0.0), np.array([10.0, 0.0]), np.array([0.0, 10.5]))
    flat = polygon_spans(np.array([0.0, 10.0, 0.0]), np.array([0.0, 0.0, 10.5]), 64, 64)
    assert np.array_equal(polygon_spans(px2, py2, 64, 64), flat)


def test_a_door_cell_next_to_its_frame_follows_the_door() -> None:
    # a 1 m door in a wall at y = 1.0125 (mid-cell), the sensor 2 m in front: the door's end cells are next
    # to the frame's hits, but beams pass through them when the door is open
    toggles = tuple(float(t) for t in range(5, 60, 5))
    world = World(
        walls=[((-3.0, 1.0125), (-0.5, 1.0125)), ((0.5, 1.0125), (3.0, 1.0125)), ((-3.0, 3.0), (3.0, 3.0))],
        doors=[Door("d", (-0.5, 1.0125), (0.5, 1.0125), toggles)],
    )
    mapper = run(world, [(0.0, -1.0)] * 600)
    first = -0.5 + 1.5 * RES  # the second cell of the leaf, next to the frame's cell
    assert changes(mapper, first, 1.0125) >= 8
    assert changes(mapper, 0.0, 1.0125) >= 8
    assert changes(mapper, -0.6, 1.0125) == 0  # the frame


def test_a_wall_seen_along_its_face_is_not_cleared() -> None:
    # a 0.12 m thick wall; the sensor drives past its end in the plane of its face, then comes back:
    # the face's cells are 20% wall and the beams along the face cross the rest
    wall = thick_wall((-4.0, 0.0125), (0.0, 0.0125), 0.12)
    world = World(walls=[*wall, *thick_wall((-4.0, 3.0), (4.0, 3.0), 0.12)])
    up = [(1.0, -2.0 + 0.02 * i) for i in range(200)]
    mapper = run(world, up + up[::-1] + up + up[::-1])
    face = 0.0125 + 0.06  # the upper face, in the cells of row 0.05..0.10
    for x in np.arange(-3.5, -0.5, 0.25):
        assert changes(mapper, float(x), face + 0.01) == 0
        assert cell(mapper, float(x), face + 0.01, "m_state") != 0  # occupied, or unknown after a gap


def test_cells_beyond_the_free_reach_are_not_observed() -> None:
    # 181 beams over 360 degrees, 1.99 degrees apart: 3 cells apart at 4.3 m
    world = World(walls=[((-6.0, 5.0125), (6.0, 5.0125)), ((-6.0, 2.0125), (-3.0, 2.0125))])
    mapper = run(world, [(0.0, 0.0)] * 20, beams=181)
    assert mapper.state is not None
    lay, geo = mapper.state.layers, mapper.state.geometry
    far_row = int(geo.world_to_cell(0.0, 5.0125)[1])
    assert lay["hits"][far_row].sum() > 0  # the counting map sees the far wall
    assert (lay["m_last_obs_ns"][far_row] == -1).all()  # the Markov statistics do not
    near_row = int(geo.world_to_cell(0.0, 2.0125)[1])
    ix0, ix1 = (int(v) for v in geo.world_to_cell(np.array([-3.9, -3.0]), np.array([0.0, 0.0]))[0])
    wall, hit = lay["m_state"][near_row, ix0:ix1], lay["hits"][near_row, ix0:ix1] > 0
    seen = lay["m_last_obs_ns"][near_row, ix0:ix1] >= 0
    assert (wall[hit & seen] == 1).sum() >= 2  # the wall within the reach (4.3 m) is seen occupied
    assert (wall != 0).all()  # and nowhere free between its hits, 6 cells apart on this slanted wall
    assert cell(mapper, 0.0, 1.0, "t_free") > 0


def test_a_change_while_unobserved_is_not_counted() -> None:
    # the door toggles while the sensor is out of sight behind a wall; it is seen in each state for 5 s
    world = World(
        walls=[((-3.0, 1.0125), (-0.5, 1.0125)), ((0.5, 1.0125), (3.0, 1.0125)), ((-3.0, 3.0), (3.0, 3.0))],
        doors=[Door("d", (-0.5, 1.0125), (0.5, 1.0125), (7.5,))],
    )
    look, away = [(0.0, -1.0)] * 50, [(50.0, 50.0)] * 50  # 5 s each
    mapper = run(world, look + away + look)
    assert changes(mapper, 0.0, 1.0125) == 0
    assert cell(mapper, 0.0, 1.0125, "m_state") == 0  # it does show the open door
    mapper = run(world, look + look + look)  # watched throughout: one change
    assert changes(mapper, 0.0, 1.0125) == 1
