"""``dynmap batch``: discovery, names, failures, resume, merge, and a real Dask cluster on loopback."""

from __future__ import annotations

import gzip
import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.commands.batch import discover, plan, run_batch, safe_name
from dynmap_cli.commands.merge import merge_maps
from dynmap_cli.config import build_config
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mapfile import load_map
from tests.conftest import SAMPLES

CARMEN = """# a tiny CARMEN log
PARAM robot_front_laser_max 50.0
ODOM 0.0 0.0 0.0 0 0 0 1.0 host 1.0
FLASER 5 1.0 1.0 1.0 1.0 1.0 0.0 0.0 0.0 0.0 0.0 0.0 0 0 0 1.0 host 1.0
"""


@pytest.fixture
def logs(tmp_path: Path, sessions: dict[str, Path]) -> Path:
    """A folder of logs: two ROS 1 bags (one in a sub-folder), a ROS 2 bag folder, a CARMEN log,
    a broken bag and files that are not logs."""
    root = tmp_path / "logs"
    (root / "day 2").mkdir(parents=True)
    shutil.copy(sessions["a"], root / "a.bag")
    shutil.copy(sessions["b"], root / "day 2" / "b.bag")
    shutil.copytree(SAMPLES / "walking", root / "day 2" / "walking")
    with gzip.open(root / "tiny.log.gz", "wt") as f:
        f.write(CARMEN)
    (root / "broken.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 64)
    (root / "notes.txt").write_text("not a log\n")
    (root / "a.bag.truth.json").write_text("{}")
    return root


def test_discover_finds_every_kind_of_log(logs: Path) -> None:
    found = [p.relative_to(logs).as_posix() for p in discover([str(logs)])]
    assert found == ["a.bag", "broken.bag", "tiny.log.gz", "day 2/b.bag", "day 2/walking"]
    assert discover([str(logs / "*.bag")]) == [logs / "a.bag", logs / "broken.bag"]
    assert discover([str(logs / "a.bag"), str(logs)])[0] == logs / "a.bag"  # each log once
    with pytest.raises(DynmapError, match="no such file"):
        discover([str(logs / "missing.bag")])
    with pytest.raises(DynmapError, match="no file matches"):
        discover([str(logs / "*.db3")])


def test_names_are_safe_and_unique(tmp_path: Path) -> None:
    assert safe_name(Path("/x/../evil name;rm -rf.bag")) == "evil_name_rm_-rf"
    assert safe_name(Path("..bag")) == "log"
    assert safe_name(Path("run.log.gz")) == "run"
    jobs = plan(
        [Path("a/run.bag"), Path("b/run.bag"), Path("c/RUN.mcap"), Path("fleet.bag")], tmp_path, reserved=["fleet"]
    )
    names = [j.name for j in jobs]
    assert names[0] == "run"
    assert re.fullmatch(r"run-[0-9a-f]{8}", names[1])
    assert re.fullmatch(r"RUN-[0-9a-f]{8}", names[2])
    assert re.fullmatch(r"fleet-[0-9a-f]{8}", names[3])
    assert len({n.lower() for n in names}) == 4
    assert all(Path(j.out).parent == tmp_path for j in jobs)
    # a name taken by another log gets the hash of the log's own path: the same whatever else is there
    assert plan([Path("z/run.bag"), Path("b/run.bag")], tmp_path)[1].name == names[1]


def test_batch_processes_reports_failures_and_resumes(logs: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["batch", str(logs), "-o", str(out), "--jobs", "2"])
    assert res.exit_code == 2, res.output  # the broken bag failed
    data = json.loads((out / "batch.json").read_text())
    status = {e["name"]: e["status"] for e in data["logs"]}
    assert status == {"a": "ok", "broken": "failed", "tiny": "ok", "b": "ok", "walking": "ok"}
    broken = next(e for e in data["logs"] if e["name"] == "broken")
    assert "broken.bag" in broken["error"]
    assert not (out / "broken").exists()  # nothing half-written
    walking = next(e for e in data["logs"] if e["name"] == "walking")
    assert walking["scans"] == 1200
    assert walking["dynamic_areas"] > 0
    assert "walking  ok" in res.stdout.replace("  ", "  ")
    before = (out / "a" / "map.yaml").stat().st_mtime_ns
    again = run_batch([str(logs)], out, build_config(), jobs=1)
    assert {e.name: e.status for e in again.entries}["a"] == "skipped"
    assert (out / "a" / "map.yaml").stat().st_mtime_ns == before
    assert again.failed == 1
    redo = run_batch([str(logs / "a.bag")], out, build_config(), jobs=1, overwrite=True)
    assert redo.entries[0].status == "ok"
    assert (out / "a" / "map.yaml").stat().st_mtime_ns != before


def test_batch_merge_equals_merging_the_results(sessions: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = run_batch([str(sessions["a"]), str(sessions["b"])], out, build_config(), jobs=2, merge="fleet")
    assert res.merged == str(out / "fleet")
    merge_maps([out / "a" / "map.yaml", out / "b" / "map.yaml"], tmp_path / "by-hand")
    x, y = load_map(out / "fleet" / "map.yaml"), load_map(tmp_path / "by-hand" / "map.yaml")
    assert x.state is not None
    assert y.state is not None
    for k in ("visits", "hits", "n_entry", "n_exit"):
        assert np.array_equal(x.state.layers[k], y.state.layers[k])
    assert json.loads((out / "batch.json").read_text())["merged"] == str(out / "fleet")


@pytest.mark.parametrize("budget", [0, 1, 1 << 30])
def test_maps_read_ahead_or_not_merge_the_same(
    sessions: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, budget: int
) -> None:
    from dynmap_cli.commands import batch

    monkeypatch.setattr(batch, "PRELOAD_BYTES", budget)  # none, none that fits, all read while the workers run
    out = tmp_path / "out"
    run_batch([str(sessions[k]) for k in "abc"], out, build_config(), jobs=2, merge="fleet")
    merge_maps([out / k / "map.yaml" for k in "abc"], tmp_path / "by-hand")
    with np.load(out / "fleet" / "map.stats.npz") as x, np.load(tmp_path / "by-hand" / "map.stats.npz") as y:
        assert sorted(x.files) == sorted(y.files)
        for k in x.files:
            if k != "timing":
                np.testing.assert_array_equal(x[k], y[k], err_msg=k)  # bit for bit, NaN included


def test_linked_folders_are_searched_once_and_a_linked_bag_folder_is_a_log(tmp_path: Path) -> None:
    root = tmp_path / "logs"
    (root / "sub").mkdir(parents=True)
    (root / "walking").symlink_to(SAMPLES / "walking", target_is_directory=True)  # a ROS 2 bag folder
    (root / "sub" / "up").symlink_to(root, target_is_directory=True)  # a loop
    shutil.copy(SAMPLES / "doors.mcap", root / "sub" / "doors.mcap")
    found = discover([str(root)])
    assert sorted(p.name for p in found) == ["doors.mcap", "walking"]


def test_no_figures_leaves_out_the_figures_of_the_merged_map_too(sessions: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    run_batch([str(sessions["a"]), str(sessions["b"])], out, build_config(), jobs=1, merge="fleet", figures=False)
    assert (out / "fleet" / "map.yaml").is_file()
    assert not (out / "fleet" / "figures").exists()
    assert json.loads((out / "fleet" / "report.json").read_text())["figures"] == {}
    res = CliRunner().invoke(main, ["-q", "report", str(out / "fleet" / "map.yaml")])
    assert res.exit_code == 0, res.output
    assert (out / "fleet" / "figures" / "map_areas.png").is_file()


def test_batch_refuses_a_bad_merge_name(sessions: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(DynmapError, match="plain folder name"):
        run_batch([str(sessions["a"])], tmp_path / "o", build_config(), merge="../up")


@pytest.mark.slow
def test_batch_on_a_dask_cluster(sessions: dict[str, Path], tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed", reason="the dask extra (distributed) is not installed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        res = CliRunner().invoke(
            main,
            [
                "batch",
                str(sessions["a"]),
                str(sessions["b"]),
                str(sessions["c"]),
                "-o",
                str(tmp_path / "dask"),
                "--scheduler",
                cluster.scheduler_address,
                "--merge",
                "fleet",
            ],
        )
    assert res.exit_code == 0, res.output
    data = json.loads((tmp_path / "dask" / "batch.json").read_text())
    assert [e["status"] for e in data["logs"]] == ["ok", "ok", "ok"]
    merge_maps([tmp_path / "dask" / k / "map.yaml" for k in "abc"], tmp_path / "local")
    x, y = load_map(tmp_path / "dask" / "fleet" / "map.yaml"), load_map(tmp_path / "local" / "map.yaml")
    assert x.state is not None
    assert y.state is not None
    for k in ("visits", "hits", "n_entry", "n_exit"):
        assert np.array_equal(x.state.layers[k], y.state.layers[k])  # the tree reduction adds the same


def test_an_unreachable_scheduler_is_one_clear_error(sessions: dict[str, Path], tmp_path: Path) -> None:
    pytest.importorskip("distributed", reason="the dask extra (distributed) is not installed")
    with pytest.raises(DynmapError, match=r"tcp://127.0.0.1:9: cannot reach the Dask scheduler within 2 s"):
        run_batch(
            [str(sessions["a"])], tmp_path / "o", build_config(), scheduler="tcp://127.0.0.1:9", scheduler_timeout=2
        )


def test_the_pool_keeps_its_workers_and_no_figures_leaves_them_to_report(
    sessions: dict[str, Path], tmp_path: Path
) -> None:
    """Two workers serve four logs (a worker takes the next log, it is not started again); with
    figures=False no log has figures, and ``dynmap report`` draws them from the folder afterwards."""
    import os

    logs = tmp_path / "logs"
    logs.mkdir()
    for i in range(4):
        shutil.copy(sessions["abc"[i % 3]], logs / f"log{i}.bag")
    out = tmp_path / "out"
    seen: list[int] = []
    res = run_batch([str(logs)], out, build_config(), jobs=2, figures=False, on_entry=lambda e: seen.append(e.pid))
    assert res.failed == 0
    pids = [e.pid for e in res.entries]
    assert sorted(pids) == sorted(seen)
    assert os.getpid() not in pids
    assert len(set(pids)) <= 2 < len(pids)  # some worker processed more than one log
    entry = json.loads((out / "batch.json").read_text())["logs"][0]
    assert "pid" not in entry
    for i in range(4):
        folder = out / f"log{i}"
        assert not (folder / "figures").exists()
        report = json.loads((folder / "report.json").read_text())
        assert report["figures"] == {}
        assert "figures/" not in report["outputs"]
        assert "## Figures" not in (folder / "report.md").read_text()
    result = CliRunner().invoke(main, ["-q", "report", str(out / "log0" / "map.yaml")])
    assert result.exit_code == 0, result.output
    assert (out / "log0" / "figures" / "map_areas.png").is_file()
    assert json.loads((out / "log0" / "report.json").read_text())["figures"]
