"""The pieces the run is assembled from: RunResult and its report, one resampling, PNM via Pillow,
plain error reasons, matplotlib's backend, and the byte-identity comparison of benchmarks/golden.py."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import pytest
from benchmarks import golden

from dynmap_cli.config import ProcessConfig
from dynmap_cli.core.grid import GridGeometry, embed, place, resample_nearest, resample_onto
from dynmap_cli.errors import DynmapError, reason
from dynmap_cli.io.images import write_pnm
from dynmap_cli.mapping.checkpoint import Checkpoint
from dynmap_cli.mapping.report import build_report
from dynmap_cli.mapping.result import Analysis, MapSummary, RunResult, Session, TimeSpan, no_events


def _result(**kw: object) -> RunResult:
    geo = GridGeometry(0.1, 0.0, 0.0, 4, 3)
    layers = {"data": np.zeros((3, 4), np.int8), "dynamic": np.zeros((3, 4), np.uint32)}
    base = {
        "command": "report",
        "inputs": ("a/map.yaml",),
        "estimator": "markov",
        "config": ProcessConfig(),
        "geometry": geo,
        "layers": layers,
        "state": None,
        "live": None,
        "live_events": no_events(),
        "shown_events": no_events(),
        "summary": MapSummary(geo, 12, 0, 0, 0),
        "analysis": Analysis((), np.zeros((3, 4), np.int32)),
    }
    return RunResult(**{**base, **kw})  # type: ignore[arg-type]


def test_run_result_is_frozen() -> None:
    r = _result()
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.command = "merge"  # type: ignore[misc]


def test_report_sections_only_where_a_command_has_them() -> None:
    plain = build_report(_result())
    assert "notes" not in plain
    assert "sessions" not in plain
    assert "salvage" not in plain
    assert list(plain)[:3] == ["dynmap_version", "command", "inputs"]
    assert plain["beams"] == {"beams": 0, "hits": 0, "nan": 0, "inf": 0, "below_min": 0, "beyond_max": 0}
    merged = build_report(
        _result(command="merge", sessions=(Session("m.yaml", ["x.bag"], ["k"], 5, 1.0, 2.0),), time=TimeSpan(1.0))
    )
    assert list(merged)[3] == "sessions"
    assert merged["sessions"][0]["scans"] == 5
    assert merged["time"]["log_start"] == 1.0
    process = build_report(_result(command="process", notes={"x": 1}))
    assert list(process)[-2:] == ["salvage", "input_files"]
    assert process["notes"] == {"x": 1}
    assert set(process["beams"]) >= {"no_return", "neg_inf"}
    json.dumps(process, allow_nan=False)


def _old_resample(arr: np.ndarray, src: GridGeometry, dst_res: float) -> np.ndarray:
    """The import's former resampling (kept here as the reference)."""
    w = max(1, round(src.width * src.resolution / dst_res))
    h = max(1, round(src.height * src.resolution / dst_res))
    ix = np.clip(np.floor((np.arange(w) + 0.5) * dst_res / src.resolution).astype(np.int64), 0, src.width - 1)
    iy = np.clip(np.floor((np.arange(h) + 0.5) * dst_res / src.resolution).astype(np.int64), 0, src.height - 1)
    return arr[np.ix_(iy, ix)]


@pytest.mark.parametrize(("res", "dst"), [(0.05, 0.1), (0.1, 0.05), (0.05, 0.2), (0.03, 0.07), (0.2, 0.1)])
def test_resample_nearest_is_resample_onto_with_clipping(res: float, dst: float) -> None:
    src = GridGeometry(res, -1.3, 2.1, 7, 5)
    arr = np.arange(35, dtype=np.int32).reshape(5, 7)
    out, geo = resample_nearest(arr, src, dst)
    assert (geo.x0, geo.y0, geo.resolution) == (src.x0, src.y0, dst)
    assert np.array_equal(out, _old_resample(arr, src, dst))
    # beyond the source: filled, unless clipped
    wide = GridGeometry(res, src.x0, src.y0, 9, 5)
    assert resample_onto(arr, src, wide, -7)[:, 7:].tolist() == [[-7, -7]] * 5
    assert np.array_equal(resample_onto(arr, src, wide, -7, clip=True)[:, 7:], arr[:, [6, 6]])
    assert np.array_equal(resample_onto(arr, src, src, -7), arr)


def test_place_is_embed_at_the_offset() -> None:
    src = GridGeometry(0.5, 1.0, 0.5, 2, 1)
    dst = GridGeometry(0.5, 0.0, 0.0, 4, 3)
    a = np.array([[1, 2]], np.int8)
    assert np.array_equal(place(a, src, dst, -1), embed(a, dst, 2, 1, -1))


@pytest.mark.parametrize("shape", [(3, 5), (3, 5, 3)])
def test_pnm_bytes(tmp_path: Path, shape: tuple[int, ...]) -> None:
    px = np.random.default_rng(1).integers(0, 256, shape).astype(np.uint8)
    path = tmp_path / "x.pnm"
    write_pnm(path, px)
    magic = b"P6" if px.ndim == 3 else b"P5"
    assert path.read_bytes() == magic + b"\n5 3\n255\n" + np.ascontiguousarray(px[::-1]).tobytes()


def test_reason_is_plain() -> None:
    assert reason(IsADirectoryError(21, "Is a directory", "/x/y")) == "Is a directory"
    assert reason(ValueError("bad\n  value")) == "bad value"
    assert reason(OSError("no errno here")) == "no errno here"


def test_unreadable_checkpoint_names_no_errno(tmp_path: Path) -> None:
    out = tmp_path / "out"
    ck = Checkpoint(out)
    (ck.folder / "checkpoint.json").mkdir(parents=True)  # a folder where the file should be
    with pytest.raises(DynmapError) as info:
        ck.load([tmp_path / "log.bag"], ProcessConfig())
    text = str(info.value)
    assert "Errno" not in text
    assert text.startswith(f"{ck.folder}: cannot read the checkpoint (")


def test_importing_the_writers_keeps_the_matplotlib_backend() -> None:
    code = (
        "import matplotlib; b = matplotlib.get_backend(); "
        "import dynmap_cli.io.report, dynmap_cli.io.plan_outputs, dynmap_cli.io.picture; "
        "print(b, matplotlib.get_backend())"
    )
    env = {**os.environ, "MPLBACKEND": "svg"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    before, after = res.stdout.split()
    assert before == after == "svg"


def _folder(root: Path, report: Mapping[str, object], png: bytes) -> None:
    (root / "m").mkdir(parents=True)
    (root / "m" / "report.json").write_text(json.dumps(report), encoding="utf-8")
    (root / "m" / "report.md").write_text(f"- input: {root}/log\n- wall time 1.0 s\n", encoding="utf-8")
    (root / "m" / "map.png").write_bytes(png)


def test_golden_compare_ignores_only_timing_and_folder_names(tmp_path: Path) -> None:
    rep = {"command": "process", "inputs": [], "timing": {"wall_s": 1.0}, "map": {"cells": 4}}
    _folder(tmp_path / "a", rep, b"png")
    _folder(tmp_path / "b", {**rep, "timing": {"wall_s": 2.5}}, b"png")
    assert golden.compare(tmp_path / "a", tmp_path / "b") == []
    _folder(tmp_path / "c", {**rep, "map": {"cells": 5}}, b"pnG")
    assert golden.compare(tmp_path / "a", tmp_path / "c") == ["m/map.png: differs", "m/report.json: differs"]
    (tmp_path / "c" / "extra").write_text("x", encoding="utf-8")
    assert "extra: only in after" in golden.compare(tmp_path / "a", tmp_path / "c")


def test_golden_compare_ignores_the_timing_item_of_report_html_across_its_lines(tmp_path: Path) -> None:
    def html(root: Path, wall: float, rest: str) -> None:
        text = f"<ul>\n<li>wall time {wall} s (reading, replay and the finished map; writing the outputs comes\n"
        text += f"after), {180 / wall:.1f}x real time</li>\n<li>{rest}</li>\n</ul>\n"
        (root / "m").mkdir(parents=True)
        (root / "m" / "report.html").write_text(text, encoding="utf-8")

    html(tmp_path / "a", 1.0, "900 scans")
    html(tmp_path / "b", 2.5, "900 scans")
    html(tmp_path / "c", 2.5, "901 scans")
    assert golden.compare(tmp_path / "a", tmp_path / "b") == []
    assert golden.compare(tmp_path / "a", tmp_path / "c") == ["m/report.html: differs"]


@pytest.mark.parametrize("name", ["box_removed", "box_placed", "walking", "doors"])
def test_info_and_process_choose_the_same_pose_source(processed: dict[str, Path], name: str) -> None:
    from dynmap_cli.commands.info import log_info

    report = json.loads((processed[name] / "report.json").read_text(encoding="utf-8"))
    use = log_info(report["inputs"]).use
    assert (use["pose_source"], use["fixed_frame"]) == (report["pose_source"], report["fixed_frame"])


def test_pose_source_rule() -> None:
    from dynmap_cli.records import Pose2D, Scan
    from dynmap_cli.replay import choose_pose_source

    scan = Scan(
        stamp=0,
        header_stamp=0,
        topic="/scan",
        frame="laser",
        angle_min=0.0,
        angle_increment=0.1,
        range_min=0.0,
        range_max=5.0,
        ranges=np.ones(3, np.float32),
    )

    def never(parent: str, child: str) -> bool:
        return False

    def always(parent: str, child: str) -> bool:
        return True

    def pick(
        fixed: str | None, frames: set[str], connected: Callable[[str, str], bool], *, odom: bool = True, s: Scan = scan
    ) -> tuple[str, str | None]:
        return choose_pose_source(
            fixed_frame=fixed,
            frames=frames,
            scan=s,
            connected=connected,
            has_odometry=odom,
            odom_frame="odom" if odom else None,
        )

    assert pick(None, {"map"}, always) == ("tf", "map")
    # no chain to the laser: odometry, in the odometry's frame
    assert pick(None, {"map"}, never) == ("odometry", "odom")
    # a fixed frame asked for that does not connect (and is not the odometry's): TF, skipped until it connects
    assert pick("world", set(), never) == ("tf", "world")
    assert pick(None, set(), never, odom=False) == ("none", None)
    assert pick(None, {"odom"}, always, s=dataclasses.replace(scan, pose=Pose2D(1.0, 2.0, 0.0))) == ("log", "odom")


def test_unreadable_statistics_and_images_give_the_plain_reason(tmp_path: Path) -> None:
    from dynmap_cli.io.images import _text
    from dynmap_cli.io.mapfile import _problem

    err = PermissionError(13, "Permission denied", str(tmp_path / "map.stats.npz"))
    assert _problem(err) == "Permission denied"
    assert _text(err) == "Permission denied"
    assert "Errno" not in _problem(OSError(5, "Input/output error"))


def test_a_signal_inside_a_kernel_is_reported_as_the_signal() -> None:
    from dynmap_cli.cli import _signal_in
    from dynmap_cli.errors import Terminated

    try:
        try:
            raise Terminated
        except Terminated as inner:
            raise SystemError(
                "CPUDispatcher(<function markov_scan>) returned a result with an exception set"
            ) from inner
    except SystemError as err:
        assert _signal_in(err) == "terminated by SIGTERM"
    assert _signal_in(ValueError("x")) is None


def test_areas_of_a_map_without_statistics_warn(
    processed: dict[str, Path], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import logging
    import shutil

    from click.testing import CliRunner

    from dynmap_cli.cli import main

    folder = tmp_path / "nostats"
    shutil.copytree(processed["doors"], folder)
    (folder / "map.stats.npz").unlink()
    caplog.set_level(logging.WARNING, logger="dynmap")
    res = CliRunner().invoke(main, ["areas", str(folder / "map.yaml")])
    assert res.exit_code == 0, res.output
    assert any("no statistics file (map.stats.npz)" in r.getMessage() for r in caplog.records)


def test_a_swallowed_stop_signal_still_stops_the_run() -> None:
    import pytest

    from dynmap_cli.errors import PENDING_SIGNAL, Terminated, check_signal

    check_signal()  # nothing pending
    PENDING_SIGNAL.append("SIGINT")
    try:
        with pytest.raises(KeyboardInterrupt):
            check_signal()
        PENDING_SIGNAL[:] = ["SIGTERM"]
        with pytest.raises(Terminated):
            check_signal()
    finally:
        PENDING_SIGNAL.clear()
