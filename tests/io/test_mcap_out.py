"""The messages of the MCAP output, against rosbags' serialiser and the Markov rate layers."""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynmap_cli.core.areas import find_areas
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.markov import rate_layers
from dynmap_cli.core.state import MapState
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mcap_out import (
    GRID,
    GRID_FIELDS,
    POSE_STAMPED,
    McapSink,
    area_outline,
    grid_cdr,
    grid_fields,
    markov_fields,
    occupancy_grid_cdr,
    pose_cdr,
    scene_update_cdr,
    schema_text,
    typestore,
)
from dynmap_cli.io.timeline import Timeline
from tests.io.mcap_check import check_mcap


@settings(max_examples=50, deadline=None)
@given(
    st.integers(0, 2**62),
    st.floats(-1e4, 1e4, allow_nan=False),
    st.floats(-1e4, 1e4, allow_nan=False),
    st.floats(-10, 10, allow_nan=False),
    st.sampled_from(["map", "laser", "odom", "m", "base_link", "a_frame_of_15ch"]),
)
def test_pose_cdr_is_rosbags_cdr(stamp: int, x: float, y: float, yaw: float, frame: str) -> None:
    ts = typestore()
    t = ts.types
    msg = t[POSE_STAMPED](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=frame
        ),
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
        ),
    )
    if stamp // 10**9 >= 2**31:
        return  # int32 seconds
    assert pose_cdr(stamp, x, y, yaw, frame) == bytes(ts.serialize_cdr(msg, POSE_STAMPED))


def _random_state(seed: int, h: int = 30, w: int = 40) -> MapState:
    rng = np.random.default_rng(seed)
    s = MapState.empty(GridGeometry(0.05, -1.0, 2.0, w, h))
    lay = s.layers
    lay["data"][:] = rng.choice(np.array([-1, 0, 37, 100], np.int8), size=(h, w))
    seen = rng.random((h, w)) < 0.7
    lay["t_occ"][seen] = rng.random(seen.sum()) * 50
    lay["t_free"][seen] = rng.random(seen.sum()) * 50 * (rng.random(seen.sum()) < 0.8)
    lay["n_entry"][seen] = rng.integers(0, 6, seen.sum())
    lay["n_exit"][seen] = rng.integers(0, 6, seen.sum())
    lay["dynamic"][:] = np.where(rng.random((h, w)) < 0.2, rng.integers(1, 60_000, (h, w)), 0)
    lay["events"][:] = rng.integers(0, 5, (h, w))
    return s


@pytest.mark.parametrize("seed", range(5))
def test_markov_fields_are_the_rate_layers(seed: int) -> None:
    lay = _random_state(seed).layers
    ref = rate_layers(lay)
    got = markov_fields(lay)
    for key, arr in got.items():
        assert arr.dtype == np.float32
        assert np.array_equal(arr, ref[key], equal_nan=True), key


def test_grid_message_round_trip_float32_exact() -> None:
    s = _random_state(7)
    lay, geo = s.layers, s.geometry
    extra = {"traffic": np.random.default_rng(1).random(geo.shape).astype(np.float32)}
    fields = grid_fields(lay["data"], lay["dynamic"], markov_fields(lay), extra)
    assert list(fields) == [*GRID_FIELDS, "traffic"]
    msg: Any = typestore().deserialize_cdr(grid_cdr(geo, 0.0, fields, 1_700_000_000_123_456_789), GRID)
    assert (msg.timestamp.sec, msg.timestamp.nanosec) == (1_700_000_000, 123_456_789)
    assert msg.frame_id == "map"
    assert msg.column_count == geo.width
    assert msg.cell_stride == 4 * len(fields)
    assert msg.row_stride == msg.cell_stride * geo.width
    assert (msg.cell_size.x, msg.cell_size.y) == (geo.resolution, geo.resolution)
    assert (msg.pose.position.x, msg.pose.position.y) == (geo.x0, geo.y0)
    assert [(f.name, f.offset, f.type) for f in msg.fields] == [(n, 4 * k, 7) for k, n in enumerate(fields)]
    cells = msg.data.view("<f4").reshape(geo.height, geo.width, len(fields))
    for k, name in enumerate(fields):
        assert np.array_equal(cells[:, :, k], fields[name], equal_nan=True), name
    occ = lay["data"]
    assert np.array_equal(cells[:, :, 0][occ >= 0], (occ[occ >= 0].astype(np.float32) / np.float32(100)))
    assert np.isnan(cells[:, :, 0][occ < 0]).all()
    dyn = lay["dynamic"]
    assert np.array_equal(cells[:, :, 1][dyn > 0], (dyn[dyn > 0] / 1000.0).astype(np.float32))


def test_grid_fields_refuse_a_mismatched_or_clashing_layer() -> None:
    s = _random_state(0)
    lay = s.layers
    with pytest.raises(ValueError, match="shape"):
        grid_fields(lay["data"], lay["dynamic"], None, {"traffic": np.zeros((2, 2))})
    with pytest.raises(ValueError, match="standard field"):
        grid_fields(lay["data"], lay["dynamic"], None, {"occupancy": np.zeros(s.geometry.shape)})


def test_occupancy_grid_message_exact() -> None:
    s = _random_state(3)
    msg: Any = typestore().deserialize_cdr(
        occupancy_grid_cdr(s.geometry, 0.5, s.layers["data"], 5 * 10**9), "nav_msgs/msg/OccupancyGrid"
    )
    assert msg.header.frame_id == "map"
    assert (msg.info.width, msg.info.height) == (s.geometry.width, s.geometry.height)
    assert msg.info.resolution == np.float32(s.geometry.resolution)
    assert math.isclose(2 * math.atan2(msg.info.origin.orientation.z, msg.info.origin.orientation.w), 0.5)
    assert np.array_equal(msg.data, s.layers["data"].reshape(-1))


def test_area_outline_is_the_boundary() -> None:
    labels = np.zeros((5, 6), np.int32)
    labels[1:3, 1:4] = 1  # a 2 x 3 block: perimeter 10 cell edges
    labels[4, 5] = 2
    seg = area_outline(labels, 1)
    assert seg.shape == (10, 2, 2)
    assert seg[:, :, 0].min() == 1
    assert seg[:, :, 0].max() == 4
    assert seg[:, :, 1].min() == 1
    assert seg[:, :, 1].max() == 3
    ring = np.ones((3, 3), np.int32)
    ring[1, 1] = 0  # a hole: 12 outer + 4 inner edges
    assert area_outline(ring, 1).shape == (16, 2, 2)


def test_scene_update_has_an_entity_per_area() -> None:
    s = _random_state(4)
    areas, labels = find_areas(s.layers, s.geometry, "markov", 86_400_000)
    assert areas
    msg: Any = typestore().deserialize_cdr(
        scene_update_cdr(areas, labels, s.geometry, 0.0, 10**9), "foxglove_msgs/msg/SceneUpdate"
    )
    assert [d.type for d in msg.deletions] == [1]
    assert [e.id for e in msg.entities] == [f"area-{a.id}" for a in areas]
    for e, a in zip(msg.entities, areas, strict=True):
        assert len(e.lines) == 1
        assert len(e.texts) == 1
        assert e.lines[0].type == 2
        assert len(e.lines[0].points) == 2 * area_outline(labels, a.id).shape[0]
        assert e.texts[0].text.startswith(f"#{a.id} {a.kind}")


def test_schemas_carry_their_dependencies_and_constants() -> None:
    grid = schema_text(GRID)
    assert grid.startswith("builtin_interfaces/Time timestamp\nstring frame_id\n")
    assert "MSG: foxglove_msgs/PackedElementField" in grid
    assert "uint8 FLOAT32=7" in grid
    scene = schema_text("foxglove_msgs/msg/SceneUpdate")
    for dep in ("SceneEntity", "SceneEntityDeletion", "LinePrimitive", "TextPrimitive", "Color", "KeyValuePair"):
        assert f"MSG: foxglove_msgs/{dep}\n" in scene


def test_sink_writes_a_conformant_file() -> None:
    s = _random_state(5)
    buf = io.BytesIO()
    sink = McapSink(buf, chunk_size=1000)
    for k in range(20):
        sink.write("/dynmap/pose", k * 10**8, pose_cdr(k * 10**8, 0.1 * k, 0.0, 0.0))
    sink.write("/map", 2 * 10**9, occupancy_grid_cdr(s.geometry, 0.0, s.layers["data"], 2 * 10**9))
    sink.attach("report.json", "application/json", b"{}", 2 * 10**9)
    sink.finish()
    res = check_mcap(buf.getvalue())
    assert res.profile == "ros2"
    assert res.chunks > 1
    assert res.compressions == {"zstd"}
    assert res.messages_in_chunks == 21
    assert res.attachments == 1


def test_checker_finds_a_broken_chunk() -> None:
    buf = io.BytesIO()
    sink = McapSink(buf)
    sink.write("/dynmap/pose", 1, pose_cdr(1, 0.0, 0.0, 0.0))
    sink.finish()
    data = bytearray(buf.getvalue())
    at = data.index(b"zstd")
    data[at - 6] ^= 0xFF  # the chunk's uncompressed CRC (before the string length and "zstd")
    with pytest.raises(AssertionError, match="CRC"):
        check_mcap(bytes(data))
    good = buf.getvalue()
    with pytest.raises(AssertionError, match="trailing magic"):
        check_mcap(good[:-1] + b"\x00")


class _FullDisk(io.BytesIO):
    """A stream that fails like a full disk after ``room`` bytes."""

    def __init__(self, room: int) -> None:
        super().__init__()
        self.room = room

    def write(self, b: Any) -> int:
        self.room -= len(memoryview(b))
        if self.room < 0:
            raise OSError(28, "No space left on device")
        return super().write(b)


def test_timeline_writer_errors_reach_the_replay(tmp_path: Path) -> None:
    s = _random_state(2, 200, 200)
    tl = Timeline(tmp_path / "t.mcap", _FullDisk(20_000), 1.0)

    def run() -> None:
        for k in range(200):
            tl.scan(k * 10**8, (0.0, 0.0, 0.0), s)
        tl.finish(s, 200 * 10**8, find_areas(s.layers, s.geometry, "markov", 86_400_000))

    try:
        with pytest.raises(DynmapError, match=r"cannot write the timeline \(No space left"):
            run()
    finally:
        tl.stop()
    assert not tl._thread.is_alive()


def test_timeline_frames_in_bag_time(tmp_path: Path) -> None:
    s = _random_state(6)
    path = tmp_path / "t.mcap"
    tl = Timeline(path, path.open("wb"), 2.5)
    for k in range(101):  # 10 s at 10 Hz
        tl.scan(10**9 + k * 10**8, (0.01 * k, 0.0, 0.0), s)
    tl.finish(s, 11 * 10**9, find_areas(s.layers, s.geometry, "markov", 86_400_000))
    res = check_mcap(path.read_bytes())
    assert res.messages_in_chunks == 101 + 2 * 5 + 1  # poses, /map + /dynmap/grid at 2.5, 5, 7.5, 10 s and the end
    assert tl.frames == 5


def test_timeline_summary_counts_frames_and_warns_when_large(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from dynmap_cli.io import timeline

    s = _random_state(6)
    path = tmp_path / "t.mcap"
    tl = Timeline(path, path.open("wb"), 1.0)
    for k in range(31):  # 3 s at 10 Hz: frames at 1, 2, 3 s, then the end
        tl.scan(k * 10**8, (0.0, 0.0, 0.0), s, "laser")
    tl.finish(s, 3 * 10**9, find_areas(s.layers, s.geometry, "markov", 86_400_000))
    cells = s.geometry.cells
    summary = tl.summary()
    assert summary == {
        "every_s": 1.0,
        "frame_id": "laser",
        "frames": 4,
        "poses": 31,
        "last_frame_cells": cells,
        "last_frame_bytes_uncompressed": cells * 25,
        "frames_bytes_uncompressed": 4 * cells * 25,
        "file_bytes": path.stat().st_size,
    }
    monkeypatch.setattr(timeline, "LARGE_BYTES", 4 * cells * 25 - 1)
    assert "a longer --timeline than 1 s writes fewer" in tl.summary()["warning"]
