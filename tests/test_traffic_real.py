"""The traffic layer on real people: the leg_tracker stationary demo (../shared/data, see its README)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.areas import find_areas
from dynmap_cli.io.mapfile import load_map
from tests.conftest import shared_path


@pytest.mark.slow
def test_people_of_the_leg_tracker_demo_walk_one_connected_path(tmp_path: Path) -> None:
    bag = shared_path("real", "bags", "leg_tracker", "demos__demo_stationary_simple_environment.bag")
    process([bag], tmp_path / "leg", build_config(fixed_frame="laser"))
    m = load_map(tmp_path / "leg" / "map.yaml")
    assert m.state is not None
    assert m.output is not None
    areas, _labels = find_areas(m.layers(), m.geometry, "markov", 86_400_000)
    walking = [a for a in areas if a.kind == "walking path"]
    cells = sum(a.cells for a in walking)
    assert cells > 2000  # people walked across the room for two minutes
    largest = max(a.cells for a in walking)
    assert largest >= 0.8 * cells  # one connected walking area, not speckles
    assert len([a for a in walking if a.area_m2 >= 0.25]) <= 5  # a few more where people stood by the wall
    lay = m.state.layers
    v = lay["visits"].astype(np.float64)
    background = (v >= 50) & (lay["hits"] >= 0.8 * v)  # the room's walls and furniture
    assert background.sum() > 50
    assert int(((m.output["dynamic"] > 0) & background).sum()) <= 0.02 * background.sum()
