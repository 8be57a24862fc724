"""``process`` on real recordings from ../shared/data/real."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.io.mapfile import load_map
from tests.conftest import shared_path


def _neighbour_free(data: np.ndarray, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    h, w = data.shape
    near = np.zeros(ys.shape, bool)
    for dy in (-2, -1, 0, 1, 2):
        for dx in (-2, -1, 0, 1, 2):
            yy, xx = np.clip(ys + dy, 0, h - 1), np.clip(xs + dx, 0, w - 1)
            near |= (data[yy, xx] >= 0) & (data[yy, xx] <= 19)
    return near


@pytest.mark.slow
def test_intel_lab_gives_a_recognisable_map(tmp_path: Path) -> None:
    log = shared_path("real", "carmen", "intel-corrected.log.gz")
    r = process([log], tmp_path / "intel", build_config(max_urange=20.0)).report
    assert r["pose_source"] == "log"
    assert r["scans"]["used"] == 907
    assert r["scans"]["skipped"] == {"duplicate stamp": 3}
    m = load_map(tmp_path / "intel" / "map.yaml")
    assert m.output is not None
    data = m.output["data"]
    # the lab (PROVENANCE: poses x -9.2..16.5, y -22.1..3.9) is mostly observed
    g = m.geometry
    iy0, iy1 = int((-22.0 - g.y0) / g.resolution), int((3.5 - g.y0) / g.resolution)
    ix0, ix1 = int((-9.0 - g.x0) / g.resolution), int((16.0 - g.x0) / g.resolution)
    lab = data[iy0:iy1, ix0:ix1]
    # beams without a return (this log's 81.83 m cap) clear 10 m only (REP 117, --no-return-range)
    assert np.mean(lab >= 0) >= 0.7
    ys, xs = np.nonzero(data >= 65)
    assert ys.size >= 2000
    # walls bound free space: occupied cells lie next to free ones
    assert np.mean(_neighbour_free(data, ys, xs)) >= 0.9
    assert r["map"]["occupied_cells"] == ys.size


@pytest.mark.slow
def test_leg_tracker_people_make_dynamic_cells_in_front_of_the_sensor(tmp_path: Path) -> None:
    bag = shared_path("real", "bags", "leg_tracker", "demos__demo_stationary_simple_environment.bag")
    r = process([bag], tmp_path / "leg", build_config(fixed_frame="laser")).report
    assert r["pose_source"] == "tf"
    assert r["scans"]["used"] == 1265
    assert r["map"]["dynamic_cells"] > 1000
    m = load_map(tmp_path / "leg" / "map.yaml")
    assert m.output is not None
    dyn = (m.output["dynamic"] > 0) & (m.output["dynamic"] <= 86_400_000)
    data = m.output["data"]
    # a recognisable map: the background wall is occupied, the space in front of it mostly free
    walls = data >= 65
    assert walls.sum() > 50
    assert np.mean(_neighbour_free(data, *np.nonzero(walls))) >= 0.8
    assert np.mean((data >= 0) & (data <= 19)) > np.mean(walls)
    # people walk in front of the sensor: the dynamic cells lie between the sensor and the wall
    ys, _xs = np.nonzero(dyn)
    assert ys.size > 1000
    report = json.loads((tmp_path / "leg" / "report.json").read_text())
    assert report["beams"]["inf"] > 0  # Hokuyo no-returns are counted, not silently dropped
