"""Other projects' own reader test files (../shared/data/readers).

Every file is either read with the message count its own metadata or
expectation file states, or refused with a clear :class:`DynmapError`:
never a traceback.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from dynmap_cli.bags import open_bag
from dynmap_cli.errors import DynmapError
from tests.conftest import DATA, or_absent, shared_files, shared_path

ROS2 = DATA / "readers" / "rosbag2-test-resources"


def _count(path: Path | list[Path]) -> int:
    with open_bag(path) as bag:
        n = sum(1 for _ in bag.raw())
        list(bag.records(topics={t.name for t in bag.topics if t.kind is not None}))
        return n


def _metadata_count(folder: Path) -> int:
    meta = yaml.safe_load((folder / "metadata.yaml").read_text())
    return int(meta["rosbag2_bagfile_information"]["message_count"])


ROS2_FOLDERS = sorted({p.parent for p in shared_files("readers", pattern="metadata.yaml")})


@pytest.mark.parametrize(
    "folder", or_absent(ROS2_FOLDERS, "readers"), ids=lambda p: str(p.relative_to(DATA / "readers"))
)
def test_ros2_bag_folders_read_with_their_metadata_count(folder: Path) -> None:
    assert _count(folder) == _metadata_count(folder)


BARE_ROS2 = [
    p
    for p in shared_files("readers", "rosbag2-test-resources")
    if p.suffix in {".db3", ".mcap"} and not (p.parent / "metadata.yaml").exists()
]


@pytest.mark.parametrize("path", or_absent(BARE_ROS2, "readers", "rosbag2-test-resources"), ids=lambda p: p.name)
def test_bare_ros2_storage_files_read_with_their_own_index_count(path: Path) -> None:
    with open_bag(path) as bag:
        indexed = sum(t.count or 0 for t in bag.topics)
    assert indexed > 0
    assert _count(path) == indexed


# rosbag.js' own fixture expectations (its tests and PROVENANCE.txt)
ROSBAGJS = {
    "example-bz2.bag": 8647,
    "example-lz4.bag": 8647,
    "example-unsorted-chunks.bag": 3,
    "no-messages.bag": 0,
}
ROSBAGJS_REFUSED = {"empty-file.bag": "empty", "asci-file.txt": "not a log", "example.bag": "damaged"}
# rosbag.js reads example.bag's 8647 messages; its index is damaged for rosbags, so dynmap refuses it
# without --salvage (above) and recovers all but the 4 messages of the damaged stretch with it.
ROSBAGJS_SALVAGED = {"example.bag": 8643}


@pytest.mark.parametrize("name", sorted(ROSBAGJS))
def test_rosbagjs_fixtures_read(name: str) -> None:
    assert _count(shared_path("readers", "rosbagjs-fixtures", name)) == ROSBAGJS[name]


@pytest.mark.parametrize("name", sorted(ROSBAGJS_REFUSED))
def test_rosbagjs_fixtures_refused(name: str) -> None:
    path = shared_path("readers", "rosbagjs-fixtures", name)
    with pytest.raises(DynmapError) as info:
        _count(path)
    assert ROSBAGJS_REFUSED[name] in str(info.value)
    assert name in str(info.value)


@pytest.mark.parametrize("name", sorted(ROSBAGJS_SALVAGED))
def test_rosbagjs_fixtures_salvaged(name: str) -> None:
    path = shared_path("readers", "rosbagjs-fixtures", name)
    with open_bag(path, salvage=True) as bag:
        assert sum(1 for _ in bag.raw()) == ROSBAGJS_SALVAGED[name]


MCAP_FILES = shared_files("readers", "mcap-conformance", pattern="*.mcap")


@pytest.mark.parametrize("path", or_absent(MCAP_FILES, "readers", "mcap-conformance"), ids=lambda p: p.name)
def test_mcap_conformance(path: Path) -> None:
    expected = json.loads(path.with_suffix(".json").read_text())
    n_expected = sum(1 for r in expected["records"] if r["type"] == "Message")
    try:
        n = _count(path)
    except DynmapError as err:
        assert path.name in str(err)
        pytest.fail(f"refused: {err}")
    assert n == n_expected


def test_peer_suites_are_present() -> None:
    shared_path("readers")
    assert len(ROS2_FOLDERS) >= 20
    assert len(MCAP_FILES) == 208
    assert len(BARE_ROS2) >= 10
