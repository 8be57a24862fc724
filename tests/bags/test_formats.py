"""The reader on every format it writes, with fixtures made in tmp_path."""

from __future__ import annotations

import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from dynmap_cli.bags import detect_format, open_bag
from dynmap_cli.errors import BagError, TopicError, UnsupportedFormatError
from dynmap_cli.records import Grid, Odometry, Scan, Transform
from dynmap_cli.sim import EPOCH_NS, emit, make_scenario
from dynmap_cli.sim.writers import write_log

DURATION = 10.0  # s of the doors scenario: 50 scans, 50 odometry, 100 TF messages


def _write(tmp_path: Path, fmt: str, compression: str | None = None, *, epoch: int = EPOCH_NS) -> Path:
    name = {"ros1": "log.bag", "mcap": "log.mcap"}.get(fmt, "log")
    path = tmp_path / name
    sc = make_scenario("doors", duration=DURATION)
    write_log(emit(sc), path, fmt, epoch_ns=epoch, compression=compression)
    return path


FORMATS = [
    ("ros1", None, "ros1", "bag"),
    ("ros1", "bz2", "ros1", "bag"),
    ("ros1", "lz4", "ros1", "bag"),
    ("ros2-mcap", None, "ros2", "mcap"),
    ("ros2-mcap", "zstd", "ros2", "mcap"),
    ("ros2-sqlite3", None, "ros2", "sqlite3"),
    ("mcap", None, "ros2", "mcap"),
    ("mcap", "zstd", "ros2", "mcap"),
]


@pytest.mark.parametrize(("fmt", "compression", "family", "storage"), FORMATS)
def test_every_format_yields_the_same_records(
    tmp_path: Path, fmt: str, compression: str | None, family: str, storage: str
) -> None:
    path = _write(tmp_path, fmt, compression)
    with open_bag(path) as bag:
        assert bag.format == family
        assert bag.storage == storage
        counts = {t.name: t.count for t in bag.topics}
        assert counts == {"/scan": 50, "/odom": 50, "/tf": 100, "/tf_static": 1}
        records = list(bag)
    kinds = Counter(type(r).__name__ for r in records)
    assert kinds == {"Scan": 50, "Odometry": 50, "Transform": 201}
    stamps = [r.stamp for r in records]
    assert stamps == sorted(stamps)
    assert stamps[0] == EPOCH_NS
    scans = [r for r in records if isinstance(r, Scan)]
    assert all(s.frame == "laser" and s.beams == 181 and s.ranges.dtype == np.float32 for s in scans)
    assert scans[0].header_stamp == scans[0].stamp
    assert scans[0].angle_min == pytest.approx(-np.radians(135), abs=1e-6)
    static = [r for r in records if isinstance(r, Transform) and r.static]
    assert [(t.parent, t.child) for t in static] == [("base_link", "laser")]
    assert static[0].x == pytest.approx(0.2)
    odom = next(r for r in records if isinstance(r, Odometry))
    assert (odom.frame, odom.child) == ("odom", "base_link")


def test_formats_agree_on_the_ranges(tmp_path: Path) -> None:
    firsts = []
    for fmt, comp, _family, _storage in FORMATS:
        folder = tmp_path / f"{fmt}-{comp}"
        folder.mkdir()
        with open_bag(_write(folder, fmt, comp)) as bag:
            firsts.append(next(r for r in bag if isinstance(r, Scan)).ranges)
    for other in firsts[1:]:
        np.testing.assert_array_equal(firsts[0], other)


@pytest.mark.parametrize(("fmt", "suffix"), [("ros2-sqlite3", ".db3"), ("ros2-mcap", ".mcap")])
def test_bare_storage_file_without_metadata(tmp_path: Path, fmt: str, suffix: str) -> None:
    folder = _write(tmp_path, fmt)
    bare = tmp_path / f"bare{suffix}"
    shutil.copy(next(folder.glob(f"*{suffix}")), bare)
    with open_bag(bare) as bag:
        assert bag.format == "ros2"
        assert sum(isinstance(r, Scan) for r in bag) == 50


def test_several_ros1_bags_are_merged_in_time_order(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = _write(tmp_path / "a", "ros1")
    b = _write(tmp_path / "b", "ros1", epoch=EPOCH_NS + 5 * 10**9)  # overlaps a by 5 s
    with open_bag([a, b]) as bag:
        assert {t.name: t.count for t in bag.topics}["/scan"] == 100
        stamps = [r.stamp for r in bag]
    assert len(stamps) == 2 * 301
    assert stamps == sorted(stamps)


def test_only_ros1_bags_can_be_read_together(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    a = _write(tmp_path / "a", "ros1")
    b = _write(tmp_path, "mcap")
    with pytest.raises(BagError, match="only ROS 1"), open_bag([a, b]):
        pass


def _ros1_mcap(path: Path, *, schema_name: str, scan_payload_cut: int | None = None) -> None:
    """A ros1-profile MCAP with scans, a /tf using leading slashes, and a String topic."""
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    t = store.types
    with path.open("wb") as f:
        w = McapWriter(f)
        w.start(profile="ros1", library="test")
        ids = {}
        for topic, typ, name in [
            ("/scan", "sensor_msgs/msg/LaserScan", schema_name),
            ("/tf", "tf2_msgs/msg/TFMessage", "tf2_msgs/TFMessage"),
            ("/chatter", "std_msgs/msg/String", "std_msgs/String"),
        ]:
            text, _md5 = store.generate_msgdef(typ)
            sid = w.register_schema(name=name, encoding="ros1msg", data=text.encode())
            ids[topic] = (w.register_channel(topic=topic, message_encoding="ros1", schema_id=sid), typ)
        for i in range(20):
            stamp = 10**18 + i * 10**8
            time = t["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
            hdr = t["std_msgs/msg/Header"](seq=i, stamp=time, frame_id="/laser")
            scan = t["sensor_msgs/msg/LaserScan"](
                header=hdr,
                angle_min=-1.0,
                angle_max=1.0,
                angle_increment=0.5,
                time_increment=0.0,
                scan_time=0.1,
                range_min=0.1,
                range_max=5.0,
                ranges=np.array([1, 2, 3, 4, 5], np.float32) * (i + 1) / 20,
                intensities=np.zeros(0, np.float32),
            )
            data = store.serialize_ros1(scan, "sensor_msgs/msg/LaserScan")
            if scan_payload_cut is not None and i == 10:
                data = data[:scan_payload_cut]
            w.add_message(ids["/scan"][0], log_time=stamp, publish_time=stamp, data=bytes(data), sequence=i)
            tf = t["tf2_msgs/msg/TFMessage"](
                transforms=[
                    t["geometry_msgs/msg/TransformStamped"](
                        header=t["std_msgs/msg/Header"](seq=i, stamp=time, frame_id="/map"),
                        child_frame_id="/laser",
                        transform=t["geometry_msgs/msg/Transform"](
                            translation=t["geometry_msgs/msg/Vector3"](x=float(i), y=0.0, z=0.0),
                            rotation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=2.0),  # not unit
                        ),
                    )
                ]
            )
            w.add_message(
                ids["/tf"][0],
                log_time=stamp + 1,
                publish_time=stamp,
                data=bytes(store.serialize_ros1(tf, "tf2_msgs/msg/TFMessage")),
                sequence=i,
            )
            s = t["std_msgs/msg/String"](data="hello")
            w.add_message(
                ids["/chatter"][0],
                log_time=stamp + 2,
                publish_time=stamp,
                data=bytes(store.serialize_ros1(s, "std_msgs/msg/String")),
                sequence=i,
            )
        w.finish()  # type: ignore[no-untyped-call]


@pytest.mark.parametrize("schema_name", ["sensor_msgs/LaserScan", "sensor_msgs/msg/LaserScan"])
def test_ros1_profile_mcap(tmp_path: Path, schema_name: str) -> None:
    path = tmp_path / "ros1.mcap"
    _ros1_mcap(path, schema_name=schema_name)
    assert detect_format(path) == "mcap"
    with open_bag(path) as bag:
        assert bag.storage == "mcap (ros1 profile)"
        assert {t.name: (t.msgtype, t.kind) for t in bag.topics} == {
            "/scan": ("sensor_msgs/msg/LaserScan", "scan"),
            "/tf": ("tf2_msgs/msg/TFMessage", "tf"),
            "/chatter": ("std_msgs/msg/String", None),
        }
        records = list(bag)
        assert sum(1 for _ in bag.raw()) == 60
    scans = [r for r in records if isinstance(r, Scan)]
    tfs = [r for r in records if isinstance(r, Transform)]
    assert len(scans) == 20
    assert len(tfs) == 20
    assert scans[0].frame == "laser"
    np.testing.assert_allclose(scans[19].ranges, [1, 2, 3, 4, 5])
    assert (tfs[3].parent, tfs[3].child, tfs[3].x, tfs[3].yaw) == ("map", "laser", 3.0, 0.0)


def test_damaged_message_is_a_dynmap_error_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    _ros1_mcap(path, schema_name="sensor_msgs/LaserScan", scan_payload_cut=30)
    with open_bag(path) as bag:
        it = iter(bag)
        with pytest.raises(BagError, match=r"cut\.mcap.*/scan.*cannot decode"):
            for _ in it:
                pass


def test_two_scan_topics_need_a_choice(tmp_path: Path) -> None:
    store = get_typestore(Stores.ROS2_HUMBLE)
    from rosbags.rosbag2 import Writer

    path = tmp_path / "two"
    t = store.types
    with Writer(path, version=9) as w:
        conns = [w.add_connection(n, "sensor_msgs/msg/LaserScan", typestore=store) for n in ("/front", "/rear")]
        for i, c in enumerate(conns):
            hdr = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=1, nanosec=i), frame_id="f")
            msg = t["sensor_msgs/msg/LaserScan"](
                header=hdr,
                angle_min=0.0,
                angle_max=0.0,
                angle_increment=0.1,
                time_increment=0.0,
                scan_time=0.0,
                range_min=0.0,
                range_max=1.0,
                ranges=np.ones(1, np.float32),
                intensities=np.zeros(0, np.float32),
            )
            w.write(c, 10**9 + i, store.serialize_cdr(msg, "sensor_msgs/msg/LaserScan"))
    with open_bag(path) as bag, pytest.raises(TopicError, match=r"/front, /rear.*--scan-topic"):
        list(bag)
    with open_bag(path, scan_topic="/rear") as bag:
        assert [r.topic for r in bag] == ["/rear"]
    with open_bag(path, scan_topic="rear") as bag:
        assert [r.topic for r in bag] == ["/rear"]
    with open_bag(path, scan_topic="/nope") as bag, pytest.raises(TopicError, match=r"no topic '/nope'.*/front"):
        list(bag)


@pytest.mark.parametrize(
    ("content", "error", "match"),
    [
        (b"", BagError, "empty"),
        (b"hello world, not a bag\n", UnsupportedFormatError, "not a log dynmap reads"),
        (b"#ROSRECORD V1.2\n\x00\x00", UnsupportedFormatError, "version 1.2"),
        (b"#ROSBAG V2.0\n\x01\x02\x03", BagError, "cannot open"),
        (b"\x89MCAP0\r\n\x00\x00", BagError, "MCAP"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path: Path, content: bytes, error: type[Exception], match: str) -> None:
    path = tmp_path / "bad.bag"
    path.write_bytes(content)
    with pytest.raises(error, match=match) as info, open_bag(path) as bag:
        list(bag.raw())
    assert "bad.bag" in str(info.value)


def test_missing_path(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="no such file"), open_bag(tmp_path / "nope.bag"):
        pass


def test_truncated_bag_is_refused_or_read_never_a_traceback(tmp_path: Path) -> None:
    path = _write(tmp_path, "ros1")
    data = path.read_bytes()
    for frac in (0.1, 0.5, 0.9):
        cut = tmp_path / f"cut{frac}.bag"
        cut.write_bytes(data[: int(len(data) * frac)])
        with pytest.raises(BagError, match=cut.name), open_bag(cut) as bag:
            list(bag)


def test_occupancy_grid_records(tmp_path: Path) -> None:
    path = tmp_path / "map.bag"
    sc = make_scenario("box-removed", duration=6.0)
    write_log(emit(sc), path, "ros1", epoch_ns=EPOCH_NS)
    with open_bag(path, map_topic="/slam_map") as bag:
        grids = [r for r in bag if isinstance(r, Grid)]
    assert len(grids) == 3
    g = grids[-1]
    assert g.data.shape == (g.height, g.width)
    assert g.data.dtype == np.int8
    assert set(np.unique(g.data)) <= set(range(-1, 101))
    assert (g.data == -1).any()
    assert (g.data >= 50).any()
