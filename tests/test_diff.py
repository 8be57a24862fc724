"""``dynmap diff``: occupancy and dynamic-area changes between two maps, exit codes for CI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from dynmap_cli.cli import main
from dynmap_cli.commands.diff import Tolerances, diff_maps
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from tests.conftest import SAMPLES


@pytest.fixture(scope="module")
def box(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The box_removed sample before (0-25 s) and after (35-60 s) the box is taken away at 30 s."""
    root = tmp_path_factory.mktemp("diff")
    bag = SAMPLES / "box_removed.bag"
    process([bag], root / "before", build_config(end=25.0))
    process([bag], root / "after", build_config(start=35.0))
    process([bag], root / "coarse", build_config(end=25.0, resolution=0.1))
    process([bag], root / "shifted", build_config(end=25.0, extent=(-6.4, -6.4, 6.4, 6.4)))
    return {k: root / k / "map.yaml" for k in ("before", "after", "coarse", "shifted")}


def run(*args: str) -> tuple[int, str]:
    res = CliRunner().invoke(main, ["diff", *args])
    return res.exit_code, res.output


def test_a_map_equals_itself(box: dict[str, Path]) -> None:
    code, out = run(str(box["before"]), str(box["before"]))
    assert code == 0, out
    assert ": same" in out


def test_the_removed_box_is_newly_free(box: dict[str, Path], tmp_path: Path) -> None:
    code, out = run(str(box["before"]), str(box["after"]), "--json", "--image", str(tmp_path / "d.png"))
    assert code == 1, out
    r = json.loads(out)
    assert r["different"] is True
    free = r["occupancy"]["newly_free"]
    assert free["cells"] >= 15  # the box's outline, seen from the sensor
    assert free["m2"] == pytest.approx(free["cells"] * 0.05**2, abs=1e-3)
    res = diff_maps(box["before"], box["after"])
    iy, ix = np.nonzero(res.masks["newly_free"])
    assert res.geometry is not None
    x, y = res.geometry.cell_center(ix, iy)
    inside = (x > 0.9) & (x < 1.7) & (y > -0.6) & (y < 0.4)
    assert inside.mean() >= 0.85  # the changes are where the box was (a few wall cells seen at an angle)
    with Image.open(tmp_path / "d.png") as img:
        assert img.width > res.geometry.width  # the map plus its legend
    assert r["image"] == str(tmp_path / "d.png")


def test_tolerances_hide_small_changes(box: dict[str, Path]) -> None:
    tight = diff_maps(box["before"], box["after"]).report["occupancy"]["newly_free"]["cells"]
    loose = diff_maps(box["before"], box["after"], Tolerances(min_area=1.0)).report
    assert tight > 0
    assert loose["occupancy"]["newly_free"]["cells"] == 0  # no region of 1 m² changed
    code, _out = run(str(box["before"]), str(box["after"]), "--min-area", "100", "--occupancy-tolerance", "1")
    assert code == 0
    half = diff_maps(box["before"], box["after"], Tolerances(occupancy=0.99)).report
    assert half["occupancy"]["newly_free"]["cells"] < tight


def test_different_extents_are_compared_on_their_union(box: dict[str, Path]) -> None:
    r = diff_maps(box["before"], box["shifted"]).report
    g = r["grid"]
    assert (g["width"], g["height"]) == (256, 256)  # the fixed 12.8 m extent covers the grown grid
    assert r["occupancy"]["newly_occupied"]["cells"] == 0
    assert r["occupancy"]["newly_free"]["cells"] == 0


def test_other_resolutions_need_resample(box: dict[str, Path]) -> None:
    code, out = run(str(box["before"]), str(box["coarse"]))
    assert code == 2
    assert "resolution 0.1 differs" in out
    assert "--resample" in out
    r = diff_maps(box["before"], box["coarse"], resample=True).report
    assert r["resampled"] is True
    assert r["grid"]["resolution"] == 0.05


def test_a_map_server_map_against_a_dynmap_map(processed: dict[str, Path], tmp_path: Path) -> None:
    walking = processed["walking"] / "map.yaml"
    res = CliRunner().invoke(main, ["export", str(walking), "-o", str(tmp_path / "grey"), "--grey"])
    assert res.exit_code == 0, res.output
    r = diff_maps(tmp_path / "grey" / "map.yaml", walking).report
    assert r["a"]["encoding"].startswith("map_server")
    assert r["occupancy"]["newly_occupied"]["cells"] == 0  # trinary pixels keep occupied and free
    # a map_server map has no dynamic layer: every dynamic area of the dynmap map is new, none removed
    areas = json.loads(CliRunner().invoke(main, ["areas", str(walking), "--json"]).output)
    assert areas, "the walking sample has dynamic areas"
    assert len(r["areas"]["added"]) == len(areas)
    assert r["areas"]["removed"] == []


def test_dynamic_areas_added_and_removed(processed: dict[str, Path]) -> None:
    walking = processed["walking"] / "map.yaml"
    box_map = processed["box_removed"] / "map.yaml"
    r = diff_maps(box_map, walking, resample=True).report
    assert r["areas"]["added"], "the walking path's areas are new"
    back = diff_maps(walking, box_map, resample=True).report
    assert len(back["areas"]["removed"]) == len(r["areas"]["added"])


def test_errors_exit_2(tmp_path: Path) -> None:
    code, out = run(str(tmp_path / "none.yaml"), str(tmp_path / "none.yaml"))
    assert code == 2
    assert "none.yaml" in out


def test_a_map_in_the_original_modules_encoding(box: dict[str, Path], tmp_path: Path) -> None:
    res = CliRunner().invoke(
        main, ["export", str(box["before"]), "-o", str(tmp_path / "t"), "--grey", "--grey-mode", "thesis"]
    )
    assert res.exit_code == 0, res.output
    r = diff_maps(tmp_path / "t" / "map.yaml", box["before"]).report
    assert r["a"]["encoding"] == "thesis"
    assert r["occupancy"]["newly_occupied"]["cells"] == 0  # the thesis grey keeps every value
    assert r["occupancy"]["newly_free"]["cells"] == 0
    assert r["occupancy"]["newly_known"]["cells"] == 0
    assert diff_maps(tmp_path / "t" / "map.yaml", box["after"]).different
