"""The LaserScan fast path against rosbags' generic deserialisers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from dynmap_cli.bags.convert import fast_scan_cdr, fast_scan_ros1, scan_record
from dynmap_cli.records import yaw_from_quaternion
from tests.conftest import SAMPLES, shared_path


def _compare(path: Path) -> int:
    n = 0
    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as reader:
        conns = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/LaserScan"]
        fast = fast_scan_ros1 if not reader.is2 else fast_scan_cdr
        for conn, stamp, raw in reader.messages(connections=conns):
            ref = scan_record(reader.deserialize(raw, conn.msgtype), conn.topic, stamp)
            got = fast(raw, conn.topic, stamp)
            assert got is not None
            np.testing.assert_array_equal(got.ranges, ref.ranges)
            assert (got.frame, got.header_stamp, got.angle_min, got.angle_increment) == (
                ref.frame,
                ref.header_stamp,
                ref.angle_min,
                ref.angle_increment,
            )
            assert (got.range_min, got.range_max, got.stamp, got.topic) == (
                ref.range_min,
                ref.range_max,
                ref.stamp,
                ref.topic,
            )
            n += 1
    return n


@pytest.mark.parametrize("sample", ["box_removed.bag", "box_placed", "walking", "doors.mcap"])
def test_fast_scan_equals_rosbags_on_samples(sample: str) -> None:
    assert _compare(SAMPLES / sample) > 100


@pytest.mark.parametrize(
    "name",
    ["leg_tracker/demos__demo_stationary_simple_environment.bag", "sick_lms/rms_1xxx_lms_1xx_movement_off.bag"],
)
def test_fast_scan_equals_rosbags_on_real_bags(name: str) -> None:
    assert _compare(shared_path("real", "bags", *name.split("/"))) > 50


def test_fast_scan_refuses_bytes_that_do_not_fit() -> None:
    assert fast_scan_ros1(b"\x00" * 8, "/s", 0) is None
    assert fast_scan_ros1(b"\x00" * 12 + b"\xff\xff\x00\x00" + b"\x00" * 40, "/s", 0) is None
    assert fast_scan_cdr(b"\x00\x00\x00\x00" + b"\x00" * 40, "/s", 0) is None  # big endian: generic path
    assert fast_scan_cdr(b"\x00\x01\x00\x00" + b"\x00" * 8 + b"\x02\x00\x00\x00a\x00", "/s", 0) is None


def test_yaw_of_non_unit_quaternion() -> None:
    assert yaw_from_quaternion(0.0, 0.0, 0.0, 2.0) == 0.0
    z, w = np.sin(0.35), np.cos(0.35)
    assert yaw_from_quaternion(0.0, 0.0, 3 * z, 3 * w) == pytest.approx(0.7)


def _compare_tf(path: Path) -> int:
    from dynmap_cli.bags.convert import fast_tf_cdr, fast_tf_ros1, transform_records

    n = 0
    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as reader:
        conns = [c for c in reader.connections if c.msgtype in {"tf2_msgs/msg/TFMessage", "tf/msg/tfMessage"}]
        fast = fast_tf_ros1 if not reader.is2 else fast_tf_cdr
        for conn, stamp, raw in reader.messages(connections=conns):
            ref = transform_records(reader.deserialize(raw, conn.msgtype), conn.topic, stamp, static=False)
            got = fast(raw, conn.topic, stamp, static=False)
            assert got is not None
            assert len(got) == len(ref)
            for a, b in zip(got, ref, strict=True):
                assert (a.parent, a.child, a.header_stamp, a.stamp) == (b.parent, b.child, b.header_stamp, b.stamp)
                assert (a.x, a.y) == (b.x, b.y)
                assert a.yaw == pytest.approx(b.yaw, abs=1e-12)
            n += 1
    return n


@pytest.mark.parametrize("sample", ["box_removed.bag", "box_placed", "walking", "doors.mcap"])
def test_fast_tf_equals_rosbags_on_samples(sample: str) -> None:
    assert _compare_tf(SAMPLES / sample) > 100


@pytest.mark.parametrize(
    "name",
    ["real/bags/sick_lms/rms_1xxx_lms_1xx_movement_off.bag", "readers/rosbagjs-fixtures/example-bz2.bag"],
)
def test_fast_tf_equals_rosbags_on_other_bags(name: str) -> None:
    assert _compare_tf(shared_path(*name.split("/"))) > 10


def test_fast_tf_refuses_bytes_that_do_not_fit() -> None:
    from dynmap_cli.bags.convert import fast_tf_cdr, fast_tf_ros1

    assert fast_tf_ros1(b"\x05\x00\x00\x00" + b"\x00" * 10, "/tf", 0, static=False) is None
    assert fast_tf_cdr(b"\x00\x01\x00\x00\x01\x00\x00\x00" + b"\x00" * 6, "/tf", 0, static=False) is None
    assert fast_tf_cdr(b"\x00\x00\x00\x00" * 3, "/tf", 0, static=False) is None  # big endian
