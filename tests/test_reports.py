"""Dynamic areas, the reports and their figures, ``dynmap report`` and ``dynmap areas``."""

from __future__ import annotations

import io
import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from numpy.typing import NDArray
from PIL import Image

from dynmap_cli.cli import main
from dynmap_cli.commands.process import process
from dynmap_cli.commands.reports import map_areas
from dynmap_cli.config import build_config
from dynmap_cli.core.areas import classify, dynamic_cells, find_areas
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.io.labels import overlaps
from dynmap_cli.io.picture import dynamic_mask
from dynmap_cli.io.report import make_figures
from dynmap_cli.mapping.result import no_events
from dynmap_cli.progress import Progress
from tests.conftest import shared_path
from tests.io.pictures import bar_luminance, check_labels, colour_bar_runs, drawn_labels, hidden_dynamic_cells

REMOVE_MS = 86_400_000


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_areas_and_their_classes(processed: dict[str, Path]) -> None:
    _m, doors, no_moved = map_areas(processed["doors"] / "map.yaml")
    assert no_moved == []
    assert [a.kind for a in doors] == ["door-like", "door-like"]
    by_x = sorted(doors, key=lambda a: a.centroid[0])
    assert by_x[0].centroid[0] == pytest.approx(-2.0, abs=0.2)  # door_a at x -2.5..-1.5
    assert by_x[0].time_until_change_s < by_x[1].time_until_change_s
    iv = by_x[0].time_until_change_interval_s
    assert iv is not None
    assert iv[0] < by_x[0].time_until_change_s < iv[1]
    assert by_x[0].lambda_e is not None
    _m, walk, _ = map_areas(processed["walking"] / "map.yaml")
    assert walk[0].kind == "walking path"
    assert walk[0].mean_occupancy is not None
    assert walk[0].mean_occupancy < 0.2
    # a box taken away changed once: a moved object, not a rate area, even with --min-events 1
    for key in ("box_removed", "box_removed_moved"):
        _m, box, moved = map_areas(processed[key] / "map.yaml")
        assert box == []
        assert [(a.kind, a.direction) for a in moved] == [("moved object", "removed")]
    _m, thesis, _ = map_areas(processed["doors_thesis"] / "map.yaml")
    assert len(thesis) >= 2
    assert thesis[0].lambda_e is None


def test_classify_rule() -> None:
    assert classify(1.0, 0.5, 1.0) == "moved object"
    assert classify(10, 0.45, 5.0) == "door-like"
    assert classify(10, 0.05, 0.4) == "walking path"
    assert classify(10, 0.05, 60.0) == "unclassified"
    assert classify(10, None, None) == "unclassified"


def test_report_json_md_html_and_figures(processed: dict[str, Path]) -> None:
    out = processed["doors"]
    report = json.loads((out / "report.json").read_text())
    assert len(report["areas"]) == 2
    assert set(report["figures"]) == {"map_areas", "change_rate", "coverage", "time_hist", "area_events", "traffic"}
    for rel in report["figures"].values():
        with Image.open(out / rel) as img:
            assert img.size[0] > 300
            assert len(set(np.asarray(img.convert("L")).reshape(-1).tolist())) > 5  # not blank
    md = (out / "report.md").read_text()
    assert "| 1 | door-like |" in md
    assert "![map_areas](figures/map_areas.png)" in md
    html = (out / "report.html").read_text()
    assert html.count('src="data:image/png;base64,') == 6  # five figures and the traffic layer (Markov)
    assert "figures/" not in html  # self-contained


def test_report_command_regenerates(processed: dict[str, Path], tmp_path: Path) -> None:
    src = tmp_path / "copy"
    shutil.copytree(processed["walking"], src)
    for name in ("report.json", "report.md", "report.html"):
        (src / name).unlink()
    shutil.rmtree(src / "figures")
    code, out, err = run("report", str(src / "map.yaml"))
    assert code == 0, err
    assert (src / "report.html").exists()
    assert len(list((src / "figures").glob("*.png"))) == 6
    assert json.loads((src / "report.json").read_text())["areas"][0]["kind"] == "walking path"
    assert str(src / "report.html") in out


def test_report_of_a_plain_map(processed: dict[str, Path], tmp_path: Path) -> None:
    code, _, err = run("export", str(processed["doors"] / "map.yaml"), "-o", str(tmp_path / "nav"), "--grey")
    assert code == 0, err
    code, _, err = run("report", str(tmp_path / "nav" / "map.yaml"))
    assert code == 0, err
    assert json.loads((tmp_path / "nav" / "report.json").read_text())["command"] == "report"


def test_areas_command(processed: dict[str, Path]) -> None:
    code, out, _ = run("areas", str(processed["doors"] / "map.yaml"), "--json")
    assert code == 0
    rows = json.loads(out)
    assert {r["kind"] for r in rows} == {"door-like"}
    assert set(rows[0]) >= {"id", "cells", "area_m2", "centroid", "bbox", "time_until_change_s", "kind", "events"}
    code, out, _ = run("areas", str(processed["doors"] / "map.yaml"))
    assert "door-like" in out
    code, _, err = run("areas", "/nonexistent/map.yaml")
    assert code == 2
    assert err.startswith("Error: ")


def test_progress_only_on_a_terminal() -> None:
    buf = io.StringIO()
    bar = Progress("scans", buf)
    bar(5, 10)
    bar.close()
    assert buf.getvalue() == ""  # not a terminal

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    buf = Terminal()
    bar = Progress("scans", buf)
    bar(5, 10)
    bar(10, 10)
    bar.close()
    assert "scans  [####################################]  10/10" in buf.getvalue()
    assert buf.getvalue().endswith("\n")
    buf = Terminal()
    bar = Progress("scans", buf)
    bar(7, None)  # no total known: the count alone
    bar.close()
    assert buf.getvalue().rstrip().endswith("7\x1b[?25h")


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.mark.slow
@pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed ('make test' installs Debian's chromium where apt reaches it)"
)
def test_report_html_in_a_real_browser(processed: dict[str, Path], tmp_path: Path) -> None:
    assert CHROMIUM is not None
    html = (processed["doors"] / "report.html").read_text()
    probe = (
        "<script>window.addEventListener('load', () => { const i = [...document.images];"
        " document.body.setAttribute('data-images', i.length);"
        " document.body.setAttribute('data-broken', i.filter(x => !(x.complete && x.naturalWidth > 0)).length);"
        " });</script></body>"
    )
    page = tmp_path / "report.html"
    page.write_text(html.replace("</body>", probe))
    common = [CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000"]
    dom = subprocess.run(
        [*common, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120, check=True
    ).stdout
    images = re.search(r'data-images="(\d+)"', dom)
    broken = re.search(r'data-broken="(\d+)"', dom)
    assert images is not None
    assert broken is not None
    assert int(images.group(1)) == 6
    assert int(broken.group(1)) == 0
    shot = tmp_path / "shot.png"
    subprocess.run(
        [*common, "--window-size=1280,2400", f"--screenshot={shot}", page.as_uri()],
        capture_output=True,
        timeout=120,
        check=True,
    )
    with Image.open(shot) as img:
        pixels = np.asarray(img.convert("RGB"))
    assert pixels.shape[0] >= 2000
    reds = np.count_nonzero((pixels[..., 0] > 200) & (pixels[..., 1] < 80) & (pixels[..., 2] < 80))
    assert reds > 50  # the dynamic doors and the event marks were drawn


def _screenshot(page: Path, tmp_path: Path) -> tuple[NDArray[np.uint8], tuple[float, float, float, float]]:
    """A screenshot of ``page`` and where it shows the map_areas figure (left, top, width, height)."""
    assert CHROMIUM is not None
    probe = (
        "<script>window.addEventListener('load', () => { const i = [...document.images]"
        ".find(x => x.alt.startsWith('Map with')); const r = i.getBoundingClientRect();"
        " document.body.setAttribute('data-map', [r.left, r.top, r.width, r.height].join(','));"
        " });</script></body>"
    )
    probed = tmp_path / "probed.html"
    probed.write_text(page.read_text().replace("</body>", probe))
    common = [
        CHROMIUM,
        *FLAGS,
        f"--user-data-dir={tmp_path / 'profile'}",
        "--virtual-time-budget=10000",
        "--window-size=1280,3000",
        "--force-device-scale-factor=1",
        "--hide-scrollbars",
    ]
    dom = subprocess.run(
        [*common, "--dump-dom", probed.as_uri()], capture_output=True, text=True, timeout=120, check=True
    ).stdout
    found = re.search(r'data-map="([-0-9.,]+)"', dom)
    assert found is not None, "the map_areas figure is not on the page"
    left, top, width, height = (float(v) for v in found.group(1).split(","))
    shot = tmp_path / "shot.png"
    subprocess.run([*common, f"--screenshot={shot}", page.as_uri()], capture_output=True, timeout=120, check=True)
    with Image.open(shot) as img:
        return np.asarray(img.convert("RGB")), (left, top, width, height)


@pytest.mark.slow
@pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed ('make test' installs Debian's chromium where apt reaches it)"
)
@pytest.mark.parametrize("log", ["walking", "leg_tracker"])
def test_report_html_labels_and_colour_bar_in_a_browser(log: str, processed: dict[str, Path], tmp_path: Path) -> None:
    if log == "walking":
        folder = processed["walking"]
    else:
        bag = shared_path("real", "bags", "leg_tracker", "demos__demo_stationary_simple_environment.bag")
        folder = tmp_path / "leg"
        process([bag], folder, build_config(fixed_frame="laser"))
    side = check_labels(folder)  # the sidecar agrees with the map: only the largest numbered, ids, leaders
    assert side["labels"]
    pixels, rect = _screenshot(folder / "report.html", tmp_path)
    # the label boxes as the browser drew them (each one found on the page where the sidecar says)
    boxes = drawn_labels(pixels, rect, folder)
    assert len(boxes) == len(side["labels"])
    for i, a in enumerate(boxes):
        for b in boxes[i + 1 :]:
            assert not overlaps(a, b), (a, b)
    # the dynamic cells the page does not show (under a box or a leader line), and those under a box
    hidden, under, total = hidden_dynamic_cells(pixels, rect, folder)
    assert total == side["dynamic_cells"]
    assert under < 0.1 * total
    assert hidden < 0.1 * total
    runs = colour_bar_runs(pixels)
    assert runs, "no colour bar of time until change on the page"
    lum = bar_luminance(pixels, runs[0])
    assert lum[-1] - lum[0] > 0.3  # dark (seldom) at the top, light (often) at the bottom
    assert np.all(np.diff(lum) >= -0.02)


def _dark_pixels(path: Path) -> int:
    with Image.open(path) as img:
        page = np.asarray(img.convert("RGB")).astype(int)
    return int((page.max(axis=2) < 40).sum())


def test_map_areas_draws_the_occupancy_of_map_png(tmp_path: Path) -> None:
    """The thesis ``data`` has no wall; the ray layers (what map.png shows) have a thick one."""
    n = 120
    geo = GridGeometry(0.05, 0.0, 0.0, n, n)
    data = np.zeros((n, n), np.int8)
    dyn = np.zeros((n, n), np.uint32)
    dyn[10:14, 10:14] = 5000
    drawn = {}
    for name, wall in (("wall", True), ("none", False)):
        visits = np.zeros((n, n), np.uint16)
        logodds = np.zeros((n, n), np.float32)
        if wall:
            visits[50:70, :] = 5
            logodds[50:70, :] = 4.0  # occupied
        layers: dict[str, NDArray[Any]] = {
            "data": data,
            "dynamic": dyn,
            "visits": np.ones((n, n), np.uint32),
            "events": np.zeros((n, n), np.uint32),
            "ray_visits": visits,
            "ray_clear": np.ones((n, n), np.uint16),
            "ray_logodds": logodds,
        }
        areas, labels = find_areas(layers, geo, "thesis", REMOVE_MS)
        figs = make_figures(
            tmp_path / name,
            geo,
            layers,
            areas,
            labels,
            no_events(),
            estimator="thesis",
            dynamic_time_max=600_000,
            remove_time=REMOVE_MS,
            start_ns=None,
        )
        drawn[name] = _dark_pixels(figs["map_areas"])
    # the wall is a sixth of the map: far more black pixels than the axes and text alone
    assert drawn["wall"] - drawn["none"] > 10_000, drawn


@pytest.mark.parametrize("estimator", ["thesis", "markov"])
def test_one_dynamic_cell_count_for_stdout_report_areas_and_picture(estimator: str, tmp_path: Path) -> None:
    """A Markov layer keeps times above dynamic_remove_time; such a cell, or an unknown one, is counted nowhere."""
    n = 40
    data = np.zeros((n, n), np.int8)
    dyn = np.zeros((n, n), np.uint32)
    dyn[5:8, 5:8] = 4_000
    dyn[20, 20] = 663_762_000  # above the removal time of 86 400 s
    dyn[30:32, 30] = 9_000
    data[31, 30] = -1  # unknown
    layers: dict[str, NDArray[Any]] = {"data": data, "dynamic": dyn, "events": np.zeros((n, n), np.uint32)}
    counted = int(dynamic_cells(layers, estimator, REMOVE_MS).sum())  # stdout and report.md
    drawn = int(dynamic_mask(data, dyn, REMOVE_MS).sum())  # map.png, map_areas.json
    areas, _ = find_areas(layers, GridGeometry(0.05, 0.0, 0.0, n, n), estimator, REMOVE_MS)
    assert counted == drawn == sum(a.cells for a in areas) == 10


def test_moved_object_times_before_2000_are_seconds_from_the_log_start() -> None:
    """A CARMEN log's clock counts from 0: its change times are no 1970 dates but seconds from the start."""
    from dynmap_cli.io.report import moved_table

    row = {"id": 3, "direction": "removed", "cells": 17, "area_m2": 0.0425, "centroid": (1.0, 0.0), "held_s": 29.0}
    clock = moved_table([{**row, "changed_after_s": 260.6, "changed_by_s": 261.2}], start_s=10.0)
    assert "changed after (s from the start of the log)" in clock[0]
    assert "| 250.6 | 251.2 |" in clock[2]
    assert "1970" not in "\n".join(clock)
    wall = moved_table([{**row, "changed_after_s": 1.7e9, "changed_by_s": 1.7e9 + 1.0}], start_s=1.7e9 - 30.0)
    assert "changed after (UTC)" in wall[0]
    assert "| 2023-11-14 22:13:20.0 | 2023-11-14 22:13:21.0 |" in wall[2]
