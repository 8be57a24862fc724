"""``export --mcap``, ``export --ros2-bag`` and ``process --timeline``: read back exactly, conformant files."""

from __future__ import annotations

import itertools
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from rosbags.highlevel import AnyReader

from dynmap_cli.cli import main
from dynmap_cli.commands.export_mcap import export_mcap, export_ros2_bag
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.areas import find_areas
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.io.mcap_out import GRID_FIELDS, TOPIC_TYPES, area_outline, typestore
from tests.conftest import SAMPLES, shared_path
from tests.io.mcap_check import check_mcap

NS = 1_000_000_000


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """doors.mcap processed plainly and with ``--timeline 10s``; the plain map exported both ways."""
    root = tmp_path_factory.mktemp("mcap")
    process([SAMPLES / "doors.mcap"], root / "plain", build_config())
    process([SAMPLES / "doors.mcap"], root / "timed", build_config(), timeline=10.0)
    export_mcap(root / "plain" / "map.yaml", root / "map.mcap")
    export_ros2_bag(root / "plain" / "map.yaml", root / "ros2")
    process([SAMPLES / "doors.mcap"], root / "thesis", build_config(estimator="thesis"), timeline=30.0)
    return {"root": root, "plain": root / "plain", "timed": root / "timed", "thesis": root / "thesis"}


def _mcap_messages(path: Path) -> list[tuple[str, str, int, Any]]:
    """(topic, schema, log time, message) read with the ``mcap`` reader, decoded with rosbags."""
    ts = typestore()
    out = []
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            assert schema is not None
            assert schema.encoding == "ros2msg"
            assert channel.message_encoding == "cdr"
            out.append((channel.topic, schema.name, message.log_time, ts.deserialize_cdr(message.data, schema.name)))
    return out


def _expected_fields(map_yaml: Path) -> dict[str, np.ndarray[Any, Any]]:
    m = load_map(map_yaml)
    assert m.output is not None
    with np.load(map_yaml.parent / "map.stats.npz") as z:
        rates = {k: z[f"rate_{k}"] for k in GRID_FIELDS[2:]}
        extra = {k[6:]: z[k].astype(np.float32) for k in sorted(z.files) if k.startswith("layer_")}  # by name
    data, dyn = m.output["data"], m.output["dynamic"]
    occ = np.where(data >= 0, data.astype(np.float32) / np.float32(100), np.nan).astype(np.float32)
    tuc = np.where(dyn > 0, dyn / 1000.0, np.nan).astype(np.float32)
    return {"occupancy": occ, "time_until_change": tuc, **rates, **extra}


def _check_grid(msg: Any, map_yaml: Path) -> None:
    m = load_map(map_yaml)
    geo = m.geometry
    want = _expected_fields(map_yaml)
    assert [f.name for f in msg.fields] == list(want)
    assert msg.column_count == geo.width
    assert msg.data.size == geo.cells * 4 * len(want)
    cells = msg.data.view("<f4").reshape(geo.height, geo.width, len(want))
    for k, name in enumerate(want):
        assert np.array_equal(cells[:, :, k], want[name], equal_nan=True), name
    assert (msg.pose.position.x, msg.pose.position.y) == (geo.x0, geo.y0)


def _check_map(msg: Any, map_yaml: Path) -> None:
    m = load_map(map_yaml)
    assert m.output is not None
    assert np.array_equal(msg.data, m.output["data"].reshape(-1))
    assert (msg.info.width, msg.info.height) == (m.geometry.width, m.geometry.height)
    assert msg.info.resolution == np.float32(m.geometry.resolution)
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == (m.geometry.x0, m.geometry.y0)


def _check_areas(msg: Any, map_yaml: Path) -> None:
    m = load_map(map_yaml)
    areas, labels = find_areas(m.layers(), m.geometry, m.made_by, 86_400_000, event_log=m.events)
    assert len(areas) >= 2  # the two doors
    assert [e.id for e in msg.entities] == [f"area-{a.id}" for a in areas]
    for e, a in zip(msg.entities, areas, strict=True):
        seg = area_outline(labels, a.id).reshape(-1, 2) * m.geometry.resolution
        pts = np.array([(p.x, p.y) for p in e.lines[0].points])
        assert np.array_equal(pts, seg)
        assert e.texts[0].text == f"#{a.id} {a.kind}, changes every {a.time_until_change_s:.1f} s"
        meta = {kv.key: json.loads(kv.value) for kv in e.metadata}
        assert meta["kind"] == a.kind
        assert meta["cells"] == a.cells


def test_export_mcap_reads_back_exactly(runs: dict[str, Path]) -> None:
    path = runs["root"] / "map.mcap"
    map_yaml = runs["plain"] / "map.yaml"
    report = json.loads((runs["plain"] / "report.json").read_text())
    msgs = _mcap_messages(path)
    assert [(t, s) for t, s, _, _ in msgs] == [
        ("/map", "nav_msgs/msg/OccupancyGrid"),
        ("/dynmap/grid", "foxglove_msgs/msg/Grid"),
        ("/dynmap/areas", "foxglove_msgs/msg/SceneUpdate"),
    ]
    assert {t for t, _, _, _ in msgs} <= set(TOPIC_TYPES)
    stamp = round(report["time"]["processed_to"] * NS)
    assert all(t == stamp for _, _, t, _ in msgs)
    by_topic = {t: m for t, _, _, m in msgs}
    _check_map(by_topic["/map"], map_yaml)
    _check_grid(by_topic["/dynmap/grid"], map_yaml)
    _check_areas(by_topic["/dynmap/areas"], map_yaml)
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        attachments = list(reader.iter_attachments())
        metadata = list(reader.iter_metadata())
    assert [a.name for a in attachments] == ["report.json"]
    assert attachments[0].media_type == "application/json"
    assert bytes(attachments[0].data) == (runs["plain"] / "report.json").read_bytes()
    assert metadata[0].name == "dynmap"


def test_export_mcap_is_conformant(runs: dict[str, Path]) -> None:
    for path in (runs["root"] / "map.mcap", runs["timed"] / "timeline.mcap"):
        data = path.read_bytes()
        res = check_mcap(data)
        assert res.profile == "ros2"
        assert res.compressions == {"zstd"}
        # the mcap library's own validation: every record streamed with CRC checks, and the summary
        with path.open("rb") as f:
            records = list(StreamReader(f, validate_crcs=True).records)
        assert records
        with path.open("rb") as f:
            summary = make_reader(f, validate_crcs=True).get_summary()
        assert summary is not None
        assert summary.statistics is not None
        assert len(summary.chunk_indexes) == res.chunks
        assert summary.statistics.message_count == res.messages_in_chunks


def test_ros2_bag_has_the_same_messages(runs: dict[str, Path]) -> None:
    bag = runs["root"] / "ros2"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert json.loads(meta["custom_data"]["dynmap.report.json"]) == json.loads(
        (runs["plain"] / "report.json").read_text()
    )
    with path_open(runs["root"] / "map.mcap") as f:
        want = {c.topic: bytes(m.data) for _, c, m in make_reader(f).iter_messages()}
    with AnyReader([bag]) as reader:
        got = {c.topic: bytes(raw) for c, _, raw in reader.messages()}
        types = {c.topic: c.msgtype for c in reader.connections}
    assert got == want
    assert types == {t: TOPIC_TYPES[t] for t in want}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/map":
                _check_map(msg, runs["plain"] / "map.yaml")
            elif conn.topic == "/dynmap/grid":
                _check_grid(msg, runs["plain"] / "map.yaml")
            else:
                _check_areas(msg, runs["plain"] / "map.yaml")


def path_open(path: Path) -> Any:
    return path.open("rb")


def test_rosbags_reads_the_mcap_file(runs: dict[str, Path]) -> None:
    with AnyReader([runs["root"] / "map.mcap"]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        for conn, _, raw in reader.messages():
            if conn.topic == "/dynmap/grid":
                _check_grid(reader.deserialize(raw, conn.msgtype), runs["plain"] / "map.yaml")
    assert topics == {t: TOPIC_TYPES[t] for t in ("/map", "/dynmap/grid", "/dynmap/areas")}


def test_an_extra_layer_becomes_a_grid_field(runs: dict[str, Path], tmp_path: Path) -> None:
    folder = tmp_path / "map"
    shutil.copytree(runs["plain"], folder)
    npz = folder / "map.stats.npz"
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}
    shape = arrays["out_data"].shape
    traffic = np.random.default_rng(0).random(shape).astype(np.float32)
    np.savez_compressed(npz, **arrays, layer_traffic=traffic)
    export_mcap(folder / "map.yaml", tmp_path / "t.mcap")
    grid = next(m for t, _, _, m in _mcap_messages(tmp_path / "t.mcap") if t == "/dynmap/grid")
    # the Markov estimator's own layers (moved objects, traffic) and the added one, by name
    assert [f.name for f in grid.fields] == [
        *GRID_FIELDS,
        "moved",
        "traffic",
        "traffic_passes",
        "traffic_per_hour",
        "walking_path",
    ]
    _check_grid(grid, folder / "map.yaml")
    np.savez_compressed(npz, **arrays, layer_traffic=np.zeros((2, 2), np.float32))
    result = CliRunner().invoke(main, ["export", str(folder / "map.yaml"), "-o", str(tmp_path / "u.mcap"), "--mcap"])
    assert result.exit_code == 2
    assert "Error:" in result.output
    assert "'traffic'" in result.output
    assert not (tmp_path / "u.mcap").exists()


def test_timeline_frames_poses_and_final_map(runs: dict[str, Path]) -> None:
    report = json.loads((runs["timed"] / "report.json").read_text())
    msgs = _mcap_messages(runs["timed"] / "timeline.mcap")
    poses = [(t, m) for topic, _, t, m in msgs if topic == "/dynmap/pose"]
    grids = [(t, m) for topic, _, t, m in msgs if topic == "/dynmap/grid"]
    maps = [(t, m) for topic, _, t, m in msgs if topic == "/map"]
    areas = [m for topic, _, _, m in msgs if topic == "/dynmap/areas"]
    assert len(poses) == report["scans"]["used"]
    first, last = round(report["time"]["processed_from"] * NS), round(report["time"]["processed_to"] * NS)
    duration = report["time"]["duration_s"]
    assert len(grids) == len(maps) == int(duration // 10) + 1  # one every 10 s of bag time, and the end
    stamps = [t for t, _ in grids]
    assert stamps == sorted(stamps)
    assert stamps[-1] == last
    assert all(b - a >= 10 * NS for a, b in itertools.pairwise(stamps[:-1]))  # the last is the end
    assert stamps[0] >= first + 10 * NS
    for t, m in grids:
        assert (m.timestamp.sec, m.timestamp.nanosec) == divmod(t, NS)
    for t, m in poses:
        assert m.header.frame_id == "map"
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == divmod(t, NS)
    _check_grid(grids[-1][1], runs["timed"] / "map.yaml")
    _check_map(maps[-1][1], runs["timed"] / "map.yaml")
    assert len(areas) == 1
    _check_areas(areas[0], runs["timed"] / "map.yaml")
    # the map changes over the recording: the frames differ
    assert not np.array_equal(maps[0][1].data, maps[-1][1].data)
    assert "timeline.mcap" in report["outputs"]


def test_timeline_leaves_the_other_outputs_byte_identical(runs: dict[str, Path]) -> None:
    for name in ("map.yaml", "map.ppm", "map.png", "map.stats.npz", "config.yaml"):
        assert (runs["plain"] / name).read_bytes() == (runs["timed"] / name).read_bytes(), name
    assert not (runs["plain"] / "timeline.mcap").exists()
    assert not list(runs["root"].glob(".*timeline*"))


def test_timeline_is_not_left_behind_on_an_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\nnot an mcap file")
    result = CliRunner().invoke(main, ["process", str(bad), "-o", str(tmp_path / "out"), "--timeline", "10s"])
    assert result.exit_code == 2
    assert result.output.startswith("Error:")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mcap"]


def test_info_reads_every_written_file(runs: dict[str, Path]) -> None:
    for path, n in (
        (runs["root"] / "map.mcap", 3),
        (runs["root"] / "ros2", 3),
        (runs["timed"] / "timeline.mcap", None),
    ):
        result = CliRunner().invoke(main, ["info", str(path), "--json"])
        assert result.exit_code == 0, result.output
        info = json.loads(result.stdout)
        topics = {t["name"]: t["type"] for t in info["topics"]}
        assert topics["/map"] == "nav_msgs/msg/OccupancyGrid"
        assert topics["/dynmap/grid"] == "foxglove_msgs/msg/Grid"
        if n is not None:
            assert info["messages"] == n


def test_cli_export_refusals(runs: dict[str, Path], tmp_path: Path) -> None:
    map_yaml = str(runs["plain"] / "map.yaml")
    r = CliRunner()
    res = r.invoke(main, ["export", map_yaml, "-o", str(runs["root"] / "map.mcap"), "--mcap"])
    assert res.exit_code == 2
    assert "exists" in res.output
    res = r.invoke(main, ["export", map_yaml, "-o", str(runs["plain"] / "map.ppm"), "--mcap", "--overwrite"])
    assert res.exit_code == 2
    assert "refused" in res.output
    res = r.invoke(main, ["export", map_yaml, "-o", str(runs["plain"]), "--ros2-bag", "--overwrite"])
    assert res.exit_code == 2
    assert "refused" in res.output
    res = r.invoke(main, ["export", map_yaml, "-o", str(tmp_path / "x"), "--mcap", "--ros2-bag"])
    assert res.exit_code == 2
    assert not (tmp_path / "x").exists()
    before = (runs["root"] / "map.mcap").read_bytes()
    res = r.invoke(main, ["export", map_yaml, "-o", str(runs["root"] / "map.mcap"), "--mcap", "--overwrite"])
    assert res.exit_code == 0
    assert (runs["root"] / "map.mcap").read_bytes() == before  # deterministic
    res = r.invoke(main, ["export", map_yaml, "-o", str(tmp_path / "bag"), "--ros2-bag"])
    assert res.exit_code == 0
    assert sorted(p.name for p in (tmp_path / "bag").iterdir()) == ["bag.mcap", "dynmap-manifest.json", "metadata.yaml"]


def test_foxglove_layout_shows_our_topics_and_fields() -> None:
    layout = json.loads((SAMPLES.parent / "docs" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    three_d = [cfg for key, cfg in panels.items() if key.startswith("3D!")]
    assert three_d
    shown: set[str] = set()
    for cfg in three_d:
        assert cfg["followTf"] == "map"
        for topic, settings in cfg["topics"].items():
            assert topic in TOPIC_TYPES
            if settings.get("visible"):
                shown.add(topic)
            if "colorField" in settings:
                assert settings["colorField"] in GRID_FIELDS
    assert shown == {"/dynmap/grid", "/dynmap/areas", "/dynmap/pose"}

    def leaves(node: Any) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)


def test_thesis_map_and_timeline(runs: dict[str, Path], tmp_path: Path) -> None:
    """The thesis estimator keeps no rates: those fields are NaN, its EMA time until change is there."""
    map_yaml = runs["thesis"] / "map.yaml"
    export_mcap(map_yaml, tmp_path / "t.mcap")
    grid = next(m for t, _, _, m in _mcap_messages(tmp_path / "t.mcap") if t == "/dynmap/grid")
    _check_grid(grid, map_yaml)
    layers = grid.data.view("<f4").reshape(grid.data.size // grid.row_stride, grid.column_count, -1)
    assert np.isnan(layers[:, :, 2:]).all()
    assert np.isfinite(layers[:, :, 1]).sum() > 0
    msgs = _mcap_messages(runs["thesis"] / "timeline.mcap")
    grids = [m for topic, _, _, m in msgs if topic == "/dynmap/grid"]
    report = json.loads((runs["thesis"] / "report.json").read_text())
    assert len(grids) == int(report["time"]["duration_s"] // 30) + 1
    _check_grid(grids[-1], map_yaml)
    # the thesis estimator's live dynamic layer grows during the run: frames in between show it
    assert np.isfinite(grids[1].data.view("<f4")[1 :: len(grid.fields)]).sum() > 0


def _frames_of(path: Path) -> set[str]:
    """Every frame id in the file: headers, grids, scene entities."""
    frames: set[str] = set()
    for topic, _, _, m in _mcap_messages(path):
        if topic in ("/map", "/dynmap/pose"):
            frames.add(m.header.frame_id)
        elif topic == "/dynmap/grid":
            frames.add(m.frame_id)
        else:
            frames.update(e.frame_id for e in m.entities)
            assert m.entities
    return frames


def test_the_map_fixed_frame_is_the_frame_of_every_message(tmp_path: Path) -> None:
    """A run with ``--fixed-frame laser``: its export and its timeline are in ``laser``, not ``map``."""
    bag = shared_path("real", "bags", "leg_tracker", "demos__demo_stationary_simple_environment.bag")
    out = tmp_path / "leg"
    res = CliRunner().invoke(
        main, ["process", str(bag), "-o", str(out), "--fixed-frame", "laser", "--timeline", "2s", "--end", "30"]
    )
    assert res.exit_code == 0, res.output
    report = json.loads((out / "report.json").read_text())
    assert report["fixed_frame"] == "laser"
    tl = report["timeline"]
    assert tl["frame_id"] == "laser"
    assert tl["file_bytes"] == (out / "timeline.mcap").stat().st_size
    assert tl["every_s"] == 2.0
    grids = [m for t, _, _, m in _mcap_messages(out / "timeline.mcap") if t == "/dynmap/grid"]
    assert tl["frames"] == len(grids)
    assert int(report["time"]["duration_s"] // 2) <= len(grids) <= int(report["time"]["duration_s"] // 2) + 1
    assert tl["poses"] == report["scans"]["used"]
    assert tl["last_frame_cells"] == report["map"]["width"] * report["map"]["height"]
    # the last frame also carries the three traffic fields (core/traffic.py) and the moved-object field
    # (core/markov/moved.py) of the Markov estimator
    assert tl["last_frame_bytes_uncompressed"] == tl["last_frame_cells"] * (1 + 4 * (len(GRID_FIELDS) + 4))
    assert f"timeline: {tl['frames']} frames, {tl['poses']} poses, {tl['file_bytes']} bytes" in res.output
    assert _frames_of(out / "timeline.mcap") == {"laser"}
    export_mcap(out / "map.yaml", tmp_path / "leg.mcap")
    assert _frames_of(tmp_path / "leg.mcap") == {"laser"}
    with (tmp_path / "leg.mcap").open("rb") as f:
        meta = list(make_reader(f).iter_metadata())
    assert [(m.name, m.metadata["frame_id"]) for m in meta] == [("dynmap", "laser")]
    export_ros2_bag(out / "map.yaml", tmp_path / "ros2")
    with AnyReader([tmp_path / "ros2"]) as reader:
        for conn, _, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if conn.topic == "/map":
                assert msg.header.frame_id == "laser"
            elif conn.topic == "/dynmap/grid":
                assert msg.frame_id == "laser"


def test_a_map_that_does_not_say_its_frame_is_in_map(runs: dict[str, Path], tmp_path: Path) -> None:
    """Without report.json (and no ``fixed_frame`` in map.yaml) the frame falls back to ``map``."""
    folder = tmp_path / "copy"
    shutil.copytree(runs["plain"], folder)
    (folder / "report.json").unlink()
    export_mcap(folder / "map.yaml", tmp_path / "m.mcap")
    assert _frames_of(tmp_path / "m.mcap") == {"map"}


def test_timeline_interval_below_the_minimum_is_refused(tmp_path: Path) -> None:
    with pytest.raises(DynmapError, match=r"at least 0\.1 s"):
        process([SAMPLES / "doors.mcap"], tmp_path / "o", build_config(), timeline=1e-9)
    with pytest.raises(DynmapError, match=r"at least 0\.1 s"):
        process([SAMPLES / "doors.mcap"], tmp_path / "o", build_config(), timeline=float("inf"))
    assert not (tmp_path / "o").exists()
