"""``dynmap export --nav2-filters``: the masks loaded with nav2 ``map_io``'s (and ROS 1 map_server's) rules."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.core.costmap_filters import KEEPOUT_OCCUPANCY, SPEED_MARGIN_M, filter_masks, speed_percent
from dynmap_cli.gates import map_gates
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.sim.scenarios import ROOMS_DOORS
from tests.test_export import nav2_load, ros1_load


@pytest.fixture(scope="module")
def exported(rooms_map: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("nav2") / "filters"
    result = CliRunner().invoke(main, ["export", str(rooms_map), "-o", str(out), "--grey", "--nav2-filters"])
    assert result.exit_code == 0, result.output
    return out


def test_percentage_rule() -> None:
    assert speed_percent(0.0) == 100
    assert speed_percent(1.0) == 50
    assert speed_percent(0.7) == 59
    assert speed_percent(math.nan) == 50


def test_speed_mask_loads_as_the_rule_says(exported: Path, rooms_map: Path) -> None:
    m = load_map(rooms_map)
    gates, labels, _ = map_gates(m)
    loaded = nav2_load(exported / "speed_mask.yaml")
    assert loaded.shape == m.geometry.shape
    np.testing.assert_array_equal(ros1_load(exported / "speed_mask.yaml"), loaded)
    # nav2's speed filter with type 1, base 100, multiplier -1: percent = 100 - value, 0 = no limit
    for name, a, b, _p, _tau in ROOMS_DOORS:
        mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
        ix, iy = m.geometry.world_to_cell(*mid)
        gid = int(labels[int(iy), int(ix)])
        assert gid, name
        gate = next(g for g in gates if g.id == gid)
        cells = labels == gid
        assert (loaded[cells] >= 100 - speed_percent(gate.rates.occupancy)).all(), name
        assert (100 - loaded[cells]).min() <= speed_percent(gate.rates.occupancy), name
    far = np.ones(labels.shape, bool)
    ys, xs = np.nonzero(labels)
    r = math.ceil(SPEED_MARGIN_M / m.geometry.resolution)
    for y, x in zip(ys, xs, strict=True):
        far[max(0, y - r) : y + r + 1, max(0, x - r) : x + r + 1] = False
    assert (loaded[far] == 0).all()
    assert (loaded >= 0).all()
    assert (loaded <= 50).all()
    expect, _ = filter_masks(labels, gates, m.geometry.resolution)
    np.testing.assert_array_equal(loaded, expect.astype(np.int8))


def test_keepout_mask_blocks_the_door_closed_most_of_the_time(exported: Path, rooms_map: Path) -> None:
    m = load_map(rooms_map)
    gates, labels, _ = map_gates(m)
    loaded = nav2_load(exported / "keepout_mask.yaml")
    np.testing.assert_array_equal(ros1_load(exported / "keepout_mask.yaml"), loaded)
    assert set(np.unique(loaded).tolist()) <= {0, 100}
    keep = {g.id for g in gates if g.rates.occupancy >= KEEPOUT_OCCUPANCY}
    np.testing.assert_array_equal(loaded == 100, np.isin(labels, list(keep)))
    ac = ROOMS_DOORS[2]
    ix, iy = m.geometry.world_to_cell((ac[1][0] + ac[2][0]) / 2, (ac[1][1] + ac[2][1]) / 2)
    assert loaded[int(iy), int(ix)] == 100  # A-C is closed 70 % of the time
    ab = ROOMS_DOORS[0]
    ix, iy = m.geometry.world_to_cell((ab[1][0] + ab[2][0]) / 2, (ab[1][1] + ab[2][1]) / 2)
    assert loaded[int(iy), int(ix)] == 0  # A-B 40 %


def test_masks_share_the_map_geometry(exported: Path) -> None:
    base = yaml.safe_load((exported / "map.yaml").read_text().split("\ndynamic")[0])
    for name in ("speed_mask.yaml", "keepout_mask.yaml"):
        meta = yaml.safe_load((exported / name).read_text())
        assert meta["resolution"] == pytest.approx(base["resolution"])
        assert meta["origin"] == pytest.approx(base["origin"])
    assert yaml.safe_load((exported / "speed_mask.yaml").read_text())["mode"] == "raw"


def test_params_snippet_loads_the_masks(exported: Path) -> None:
    params = yaml.safe_load((exported / "nav2_filters.yaml").read_text())
    speed_info = params["speed_costmap_filter_info_server"]["ros__parameters"]
    keep_info = params["keepout_costmap_filter_info_server"]["ros__parameters"]
    assert (speed_info["type"], speed_info["base"], speed_info["multiplier"]) == (1, 100.0, -1.0)
    assert keep_info["type"] == 0
    for server, info in (("speed_filter_mask_server", speed_info), ("keepout_filter_mask_server", keep_info)):
        p = params[server]["ros__parameters"]
        assert Path(p["yaml_filename"]).is_file()
        assert p["topic_name"] == info["mask_topic"]
    costmap = params["global_costmap"]["global_costmap"]["ros__parameters"]
    assert costmap["speed_filter"]["plugin"] == "nav2_costmap_2d::SpeedFilter"
    assert costmap["keepout_filter"]["plugin"] == "nav2_costmap_2d::KeepoutFilter"
    assert costmap["speed_filter"]["filter_info_topic"] == speed_info["filter_info_topic"]
    assert costmap["keepout_filter"]["filter_info_topic"] == keep_info["filter_info_topic"]


def test_thesis_estimator_map_masks(processed: dict[str, Path], tmp_path: Path) -> None:
    """A thesis-estimator map has no rates: its gates use the mean occupancy of each area."""
    out = tmp_path / "n"
    y = processed["doors_thesis"] / "map.yaml"
    result = CliRunner().invoke(main, ["export", str(y), "-o", str(out), "--nav2-filters"])
    assert result.exit_code == 0, result.output
    m = load_map(y)
    gates, labels, _ = map_gates(m)
    assert gates
    speed, keepout = filter_masks(labels, gates, m.geometry.resolution)
    assert speed.any()
    np.testing.assert_array_equal(nav2_load(out / "speed_mask.yaml"), speed.astype(np.int8))
    np.testing.assert_array_equal(nav2_load(out / "keepout_mask.yaml") == 100, keepout)
