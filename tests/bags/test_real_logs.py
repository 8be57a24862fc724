"""Real recordings in ../shared/data/real."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from dynmap_cli.bags import open_bag
from dynmap_cli.errors import BagError, UnsupportedFormatError
from dynmap_cli.records import Odometry, Scan
from tests.conftest import shared_path

# FLASER and ODOM line counts from the folder's PROVENANCE.txt
CARMEN = {
    "acapulco": (861, 12142, 181),
    "aces": (440, 7814, 180),
    "belgioioso": (395, 4442, 361),
    "csail": (406, 2394, 361),
    "freiburg-079": (4791, 9725, 360),
    "freiburg-101": (292, 4569, 360),
    "freiburg-campus": (2008, 17691, 360),
    "infinite-corridor": (1941, 18191, 180),
    "intel": (910, 14541, 180),
    "orebro": (237, 255, 181),
}


@pytest.mark.parametrize("name", sorted(CARMEN))
def test_carmen_logs_read_with_their_scan_count(name: str) -> None:
    path = shared_path("real", "carmen", f"{name}-corrected.log.gz")
    scans, odoms, beams = CARMEN[name]
    with open_bag(path) as bag:
        assert bag.format == "carmen"
        records = list(bag.records(topics={"FLASER", "ODOM"}))
    kinds = Counter(type(r).__name__ for r in records)
    assert kinds == {"Scan": scans, "Odometry": odoms}
    first = next(r for r in records if isinstance(r, Scan))
    assert first.beams == beams
    assert first.pose is not None
    assert first.angle_min == pytest.approx(-np.pi / 2)
    spacing = np.pi / (beams - 1) if beams % 2 else np.pi / beams
    assert first.angle_increment == pytest.approx(spacing)
    stamps = [r.stamp for r in records]
    assert stamps == sorted(stamps)
    assert any(isinstance(r, Odometry) for r in records)


def test_intel_poses_span_the_known_extent() -> None:
    path = shared_path("real", "carmen", "intel-corrected.log.gz")
    with open_bag(path) as bag:
        poses = [r.pose for r in bag if isinstance(r, Scan) and r.pose is not None]
    xs = [p.x for p in poses]
    ys = [p.y for p in poses]
    # PROVENANCE: pose extent x=(-9.22668, 16.545) y=(-22.1254, 3.89881)
    assert min(xs) == pytest.approx(-9.22668, abs=1e-4)
    assert max(ys) == pytest.approx(3.89881, abs=1e-4)


@pytest.mark.parametrize(
    ("name", "topic", "scans", "beams"),
    [
        ("leg_tracker/demos__demo_stationary_simple_environment.bag", "/scan", 1265, 512),
        ("leg_tracker/training_scans_res=0.33__negative_2.bag", "/left_scan", 435, 768),
        ("leg_tracker/training_scans_res=0.33__positive_1_extracted.bag", "/training_scan", 197, 768),
        ("sick_lms/rms_1xxx_lms_1xx_movement_off.bag", "/sick_lms_1xx/scan", 89, 541),
        ("scan_tools/laser_scan_matcher_demo__ref_fc76e854.bag", "/scan", 360, 681),
    ],
)
def test_real_bags_read(name: str, topic: str, scans: int, beams: int) -> None:
    path = shared_path("real", "bags", *name.split("/"))
    with open_bag(path, scan_topic=topic) as bag:
        got = [r for r in bag if isinstance(r, Scan)]
    assert len(got) == scans
    assert {s.beams for s in got} == {beams}
    assert not any(s.frame.startswith("/") for s in got)


def test_sick_bag_tf_frames_lose_their_leading_slash() -> None:
    path = shared_path("real", "bags", "sick_lms", "rms_1xxx_lms_1xx_movement_off.bag")
    with open_bag(path) as bag:
        tfs = list(bag.records(topics={"/tf"}))
    assert len(tfs) == 17
    assert {(t.parent, t.child) for t in tfs} == {("cloud", "radar")}  # type: ignore[union-attr]


def test_corrupted_index_bag_gives_a_clear_error() -> None:
    path = shared_path("real", "bags", "scan_tools", "laser_scan_matcher_demo.bag")
    with pytest.raises(BagError, match=r"laser_scan_matcher_demo\.bag: cannot open the bag: .*index"), open_bag(path):
        pass


def test_v12_bag_is_refused_naming_the_version() -> None:
    path = shared_path("real", "bags", "scan_tools", "laser_scan_sparsifier_demo.bag")
    with (
        pytest.raises(UnsupportedFormatError, match=r"sparsifier_demo\.bag: ROS bag format version 1\.2"),
        open_bag(path),
    ):
        pass
