"""Moved objects end to end on the box samples: report, map.yaml, map.stats.npz, areas, plan."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.commands.merge import merge_maps
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.io.mapfile import read_map_yaml
from tests.conftest import SAMPLES

#: the box of both samples (x0, y0, x1, y1) and when it moved (s after the log's start)
BOX = (1.0, -0.5, 1.6, 0.3)
MOVED_AT_S = 30.0


@pytest.mark.parametrize(
    ("sample", "direction", "code"), [("box_removed", "removed", -1), ("box_placed", "appeared", 1)]
)
def test_the_box_is_a_moved_object(processed: dict[str, Path], sample: str, direction: str, code: int) -> None:
    out = processed[sample]
    report = json.loads((out / "report.json").read_text())
    assert report["areas"] == []  # one change is no rate: no dynamic area
    mv = report["moved_objects"]
    assert (mv["areas"], mv[direction]) == (1, 1)
    (area,) = mv["list"]
    assert area["kind"] == "moved object"
    assert area["direction"] == direction
    x, y = area["centroid"]
    assert BOX[0] - 0.1 <= x <= BOX[2] + 0.1
    assert BOX[1] - 0.1 <= y <= BOX[3] + 0.1
    start = report["time"]["processed_from"]
    assert area["changed_after_s"] <= area["changed_by_s"]
    assert area["changed_by_s"] - start == pytest.approx(MOVED_AT_S, abs=1.5)
    assert area["held_s"] > 20.0
    assert "## Moved objects (1)" in (out / "report.md").read_text()
    # its own layer: map.yaml and map.stats.npz
    _meta, arrays = read_map_yaml(out / "map.yaml")
    assert int((arrays["dynamic_moved"] == code).sum()) == area["cells"]
    assert not (arrays["dynamic_moved"] == -code).any()
    with np.load(out / "map.stats.npz") as z:
        layer, to = z["layer_moved"], z["state_m_moved_to_ns"]
    assert int((layer == code).sum()) == area["cells"]
    assert (to[layer != 0] > 0).all()  # when each cell changed
    # dynmap areas --json lists it after the rate areas
    res = CliRunner().invoke(main, ["areas", str(out / "map.yaml"), "--json"])
    assert res.exit_code == 0, res.output
    assert [(a.get("direction"), a["layer"]) for a in json.loads(res.stdout)] == [(direction, "moved")]


def test_no_moved_object_where_nothing_moved(processed: dict[str, Path]) -> None:
    for sample in ("doors", "walking"):
        report = json.loads((processed[sample] / "report.json").read_text())
        assert report["moved_objects"]["areas"] == 0, sample
        res = CliRunner().invoke(main, ["areas", str(processed[sample] / "map.yaml"), "--json"])
        assert res.exit_code == 0, res.output
        listed = json.loads(res.stdout)
        assert listed, sample
        assert {a["layer"] for a in listed} == {"rate"}, sample
    thesis = json.loads((processed["box_removed_thesis"] / "report.json").read_text())
    assert "moved_objects" not in thesis


def test_plan_takes_a_box_put_down_as_an_obstacle(processed: dict[str, Path], tmp_path: Path) -> None:
    """A moved object is the new static state: no gate, and the path does not cross the box put down."""
    args = ["plan", str(processed["box_placed"] / "map.yaml"), "--start", "-1.5,0", "--goal", "2.5,0"]
    res = CliRunner().invoke(main, [*args, "-o", str(tmp_path / "plan")])
    assert res.exit_code == 0, res.output
    plan = json.loads((tmp_path / "plan" / "plan.json").read_text())
    assert plan["gates"] == []
    assert plan["moved_objects"]["appeared_cells_occupied"] > 0
    for x, y in ((p["x"], p["y"]) for p in plan["path"]):
        assert not (BOX[0] - 0.05 <= x <= BOX[0] + 0.1 and BOX[1] <= y <= BOX[3])


def test_two_sessions_merged_find_the_box_gone_between_them(tmp_path: Path) -> None:
    """Before (0-25 s) and after (35-60 s) the box is taken away, as two maps merged in either order."""
    bag = SAMPLES / "box_removed.bag"
    process([bag], tmp_path / "before", build_config(end=25.0))
    process([bag], tmp_path / "after", build_config(start=35.0))
    for order in ((tmp_path / "before", tmp_path / "after"), (tmp_path / "after", tmp_path / "before")):
        out = tmp_path / f"merged-{order[0].name}"
        merge_maps([p / "map.yaml" for p in order], out, allow_duplicates=True)  # two windows of one log
        report = json.loads((out / "report.json").read_text())
        assert report["areas"] == []
        (area,) = report["moved_objects"]["list"]
        assert area["direction"] == "removed"
        assert BOX[0] - 0.1 <= area["centroid"][0] <= BOX[2] + 0.1
        start = json.loads((tmp_path / "before" / "report.json").read_text())["time"]["processed_from"]
        # last seen in place before 25 s, seen gone from 35 s on: the change lies between the sessions
        assert area["changed_after_s"] - start <= 25.0
        assert area["changed_by_s"] - start >= 35.0
        face = round((BOX[3] - BOX[1]) / 0.05)  # the cells of the face the robot saw (it hides the rest)
        assert area["cells"] >= 0.8 * face


def test_the_summary_line_and_the_areas_figure_show_the_moved_object(
    processed: dict[str, Path], tmp_path: Path
) -> None:
    """A box taken away: the one-line summary counts it and map_areas.png draws it in its own colour."""
    from PIL import Image

    from dynmap_cli.io.report import MOVED_COLOURS

    res = CliRunner().invoke(main, ["process", str(SAMPLES / "box_removed.bag"), "-o", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    assert ", 0 dynamic, 1 moved object, " in res.stderr
    for sample, code in (("box_removed", -1), ("box_placed", 1)):
        with Image.open(processed[sample] / "figures" / "map_areas.png") as img:
            rgb = np.asarray(img.convert("RGB"))
        for c, (colour, _label) in MOVED_COLOURS.items():
            drawn = int((rgb == np.array(colour, np.uint8)).all(axis=-1).sum())
            # the cells, and the legend entry of the direction found only
            assert (drawn > 50) if c == code else (drawn == 0), (sample, c, drawn)
    with Image.open(processed["doors"] / "figures" / "map_areas.png") as img:
        rgb = np.asarray(img.convert("RGB"))
    for colour, _label in MOVED_COLOURS.values():
        assert not (rgb == np.array(colour, np.uint8)).all(axis=-1).any()
