"""``make realmaps`` on two real CARMEN logs, with the targets of docs/realmaps.md as assertions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from benchmarks.realmaps import TARGETS, measure

from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.beams import NO_RETURN_RANGE
from dynmap_cli.core.grid import GROW_BLOCK
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mapfile import load_map
from tests.conftest import shared_path


@pytest.mark.slow
@pytest.mark.parametrize("name", ["intel-corrected.log.gz", "aces-corrected.log.gz"])
def test_export_matches_the_textbook_grid(name: str, tmp_path: Path) -> None:
    log = shared_path("real", "carmen", name)
    r = measure(log, tmp_path, tmp_path)
    assert r.wall_recall >= TARGETS["wall_recall"], r
    assert r.leaks <= TARGETS["leaks"], r
    assert r.wall_precision >= TARGETS["wall_precision"], r
    assert r.peak_rss_mb < TARGETS["peak_rss_mb"], r
    assert (tmp_path / f"realmap-{name.split('.', maxsplit=1)[0]}.png").stat().st_size > 1000


@pytest.mark.slow
def test_defaults_bound_the_grid_by_the_hits_and_take_caps_as_no_return(tmp_path: Path) -> None:
    log = shared_path("real", "carmen", "intel-corrected.log.gz")
    r = process([log], tmp_path / "intel", build_config()).report
    assert r["beams"]["no_return"] >= 4000  # the 81.83 m cap of this log
    assert r["beams"]["hits"] + r["beams"]["no_return"] == r["beams"]["beams"]
    m = load_map(tmp_path / "intel" / "map.yaml")
    assert m.state is not None
    g = m.geometry
    ys, xs = np.nonzero(m.state.layers["ray_hits"])
    reach = NO_RETURN_RANGE + GROW_BLOCK * g.resolution  # the grid grows in whole blocks
    assert g.x0 >= g.x0 + xs.min() * g.resolution - reach
    assert g.x1 <= g.x0 + (xs.max() + 1) * g.resolution + reach
    assert g.y0 >= g.y0 + ys.min() * g.resolution - reach
    assert g.y1 <= g.y0 + (ys.max() + 1) * g.resolution + reach


@pytest.mark.slow
def test_no_pose_source_names_the_option_and_the_frame(tmp_path: Path) -> None:
    bag = shared_path("real", "bags", "leg_tracker", "demos__demo_stationary_simple_environment.bag")
    with pytest.raises(DynmapError, match="--fixed-frame laser"):
        process([bag], tmp_path / "leg", build_config())
    assert not (tmp_path / "leg").exists()
