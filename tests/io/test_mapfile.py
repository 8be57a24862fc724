"""Map YAML with large arrays, images, the colour encoding."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from dynmap_cli.errors import MapFileError
from dynmap_cli.io.images import decode_colour, encode_colour, write_pnm
from dynmap_cli.io.mapfile import load_map, read_map_yaml, write_map_yaml


def test_yaml_round_trip_and_valid_yaml(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    dyn = rng.integers(0, 2**32 - 1, 12, dtype=np.uint64).astype(np.uint32)
    trend = rng.integers(-1, 2, 12).astype(np.int8)
    meta = {"image": "map.ppm", "resolution": 0.02, "origin": [-1.0, 2.5, 0.0], "negate": 0, "dynamic_map": True}
    path = tmp_path / "m.yaml"
    write_map_yaml(path, meta, {"dynamic": dyn, "dynamic_trend": trend})
    parsed = yaml.safe_load(path.read_text())
    assert parsed["dynamic"] == dyn.tolist()
    assert parsed["dynamic_trend"] == trend.tolist()
    assert parsed["origin"] == [-1.0, 2.5, 0.0]
    assert parsed["dynamic_map"] is True
    got_meta, arrays = read_map_yaml(path)
    assert got_meta == {k: v for k, v in parsed.items() if k not in ("dynamic", "dynamic_trend")}
    np.testing.assert_array_equal(arrays["dynamic"], dyn)
    np.testing.assert_array_equal(arrays["dynamic_trend"], trend)


def test_yaml_in_block_style_is_read_too(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\ndynamic:\n  - 1\n  - 2\n")
    _meta, arrays = read_map_yaml(path)
    assert arrays["dynamic"].tolist() == [1, 2]


def test_non_integer_array_values(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text("image: m.pgm\ndynamic: [1,x,3]\n")
    with pytest.raises(MapFileError, match="not integers"):
        read_map_yaml(path)


def test_large_arrays_stay_one_line(tmp_path: Path) -> None:
    arr = np.arange(1_000_000, dtype=np.uint32)
    path = tmp_path / "big.yaml"
    write_map_yaml(path, {"image": "m.ppm"}, {"dynamic": arr, "dynamic_time": arr})
    assert len(path.read_text().splitlines()) == 3
    _meta, arrays = read_map_yaml(path)
    np.testing.assert_array_equal(arrays["dynamic_time"], arr)


@given(st.lists(st.integers(-1, 100), min_size=1, max_size=50), st.data())
def test_colour_round_trip(data_list: list[int], draw: st.DataObject) -> None:
    data = np.array(data_list, np.int8).reshape(1, -1)
    dyn = np.array(draw.draw(st.lists(st.integers(0, 2_000_000), min_size=data.size, max_size=data.size)), np.uint32)
    dyn = dyn.reshape(1, -1)
    rgb = encode_colour(data, dyn, 600_000, 86_400_000)
    back = decode_colour(rgb)
    dynamic = (dyn > 0) & (data >= 0)
    np.testing.assert_array_equal(back[~dynamic], data[~dynamic])
    assert np.all(np.abs(back[dynamic].astype(int) - data[dynamic].astype(int)) <= 2)
    assert (rgb[dynamic][:, 0] >= 60).all()
    assert (rgb[data < 0] == [200, 200, 255]).all()


def _map(tmp_path: Path, yaml_text: str, pixels: np.ndarray) -> Path:
    write_pnm(tmp_path / "m.pgm", pixels)
    (tmp_path / "m.yaml").write_text(yaml_text)
    return tmp_path / "m.yaml"


def test_plain_map_server_map(tmp_path: Path) -> None:
    px = np.array([[254, 0, 205]], np.uint8)
    path = _map(
        tmp_path,
        "image: m.pgm\nresolution: 0.05\norigin: [1, 2, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        px,
    )
    m = load_map(path)
    assert m.data.tolist() == [[0, 100, -1]]
    assert m.encoding == "map_server trinary"
    assert (m.geometry.x0, m.geometry.y0, m.geometry.width) == (1.0, 2.0, 3)


def test_original_module_grey_map_uses_eq_5_6(tmp_path: Path) -> None:
    px = np.array([[0, 254, 150, 200]], np.uint8)
    m = load_map(_map(tmp_path, "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\ndynamic_map: true\n", px))
    assert m.data.tolist() == [[-1, 0, 50, 100]]
    assert m.encoding == "thesis"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("resolution: 0.05\norigin: [0, 0, 0]\n", "missing key 'image'"),
        ("image: m.pgm\norigin: [0, 0, 0]\n", "missing key 'resolution'"),
        ("image: m.pgm\nresolution: abc\norigin: [0, 0, 0]\n", "'resolution' is not a number"),
        ("image: m.pgm\nresolution: 0.05\norigin: 3\n", "'origin' must be a list"),
        ("image: ../m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", "outside the map's folder"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\ndynamic: [1, 2]\n", "has 2 entries"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nwidth: 7\n", "disagrees with the image"),
        ("image: nope.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", "cannot read the map image"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nmode: weird\n", "unknown map mode"),
        ("- a\n- b\n", "must be a mapping"),
    ],
)
def test_bad_map_files(tmp_path: Path, text: str, match: str) -> None:
    sub = tmp_path / "sub"
    sub.mkdir()
    with pytest.raises(MapFileError, match=match):
        load_map(_map(sub, text, np.zeros((2, 3), np.uint8)))


def test_truncated_image(tmp_path: Path) -> None:
    path = _map(tmp_path, "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n", np.zeros((20, 30), np.uint8))
    data = (tmp_path / "m.pgm").read_bytes()
    (tmp_path / "m.pgm").write_bytes(data[: len(data) // 2])
    with pytest.raises(MapFileError, match=r"m\.pgm: cannot read the map image"):
        load_map(path)


def test_npz_at_level_one_reads_back_as_numpy_s_own(tmp_path: Path) -> None:
    """write_npz (zlib level 1) and numpy's savez_compressed / savez hold the same arrays, read by np.load."""
    import zipfile

    from dynmap_cli.io.mapfile import NPZ_LEVEL, write_npz

    rng = np.random.default_rng(3)
    arrays = {
        "state_visits": rng.integers(0, 500, (40, 30)).astype(np.uint32),
        "out_data": rng.integers(-1, 101, (40, 30)).astype(np.int8),
        "rate_lambda_e": np.where(rng.random((40, 30)) < 0.2, np.nan, rng.random((40, 30))).astype(np.float32),
        "events_t": np.zeros(0, np.int64),
        "info": np.array("estimator: markov\n"),
        "version": np.int64(7),
    }
    ours, compressed, stored = tmp_path / "a.npz", tmp_path / "b.npz", tmp_path / "c.npz"
    write_npz(ours, **arrays)
    np.savez_compressed(compressed, **arrays)  # type: ignore[arg-type]
    np.savez(stored, **arrays)  # type: ignore[arg-type]
    with np.load(ours) as a, np.load(compressed) as b, np.load(stored) as c:
        assert a.files == b.files == c.files == list(arrays)
        for k in arrays:
            assert a[k].dtype == b[k].dtype == c[k].dtype
            np.testing.assert_array_equal(a[k], b[k])
            np.testing.assert_array_equal(a[k], c[k])
    with zipfile.ZipFile(ours) as zf:
        assert {i.compress_type for i in zf.infolist()} == {zipfile.ZIP_DEFLATED}
    assert NPZ_LEVEL == 1
    # compressed: smaller than the stored arrays
    assert ours.stat().st_size < stored.stat().st_size
