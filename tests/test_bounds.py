"""Small hostile files must not take the machine down: each is run as its own process under a memory limit.

Every case asserts the one-line ``Error: <file>: <problem>`` (exit 2) and a peak RSS under 1 GB.
The hostile files are built here, in ``tmp_path``; each would cost gigabytes if read without its bound.
"""

from __future__ import annotations

import json
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from benchmarks.hostile import (
    LAUGHS,
    big_png,
    bz2_bomb_bag,
    huge_line_gz,
    indexed_bz2_bomb_bag,
    laughs_map,
    map_yaml,
    robotlaser_log,
    run_limited,
    zip_bomb_npz,
)
from click.testing import CliRunner

from dynmap_cli.bounds import BYTES_PER_CELL
from dynmap_cli.cli import main
from tests.conftest import SAMPLES

RSS_LIMIT = 1 << 30


def assert_refused(path: Path, *args: object, problem: str) -> str:
    """The command exits 2 with one line ``Error: <path>: ...problem...`` and stays under 1 GB."""
    code, _out, err, peak = run_limited(*args)
    assert code == 2, err
    assert err.count("\n") == 0, err
    assert err.startswith(f"Error: {path}: "), err
    assert problem in err, err
    assert "internal error" not in err
    assert peak < RSS_LIMIT, f"peak RSS {peak / 2**20:.0f} MB"
    return err


# -- building blocks ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A map written by dynmap process (its map.yaml), from the ROS 1 sample."""
    out = tmp_path_factory.mktemp("small") / "map"
    res = CliRunner().invoke(main, ["-q", "process", str(SAMPLES / "box_removed.bag"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    return out / "map.yaml"


def copy_map(src: Path, dst: Path) -> Path:
    shutil.copytree(src.parent, dst)
    return dst / "map.yaml"


# -- the table of issue cases ------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["mode", "resolution", "width", "dynamic_estimator"])
def test_billion_laughs_in_a_map_yaml_is_refused(tmp_path: Path, key: str) -> None:
    path = laughs_map(tmp_path, key)
    assert_refused(path, "areas", path, problem="aliases")


def test_billion_laughs_in_a_config_file_is_refused(tmp_path: Path) -> None:
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(LAUGHS + "estimator: *l9\n", encoding="utf-8")
    assert_refused(
        cfg, "process", SAMPLES / "box_removed.bag", "-o", tmp_path / "o", "--config", cfg, problem="aliases"
    )


def test_billion_laughs_in_a_ros2_bag_metadata_is_refused(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    meta = bag / "metadata.yaml"
    meta.write_text(LAUGHS + "rosbag2_bagfile_information: *l9\n", encoding="utf-8")
    assert_refused(meta, "info", bag, problem="aliases")


def test_a_zip_bomb_npz_is_refused_from_its_headers(small_map: Path, tmp_path: Path) -> None:
    path = copy_map(small_map, tmp_path / "m")
    npz = path.parent / "map.stats.npz"
    npz.unlink()
    zip_bomb_npz(npz)
    assert npz.stat().st_size < 1_000_000
    assert_refused(npz, "areas", path, problem="more than --max-cells")


def test_an_npz_whose_info_header_declares_gigabytes_is_refused(small_map: Path, tmp_path: Path) -> None:
    path = copy_map(small_map, tmp_path / "m")
    npz = path.parent / "map.stats.npz"
    original = npz.with_suffix(".orig")
    npz.rename(original)
    with zipfile.ZipFile(original) as src, zipfile.ZipFile(npz, "w", zipfile.ZIP_DEFLATED) as z:
        for info in src.infolist():
            if info.filename != "events_t.npy":
                z.writestr(info.filename, src.read(info))
        with z.open("events_t.npy", "w") as f:
            np.lib.format.write_array_header_1_0(f, {"descr": "<i8", "fortran_order": False, "shape": (10**9,)})
            f.write(bytes(4096))
    assert_refused(npz, "areas", path, problem="other than the grid layers")


def test_a_png_of_150_million_pixels_is_refused_before_decoding(small_map: Path, tmp_path: Path) -> None:
    folder = tmp_path / "big"
    folder.mkdir()
    big_png(folder / "map.png", 12_500, 12_000)
    assert (folder / "map.png").stat().st_size < 400_000
    path = map_yaml(folder, "resolution: 0.05\norigin: [0, 0, 0]\nmode: trinary\n", image="map.png")
    problem = "150,000,000 pixels, more than --max-cells 50,000,000"
    assert_refused(folder / "map.png", "areas", path, problem=problem)
    assert_refused(folder / "map.png", "diff", path, small_map, problem=problem)
    assert_refused(folder / "map.png", "diff", small_map, path, problem=problem)
    out = tmp_path / "o"
    assert_refused(
        folder / "map.png", "process", SAMPLES / "box_removed.bag", "-o", out, "--import", path, problem=problem
    )
    assert not out.exists()


def test_max_cells_applies_to_import_diff_and_areas(small_map: Path, tmp_path: Path) -> None:
    image = small_map.parent / "map.ppm"
    for args in (["areas", small_map], ["diff", small_map, small_map]):
        code, _o, err, _p = run_limited(*args, "--max-cells", 100)
        assert code == 2, err
        assert err.startswith(f"Error: {image}: the image is "), err
        assert "--max-cells 100" in err
    code, _o, err, _p = run_limited(
        "process", SAMPLES / "box_removed.bag", "-o", tmp_path / "o", "--import", small_map, "--max-cells", 100
    )
    assert code == 2, err
    assert err.startswith(f"Error: {image}: "), err
    assert "--max-cells 100" in err


def test_a_pgm_header_claiming_100000_squared_is_refused(tmp_path: Path) -> None:
    img = tmp_path / "map.pgm"
    img.write_bytes(b"P5\n100000 100000\n255\n" + bytes(100))
    path = map_yaml(tmp_path, "resolution: 0.05\norigin: [0, 0, 0]\n")
    assert_refused(img, "areas", path, problem="10,000,000,000 pixels, more than --max-cells")


def test_a_gz_log_holding_a_huge_line_is_refused(tmp_path: Path) -> None:
    log = huge_line_gz(tmp_path / "huge.log.gz")  # a 1.1 GiB line
    assert log.stat().st_size < 2_000_000
    assert_refused(log, "info", log, problem="line 2 is longer than 1,048,576 characters")


def test_a_plain_text_log_with_a_huge_line_is_refused(tmp_path: Path) -> None:
    log = tmp_path / "huge.log"
    with log.open("wb") as f:
        f.write(b"ODOM 0 0 0 0 0 0 1.0 host 1.0\nFLASER 3 ")
        f.truncate(1 << 31)  # a real record, then a sparse 2 GiB line of NUL bytes
    assert_refused(log, "info", log, problem="line 2 is longer than")


def test_devices_and_fifos_are_refused(tmp_path: Path) -> None:
    assert_refused(Path("/dev/zero"), "info", "/dev/zero", problem="not a regular file")
    fifo = tmp_path / "log.fifo"
    os.mkfifo(fifo)
    assert_refused(fifo, "info", fifo, problem="is a FIFO")
    folder = tmp_path / "m"
    folder.mkdir()
    os.mkfifo(folder / "map.pgm")
    path = map_yaml(folder, "resolution: 0.05\norigin: [0, 0, 0]\n")
    assert_refused(folder / "map.pgm", "areas", path, problem="is a FIFO")
    os.mkfifo(tmp_path / "cfg.yaml")
    assert_refused(
        tmp_path / "cfg.yaml", "process", SAMPLES / "box_removed.bag", "-o", tmp_path / "o", "--config",
        tmp_path / "cfg.yaml", problem="is a FIFO",
    )  # fmt: skip


@pytest.mark.parametrize("declared", [1_000_000, 4_000_000_000])
def test_a_ros1_bz2_chunk_bomb_under_salvage_stays_bounded(tmp_path: Path, declared: int) -> None:
    bag = bz2_bomb_bag(tmp_path / "bomb.bag", declared)
    assert bag.stat().st_size < 10_000
    code, out, err, peak = run_limited("info", "--json", "--salvage", bag)
    assert peak < RSS_LIMIT, f"peak RSS {peak / 2**20:.0f} MB"
    assert code == 0, err  # read to the end: the chunk is skipped and reported
    skipped = json.loads(out)["salvage"][0]["chunks_skipped"]
    expect = "more than its declared 1,000,000" if declared < 1 << 28 else "more than the 268,435,456 a chunk may"
    assert len(skipped) == 1
    assert skipped[0].startswith("chunk at byte 4109: ")
    assert expect in skipped[0]


def test_an_indexed_ros1_bag_with_a_bz2_chunk_bomb_is_refused(tmp_path: Path) -> None:
    bag = indexed_bz2_bomb_bag(tmp_path / "bomb.bag")
    assert bag.stat().st_size < 10_000
    assert_refused(bag, "info", bag, problem="a chunk decompresses to more than 268,435,456 bytes")


def test_a_small_log_with_165_m_scans_is_refused_by_the_memory_budget(tmp_path: Path) -> None:
    log = robotlaser_log(tmp_path / "far.log", 165.0, 30)
    assert log.stat().st_size < 40_000
    out = tmp_path / "o"
    err = assert_refused(log, "process", log, "-o", out, problem="MB (--max-memory, at most ulimit -v)")
    assert f"{BYTES_PER_CELL['markov']} bytes per cell" in err
    assert not out.exists()


def test_the_memory_budget_lets_a_small_map_through(tmp_path: Path) -> None:
    log = robotlaser_log(tmp_path / "near.log", 5.0, 30)
    code, _o, err, peak = run_limited("-q", "process", log, "-o", tmp_path / "o", "--max-memory", 200)
    assert code == 0, err
    assert peak < RSS_LIMIT
