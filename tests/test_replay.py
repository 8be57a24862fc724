"""The TF buffer, pose sources and skip counting of the replay."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.mapping.imports import regrid
from dynmap_cli.records import Grid, Odometry, Pose2D, Record, Scan, Transform
from dynmap_cli.replay import PosedScan, Replay, TfBuffer, compose, inverse
from dynmap_cli.sim import EPOCH_NS, emit, make_scenario
from dynmap_cli.sim.writers import write_log

S = 1_000_000_000


def _tf(
    parent: str, child: str, t: float, x: float, y: float = 0.0, yaw: float = 0.0, *, static: bool = False
) -> Transform:
    stamp = round(t * S)
    return Transform(stamp, stamp, "/tf", parent, child, x, y, yaw, static)


def _scan(t: float, frame: str = "laser", pose: Pose2D | None = None) -> Scan:
    stamp = round(t * S)
    return Scan(stamp, stamp, "/scan", frame, -1.0, 0.5, 0.1, 10.0, np.ones(5, np.float32), pose)


def test_compose_and_inverse() -> None:
    a = (1.0, 2.0, 0.5)
    b = (0.3, -0.2, 1.0)
    x, y, th = compose(compose(a, b), inverse(b))
    assert (x, y, th) == pytest.approx(a)


def test_tf_interpolation_static_and_tolerance() -> None:
    tf = TfBuffer(round(0.1 * S))
    tf.add(_tf("base_link", "laser", 0.0, 0.2, static=True), 0)
    tf.add(_tf("odom", "base_link", 1.0, 1.0, yaw=math.pi - 0.1), S)
    tf.add(_tf("odom", "base_link", 2.0, 3.0, yaw=-math.pi + 0.1), 2 * S)
    pose = tf.lookup("odom", "laser", round(1.5 * S))
    assert pose is not None
    # halfway, yaw interpolated across +-pi (the short way round), laser 0.2 m ahead of the base
    assert pose[0] == pytest.approx(2.0 - 0.2, abs=1e-9)
    assert math.cos(pose[2]) == pytest.approx(-1.0)
    assert tf.lookup("odom", "laser", round(2.05 * S)) is not None  # within tolerance after the last sample
    assert tf.lookup("odom", "laser", round(2.2 * S)) is None
    assert tf.lookup("odom", "laser", round(0.5 * S)) is None
    assert tf.lookup("laser", "laser", 0) == (0.0, 0.0, 0.0)
    assert tf.lookup("map", "laser", S) is None
    assert tf.connected("odom", "laser")
    assert not tf.connected("map", "laser")


def test_tf_lookup_through_a_common_ancestor() -> None:
    tf = TfBuffer(0)
    tf.add(_tf("base", "laser", 0.0, 1.0, static=True), 0)
    tf.add(_tf("base", "camera", 0.0, 0.0, 2.0, static=True), 0)
    pose = tf.lookup("camera", "laser", 0)
    assert pose is not None
    assert pose[:2] == pytest.approx((1.0, -2.0))


def test_tf_conflicts_are_ignored_and_counted() -> None:
    tf = TfBuffer(0)
    tf.add(_tf("a", "b", 0.0, 1.0), 0)
    tf.add(_tf("c", "b", 0.0, 1.0), 0)  # second parent
    tf.add(_tf("b", "a", 0.0, 1.0), 0)  # cycle
    tf.add(_tf("a", "a", 0.0, 1.0), 0)  # self
    assert tf.parent == {"b": "a"}
    assert sum(tf.conflicts.values()) == 3


def test_replay_waits_for_later_transforms_and_counts_skips() -> None:
    replay = Replay(
        fixed_frame=None,
        tf_tolerance_ns=round(0.1 * S),
        laser_offset=(0.0, 0.0, 0.0),
        clock="log",
        start_ns=None,
        end_ns=None,
        initial_pose=(10.0, 0.0, 0.0),
    )
    records: list[Record] = [
        _tf("base_link", "laser", 0.0, 0.0, static=True),
        _tf("map", "base_link", 0.0, 0.0),
        _scan(0.5),  # after the last transform, but the next one comes at 1.0: interpolated
        _tf("map", "base_link", 1.0, 2.0),
        _scan(1.0),
        _scan(1.0),  # duplicate stamp
        _scan(3.0),  # no transform within tolerance
    ]
    out = [p for p in replay.feed(records) if isinstance(p, PosedScan)]
    assert [p.pose[0] for p in out] == pytest.approx([11.0, 12.0])
    assert replay.source == "tf"
    assert replay.fixed_frame == "map"
    assert dict(replay.stats.skipped) == {"duplicate stamp": 1, "no transform map -> laser within --tf-tolerance": 1}


def test_odometry_with_laser_offset_when_there_is_no_tf() -> None:
    replay = Replay(
        fixed_frame=None,
        tf_tolerance_ns=round(0.1 * S),
        laser_offset=(0.5, 0.0, math.pi / 2),
        clock="log",
        start_ns=None,
        end_ns=None,
        initial_pose=None,
    )
    records: list[Record] = [
        Odometry(0, 0, "/odom", "odom", "base_link", 0.0, 0.0, 0.0),
        Odometry(S, S, "/odom", "odom", "base_link", 1.0, 0.0, math.pi / 2),
        _scan(0.5),
        _scan(5.0),
    ]
    out = [p for p in replay.feed(records) if isinstance(p, PosedScan)]
    assert replay.source == "odometry"
    assert replay.fixed_frame == "odom"
    x, y, yaw = out[0].pose
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    assert (x, y, yaw) == pytest.approx((0.5 + 0.5 * c, 0.5 * s, math.pi / 4 + math.pi / 2))
    assert replay.stats.skipped == {"no odometry within --tf-tolerance": 1}


def test_log_pose_wins_over_raw_odometry() -> None:
    replay = Replay(
        fixed_frame=None,
        tf_tolerance_ns=0,
        laser_offset=(0.0, 0.0, 0.0),
        clock="log",
        start_ns=None,
        end_ns=None,
        initial_pose=None,
    )
    records: list[Record] = [
        Odometry(0, 0, "ODOM", "odom", "base_link", 9.0, 9.0, 0.0),
        _scan(0.5, pose=Pose2D(1.0, 2.0, 0.3)),
    ]
    out = [p for p in replay.feed(records) if isinstance(p, PosedScan)]
    assert replay.source == "log"
    assert out[0].pose == (1.0, 2.0, 0.3)


def test_process_with_odometry_only(tmp_path: Path) -> None:
    sc = make_scenario("doors", duration=10.0)
    messages = [m for m in emit(sc) if m.kind in {"scan", "odom"}]
    bag = tmp_path / "odom_only.bag"
    write_log(iter(messages), bag, "ros1", epoch_ns=EPOCH_NS)
    r = process([bag], tmp_path / "o", build_config(laser_offset=(0.2, 0.0, 0.0))).report
    assert r["pose_source"] == "odometry"
    assert r["fixed_frame"] == "odom"
    assert r["scans"]["used"] == 50


def test_regrid_follows_origin_size_and_yaw() -> None:
    geo = GridGeometry(0.1, 0.0, 0.0, 20, 20)
    data = np.zeros((2, 4), np.int8)
    data[0, 0] = 100
    small = Grid(0, 0, "/map", "map", 0.5, 4, 2, Pose2D(0.5, 0.5, 0.0), data)
    out = regrid(small, geo)
    assert (out == 100).sum() == 25  # one 0.5 m cell covers 5 x 5 cells of 0.1 m
    assert out[5, 5] == 100
    assert out[4, 4] == -1  # outside the message
    assert (out >= 0).sum() == 15 * 10  # x 0.5..2.0 (the grid ends there), y 0.5..1.5
    turned = Grid(0, 0, "/map", "map", 0.5, 4, 2, Pose2D(1.5, 0.5, math.pi / 2), data)
    out = regrid(turned, geo)
    # rotated 90 degrees about its origin: the first cell now lies to the left of x = 1.5
    assert out[5, 12] == 100
    assert out[5, 16] == -1
