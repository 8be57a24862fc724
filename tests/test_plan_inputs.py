"""``dynmap plan`` and ``export --nav2-filters`` on inputs they must refuse, and the parameters file nav2 reads."""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.io.outdir import write_manifest
from tests.test_plan import GOAL, START, _door_gates, _plan, _tiny_map

DOCS = Path(__file__).resolve().parents[1] / "docs" / "plan.md"


def _dynmap_folder(tmp_path: Path) -> Path:
    """A map folder as dynmap writes it (with its manifest), returns the map YAML."""
    y = _tiny_map(tmp_path / "m")
    write_manifest(y.parent)
    return y


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _refused(args: list[str]) -> str:
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1, result.output
    assert lines[0].startswith("Error: ")
    return lines[0]


@pytest.mark.parametrize("where", ["folder", "parent"])
def test_plan_never_replaces_the_map_folder(tmp_path: Path, where: str) -> None:
    y = _dynmap_folder(tmp_path)
    before = _snapshot(y.parent)
    out = y.parent if where == "folder" else y.parent.parent
    args = ["plan", str(y), "--start", "0.5,0.5", "--goal", "1.0,1.5", "-o", str(out), "--overwrite"]
    assert "the output folder holds the input" in _refused(args)
    assert _snapshot(y.parent) == before


def test_plan_writes_a_manifest_and_replaces_only_its_output(tmp_path: Path) -> None:
    y = _dynmap_folder(tmp_path)
    out = tmp_path / "p"
    args = ["plan", str(y), "--start", "0.5,0.5", "--goal", "1.0,1.5", "-o", str(out)]
    assert CliRunner().invoke(main, args).exit_code == 0
    listed = json.loads((out / "dynmap-manifest.json").read_text())["files"]
    assert listed == ["plan.json", "plan.mcap", "plan.md", "plan.png"]
    (out / "notes.txt").write_text("mine")
    assert "notes.txt is not one of its files" in _refused([*args, "--overwrite"])
    assert (out / "notes.txt").read_text() == "mine"


def test_export_nav2_filters_refuses_the_map_folder(tmp_path: Path) -> None:
    y = _dynmap_folder(tmp_path)
    before = _snapshot(y.parent)
    line = _refused(["export", str(y), "-o", str(y.parent), "--grey", "--nav2-filters", "--overwrite"])
    assert "the output folder holds the input" in line
    assert _snapshot(y.parent) == before


def test_export_nav2_filters_refuses_a_rotated_origin(tmp_path: Path) -> None:
    y = _tiny_map(tmp_path / "m")
    meta = yaml.safe_load(y.read_text())
    meta["origin"] = [0.0, 0.0, 0.5]
    y.write_text(yaml.safe_dump(meta))
    out = tmp_path / "n"
    line = _refused(["export", str(y), "-o", str(out), "--nav2-filters"])
    assert line.startswith(f"Error: {y}: ")
    assert "rotated map origin (yaw 0.5)" in line
    assert not out.exists()


def _documented_params() -> dict[str, Any]:
    text = DOCS.read_text(encoding="utf-8").split("## nav2 costmap filters", 1)[1]
    block = re.search(r"```yaml\n(.*?)```", text, re.DOTALL)
    assert block is not None
    params: dict[str, Any] = yaml.safe_load(block.group(1))
    return params


def test_nav2_params_have_no_aliases_and_match_the_docs(tmp_path: Path) -> None:
    y = _tiny_map(tmp_path / "m")
    out = tmp_path / "n"
    result = CliRunner().invoke(main, ["export", str(y), "-o", str(out), "--grey", "--nav2-filters"])
    assert result.exit_code == 0, result.output
    text = (out / "nav2_filters.yaml").read_text()
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#"))
    assert not re.search(r"(^|\s)[&*]\w", body), "rcl_yaml_param_parser refuses anchors and aliases"
    params = yaml.safe_load(text)
    expect = _documented_params()
    for server, name in (("speed_filter_mask_server", "speed"), ("keepout_filter_mask_server", "keepout")):
        assert params[server]["ros__parameters"]["yaml_filename"] == str((out / f"{name}_mask.yaml").resolve())
        expect[server]["ros__parameters"]["yaml_filename"] = params[server]["ros__parameters"]["yaml_filename"]
    assert params == expect


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--observe", "1=closed@nan"], "is not a finite number of seconds"),
        (["--observe", "1=closed@inf"], "is not a finite number of seconds"),
        (["--speed", "inf"], "--speed must be a positive finite number, not inf"),
        (["--slowdown", "inf"], "--slowdown must be a non-negative finite number, not inf"),
        (["--slowdown", "nan"], "--slowdown must be a non-negative finite number, not nan"),
        (["--clearance", "inf"], "--clearance must be a non-negative finite number, not inf"),
        (["--gate-margin", "-0.1"], "--gate-margin must be a non-negative finite number, not -0.1"),
        (["--gate-margin", "nan"], "--gate-margin must be a non-negative finite number, not nan"),
        (["--observe", "1=closed@0", "--observe", "1=open@0"], "observed the other way at the same time"),
    ],
)
def test_non_finite_and_contradictory_values(rooms_map: Path, tmp_path: Path, args: list[str], message: str) -> None:
    out = tmp_path / "x"
    line = _refused(["plan", str(rooms_map), "--start", START, "--goal", GOAL, "-o", str(out), *args])
    assert message in line
    assert not out.exists()


def test_the_latest_observation_of_an_area_holds(rooms_map: Path, tmp_path: Path) -> None:
    base = _plan(rooms_map, tmp_path / "b")
    ac = _door_gates(base)["door_ac"]["id"]
    arrival = base["crossings"][0]["arrival_s"]
    late = f"{ac}=closed@{arrival:.2f}"
    only = _plan(rooms_map, tmp_path / "o", "--observe", late)
    for order in ((f"{ac}=open@-30", late), (late, f"{ac}=open@-30")):
        both = _plan(rooms_map, tmp_path / f"o{len(order[0])}", "--observe", order[0], "--observe", order[1])
        assert both["crossings"] == only["crossings"]
        assert both["gates"][ac - 1]["observation"] == {"state": "closed", "t_s": pytest.approx(arrival, abs=0.01)}
    assert np.isfinite(only["expected_time_s"])


def test_a_map_without_its_statistics_says_so(
    rooms_map: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING, logger="dynmap")
    folder = tmp_path / "m"
    folder.mkdir()
    meta = yaml.safe_load(rooms_map.read_text())
    for name in ("map.yaml", meta["image"]):
        (folder / name).write_bytes((rooms_map.parent / name).read_bytes())
    out = tmp_path / "p"
    args = ["plan", str(folder / "map.yaml"), "--start", START, "--goal", GOAL, "-o", str(out)]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert any(r.levelno == logging.WARNING and "no map.stats.npz" in r.getMessage() for r in caplog.records)
    plan = json.loads((out / "plan.json").read_text())
    assert len(plan["notes"]) == 1
    assert "no map.stats.npz" in plan["notes"][0]
    assert "Note: the map has no map.stats.npz" in (out / "plan.md").read_text()
    full = _plan(rooms_map, tmp_path / "f")
    assert full["notes"] == []


def test_decision_text_under_the_probability_criterion(rooms_map: Path, tmp_path: Path) -> None:
    plan = _plan(rooms_map, tmp_path / "p", "--criterion", "probability")
    assert plan["crossings"]
    md = (tmp_path / "p" / "plan.md").read_text()
    assert any(c["detour"]["extra_s"] < 0 for c in plan["crossings"])  # the faster way is less sure
    for c in plan["crossings"]:
        assert c["decision"] == "wait"
        d = c["detour"]
        if d["extra_s"] < 0:
            assert f"({-d['extra_s']:.1f} s less) but is less sure" in md
            assert d["p_all_open"] < plan["p_all_open"]
    assert not re.search(r"\(-\d", md), "no negative 'more'"


def test_nav2_preview_has_whole_pixels_per_cell(rooms_map: Path, tmp_path: Path) -> None:
    from PIL import Image

    from dynmap_cli.io.mapfile import load_map

    out = tmp_path / "n"
    assert CliRunner().invoke(main, ["export", str(rooms_map), "-o", str(out), "--nav2-filters"]).exit_code == 0
    geo = load_map(rooms_map).geometry
    with Image.open(out / "nav2_filters.png") as img:
        w, h = img.size
        px = np.asarray(img.convert("RGB"))
    scale = w // geo.width
    assert scale >= 2
    assert (w, h) == (geo.width * scale, geo.height * scale)
    blocks = px.reshape(geo.height, scale, geo.width, scale, 3)
    assert (blocks == blocks[:, :1, :, :1, :]).all()  # every cell one colour


def test_plan_png_gate_labels_do_not_overlap(
    processed: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dynmap_cli.io.labels import Label, overlaps
    from dynmap_cli.io.plan_outputs import write_plan_png

    boxes: list[list[Label]] = []
    real = write_plan_png

    def spy(*args: Any, **kwargs: Any) -> list[Label]:
        placed = real(*args, **kwargs)
        boxes.append(placed)
        return placed

    monkeypatch.setattr("dynmap_cli.mapping.plan.write_plan_png", spy)
    y = processed["doors"] / "map.yaml"  # from one room to the other: through door A, the corridor, door B
    args = ["plan", str(y), "--start", "-2.0,2.8", "--goal", "2.0,2.8", "--allow-unknown", "-o", str(tmp_path / "w")]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    (placed,) = boxes
    assert len(placed) >= 2
    for i, a in enumerate(placed):
        for b in placed[i + 1 :]:
            assert not overlaps(a.box, b.box), (a, b)
