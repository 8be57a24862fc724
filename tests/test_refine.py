"""``--refine-poses`` through the command line, and the odometry-only note."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.refine import ODOMETRY_NOTE
from dynmap_cli.sim import simulate_to


@pytest.fixture(scope="module")
def noisy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("noisy") / "drive.bag"
    simulate_to("drive", log, duration=40.0, pose_noise="amcl")
    return log


def _run(log: Path, out: Path, *extra: str) -> dict[str, Any]:
    res = CliRunner().invoke(main, ["process", str(log), "-o", str(out), *extra])
    assert res.exit_code == 0, res.output
    report: dict[str, Any] = json.loads((out / "report.json").read_text())
    return report


def test_refine_poses_reports_its_corrections(noisy: Path, tmp_path: Path) -> None:
    plain = _run(noisy, tmp_path / "plain")
    refined = _run(noisy, tmp_path / "refined", "--refine-poses")
    assert "refine_poses" not in plain
    c = refined["refine_poses"]
    assert c["scans_refined"] + sum(c["scans_kept"].values()) == refined["scans"]["used"]
    assert c["scans_refined"] > 0.9 * refined["scans"]["used"]
    tr, rot = c["translation_m"], c["rotation_deg"]
    # the localiser's errors are about 3 cm and 0.5 deg; the search reaches 0.2 m and 3 deg past the prediction
    assert 0.003 < tr["median"] < 0.06
    assert tr["median"] <= tr["p95"] <= tr["max"] < 0.4
    assert 0.0 < rot["p95"] <= rot["max"] < 6.0
    # fewer dynamic cells where the walls are: the wall stays where the map has it
    assert refined["map"]["dynamic_cells"] < plain["map"]["dynamic_cells"]
    # a localiser's poses do not drift: every scan is matched against the map of the whole log
    assert c["matched_against"] == "every scan of the run"
    assert c["prior"] == "input"
    # the people's reports say it too, with the corrections
    md = (tmp_path / "refined" / "report.md").read_text()
    line = next(x for x in md.splitlines() if "poses refined" in x)
    assert "matched against every scan of the run" in line
    assert f"{c['scans_refined']} scans refined" in line
    assert f"{100 * tr['median']:.1f} / {100 * tr['p95']:.1f} / {100 * tr['max']:.1f} cm" in line
    assert "poses refined" in (tmp_path / "refined" / "report.html").read_text()
    assert "poses refined" not in (tmp_path / "plain" / "report.md").read_text()


def test_odometry_only_gets_the_note(noisy: Path, tmp_path: Path) -> None:
    r = _run(noisy, tmp_path / "odom", "--fixed-frame", "odom", "--end", "10")
    assert r["notes"].get(ODOMETRY_NOTE) == r["scans"]["used"]
    html = (tmp_path / "odom" / "report.html").read_text()
    assert "Used, but worth knowing" in html  # the notes are in the HTML report too
    assert "try --refine-poses or --poses FILE" in html
    r = _run(noisy, tmp_path / "odom-refined", "--fixed-frame", "odom", "--end", "10", "--refine-poses")
    assert ODOMETRY_NOTE not in r["notes"]
    # odometry drifts: its scans are matched against the scans before them, the prior follows the last correction
    assert r["refine_poses"]["matched_against"] == "the scans before"
    assert r["refine_poses"]["prior"] == "previous"
    r = _run(noisy, tmp_path / "map", "--end", "10")
    assert ODOMETRY_NOTE not in r["notes"]


def test_refine_poses_refuses_checkpoints(noisy: Path, tmp_path: Path) -> None:
    for extra in (["--checkpoint-every", "10s"], ["--resume"]):
        res = CliRunner().invoke(main, ["process", str(noisy), "-o", str(tmp_path / "o"), "--refine-poses", *extra])
        assert res.exit_code == 2, res.output
        assert res.output.strip().splitlines() == [
            "Error: --refine-poses cannot be combined with --checkpoint-every or --resume "
            "(the matcher's map is not saved in the checkpoint)"
        ]
        assert not (tmp_path / "o").exists()


def test_a_refinement_that_follows_a_drift_says_it_closes_no_loop() -> None:
    from dynmap_cli.core.registration import PoseRefiner
    from dynmap_cli.refine import DRIFT_NOTE_M, pose_report
    from dynmap_cli.replay import Replay

    def notes(corrections: list[float], fixed: bool) -> dict[str, int]:
        replay = Replay(
            fixed_frame="odom",
            tf_tolerance_ns=0,
            laser_offset=(0.0, 0.0, 0.0),
            clock="log",
            start_ns=None,
            end_ns=None,
            initial_pose=None,
        )
        ref = PoseRefiner()
        ref.fixed = fixed
        ref.corrections.translation = corrections
        ref.corrections.rotation = [0.0] * len(corrections)
        report = pose_report(replay, ref)
        assert report["refine_poses"]["matched_against"] == ("every scan of the run" if fixed else "the scans before")
        return replay.stats.notes

    drift = [n for n in notes([0.1, DRIFT_NOTE_M + 0.3], fixed=False) if "closes no loop" in n]
    assert len(drift) == 1
    assert "0.80 m" in drift[0]
    assert "--poses" in drift[0]
    assert not any("closes no loop" in n for n in notes([0.1, 0.3], fixed=False))
    assert not any("closes no loop" in n for n in notes([0.1, 0.9], fixed=True))  # a fixed map follows no drift
