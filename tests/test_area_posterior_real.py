"""The area posterior on a real log (../shared/data, see its README): every point lies inside its own interval.

The leg_tracker stationary demo: people walking in front of a standing laser.  ``dynmap areas
--json`` lists each area's time until change with its 90% interval and says what the posterior
counts; the report labels the per-cell intervals of map.stats.npz as per cell.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.io.report import AREAS_NOTE
from tests.conftest import shared_path


@pytest.mark.slow
def test_every_area_of_the_leg_tracker_demo_reports_its_point_inside_its_interval(tmp_path: Path) -> None:
    bag = shared_path("real", "bags", "leg_tracker", "demos__demo_stationary_simple_environment.bag")
    out = tmp_path / "leg"
    process([bag], out, build_config(fixed_frame="laser"))
    res = CliRunner().invoke(main, ["areas", str(out / "map.yaml"), "--json"])
    assert res.exit_code == 0, res.output
    areas = json.loads(res.output)
    assert len(areas) >= 3  # the room's walking area and the spots where people stood
    with_interval = 0
    for a in areas:
        iv = a["time_until_change_interval_s"]
        assert iv is not None, a
        with_interval += 1
        assert 0 < iv[0] <= a["time_until_change_s"] <= iv[1], a
        for rate in (a["lambda_e"], a["lambda_x"]):
            if math.isfinite(rate[0]):
                assert rate[1] <= rate[0] <= rate[2], a
        p = a["posterior"]
        assert p["counts"].startswith("median cell"), p  # says what it counts
        assert p["observed_s"] > 0
        assert p["observed_s"] <= 130.0  # the median cell's seconds, never a sum over cells (a 2-minute log)
    assert with_interval == len(areas)
    report = (out / "report.md").read_text()
    assert AREAS_NOTE in report
    assert "one per cell" in AREAS_NOTE
