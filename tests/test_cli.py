"""The command line through click's CliRunner: exit codes, messages, JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from dynmap_cli import __version__
from dynmap_cli.cli import main
from tests.conftest import SAMPLES, shared_path


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_version_and_help() -> None:
    code, out, _ = run("--version")
    assert code == 0
    assert __version__ in out
    code, out, _ = run("--help")
    assert code == 0
    assert "info" in out
    assert "--debug" in out


def test_usage_error_exits_2() -> None:
    code, _, err = run("info")
    assert code == 2
    assert "Missing argument" in err
    code, _, err = run("nosuchcommand")
    assert code == 2


@pytest.mark.parametrize("sample", ["doors.mcap", "box_removed.bag", "box_placed", "walking"])
def test_info_on_samples(sample: str) -> None:
    code, out, err = run("info", str(SAMPLES / sample))
    assert code == 0, err
    assert "/scan" in out
    assert "scan poses:   tf" in out
    assert "map -> odom" in out


def test_info_json_is_one_object() -> None:
    code, out, _ = run("info", str(SAMPLES / "doors.mcap"), "--json")
    assert code == 0
    data = json.loads(out)
    assert data["format"] == "ros2"
    assert data["storage"] == "mcap"
    assert data["duration"] == pytest.approx(179.9)
    topics = {t["name"]: t for t in data["topics"]}
    assert topics["/scan"]["count"] == 900
    assert topics["/scan"]["rate_hz"] == pytest.approx(5.0)
    assert topics["/tf"]["rate_hz"] == pytest.approx(10.0)
    assert data["use"] == {
        "scan_topic": "/scan",
        "odom_topic": "/odom",
        "tf_topics": ["/tf", "/tf_static"],
        "map_topic": None,
        "fixed_frame": "map",
        "pose_source": "tf",
    }
    edges = {(e["parent"], e["child"]): e for e in data["tf_tree"]}
    assert edges["base_link", "laser"]["static"] is True
    assert edges["map", "odom"]["static"] is False
    assert data["scans"][0]["beams"] == 541  # the samples' 0.5 degree laser (sim: SAMPLE_BEAMS)
    assert data["warnings"] == []


def test_info_missing_file_is_one_line_error(tmp_path: Path) -> None:
    code, out, err = run("info", str(tmp_path / "nope.bag"))
    assert code == 2
    assert out == ""
    assert err.startswith("Error: ")
    assert err.count("\n") == 1
    assert "nope.bag" in err


def test_info_warns_without_pose_source() -> None:
    path = shared_path("real", "bags", "leg_tracker", "demos__demo_stationary_simple_environment.bag")
    code, out, _ = run("info", str(path), "--json")
    assert code == 0
    data = json.loads(out)
    assert data["use"]["pose_source"] is None
    assert any("no pose source" in w for w in data["warnings"])


def test_info_lists_ambiguous_scan_topics() -> None:
    path = shared_path("real", "bags", "leg_tracker", "training_scans_res=0.33__negative_2.bag")
    code, out, _ = run("info", str(path))
    assert code == 0
    assert "several scan topics: /left_scan, /rear_scan, /right_scan; choose one with --scan-topic" in out
    code, out, _ = run("info", str(path), "--scan-topic", "/rear_scan", "--json")
    assert json.loads(out)["use"]["scan_topic"] == "/rear_scan"


def test_info_bad_topic_choice_is_an_error() -> None:
    code, out, err = run("info", str(SAMPLES / "doors.mcap"), "--odom-topic", "/nope", "--json")
    assert code == 2
    assert out == ""
    assert "no topic '/nope' (--odom-topic); odom topics in the log: /odom" in err
    code, _, err = run("info", str(SAMPLES / "doors.mcap"), "--scan-topic", "/odom")
    assert code == 2
    assert "is a nav_msgs/msg/Odometry, not a scan topic" in err


def test_info_on_carmen() -> None:
    path = shared_path("real", "carmen", "intel-corrected.log.gz")
    code, out, _ = run("info", str(path), "--json")
    assert code == 0
    data = json.loads(out)
    assert data["format"] == "carmen"
    assert data["use"]["pose_source"] == "log"
    assert {t["name"]: t["count"] for t in data["topics"]} == {"FLASER": 910, "ODOM": 14541}


def test_debug_shows_traceback(tmp_path: Path) -> None:
    result = CliRunner().invoke(main, ["--debug", "info", str(tmp_path / "nope.bag")])
    assert result.exit_code == 1
    assert result.exception is not None


def test_simulate_writes_log_and_truth(tmp_path: Path) -> None:
    out = tmp_path / "d.bag"
    code, _stdout, err = run("simulate", "doors", "-o", str(out), "--duration", "5")
    assert code == 0, err
    assert out.exists()
    truth = json.loads((tmp_path / "d.bag.truth.json").read_text())
    assert truth["scans"] == 25
    code, _, err = run("simulate", "doors", "-o", str(out), "--duration", "5")
    assert code == 2
    assert "already exists" in err


def test_export_cli_errors(tmp_path: Path) -> None:
    code, _, err = run("export", str(tmp_path / "nope.yaml"), "-o", str(tmp_path / "o"))
    assert code == 2
    assert err.startswith("Error: ")
    assert "nope.yaml" in err
    code, _, err = run("export", str(tmp_path / "nope.yaml"), "-o", str(tmp_path / "o"), "--grey-mode", "odd")
    assert code == 2
    assert "Invalid value for '--grey-mode'" in err


def test_process_cli_errors(tmp_path: Path) -> None:
    code, _, err = run("process", str(tmp_path / "nope.bag"), "-o", str(tmp_path / "o"))
    assert code == 2
    assert "nope.bag: no such file" in err
    code, _, err = run("process", str(SAMPLES / "doors.mcap"), "-o", str(tmp_path / "o"), "--map-weight", "2")
    assert code == 2
    assert "--map-weight" in err
    assert not (tmp_path / "o").exists()
