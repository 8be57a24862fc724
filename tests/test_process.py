"""``dynmap process``: outputs, options, import and resume."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.errors import ConfigError, DynmapError, MapFileError
from dynmap_cli.io.mapfile import load_map, load_state
from tests.conftest import SAMPLES


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_outputs_of_a_run(processed: dict[str, Path]) -> None:
    out = processed["doors"]
    names = {p.name for p in out.iterdir()}
    assert names == {
        "map.yaml",
        "map.ppm",
        "map.png",
        "map.stats.npz",
        "report.json",
        "report.md",
        "report.html",
        "figures",
        "config.yaml",
        "dynmap-manifest.json",
    }
    meta = yaml.safe_load((out / "map.yaml").read_text())
    n = meta["width"] * meta["height"]
    assert meta["map_array_size"] == n
    assert len(meta["dynamic"]) == len(meta["dynamic_trend"]) == len(meta["dynamic_time"]) == n
    assert meta["image"] == "map.ppm"
    assert meta["dynamic_map"] is True
    assert meta["dynamic_time_max"] == 600_000
    assert meta["dynamic_estimator"] == "markov"
    report = json.loads((out / "report.json").read_text())
    assert report["scans"]["used"] == 900
    assert report["scans"]["skipped_total"] == 0
    assert report["pose_source"] == "tf"
    assert report["fixed_frame"] == "map"
    assert report["map"]["dynamic_cells"] > 0
    assert report["map"]["dynamic_cells"] == int(np.count_nonzero(meta["dynamic"]))
    assert report["timing"]["realtime_factor"] > 1
    assert "## Scans" in (out / "report.md").read_text()
    # config.yaml loads back into the same configuration
    assert build_config(out / "config.yaml") == build_config(trend=True, time=True)


def test_cli_process_prints_the_png(tmp_path: Path) -> None:
    code, out, err = run("process", str(SAMPLES / "box_placed"), "-o", str(tmp_path / "o"), "--end", "10")
    assert code == 0, err
    assert out.strip() == str(tmp_path / "o" / "map.png")
    assert "scans used" in err


def test_non_empty_output_is_refused_and_overwrite_replaces(tmp_path: Path) -> None:
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    code, _, err = run("process", str(SAMPLES / "box_placed"), "-o", str(out), "--end", "5")
    assert code == 2
    # a folder dynmap did not write: --overwrite would not help, so the message does not suggest it
    assert "not empty and dynmap did not write it (it holds keep.txt); choose another folder" in err
    assert "--overwrite" not in err
    assert (out / "keep.txt").exists()
    # --overwrite replaces only a folder dynmap wrote (docs/robustness.md)
    code, _, err = run("process", str(SAMPLES / "box_placed"), "-o", str(out), "--end", "5", "--overwrite")
    assert code == 2
    assert "keep.txt" in err
    # a folder dynmap wrote: refused without --overwrite, which is named, and replaced with it
    done = tmp_path / "done"
    assert run("process", str(SAMPLES / "box_placed"), "-o", str(done), "--end", "5")[0] == 0
    code, _, err = run("process", str(SAMPLES / "box_placed"), "-o", str(done), "--end", "5")
    assert code == 2
    assert "not empty (use --overwrite to replace it)" in err
    assert run("process", str(SAMPLES / "box_placed"), "-o", str(done), "--end", "5", "--overwrite")[0] == 0
    # a folder dynmap wrote with a file of the user's in it: that file is named, and --overwrite is not suggested
    (done / "README.txt").write_text("mine")
    for extra in ((), ("--overwrite",)):
        code, _, err = run("process", str(SAMPLES / "box_placed"), "-o", str(done), "--end", "5", *extra)
        assert code == 2
        assert "README.txt is not one of its files; move it away first" in err
        assert "use --overwrite" not in err
    assert (done / "README.txt").read_text() == "mine"
    # a manifest that is not one: said so, not that there is none
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "dynmap-manifest.json").write_text("not json")
    (junk / "a.txt").write_text("x")
    code, _, err = run("process", str(SAMPLES / "box_placed"), "-o", str(junk), "--end", "5", "--overwrite")
    assert code == 2
    assert "its dynmap-manifest.json is unreadable (it holds a.txt and 1 more)" in err
    (out / "keep.txt").unlink()
    out.rmdir()
    code, _, err = run("process", str(SAMPLES / "box_placed"), "-o", str(out), "--end", "5")
    assert code == 0, err
    code, _, err = run("process", str(SAMPLES / "box_placed"), "-o", str(out), "--end", "6", "--overwrite")
    assert code == 0, err
    assert (out / "map.yaml").exists()
    assert not list(tmp_path.glob(".o.*"))


def test_a_failed_run_leaves_no_output_and_keeps_the_old_one(tmp_path: Path) -> None:
    out = tmp_path / "o"
    code, _, _ = run("process", str(SAMPLES / "box_placed"), "-o", str(out), "--end", "5")
    assert code == 0
    before = (out / "map.yaml").read_bytes()
    code, _, err = run("process", str(SAMPLES / "box_placed"), "-o", str(out), "--overwrite", "--scan-topic", "/nope")
    assert code == 2
    assert "no topic '/nope'" in err
    assert (out / "map.yaml").read_bytes() == before
    code, _, err = run("process", str(SAMPLES / "box_placed"), "-o", str(tmp_path / "new"), "--max-cells", "100")
    assert code == 2
    assert "--max-cells" in err
    assert not (tmp_path / "new").exists()
    assert not list(tmp_path.glob(".new.*"))


def test_config_file_and_flags(tmp_path: Path) -> None:
    cfg_file = tmp_path / "p.yaml"
    cfg_file.write_text("resolution: 0.1\nthesis:\n  dilate_size: 3\n  time_period: 2000\n")
    cfg = build_config(cfg_file, time_period=1000)
    assert (cfg.resolution, cfg.thesis.dilate_size, cfg.thesis.time_period) == (0.1, 3, 1000)
    cfg_file.write_text("resolution: 0.1\nbogus: 3\n")
    with pytest.raises(ConfigError, match="unknown key 'bogus'"):
        build_config(cfg_file)
    code, _, err = run("process", str(SAMPLES / "doors.mcap"), "-o", str(tmp_path / "o"), "--config", str(cfg_file))
    assert code == 2
    assert "unknown key 'bogus'" in err
    with pytest.raises(ConfigError, match="map_weight must be between 0 and 1"):
        build_config(map_weight=1.5)
    code, _, err = run("process", str(SAMPLES / "doors.mcap"), "-o", str(tmp_path / "o"), "--laser-offset", "1,2")
    assert code == 2
    assert "expected 3" in err


def test_fixed_extent_and_resolution(tmp_path: Path) -> None:
    cfg = build_config(extent=(-2.0, -2.0, 2.0, 1.0), resolution=0.1, end=10.0)
    r = process([SAMPLES / "doors.mcap"], tmp_path / "o", cfg).report
    assert (r["map"]["width"], r["map"]["height"], r["map"]["origin"][:2]) == (40, 30, [-2.0, -2.0])
    # extents whose size in cells is a whole number only up to float rounding: no extra row or column
    cfg = build_config(extent=(-2.7, 1.6, -2.0, 2.05), resolution=0.05, end=2.0)
    r = process([SAMPLES / "doors.mcap"], tmp_path / "p", cfg).report
    assert (r["map"]["width"], r["map"]["height"]) == (14, 9)


def test_map_topic_input(tmp_path: Path) -> None:
    r = process([SAMPLES / "box_removed.bag"], tmp_path / "o", build_config(map_topic="/slam_map")).report
    assert r["topics"]["map"] == "/slam_map"
    assert r["maps"]["used"] == 30
    assert r["maps"]["merges"] == 30
    assert r["map"]["known_cells"] > 1000
    # the counts of the layer map.png and the grey export show, beside those of the thesis map
    nav = r["map"]["navigation"]
    assert nav["known_cells"] >= nav["occupied_cells"] + nav["free_cells"] > 1000


def _layers(out: Path) -> dict[str, np.ndarray]:
    state, output = load_state(out / "map.stats.npz")
    return {**{f"state_{k}": v for k, v in state.layers.items()}, **{f"out_{k}": v for k, v in output.items()}}


@pytest.mark.slow
@pytest.mark.parametrize(("estimator", "events"), [("markov", "laser"), ("thesis", "laser"), ("thesis", "extrema")])
def test_import_and_resume_equals_one_run(tmp_path: Path, estimator: str, events: str) -> None:
    opts = {"estimator": estimator, "events": events}
    whole = process([SAMPLES / "doors.mcap"], tmp_path / "whole", build_config(**opts))
    first = process([SAMPLES / "doors.mcap"], tmp_path / "first", build_config(**opts, end=77.3))
    second = process(
        [SAMPLES / "doors.mcap"],
        tmp_path / "second",
        build_config(**opts, start=77.3),
        import_map=tmp_path / "first" / "map.yaml",
    )
    assert first.report["scans"]["used"] + second.report["scans"]["used"] == whole.report["scans"]["used"]
    a, b = _layers(tmp_path / "whole"), _layers(tmp_path / "second")
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert (tmp_path / "whole" / "map.yaml").read_text().split("dynmap_version")[1] == (
        tmp_path / "second" / "map.yaml"
    ).read_text().split("dynmap_version")[1]


def test_import_plain_map_with_initial_pose(tmp_path: Path, processed: dict[str, Path]) -> None:
    code, _, err = run("export", str(processed["box_placed"] / "map.yaml"), "-o", str(tmp_path / "nav"), "--grey")
    assert code == 0, err
    base = load_map(tmp_path / "nav" / "map.yaml")
    assert base.state is None
    cfg = build_config(initial_pose=(10.0, 0.0, 0.0), end=10.0)
    r = process([SAMPLES / "box_placed"], tmp_path / "o", cfg, import_map=tmp_path / "nav" / "map.yaml").report
    assert r["import"]["encoding"] == "map_server trinary"
    new = load_map(tmp_path / "o" / "map.yaml")
    assert new.output is not None
    # the imported map keeps its place; this log's observations land 10 m to the right
    assert new.geometry.x0 == pytest.approx(base.geometry.x0)
    assert new.geometry.x1 >= base.geometry.x1 + 9.0
    res = new.geometry.resolution

    def cell(x: float, y: float) -> int:
        return int(new.output["data"][int((y - new.geometry.y0) // res), int((x - new.geometry.x0) // res)])  # type: ignore[index]

    assert cell(0.0, 0.0) == 0  # imported free space stays free
    assert 0 <= cell(10.0, 1.0) <= 19  # free space seen from the new pose
    assert cell(10.0 + 4.2, 0.0) == -1  # beyond the right wall (x = 4 + 10)


def test_resolution_mismatch_needs_resample(tmp_path: Path, processed: dict[str, Path]) -> None:
    imp = processed["box_placed"] / "map.yaml"
    with pytest.raises(MapFileError, match="use --resample"):
        process([SAMPLES / "box_placed"], tmp_path / "o", build_config(resolution=0.1), import_map=imp)
    r = process(
        [SAMPLES / "box_placed"], tmp_path / "o", build_config(resolution=0.1, resample=True, end=5.0), import_map=imp
    ).report
    assert r["map"]["resolution"] == 0.1


def test_no_usable_scan_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(DynmapError, match="no scan could be used"):
        process([SAMPLES / "doors.mcap"], tmp_path / "o", build_config(fixed_frame="nowhere"))
    assert not (tmp_path / "o").exists()


def test_import_without_stats_restores_the_dynamic_layers(tmp_path: Path, processed: dict[str, Path]) -> None:
    from dynmap_cli.commands.export import export_map

    export_map(processed["doors"] / "map.yaml", tmp_path / "plain", trend=True, time=True)
    plain = load_map(tmp_path / "plain" / "map.yaml")
    assert plain.state is None
    assert plain.dynamic_trend is not None
    assert plain.dynamic_time is not None
    from dynmap_cli.mapping.imports import state_from_import

    state = state_from_import(plain, None, resample=False)
    np.testing.assert_array_equal(state.layers["dynamic"], plain.dynamic)
    np.testing.assert_array_equal(state.layers["dynamic_trend"], plain.dynamic_trend)
    np.testing.assert_array_equal(state.layers["dynamic_time"], plain.dynamic_time)
    assert (state.layers["visits"] == 0).all()
    r = process(
        [SAMPLES / "doors.mcap"], tmp_path / "o", build_config(end=20.0), import_map=tmp_path / "plain" / "map.yaml"
    ).report
    assert r["import"] == {"path": str(tmp_path / "plain" / "map.yaml"), "encoding": "colour", "with_stats": False}
    assert r["map"]["dynamic_cells"] > 0


def test_map_topic_whose_size_and_origin_change(tmp_path: Path) -> None:
    from dynmap_cli.sim import EPOCH_NS, Emitted, emit, make_scenario
    from dynmap_cli.sim.writers import write_log

    sc = make_scenario("doors", duration=6.0)
    small = np.zeros((20, 30), np.int8)
    big = np.full((40, 60), 50, np.int8)
    big[:15] = -1  # y -2.0 .. -0.5 unknown in the second message
    grids = [
        Emitted(
            2.0, "/map", "map", {"resolution": 0.1, "origin": (-1.0, -1.0), "width": 30, "height": 20, "data": small}
        ),
        Emitted(
            4.0, "/map", "map", {"resolution": 0.1, "origin": (-3.0, -2.0), "width": 60, "height": 40, "data": big}
        ),
    ]
    msgs = sorted([*emit(sc), *grids], key=lambda m: m.t)
    bag = tmp_path / "grids.bag"
    write_log(iter(msgs), bag, "ros1", epoch_ns=EPOCH_NS)
    r = process([bag], tmp_path / "o", build_config(map_topic="/map", estimator="thesis")).report
    assert r["maps"]["used"] == 2
    m = load_map(tmp_path / "o" / "map.yaml")
    assert m.output is not None
    g = m.geometry
    data = m.output["data"]

    def at(x: float, y: float) -> int:
        return int(data[int((y - g.y0) // g.resolution), int((x - g.x0) // g.resolution)])

    # (0, 0): 0 in the first message, 50 in the second: round(0.8 * 0 + 0.2 * 50) = 10
    assert at(0.02, 0.02) == 10
    # (2.5, 1.5): only in the second message
    assert at(2.52, 1.52) == 50
    # unknown in both
    assert at(-0.98, -1.52) == -1
    # unknown in the second message: the first message's 0 stays
    assert at(-0.98, -0.98) == 0


def test_the_report_counts_the_navigation_layer_it_draws(tmp_path: Path) -> None:
    import html

    from dynmap_cli.core.occupancy import shown_occupancy

    out = tmp_path / "o"
    r = process([SAMPLES / "box_placed"], out, build_config(end=20.0)).report
    m = load_map(out / "map.yaml")
    assert m.state is not None
    assert m.output is not None
    nav = shown_occupancy(m.state.layers, m.output["data"])
    want = {
        "known_cells": int((nav >= 0).sum()),
        "occupied_cells": int((nav >= 65).sum()),
        "free_cells": int(((nav >= 0) & (nav <= 19)).sum()),
    }
    assert r["map"]["navigation"] == want
    line = f"{want['known_cells']} known, {want['occupied_cells']} occupied (>= 65), {want['free_cells']} free (<= 19)"
    assert f"- navigation layer (map.png, export --grey): {line}" in (out / "report.md").read_text()
    assert html.escape(line) in (out / "report.html").read_text()
    # drawn again from the folder: the same counts
    res = CliRunner().invoke(main, ["report", str(out / "map.yaml")])
    assert res.exit_code == 0, res.output
    assert json.loads((out / "report.json").read_text())["map"]["navigation"] == want
