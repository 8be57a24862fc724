"""The traffic layer (core/traffic.py): brief passes of moving clusters, walking paths, exact merge and import."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from dynmap_cli.commands.merge import merge_maps
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.areas import find_areas
from dynmap_cli.core.merge import ADDITIVE, LATEST
from dynmap_cli.core.traffic import (
    CLUSTER_MAX_M,
    PASS_MAX_S,
    passes_per_hour,
    traffic_scan,
    traffic_yaml,
    walking_path,
)
from dynmap_cli.io.mapfile import load_map, load_state

W = H = 40
RES = 0.05
SHORT = round(PASS_MAX_S * 1e9)
SAMPLES = Path(__file__).resolve().parents[2] / "sample_bags"


class Grid:
    """The Markov layers a traffic update reads, and the traffic layers it writes, for a 40 x 40 grid."""

    def __init__(self) -> None:
        self.mstate = np.zeros(W * H, np.int8)  # everything free in the filtered state
        self.last_obs = np.full(W * H, -1, np.int64)
        self.last_flip = np.full(W * H, -1, np.int64)
        self.tr_start = np.full(W * H, -1, np.int64)
        self.n_pass = np.zeros(W * H, np.uint32)
        self.cur = np.zeros(W * H, np.int32)
        self.open = np.zeros(0, np.int64)
        self.code = 2

    def scan(self, t_s: float, hits: list[tuple[float, float]]) -> None:
        """One scan: every cell observed free, except those the hit end points (grid units, beam order) fall in."""
        t = round(t_s * 1e9)
        self.code += 2
        self.cur[:] = self.code
        self.last_obs[:] = t
        ex = np.array([p[0] for p in hits], np.float64)
        ey = np.array([p[1] for p in hits], np.float64)
        for x, y in hits:
            self.cur[int(y) * W + int(x)] = self.code + 1
        self.open = traffic_scan(
            self.open,
            self.cur,
            self.code,
            ex,
            ey,
            np.ones(ex.size, np.bool_),
            W,
            H,
            t,
            SHORT,
            CLUSTER_MAX_M / RES,
            self.mstate,
            self.last_obs,
            self.last_flip,
            self.tr_start,
            self.n_pass,
        )

    def passes(self, x: int, y: int) -> int:
        return int(self.n_pass[y * W + x])


def test_a_leg_crossing_a_free_cell_in_one_scan_is_one_pass() -> None:
    g = Grid()
    g.scan(0.0, [])
    g.scan(0.1, [(10.5, 10.5), (11.5, 10.5)])  # a leg: two beams, two cells
    assert g.passes(10, 10) == 0  # not yet: the episode is open
    g.scan(0.2, [])
    assert g.passes(10, 10) == 1
    assert g.passes(11, 10) == 1
    assert int(g.n_pass.sum()) == 2
    assert g.open.size == 0


def test_an_occupancy_longer_than_a_pass_is_no_pass() -> None:
    g = Grid()
    for k in range(15):  # a door closes for 1.4 s, longer than PASS_MAX_S
        g.scan(0.1 * k, [(10.5, 10.5)])
    g.scan(1.5, [])
    assert g.passes(10, 10) == 0
    h = Grid()
    for k in range(9):  # 0.8 s: a pass (someone stopping briefly)
        h.scan(0.1 * k, [(10.5, 10.5)])
    h.scan(0.9, [])
    assert h.passes(10, 10) == 1


def test_a_cluster_touching_a_static_cell_is_not_moving() -> None:
    g = Grid()
    g.mstate[10 * W + 12] = 1  # held occupied since it was first seen: a wall
    g.scan(0.0, [])
    g.scan(0.1, [(11.5, 10.5)])  # the wall seen one cell off (a pose error)
    g.scan(0.2, [])
    assert g.passes(11, 10) == 0
    g.scan(0.3, [(5.5, 5.5)])  # the same far from the wall is a pass
    g.scan(0.4, [])
    assert g.passes(5, 5) == 1


def test_a_large_cluster_is_not_moving() -> None:
    g = Grid()
    n = int(CLUSTER_MAX_M / RES) + 3  # hits one cell apart over more than CLUSTER_MAX_M: a wall or a door leaf
    g.scan(0.0, [])
    g.scan(0.1, [(5.5 + i, 20.5) for i in range(n)])
    g.scan(0.2, [])
    assert int(g.n_pass.sum()) == 0


def test_a_cluster_on_cells_held_occupied_is_not_moving() -> None:
    g = Grid()
    g.mstate[:] = -1  # not yet confirmed: unknown is not free
    g.scan(0.0, [(10.5, 10.5)])
    g.scan(0.1, [])
    assert g.passes(10, 10) == 0


def _layers(passes: NDArray[np.uint32], hits_share: float = 0.0) -> dict[str, NDArray[Any]]:
    visits = np.full(passes.shape, 100.0)
    return {
        "n_pass": passes,
        "visits": visits.astype(np.uint32),
        "hits": np.floor(visits * hits_share).astype(np.uint32),
        "t_occ": np.zeros(passes.shape),
        "t_free": np.full(passes.shape, 36.0),
        "n_entry": np.zeros(passes.shape, np.uint32),
        "n_exit": np.zeros(passes.shape, np.uint32),
    }


def test_speckles_of_one_path_become_one_walking_path() -> None:
    passes = np.zeros((60, 60), np.uint32)
    passes[30, 5:55:3] = 2  # a path seen at every third cell
    passes[28, 6:54:4] = 1
    path = walking_path(_layers(passes), RES)
    from scipy import ndimage

    _lab, n = ndimage.label(path, structure=np.ones((3, 3), bool))
    assert n == 1
    assert path[30, 5:53].all()
    assert not path[:20].any()  # a closing and a small growth, not a flood
    assert not walking_path(_layers(passes, hits_share=0.5), RES).any()  # static cells are never a path
    beside = _layers(passes)
    beside["hits"][31, :] = 95  # a wall along the path's row 30, hit in 95% of its scans: a static surface
    walk = walking_path(beside, RES)
    assert not walk[30:33].any()  # the path's cells beside it are that wall seen a cell off
    assert walking_path(beside, RES, surface=False)[30, 5:53].all()
    single = np.zeros((60, 60), np.uint32)
    single[10, 10] = 1  # one stray pass is not a path
    assert not walking_path(_layers(single), RES).any()


def test_passes_per_hour_and_the_yaml_layer() -> None:
    passes = np.array([[0, 1], [3, 0]], np.uint32)
    lay = _layers(passes)
    lay["t_free"][0, 0] = 0.0
    rate = passes_per_hour(lay)
    assert np.isnan(rate[0, 0])
    assert rate[0, 1] == pytest.approx(100.0)
    assert rate[1, 0] == pytest.approx(300.0)
    assert traffic_yaml(lay).tolist() == [[0, 100], [300, 0]]


def test_traffic_layers_add_exactly_when_sessions_merge(sessions: dict[str, Path], tmp_path: Path) -> None:
    assert "n_pass" in ADDITIVE
    assert "tr_start_ns" in LATEST
    merge_maps([sessions["A"], sessions["B"]], tmp_path / "M")
    merged, joint = load_map(tmp_path / "M" / "map.yaml"), load_map(sessions["AB"])
    assert merged.state is not None
    assert joint.state is not None
    assert int(joint.state.layers["n_pass"].sum()) > 100  # a person walked: passes to add
    assert np.array_equal(merged.state.layers["n_pass"], joint.state.layers["n_pass"])
    merged_walk = walking_path(merged.state.layers, merged.geometry.resolution)
    joint_walk = walking_path(joint.state.layers, joint.geometry.resolution)
    assert merged_walk.any()
    assert np.array_equal(merged_walk, joint_walk)
    with np.load(tmp_path / "M" / "map.stats.npz") as z:
        assert np.array_equal(z["layer_walking_path"] > 0, merged_walk)


@pytest.mark.slow
def test_import_continues_the_traffic_layer_exactly(tmp_path: Path) -> None:
    log = SAMPLES / "walking"
    whole = process([log], tmp_path / "whole", build_config())
    process([log], tmp_path / "first", build_config(end=10.05))
    process([log], tmp_path / "second", build_config(start=10.05), import_map=tmp_path / "first" / "map.yaml")
    a, _ = load_state(tmp_path / "whole" / "map.stats.npz")
    b, _ = load_state(tmp_path / "second" / "map.stats.npz")
    first, _ = load_state(tmp_path / "first" / "map.stats.npz")
    assert int(first.layers["n_pass"].sum()) > 0
    assert int(a.layers["n_pass"].sum()) > int(first.layers["n_pass"].sum())
    for key in ("n_pass", "tr_start_ns", "t_occ", "t_free"):
        np.testing.assert_array_equal(a.layers[key], b.layers[key], err_msg=key)
    assert whole.report["scans"]["used"] > 0
    w, s = (load_map(tmp_path / n / "map.yaml") for n in ("whole", "second"))
    assert w.output is not None
    assert s.output is not None
    np.testing.assert_array_equal(w.output["dynamic"], s.output["dynamic"])
    assert "dynamic_traffic:" in (tmp_path / "whole" / "map.yaml").read_text()


def test_the_walking_sample_is_one_walking_path_area(tmp_path: Path) -> None:
    process([SAMPLES / "walking"], tmp_path / "w", build_config())
    m = load_map(tmp_path / "w" / "map.yaml")
    areas, _labels = find_areas(m.layers(), m.geometry, "markov", 86_400_000)
    walking = [a for a in areas if a.kind == "walking path"]
    assert len(walking) == 1
    assert walking[0].cells >= 0.9 * sum(a.cells for a in areas)
    thesis = process([SAMPLES / "walking"], tmp_path / "t", build_config(estimator="thesis"))
    assert thesis.report is not None
    with np.load(tmp_path / "t" / "map.stats.npz") as z:
        assert not any(k.startswith("layer_") for k in z.files)  # the thesis estimator has no traffic layer
        assert int(z["state_n_pass"].sum()) == 0


def test_a_walking_path_is_blocked_by_its_passes_for_plan_and_nav2(tmp_path: Path) -> None:
    """λe = the median cell's passes per observed second, λx = 1 / PASS_MAX_S; gates and masks use them."""
    from dynmap_cli.core.costmap_filters import filter_masks
    from dynmap_cli.gates import map_gates

    process([SAMPLES / "walking"], tmp_path / "w", build_config())
    m = load_map(tmp_path / "w" / "map.yaml")
    gates, labels, areas = map_gates(m)
    walk = next(a for a in areas if a.kind == "walking path")
    p = walk.posterior
    assert p is not None
    assert p["passes"] > 0
    assert walk.lambda_e is not None
    assert walk.lambda_e[1] <= walk.lambda_e[0] <= walk.lambda_e[2]
    assert walk.lambda_e[0] == pytest.approx(p["passes"] / p["passes_observed_s"], rel=0.2)
    assert walk.lambda_x == (1.0 / PASS_MAX_S,) * 3
    g = next(g for g in gates if g.id == walk.id)
    assert g.rates.lambda_e == walk.lambda_e[0]
    assert g.rates.expected_wait == PASS_MAX_S
    assert 0.0 < g.rates.occupancy < 0.5
    speed, keepout = filter_masks(labels, gates, m.geometry.resolution)
    assert (speed[labels == walk.id] > 0).all()  # the robot slows down on the walkway
    assert not keepout[labels == walk.id].any()
