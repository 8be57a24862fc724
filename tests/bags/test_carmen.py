"""The CARMEN parser on hand-written logs."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from dynmap_cli.bags import detect_format, open_bag
from dynmap_cli.errors import BagError
from dynmap_cli.records import Odometry, Scan

LOG = """\
# CARMEN Laser Message File
PARAM laser_front_laser_fov 100 nohost 0
PARAM robot_frontlaser_offset 0.5 nohost 0
ODOM 1.0 2.0 0.5 0 0 0 10.0 host 10.0
FLASER 5 1.0 2.0 3.0 4.0 81.91 1.0 2.0 0.0 1.1 2.1 0.1 10.5 host 10.5
NEFF 123.4
RLASER 4 1 1 1 1 0.0 0.0 0.0 0 0 0 10.25 host 10.25
ROBOTLASER1 0 -1.5 3.0 0.75 50.0 0.01 0 5 1 2 3 4 5 0 3.0 4.0 0.2 2.9 4.0 0.2 0 0 0 0 0 11.0 host 11.0
ODOM 1.5 2.0 0.5 0 0 0 0 host 0
"""


def _write(tmp_path: Path, text: str, *, gz: bool, name: str = "run") -> Path:
    path = tmp_path / (name + (".log.gz" if gz else ".log"))
    if gz:
        with gzip.open(path, "wt") as f:
            f.write(text)
    else:
        path.write_text(text)
    return path


@pytest.mark.parametrize("gz", [False, True])
def test_carmen_lines(tmp_path: Path, gz: bool) -> None:
    path = _write(tmp_path, LOG, gz=gz)
    assert detect_format(path) == "carmen"
    with open_bag(path) as bag:
        assert {t.name: t.count for t in bag.topics} == {"ODOM": 2, "FLASER": 1, "RLASER": 1, "ROBOTLASER1": 1}
        assert bag.storage == ("gzip text" if gz else "text")
        records = list(bag.records(topics={"FLASER", "RLASER", "ROBOTLASER1", "ODOM"}))
        raised = bag.backend.stamps_raised  # type: ignore[attr-defined]
    assert [type(r).__name__ for r in records] == ["Odometry", "Scan", "Scan", "Scan", "Odometry"]
    odom, front, rear, robot, last = records
    assert isinstance(odom, Odometry)
    assert (odom.x, odom.y, odom.yaw, odom.stamp) == (1.0, 2.0, 0.5, 10_000_000_000)
    assert isinstance(front, Scan)
    assert front.beams == 5
    assert front.angle_min == pytest.approx(-math.radians(50))
    assert front.angle_increment == pytest.approx(math.radians(100) / 4)  # odd count: both end points
    assert front.pose is not None
    assert front.pose.x == pytest.approx(1.0 + 0.5)  # moved forward by the front laser offset
    assert front.range_max == 80.0
    np.testing.assert_allclose(front.ranges, [1, 2, 3, 4, 81.91], rtol=1e-6)
    assert isinstance(rear, Scan)
    assert rear.pose is not None
    assert rear.pose.yaw == pytest.approx(math.pi)
    assert rear.angle_increment == pytest.approx(math.pi / 4)  # even count, 180 degrees default
    assert rear.stamp == 10_500_000_000  # 10.25 is lower than 10.5: raised
    assert isinstance(robot, Scan)
    assert (robot.angle_min, robot.angle_increment, robot.range_max) == (-1.5, 0.75, 50.0)
    assert robot.pose is not None
    assert (robot.pose.x, robot.pose.y) == (3.0, 4.0)
    assert last.stamp == 11_000_000_000
    assert raised == 2


def test_malformed_line_names_file_and_line(tmp_path: Path) -> None:
    path = _write(tmp_path, LOG + "FLASER 10 1 2 3\n", gz=False)
    with open_bag(path) as bag, pytest.raises(BagError, match=r"run\.log: line 10: (truncated|malformed)"):
        list(bag.records(topics={"FLASER"}))


def test_bad_number_names_file_and_line(tmp_path: Path) -> None:
    path = _write(tmp_path, LOG.replace("FLASER 5 1.0", "FLASER 5 x.0"), gz=False)
    with open_bag(path) as bag, pytest.raises(BagError, match=r"line 5: malformed FLASER"):
        list(bag.records(topics={"FLASER"}))


def test_damaged_gzip(tmp_path: Path) -> None:
    path = _write(tmp_path, LOG * 50, gz=True)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with open_bag(path) as bag, pytest.raises(BagError, match=r"run\.log\.gz: cannot read the CARMEN log"):
        list(bag.records(topics={"FLASER"}))


def test_carmen_by_content(tmp_path: Path) -> None:
    path = tmp_path / "noext"
    path.write_text(LOG)
    assert detect_format(path) == "carmen"


def _stamps_of(tmp_path: Path, stamps: list[float]) -> tuple[list[float], int]:
    text = "".join(f"ODOM {0.01 * i} 0 0 0 0 0 {t} host {t}\n" for i, t in enumerate(stamps))
    with open_bag(_write(tmp_path, text, gz=False, name=f"s{len(list(tmp_path.iterdir()))}")) as bag:
        got = [r.stamp / 1e9 for r in bag.records(topics={"ODOM"})]
        return got, bag.backend.stamps_raised  # type: ignore[attr-defined]


def test_a_lone_stamp_far_ahead_takes_the_stamp_before_it(tmp_path: Path) -> None:
    # one line 100000 s ahead, the next back where the log was: that line is the bad one, not all the rest
    got, raised = _stamps_of(tmp_path, [1000.0, 1000.5, 100000.0, 1001.0, 1001.5])
    assert got == [1000.0, 1000.5, 1000.5, 1001.0, 1001.5]
    assert raised == 1
    # a pause in the recording: the log goes on from the new stamp (a line a little behind it is raised)
    got, raised = _stamps_of(tmp_path, [1000.0, 1000.5, 1300.0, 1299.8, 1300.5])
    assert got == [1000.0, 1000.5, 1300.0, 1300.0, 1300.5]
    assert raised == 1
    # logs that write an ODOM line stamped 0 after every laser line: the next line that does not go back decides
    got, raised = _stamps_of(tmp_path, [1000.0, 0.0, 1000.5, 0.0, 100000.0, 0.0, 1001.0, 0.0])
    assert got == [1000.0, 1000.0, 1000.5, 1000.5, 1000.5, 1000.5, 1001.0, 1001.0]
    assert raised == 5  # four zeros and the spike
    # a stamp far ahead as the last line: nothing shows it was one, it is kept
    got, raised = _stamps_of(tmp_path, [1000.0, 1000.5, 100000.0])
    assert got == [1000.0, 1000.5, 100000.0]
    # the first line has no line before it to be a spike against (zero stamps after it are raised to it)
    got, raised = _stamps_of(tmp_path, [1000.0, 0.0, 1002.0, 0.0])
    assert got == [1000.0, 1000.0, 1002.0, 1002.0]
    assert raised == 2
