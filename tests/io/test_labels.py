"""Area labels of ``figures/map_areas.png`` (io/labels.py) and their sidecar ``map_areas.json``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dynmap_cli.core.areas import find_areas
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.state import MapState
from dynmap_cli.io.labels import LABEL_MAX, box_cells, covered_cells, crosses, overlaps, place_labels
from dynmap_cli.io.mapfile import save_state
from dynmap_cli.io.outputs import write_colour_map
from dynmap_cli.io.report import write_reports
from tests.io.pictures import REMOVE, check_labels, drawn_labels, hidden_dynamic_cells


def test_labels_of_the_walking_sample(processed: dict[str, Path]) -> None:
    side = check_labels(processed["walking"])
    assert side["areas"] == 1  # the walked line is one walking path (the traffic layer), not 64 speckles
    assert side["unlabelled"] == []


def test_labels_when_there_are_more_areas_than_numbers(processed: dict[str, Path], tmp_path: Path) -> None:
    folder = tmp_path / "many"
    folder.mkdir()
    geo = GridGeometry(0.05, 0.0, 0.0, 160, 120)
    state = MapState.empty(geo)
    data = np.zeros(geo.shape, np.int8)
    data[0, :] = 100
    dyn = np.zeros(geo.shape, np.uint32)
    for i in range(30):  # 30 small areas along a line, as people's paths are for the thesis estimator
        dyn[60 + i % 3, 5 + 5 * i : 7 + 5 * i] = 4000 + 100 * i
    state.layers.update({"data": data, "dynamic": dyn, "events": 3 * (dyn > 0).astype(np.uint32)})
    state.layers["visits"][:] = 10
    extra = {"dynamic_estimator": "thesis", "dynamic_remove_time": REMOVE, "stats": "map.stats.npz"}
    write_colour_map(folder, geo, data, {"dynamic": dyn}, dynamic_time_max=600_000, remove_time=REMOVE, extra=extra)
    save_state(folder / "map.stats.npz", state, state, {"estimator": "thesis"}, rates={})
    report = json.loads((processed["walking"] / "report.json").read_text())
    report["estimator"] = "thesis"
    empty = (np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32))
    areas, labels = find_areas(state.layers, geo, "thesis", REMOVE)
    write_reports(folder, report, geo, state.layers, empty, areas, labels)
    side = check_labels(folder)
    assert side["areas"] == 30
    assert len(side["unlabelled"]) >= side["areas"] - LABEL_MAX


def test_labels_of_the_doors(processed: dict[str, Path]) -> None:
    side = check_labels(processed["doors"])
    assert len(side["labels"]) == 2
    assert side["dynamic_cells_under_labels"] == 0


def test_drawn_labels_are_found_and_the_checks_can_fail(processed: dict[str, Path], tmp_path: Path) -> None:
    """The checks of the browser test, on map_areas.png itself (the page shows it unscaled)."""
    folder = tmp_path / "doors"
    shutil.copytree(processed["doors"], folder)
    with Image.open(folder / "figures" / "map_areas.png") as img:
        pixels = np.asarray(img.convert("RGB"))
    rect = (0.0, 0.0, float(pixels.shape[1]), float(pixels.shape[0]))
    side = json.loads((folder / "figures" / "map_areas.json").read_text())
    assert side["image_px"] == [pixels.shape[1], pixels.shape[0]]
    boxes = drawn_labels(pixels, rect, folder)
    assert len(boxes) == 2
    assert not overlaps(boxes[0], boxes[1])
    hidden, under, total = hidden_dynamic_cells(pixels, rect, folder)
    assert total == side["dynamic_cells"] > 0
    assert under == 0
    assert hidden < 0.1 * total
    # a box the sidecar names where the figure has none is found missing
    moved = json.loads(json.dumps(side))
    moved["labels"][0]["box_px"] = [v + (40 if i % 2 == 0 else 0) for i, v in enumerate(moved["labels"][0]["box_px"])]
    (folder / "figures" / "map_areas.json").write_text(json.dumps(moved))
    with pytest.raises(AssertionError):
        drawn_labels(pixels, rect, folder)
    (folder / "figures" / "map_areas.json").write_text(json.dumps(side))
    # dynamic cells painted over (as a label over its area would) are counted as hidden
    x0, y0, x1, y1 = (round(v) for v in side["axes_px"])
    covered = pixels.copy()
    covered[y0:y1, x0:x1] = 255
    with pytest.raises(AssertionError):  # the label boxes are gone with them
        hidden_dynamic_cells(covered, rect, folder)
    covered = pixels.copy()
    warm = (covered[..., 0] > 150) & (covered[..., 2] < 120)
    covered[warm] = 255  # the colour bar and the dynamic cells, not the boxes
    assert hidden_dynamic_cells(covered, rect, folder)[0] == total


def test_place_labels_keeps_boxes_apart_and_off_the_cells() -> None:
    geo = GridGeometry(0.1, 0.0, 0.0, 100, 100)
    mask = np.zeros(geo.shape, bool)
    mask[40:60, 10:90] = True  # a wide band: every label has to go beside it
    points = {i: (1.5 + i * 0.35, 5.0) for i in range(1, 21)}
    sizes = dict.fromkeys(points, (0.3, 0.25))
    placed = place_labels(geo, mask, points, sizes, dict.fromkeys(points, 0.2), (0.0, 0.0, 10.0, 10.0))
    assert len(placed) == 20
    for i, a in enumerate(placed):
        assert a.leader
        assert a.box[0] >= 0.0
        assert a.box[2] <= 10.0
        assert a.box[1] >= 0.0
        assert a.box[3] <= 10.0
        for b in placed[i + 1 :]:
            assert not overlaps(a.box, b.box)
    assert covered_cells(mask, geo, [lab.box for lab in placed]) == 0


def test_a_label_with_no_room_is_left_out() -> None:
    geo = GridGeometry(0.1, 0.0, 0.0, 10, 10)
    mask = np.ones(geo.shape, bool)
    points = {1: (0.5, 0.5), 2: (0.5, 0.5)}
    placed = place_labels(geo, mask, points, {1: (0.9, 0.9), 2: (0.9, 0.9)}, {1: 0.1, 2: 0.1}, (0.0, 0.0, 1.0, 1.0))
    assert [lab.id for lab in placed] == [1]


def test_box_cells_clip_to_the_grid() -> None:
    geo = GridGeometry(0.5, -1.0, -1.0, 4, 4)
    assert box_cells(geo, (-5.0, -5.0, 5.0, 5.0)) == (0, 4, 0, 4)
    assert box_cells(geo, (-0.9, -0.1, -0.6, 0.4)) == (1, 3, 0, 1)


def test_crosses_finds_segments_through_a_box() -> None:
    box = (1.0, 1.0, 2.0, 2.0)
    assert crosses((0.0, 1.5), (3.0, 1.5), box)
    assert crosses((1.5, 1.5), (5.0, 5.0), box)  # starts inside
    assert not crosses((0.0, 0.0), (3.0, 0.5), box)
    assert not crosses((0.0, 3.0), (3.0, 3.0), box)
    assert not crosses((0.0, 0.0), (0.9, 0.9), box)  # stops short
