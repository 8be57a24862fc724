"""Bad data inside good files (issue list of docs/robustness.md): each case skipped and counted, or refused."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.core.mapper import Mapper, MapperParams
from dynmap_cli.core.markov import MarkovEstimator, MarkovParams
from dynmap_cli.records import Odometry, Record, Scan, Transform, yaw_from_quaternion
from dynmap_cli.replay import PosedScan, Replay
from tests.conftest import SAMPLES

S = 1_000_000_000


def replay(records: list[Record]) -> tuple[list[PosedScan], Replay]:
    r = Replay(
        fixed_frame=None,
        tf_tolerance_ns=S // 10,
        laser_offset=(0.0, 0.0, 0.0),
        clock="log",
        start_ns=None,
        end_ns=None,
        initial_pose=None,
    )
    out = [x for x in r.feed(records) if isinstance(x, PosedScan)]
    return out, r


def tf(t: float, x: float = 0.0, yaw: float = 0.0, parent: str = "odom", child: str = "laser") -> Transform:
    return Transform(round(t * S), round(t * S), "/tf", parent, child, x, 0.0, yaw, False)


def scan(t: float, n: int = 5, inc: float = 0.5, rmax: float = 10.0, amax: float = math.nan, **kw: object) -> Scan:
    ranges = kw.pop("ranges", np.ones(n, np.float32))
    return Scan(round(t * S), round(t * S), "/scan", "laser", -1.0, inc, 0.1, rmax, ranges, None, amax)  # type: ignore[arg-type]


def with_tf(scans: list[Scan]) -> list[Record]:
    out: list[Record] = []
    for i in range(12):
        out.append(tf(i * 0.1, x=0.01 * i))
    for s in scans:
        out.append(s)
    return sorted(out, key=lambda r: r.stamp)


def test_bad_scans_are_skipped_with_a_reason() -> None:
    scans = [
        scan(0.1),
        scan(0.2, n=0),
        scan(0.3, inc=0.0),
        scan(0.4, inc=math.nan),
        scan(0.5, inc=0.1, n=100),  # 9.9 rad: more than a full turn
        scan(0.6, rmax=math.nan),
        scan(0.7, rmax=-1.0),
        scan(0.8, inc=-0.5),  # clockwise: fine
        scan(0.9, amax=5.0),  # its ranges disagree with angle_max: used, noted
    ]
    used, r = replay(with_tf(scans))
    assert [round(p.stamp / S, 1) for p in used] == [0.1, 0.8, 0.9]
    sk = r.stats.skipped
    assert sk["empty scan (no ranges)"] == 1
    assert sk["angle_increment is 0 or angle_min / angle_increment not finite"] == 2
    assert sk["beams cover more than a full turn (angle_increment x ranges)"] == 1
    assert sk["range_max not positive or range_min / range_max not finite"] == 2
    assert sum(r.stats.notes.values()) == 1


def test_nan_inf_negative_and_far_ranges_are_counted() -> None:
    params = MapperParams(extent=(-5.0, -5.0, 5.0, 5.0))
    m = Mapper(params, MarkovEstimator(MarkovParams()), None)
    ranges = np.array([1.0, np.nan, np.inf, -1.0, 50.0, 0.01], np.float32)
    m.add_scan(S, (0.0, 0.0), np.linspace(-1, 1, 6), ranges, 0.05, 10.0)
    b = m.beam_stats
    assert (b.beams, b.hits, b.nan, b.inf, b.below_min, b.beyond_max) == (6, 1, 1, 1, 2, 0)
    assert b.no_return == 2  # +Inf and 50 m >= range_max: no return (REP 117), not a hit


def test_clock_going_back_and_duplicates() -> None:
    used, r = replay(with_tf([scan(0.3), scan(0.3), scan(0.5)]))
    assert len(used) == 2
    assert r.stats.skipped["duplicate stamp"] == 1
    r2 = Replay(
        fixed_frame=None,
        tf_tolerance_ns=S,
        laser_offset=(0.0, 0.0, 0.0),
        clock="header",
        start_ns=None,
        end_ns=None,
        initial_pose=None,
    )
    recs: list[Record] = [tf(0.0), tf(1.0)]
    a = scan(0.5)
    b = Scan(a.stamp + S // 10, a.stamp - S // 10, "/scan", "laser", -1.0, 0.5, 0.1, 10.0, np.ones(5, np.float32))
    c = Scan(a.stamp + S // 5, a.stamp + S // 5, "/scan", "laser", -1.0, 0.5, 0.1, 10.0, np.ones(5, np.float32))
    out = [x for x in r2.feed([recs[0], a, b, c, recs[1]]) if isinstance(x, PosedScan)]
    assert len(out) == 2
    assert r2.stats.skipped["stamp earlier than the scan before (the clock went back)"] == 1


def test_tf_cycles_two_parents_and_self_links_are_ignored_and_counted() -> None:
    recs: list[Record] = [
        tf(0.0, parent="map", child="odom"),
        tf(0.0, parent="odom", child="laser"),
        tf(0.05, parent="laser", child="map"),  # a cycle
        tf(0.05, parent="base", child="laser"),  # a second parent
        tf(0.05, parent="laser", child="laser"),
        tf(0.2, parent="map", child="odom"),
        tf(0.2, parent="odom", child="laser"),
        scan(0.1),
    ]
    used, r = replay(sorted(recs, key=lambda x: x.stamp))
    assert len(used) == 1
    problems = r.tf.conflicts
    assert any("cycle" in k for k in problems)
    assert any("two parents" in k for k in problems)
    assert any("itself" in k for k in problems)


def test_quaternions_nan_zero_and_not_unit() -> None:
    assert math.isnan(yaw_from_quaternion(0, 0, 0, 0))
    assert math.isnan(yaw_from_quaternion(math.nan, 0, 0, 1))
    assert yaw_from_quaternion(0, 0, 2 * math.sin(0.3), 2 * math.cos(0.3)) == pytest.approx(0.6)  # length 2
    used, r = replay([*with_tf([scan(0.25)]), tf(0.3, yaw=math.nan), scan(0.35)])
    assert len(used) == 1
    assert r.stats.skipped["pose is not finite"] == 1


def test_odometry_jumps_are_noted() -> None:
    recs: list[Record] = []
    for i in range(10):
        x = 0.05 * i + (5.0 if i >= 5 else 0.0)
        recs.append(Odometry(round(i * 0.1 * S), round(i * 0.1 * S), "/odom", "odom", "base", x, 0.0, 0.0))
    _used, r = replay(recs)
    assert sum(r.stats.notes.values()) == 1


def test_frame_ids_with_and_without_a_slash_are_one_frame() -> None:
    recs: list[Record] = [
        Transform(0, 0, "/tf", "odom", "laser", 0.0, 0.0, 0.0, False),
        Transform(S, S, "/tf", "odom", "laser", 1.0, 0.0, 0.0, False),
    ]
    s = scan(0.5)
    used, _r = replay([recs[0], s, recs[1]])
    assert len(used) == 1  # the converters strip the leading "/" (tests/bags/test_convert.py)


def test_config_with_an_unknown_key(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("max_gapp: 2\n")
    res = CliRunner().invoke(
        main, ["process", str(SAMPLES / "walking"), "-o", str(tmp_path / "o"), "--config", str(cfg)]
    )
    assert res.exit_code == 2
    assert "unknown key 'max_gapp'" in res.output


def _rewrite_maps(src: Path, dst: Path, change: Any) -> None:
    """``src`` with every /slam_map message passed through ``change(msg, i)`` (None drops nothing)."""
    from rosbags.rosbag1 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    with Reader(src) as r, Writer(dst) as w:
        conns = {
            c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest) for c in r.connections
        }
        i = 0
        for c, t, data in r.messages():
            out = data
            if c.topic == "/slam_map":
                out = bytes(store.serialize_ros1(change(store.deserialize_ros1(data, c.msgtype), i), c.msgtype))
                i += 1
            w.write(conns[c.id], t, out)


def test_occupancy_grids_of_the_wrong_size_changing_size_and_very_large(tmp_path: Path) -> None:
    import json
    from dataclasses import replace

    def change(msg: Any, i: int) -> Any:
        info = msg.info
        if i % 3 == 0:  # data length disagrees with width x height
            return replace(msg, info=replace(info, width=info.width + 1))
        if i == 1:  # once a much larger map: 1984 x 1984 like the leg_tracker benchmark's
            big = np.full(1984 * 1984, -1, np.int8)
            origin = replace(info.origin, position=replace(info.origin.position, x=-49.6, y=-49.6))
            return replace(msg, info=replace(info, width=1984, height=1984, origin=origin), data=big)
        return msg

    bag = tmp_path / "maps.bag"
    _rewrite_maps(SAMPLES / "box_removed.bag", bag, change)
    out = tmp_path / "o"
    res = CliRunner().invoke(
        main, ["process", str(bag), "-o", str(out), "--map-topic", "/slam_map", "--resolution", "0.1"]
    )
    assert res.exit_code == 0, res.output
    report = json.loads((out / "report.json").read_text())
    assert report["maps"]["skipped"] == {"data length differs from width x height": 10}
    assert report["maps"]["used"] == 20
