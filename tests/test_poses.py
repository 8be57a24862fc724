"""``--poses FILE``: the TUM reader, interpolation at scan stamps, scans outside, errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.poses import MAX_POSE_ROWS, OUTSIDE, PosesError, read_tum, write_tum, yaw_of
from dynmap_cli.sim import EPOCH_NS, make_scenario, simulate_to
from tests.test_one_line_errors import one_line_error

S = 1_000_000_000


def _write(path: Path, rows: list[str]) -> Path:
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


def test_reads_tum_as_evo_writes_it(tmp_path: Path) -> None:
    # evo: np.savetxt(..., delimiter=" "), 18-digit exponent notation, a comment line
    q = (0.0, 0.0, math.sin(0.3), math.cos(0.3))  # yaw 0.6
    rows = [
        "# timestamp tx ty tz qx qy qz qw",
        f"{1.0:.18e} {1.5:.18e} {-2.0:.18e} {0.7:.18e} {q[0]:.18e} {q[1]:.18e} {q[2]:.18e} {q[3]:.18e}",
        "",
        "2.5\t3.5 -2.0 0.7 0 0 0 1",
    ]
    traj = read_tum(_write(tmp_path / "t.txt", rows))
    assert traj.stamps == [S, round(2.5 * S)]
    assert traj.poses[0] == pytest.approx((1.5, -2.0, 0.6))
    assert traj.poses[1] == pytest.approx((3.5, -2.0, 0.0))


def test_yaw_from_a_tilted_quaternion() -> None:
    # roll 0.2 then yaw 1.0 (ZYX): the yaw is read, the tilt ignored
    cr, sr, cy, sy = math.cos(0.1), math.sin(0.1), math.cos(0.5), math.sin(0.5)
    qw, qx, qy, qz = cy * cr, cy * sr, sy * sr, sy * cr
    assert yaw_of(qx, qy, qz, qw) == pytest.approx(1.0)


def test_interpolation_linear_and_short_way_round(tmp_path: Path) -> None:
    stamps = [10 * S, 11 * S, 12 * S]
    poses = [(0.0, 0.0, math.pi - 0.1), (2.0, 4.0, -math.pi + 0.1), (2.0, 4.0, 0.0)]
    path = tmp_path / "t.tum"
    write_tum(path, stamps, poses)
    traj = read_tum(path)
    x, y, yaw = traj.at(round(10.25 * S), 0) or (math.nan,) * 3
    assert (x, y) == pytest.approx((0.5, 1.0), abs=1e-6)
    assert math.cos(yaw - (math.pi - 0.05)) == pytest.approx(1.0)  # across +-pi, not the long way
    assert traj.at(11 * S, 0) == pytest.approx((2.0, 4.0, -math.pi + 0.1), abs=1e-6)
    assert traj.at(round(12.05 * S), round(0.1 * S)) is not None  # the last pose within the tolerance
    assert traj.at(round(12.2 * S), round(0.1 * S)) is None
    assert traj.at(round(9.5 * S), round(0.1 * S)) is None


def test_no_pose_across_a_gap_of_the_trajectory(tmp_path: Path) -> None:
    path = tmp_path / "gap.tum"
    write_tum(path, [10 * S, 11 * S, 31 * S], [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (21.0, 0.0, 0.0)])
    traj = read_tum(path)
    tol = round(0.1 * S)
    assert traj.at(round(10.5 * S), tol) is not None  # rows 1 s apart: interpolated
    assert traj.at(21 * S, tol) is None  # in the 20 s dropout: no straight line across it
    assert traj.in_gap(21 * S, tol)
    assert traj.at(round(11.05 * S), tol) is not None  # within the tolerance of a row
    assert not traj.in_gap(round(11.05 * S), tol)


@pytest.mark.parametrize(
    ("rows", "problem"),
    [
        (["1 0 0 0 0 0 0 1", "2 0 0 0 0 0 1"], "line 2: 7 values"),
        (["# c", "1 0 0 0 0 0 0 1", "1 1 0 0 0 0 0 1"], "line 3: timestamp 1 is not later"),
        (["2 0 0 0 0 0 0 1", "1 1 0 0 0 0 0 1"], "line 2: timestamp 1 is not later"),
        (["1 0 x 0 0 0 0 1"], "line 1: ty 'x' is not a number"),
        (["1 0 nan 0 0 0 0 1"], "line 1: ty 'nan' is not finite"),
        (["1 0 0 0 0 0 0 2"], "line 1: the quaternion's norm is 2"),
        (["# only a comment"], "no pose in the trajectory file"),
    ],
)
def test_bad_rows_name_the_line(tmp_path: Path, rows: list[str], problem: str) -> None:
    path = _write(tmp_path / "t.tum", rows)
    with pytest.raises(PosesError, match=problem):
        read_tum(path)


def test_row_cap(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("dynmap_cli.poses.MAX_POSE_ROWS", 3)
    path = _write(tmp_path / "t.tum", [f"{i} 0 0 0 0 0 0 1" for i in range(1, 5)])
    with pytest.raises(PosesError, match="more than 3 poses"):
        read_tum(path)
    assert MAX_POSE_ROWS >= 8_640_000  # a 100 Hz trajectory of a day fits


def test_binary_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "t.tum"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(PosesError, match="not a text file"):
        read_tum(path)


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("drive") / "drive.bag"
    simulate_to("drive", log, duration=20.0)
    return log


def test_process_with_poses_counts_scans_outside(drive: Path, tmp_path: Path) -> None:
    sc = make_scenario("drive", duration=20.0)
    ts = [i * 0.05 for i in range(round(15 / 0.05) + 1)]  # the first 15 s of the 20 s log
    traj = tmp_path / "traj.tum"
    write_tum(traj, [EPOCH_NS + round(t * S) for t in ts], [sc.robot_pose(t) for t in ts])
    res = CliRunner().invoke(
        main, ["process", str(drive), "-o", str(tmp_path / "o"), "--poses", str(traj), "--laser-offset", "0.2,0,0"]
    )
    assert res.exit_code == 0, res.output
    r = json.loads((tmp_path / "o" / "report.json").read_text())
    assert r["pose_source"] == "poses"
    assert r["fixed_frame"] == "map"
    outside = r["scans"]["skipped"][OUTSIDE]
    assert r["poses"]["scans_outside"] == outside
    assert r["poses"]["scans_in_gaps"] == 0
    assert r["poses"]["poses"] == len(ts)
    md = (tmp_path / "o" / "report.md").read_text()
    assert f"poses from the trajectory {traj} (TUM, {len(ts)} poses): {outside} scans outside it, 0 in its gaps" in md
    assert 45 <= outside <= 50  # scans after 15.1 s of a 5 Hz log
    assert r["scans"]["used"] + outside == r["scans"]["in_log"]
    # the true poses of the trajectory give the same walls as the log's own (exact) TF
    res = CliRunner().invoke(main, ["process", str(drive), "-o", str(tmp_path / "tf"), "--end", "15"])
    assert res.exit_code == 0, res.output
    tf = json.loads((tmp_path / "tf" / "report.json").read_text())
    assert abs(r["map"]["occupied_cells"] - tf["map"]["occupied_cells"]) <= 0.02 * tf["map"]["occupied_cells"]


def test_cli_errors_name_the_file_and_line(drive: Path, tmp_path: Path) -> None:
    bad = _write(tmp_path / "bad.tum", ["1 0 0 0 0 0 0 1", "0.5 0 0 0 0 0 0 1"])
    one_line_error(["process", drive, "-o", tmp_path / "o", "--poses", bad], bad, "line 2: timestamp 0.5")
    assert not (tmp_path / "o").exists()
    missing = tmp_path / "missing.tum"
    one_line_error(["process", drive, "-o", tmp_path / "o", "--poses", missing], missing, "cannot read")


def test_output_may_not_be_the_trajectory(drive: Path, tmp_path: Path) -> None:
    traj = tmp_path / "t.tum"
    write_tum(traj, [EPOCH_NS], [(0.0, 0.0, 0.0)])
    before = traj.read_bytes()
    res = CliRunner().invoke(main, ["process", str(drive), "-o", str(traj), "--poses", str(traj), "--overwrite"])
    assert res.exit_code == 2
    assert traj.read_bytes() == before
