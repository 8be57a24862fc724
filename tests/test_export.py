"""Grey exports loaded with the rules of nav2 ``map_io`` and ROS 1 ``map_server``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.typing import NDArray
from PIL import Image

from dynmap_cli.commands.export import export_map
from dynmap_cli.core.occupancy import nav_occupancy
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mapfile import load_map


def _pixels(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Channels (H, W, C) as read by an image library, top row first; alpha separately."""
    with Image.open(path) as img:
        arr = np.asarray(img).astype(np.float64)
    if arr.ndim == 2:
        return arr[..., None], None
    if arr.shape[2] in (2, 4):
        return arr[..., :-1], arr[..., -1]
    return arr, None


def nav2_load(yaml_path: Path) -> NDArray[np.int8]:
    """nav2_map_server map_io loadMapFromFile, cell by cell (strict comparisons), OccupancyGrid order."""
    meta = yaml.safe_load(yaml_path.read_text())
    mode = meta.get("mode", "trinary")
    occ_t, free_t, negate = float(meta["occupied_thresh"]), float(meta["free_thresh"]), int(meta.get("negate", 0))
    colour, alpha = _pixels(yaml_path.parent / meta["image"])
    channels = (
        [colour[..., 0], colour[..., 0], colour[..., 0]] if colour.shape[2] == 1 else [colour[..., i] for i in range(3)]
    )
    if mode == "trinary" and alpha is not None:
        channels.append(alpha)
    shade = np.asarray(sum(channels) / len(channels) / 255.0, dtype=np.float64)
    occ = shade if negate else 1.0 - shade
    out = np.full(shade.shape, -1, np.int16)
    if mode == "trinary":
        out[occ_t < occ] = 100
        out[occ < free_t] = 0
    elif mode == "scale":
        mid = np.rint((occ - free_t) / (occ_t - free_t) * 100.0)
        out = np.where(occ_t < occ, 100, np.where(occ < free_t, 0, mid)).astype(np.int16)
        if alpha is not None:
            out[alpha != 255] = -1
    else:  # raw
        pct = np.round(shade * 255)
        out = np.where((pct >= 0) & (pct <= 100), pct, -1).astype(np.int16)
    return out[::-1].astype(np.int8)


def ros1_load(yaml_path: Path) -> NDArray[np.int8]:
    """ROS 1 map_server image_loader (strict comparisons; alpha excluded from the average)."""
    meta = yaml.safe_load(yaml_path.read_text())
    mode = meta.get("mode", "trinary")
    occ_t, free_t, negate = float(meta["occupied_thresh"]), float(meta["free_thresh"]), int(meta.get("negate", 0))
    colour, alpha = _pixels(yaml_path.parent / meta["image"])
    avg = colour.sum(axis=2) / colour.shape[2]
    if negate:
        avg = 255 - avg
    if mode == "raw":
        return np.asarray(avg[::-1].astype(np.uint8).view(np.int8))
    occ = (255 - avg) / 255.0
    out = np.where(occ > occ_t, 100, np.where(occ < free_t, 0, -1)).astype(np.int16)
    if mode == "scale":
        mid = (occ >= free_t) & (occ <= occ_t)
        ratio = (occ - free_t) / (occ_t - free_t)
        scaled = (1 + 98 * ratio).astype(np.int16)
        out = np.where(mid, scaled, out)
        if alpha is not None:
            out[mid & (alpha < 1.0)] = -1
    return out[::-1].astype(np.int8)


@pytest.fixture(scope="module")
def source(processed: dict[str, Path]) -> tuple[Path, NDArray[np.int8], NDArray[np.uint32]]:
    src = processed["walking"] / "map.yaml"
    m = load_map(src)
    assert m.output is not None
    data = m.output["data"].astype(np.int8)
    assert (data == -1).any()
    assert ((data > 19) & (data < 65)).any()
    assert (data >= 65).any()
    return src, data, m.output["dynamic"]


@pytest.fixture(scope="module")
def nav(source: tuple[Path, NDArray[np.int8], NDArray[np.uint32]]) -> NDArray[np.int8]:
    """The occupancy the grey map_server exports show: the ray-traversal layer (core/occupancy.py)."""
    m = load_map(source[0])
    assert m.state is not None
    lay = m.state.layers
    out = nav_occupancy(lay["ray_visits"], lay["ray_clear"], lay["ray_logodds"], lay["ray_hits"])
    assert (out == -1).any()
    assert (out >= 65).any()
    assert (out <= 19).any()
    return out


MAP_SERVER_KEYS = {"image", "mode", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"}


def _export(src: Path, tmp_path: Path, mode: str) -> Path:
    export_map(src, tmp_path / mode, grey=True, grey_mode=mode)
    return tmp_path / mode / "map.yaml"


def test_trinary_loads_as_free_occupied_unknown(
    source: tuple[Path, NDArray[np.int8], NDArray[np.uint32]], nav: NDArray[np.int8], tmp_path: Path
) -> None:
    src, _, _ = source
    data = nav
    y = _export(src, tmp_path, "trinary")
    expect = np.where(data < 0, -1, np.where(data <= 19, 0, np.where(data >= 65, 100, -1)))
    np.testing.assert_array_equal(nav2_load(y), expect)
    np.testing.assert_array_equal(ros1_load(y), expect)
    meta = yaml.safe_load(y.read_text())
    assert meta["mode"] == "trinary"
    assert set(meta) == MAP_SERVER_KEYS  # map_server's keys only: the dynamic layers stay in dynmap's files
    assert y.stat().st_size < 400


def test_raw_is_lossless(
    source: tuple[Path, NDArray[np.int8], NDArray[np.uint32]], nav: NDArray[np.int8], tmp_path: Path
) -> None:
    src, _, _ = source
    data = nav
    y = _export(src, tmp_path, "raw")
    np.testing.assert_array_equal(nav2_load(y), data)
    np.testing.assert_array_equal(ros1_load(y), data)
    back = load_map(y)
    np.testing.assert_array_equal(back.data, data)
    assert set(yaml.safe_load(y.read_text())) == MAP_SERVER_KEYS


def test_scale_within_one_percent(
    source: tuple[Path, NDArray[np.int8], NDArray[np.uint32]], nav: NDArray[np.int8], tmp_path: Path
) -> None:
    src, _, _ = source
    data = nav
    y = _export(src, tmp_path, "scale")
    loaded = nav2_load(y).astype(int)
    occ = data / 100.0
    ideal = np.where(occ > 0.65, 100, np.where(occ < 0.196, 0, np.rint((occ - 0.196) / (0.65 - 0.196) * 100)))
    known = data >= 0
    assert (loaded[~known] == -1).all()
    assert np.abs(loaded[known] - ideal[known]).max() <= 1
    ros1 = ros1_load(y).astype(int)
    assert (ros1[~known] == -1).all()
    ros1_ideal = np.where(occ > 0.65, 100, np.where(occ < 0.196, 0, 1 + 98 * (occ - 0.196) / (0.65 - 0.196)))
    assert np.abs(ros1[known] - ros1_ideal[known]).max() <= 1.5
    # map_server's keys only: dynmap reads the scale image back as map_server does
    back = load_map(y)
    assert np.abs(back.data.astype(int) - loaded).max() <= 1
    assert (back.data[~known] == -1).all()


def test_thesis_grey_is_lossless_and_shows_the_thesis_flaw(
    source: tuple[Path, NDArray[np.int8], NDArray[np.uint32]], tmp_path: Path
) -> None:
    src, data, _ = source
    y = _export(src, tmp_path, "thesis")
    meta = yaml.safe_load(y.read_text())
    assert "mode" not in meta
    assert meta["dynmap_encoding"] == "thesis"
    np.testing.assert_array_equal(load_map(y).data, data)
    # map_server reads Eq. 5.4's unknown (grey 0) as an obstacle: why trinary is the default
    assert (nav2_load(y)[data < 0] == 100).all()


def test_colour_export_with_another_reference(
    source: tuple[Path, NDArray[np.int8], NDArray[np.uint32]], tmp_path: Path
) -> None:
    src, data, dyn = source
    files = export_map(src, tmp_path / "c", dynamic_time_max=60_000, trend=True, time=True)
    assert {f.name for f in files} == {"map.yaml", "map.ppm", "map.png"}
    meta = yaml.safe_load((tmp_path / "c" / "map.yaml").read_text())
    assert meta["dynamic_time_max"] == 60_000
    assert len(meta["dynamic_trend"]) == data.size
    back = load_map(tmp_path / "c" / "map.yaml", use_stats=False)
    dynamic = (dyn > 0) & (data >= 0)
    np.testing.assert_array_equal(back.data[~dynamic], data[~dynamic])
    assert np.abs(back.data[dynamic].astype(int) - data[dynamic].astype(int)).max() <= 2
    with Image.open(tmp_path / "c" / "map.png") as a, Image.open(src.parent / "map.png") as b:
        assert a.size == b.size
        assert not np.array_equal(np.asarray(a), np.asarray(b))  # other red shades


def test_ppm_of_process_round_trips(source: tuple[Path, NDArray[np.int8], NDArray[np.uint32]]) -> None:
    src, data, dyn = source
    back = load_map(src, use_stats=False)
    dynamic = (dyn > 0) & (data >= 0)
    np.testing.assert_array_equal(back.data[~dynamic], data[~dynamic])
    assert np.abs(back.data[dynamic].astype(int) - data[dynamic].astype(int)).max() <= 2
    np.testing.assert_array_equal(back.dynamic, dyn)


def test_export_errors(source: tuple[Path, NDArray[np.int8], NDArray[np.uint32]], tmp_path: Path) -> None:
    src, _, _ = source
    with pytest.raises(DynmapError, match="unknown grey mode"):
        export_map(src, tmp_path / "x", grey=True, grey_mode="fancy")
    plain = _export(src, tmp_path, "trinary")
    with pytest.raises(DynmapError, match="no dynamic_trend layer"):
        export_map(plain, tmp_path / "y", trend=True)
    (tmp_path / "z").mkdir()
    (tmp_path / "z" / "f").write_text("x")
    with pytest.raises(DynmapError, match="not empty"):
        export_map(src, tmp_path / "z")
