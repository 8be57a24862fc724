"""``--salvage``: damaged ROS 1 bags, MCAP files and sqlite3 bags, built by hand in tmp_path."""

from __future__ import annotations

import shutil
import sqlite3
import struct
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from rosbags.rosbag1 import Reader

from dynmap_cli.bags import open_bag
from dynmap_cli.cli import main
from dynmap_cli.records import Scan
from dynmap_cli.sim import EPOCH_NS, emit, make_scenario
from dynmap_cli.sim.writers import write_log
from tests.conftest import SAMPLES, shared_path


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 20 s log as ROS 1 bags of 64 KiB chunks (uncompressed and bz2) and as a bare MCAP file."""
    root = tmp_path_factory.mktemp("salvage")
    sc = make_scenario("walking", duration=20.0)
    out = {}
    for name, comp in (("none", None), ("bz2", "bz2")):
        out[name] = root / f"{name}.bag"
        write_log(emit(sc), out[name], "ros1", epoch_ns=EPOCH_NS, compression=comp, chunk_bytes=64 << 10)
    out["mcap"] = root / "log.mcap"
    write_log(emit(make_scenario("walking", duration=90.0)), out["mcap"], "mcap", epoch_ns=EPOCH_NS)
    return out


def message_ends(bag: Path) -> list[int]:
    """File offset where each message record ends, from the intact bag's index (uncompressed chunks)."""
    data = bag.read_bytes()
    with Reader(bag) as r:
        ends = []
        for entries in r.indexes.values():
            for e in entries:
                pos = r.chunks[e.chunk_pos].datapos + e.offset
                (hlen,) = struct.unpack_from("<I", data, pos)
                (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
                ends.append(pos + 8 + hlen + dlen)
    return sorted(ends)


def salvaged(path: Path) -> tuple[int, dict[str, Any]]:
    with open_bag(path, salvage=True) as bag:
        n = sum(1 for _ in bag.raw())
        assert bag.salvage is not None
        return n, bag.salvage[0]


def cut(src: Path, dst: Path, size: int) -> Path:
    dst.write_bytes(src.read_bytes()[:size])
    return dst


@pytest.mark.parametrize("share", [0.1, 0.5, 0.9])
def test_a_truncated_bag_yields_every_whole_message_before_the_cut(
    bags: dict[str, Path], tmp_path: Path, share: float
) -> None:
    src = bags["none"]
    size = int(src.stat().st_size * share)
    damaged = cut(src, tmp_path / "cut.bag", size)
    expected = sum(1 for e in message_ends(src) if e <= size)
    assert expected > 0
    n, rep = salvaged(damaged)
    assert n == expected
    assert rep["messages"] == expected
    assert "cut off" in rep["stopped"]
    res = CliRunner().invoke(main, ["info", str(damaged)])
    assert res.exit_code == 2
    assert "--salvage" in res.output
    assert "cut.bag" in res.output


def test_a_bag_without_its_index_is_read_whole(bags: dict[str, Path], tmp_path: Path) -> None:
    src = bags["bz2"]
    with Reader(src) as r:
        total = r.message_count
    data = src.read_bytes()
    (hlen,) = struct.unpack_from("<I", data, 13)
    header = data[17 : 17 + hlen]
    k = header.find(b"index_pos=")
    (index_pos,) = struct.unpack_from("<Q", header, k + len(b"index_pos="))
    damaged = cut(src, tmp_path / "noindex.bag", index_pos)
    n, rep = salvaged(damaged)
    assert n == total
    assert rep["stopped"] is None
    assert rep["chunks"] > 3


def test_a_damaged_bz2_chunk_is_skipped_and_reported(bags: dict[str, Path], tmp_path: Path) -> None:
    src = bags["bz2"]
    with Reader(src) as r:
        total = r.message_count
        infos = sorted(r.chunk_infos, key=lambda c: c.pos)
        victim = infos[2]
        lost = sum(victim.connection_counts.values())
        datapos = r.chunks[victim.pos].datapos
    data = bytearray(src.read_bytes())
    for k in range(100, 116):  # 16 bytes in the middle of the compressed data
        data[datapos + k] ^= 0xFF
    damaged = tmp_path / "flipped.bag"
    damaged.write_bytes(bytes(data))
    n, rep = salvaged(damaged)
    assert n == total - lost
    assert len(rep["chunks_skipped"]) == 1
    assert f"chunk at byte {victim.pos}" in rep["chunks_skipped"][0]


def test_a_damaged_record_header_inside_a_chunk_costs_that_message(bags: dict[str, Path], tmp_path: Path) -> None:
    src = bags["none"]
    ends = message_ends(src)
    data = bytearray(src.read_bytes())
    with Reader(src) as r:
        total = r.message_count
        entry = sorted(e for es in r.indexes.values() for e in es)[200]
        pos = r.chunks[entry.chunk_pos].datapos + entry.offset
    data[pos : pos + 4] = b"\xff\xff\xff\x7f"  # the record's header length
    damaged = tmp_path / "header.bag"
    damaged.write_bytes(bytes(data))
    n, rep = salvaged(damaged)
    assert n == total - 1
    assert rep["skipped_bytes"]
    assert len(ends) == total


def test_the_scan_tools_bag_with_a_corrupted_index_gives_the_scans_of_its_repaired_twin() -> None:
    broken = shared_path("real", "bags", "scan_tools", "laser_scan_matcher_demo.bag")
    twin = shared_path("real", "bags", "scan_tools", "laser_scan_matcher_demo__ref_fc76e854.bag")
    res = CliRunner().invoke(main, ["info", str(broken)])
    assert res.exit_code == 2
    assert "--salvage" in res.output
    with open_bag(broken, salvage=True) as bag:
        got = list(bag)
        assert bag.salvage is not None
        assert any("index record" in note for note in bag.salvage[0]["notes"])
    with open_bag(twin) as bag:
        ref = list(bag)
    assert len(got) == len(ref) == 360
    for a, b in zip(got, ref, strict=True):  # the twin was rewritten later: its log times differ
        assert isinstance(a, Scan)
        assert isinstance(b, Scan)
        assert a.header_stamp == b.header_stamp
        assert a.frame.lstrip("/") == b.frame.lstrip("/")  # "/laser" then, "laser" in the twin
        assert (a.ranges == b.ranges).all()


def test_the_legacy_v12_bag_is_refused_naming_its_version() -> None:
    legacy = shared_path("real", "bags", "scan_tools", "laser_scan_sparsifier_demo.bag")
    for args in (["info", str(legacy)], ["info", "--salvage", str(legacy)]):
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 2
        assert "version 1.2" in res.output


def test_a_truncated_mcap_is_read_up_to_the_damage(bags: dict[str, Path], tmp_path: Path) -> None:
    src = bags["mcap"]
    with open_bag(src) as bag:
        ref = [(m.topic, m.stamp) for m in bag.raw()]
    damaged = cut(src, tmp_path / "cut.mcap", src.stat().st_size * 9 // 10)
    res = CliRunner().invoke(main, ["info", str(damaged)])
    assert res.exit_code == 2
    assert "cut.mcap" in res.output
    with open_bag(damaged, salvage=True) as bag:
        got = [(m.topic, m.stamp) for m in bag.raw()]
        assert bag.salvage is not None
        rep = bag.salvage[0]
    assert 0 < len(got) < len(ref)
    assert got == ref[: len(got)]  # what is read is a whole prefix of the log
    assert rep["stopped"] is not None


def test_a_sqlite_bag_with_a_damaged_tail(tmp_path: Path) -> None:
    folder = tmp_path / "box_placed"
    shutil.copytree(SAMPLES / "box_placed", folder)
    db = next(folder.glob("*.db3"))
    with sqlite3.connect(db) as con:
        total = con.execute("SELECT COUNT(*) FROM messages").fetchone()[0]
    data = bytearray(db.read_bytes())
    page = 4096
    start = (len(data) // page) * 3 // 4 * page
    data[start:] = b"\x00" * (len(data) - start)  # the last quarter of the pages is gone
    db.write_bytes(bytes(data))
    with open_bag(db, salvage=True) as bag:
        n = sum(1 for _ in bag.raw())
        assert bag.salvage is not None
        rep = bag.salvage[0]
    assert 0 < n < total  # 880 of 1201 here
    assert "malformed" in rep["stopped"]
    res = CliRunner().invoke(main, ["info", str(folder)])
    assert res.exit_code == 2
    assert "--salvage" in res.output


def test_process_and_batch_take_salvage(bags: dict[str, Path], tmp_path: Path) -> None:
    damaged = cut(bags["none"], tmp_path / "cut.bag", bags["none"].stat().st_size // 2)
    res = CliRunner().invoke(main, ["process", str(damaged), "-o", str(tmp_path / "out"), "--salvage"])
    assert res.exit_code == 0, res.output
    import json

    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["salvage"][0]["messages"] > 0
    assert "cut off" in report["salvage"][0]["stopped"]
    res = CliRunner().invoke(main, ["process", str(damaged), "-o", str(tmp_path / "out2")])
    assert res.exit_code == 2
    assert not (tmp_path / "out2").exists()
    res = CliRunner().invoke(main, ["batch", str(damaged), "-o", str(tmp_path / "b"), "--salvage"])
    assert res.exit_code == 0, res.output


def test_a_cut_off_gzip_carmen_log_is_read_up_to_the_cut(tmp_path: Path) -> None:
    import gzip
    import random

    from dynmap_cli.errors import DynmapError

    rng = random.Random(1)
    lines = []
    for i in range(400):
        ranges = " ".join(f"{rng.uniform(1, 5):.3f}" for _ in range(181))
        lines.append(f"FLASER 181 {ranges} 0 0 0 0 0 0 {100 + i * 0.1:.3f} host {100 + i * 0.1:.3f}")
    whole = gzip.compress(("\n".join(lines) + "\n").encode())
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(whole[: len(whole) * 6 // 10])
    with pytest.raises(DynmapError, match="--salvage reads a damaged log"), open_bag(cut) as bag:
        list(bag.raw())
    with open_bag(cut, salvage=True) as bag:
        n = sum(1 for _ in bag.raw())
        report = bag.salvage
    assert 0 < n < 400
    assert report is not None
    assert report[0]["messages"] == n
    assert "cut-off" in report[0]["stopped"] or "cut off" in report[0]["stopped"]


def _string_bag(path: Path, stamps: list[int], chunk_bytes: int) -> None:
    """A ROS 1 bag of std_msgs/String messages written in the given order (stamps need not increase)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    w = Writer(path)
    w.chunk_threshold = chunk_bytes
    with w:
        conn = w.add_connection("/text", "std_msgs/msg/String", typestore=store)
        for k, stamp in enumerate(stamps):
            msg = store.types["std_msgs/msg/String"](data=f"m{k}-" + "x" * 200)
            w.write(conn, stamp, store.serialize_ros1(msg, "std_msgs/msg/String"))


def test_salvaged_ros1_bags_come_in_time_order_across_chunks_and_files(tmp_path: Path) -> None:
    """Chunks that overlap in time and bags read together: the same order as the normal backend."""
    # the second half of each bag was recorded late: its chunks hold stamps older than the chunks before
    a = [EPOCH_NS + 10_000_000 * k for k in (*range(40), *range(20, 30), *range(40, 60))]
    b = [EPOCH_NS + 5_000_000 + 10_000_000 * k for k in (*range(30, 60), *range(30))]
    paths = [tmp_path / "a.bag", tmp_path / "b.bag"]
    for path, stamps in zip(paths, (a, b), strict=True):
        _string_bag(path, stamps, chunk_bytes=2048)
        with Reader(path) as r:
            assert len(r.chunk_infos) > 4  # several chunks, out of order in time
    for sel in ([paths[0]], [paths[1]], paths):
        with open_bag(sel) as bag:
            normal = [(m.stamp, bytes(m.payload[1])) for m in bag.raw()]
        with open_bag(sel, salvage=True) as bag:
            salv = [(m.stamp, bytes(m.payload[1])) for m in bag.raw()]
        assert [s for s, _ in salv] == sorted(s for s, _ in salv)
        assert len(salv) == len(normal) == sum(len(s) for s in ((a, b)[paths.index(p)] for p in sel))
        assert sorted(salv) == sorted(normal)
        assert [s for s, _ in salv] == [s for s, _ in normal]
