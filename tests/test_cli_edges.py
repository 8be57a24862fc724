"""Edges a new user falls over: flags after the subcommand, impossible option pairs, folders."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from tests.conftest import SAMPLES


def test_global_flags_after_the_subcommand(tmp_path: Path) -> None:
    before = CliRunner().invoke(main, ["-q", "info", str(SAMPLES / "doors.mcap"), "--json"])
    after = CliRunner().invoke(main, ["info", str(SAMPLES / "doors.mcap"), "--json", "-q"])
    assert before.exit_code == after.exit_code == 0, after.output
    assert before.output == after.output
    ctx = main.make_context("dynmap", ["info", "a.bag", "-q", "-vv", "--json", "--debug"])
    assert (ctx.params["quiet"], ctx.params["verbose"], ctx.params["debug"]) == (True, 2, True)
    assert ctx.args[-2:] == ["a.bag", "--json"]
    res = CliRunner().invoke(main, ["info", str(tmp_path / "none.bag"), "--debug"])
    assert isinstance(res.exception, Exception)  # --debug re-raises instead of printing one line
    assert "Error:" not in res.output


def test_start_after_end_is_refused(tmp_path: Path) -> None:
    res = CliRunner().invoke(
        main, ["process", str(SAMPLES / "doors.mcap"), "-o", str(tmp_path / "o"), "--start", "20", "--end", "10"]
    )
    assert res.exit_code == 2
    assert "start (20 s) must be before end (10 s)" in res.output
    assert not (tmp_path / "o").exists()


def test_a_folder_of_logs_given_to_process_suggests_batch(tmp_path: Path) -> None:
    res = CliRunner().invoke(main, ["process", str(SAMPLES), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert f"use 'dynmap batch {SAMPLES} -o OUT'" in res.output


def test_a_map_folder_instead_of_its_yaml(tmp_path: Path) -> None:
    folder = tmp_path / "m"
    folder.mkdir()
    (folder / "map.yaml").write_text("image: map.pgm\n")
    for cmd in (
        ["export", str(folder), "-o", str(tmp_path / "x"), "--grey"],
        ["areas", str(folder)],
        ["report", str(folder)],
    ):
        res = CliRunner().invoke(main, cmd)
        assert res.exit_code == 2, res.output
        assert (
            f"{folder}: is a folder, not a map YAML; give the map YAML inside it ({folder / 'map.yaml'})" in res.output
        )
        assert "Errno" not in res.output


def test_a_text_file_named_log_is_not_a_carmen_log(tmp_path: Path) -> None:
    notes = tmp_path / "notes.log"
    notes.write_text("started the robot at 10:00\nall fine\n")
    res = CliRunner().invoke(main, ["info", str(notes)])
    assert res.exit_code == 2
    assert f"{notes}: not a log dynmap reads" in res.output
    carmen = tmp_path / "run.log"
    carmen.write_text("# CARMEN log\nODOM 0 0 0 0 0 0 1.0 host 1.0\n")
    assert CliRunner().invoke(main, ["info", str(carmen)]).exit_code == 0


def test_a_grey_export_without_statistics_says_what_it_shows(
    processed: dict[str, Path], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import shutil

    folder = tmp_path / "m"
    folder.mkdir()
    for name in ("map.yaml", "map.ppm"):
        shutil.copy(processed["doors"] / name, folder / name)
    res = CliRunner().invoke(main, ["export", str(folder / "map.yaml"), "-o", str(tmp_path / "nav"), "--grey"])
    assert res.exit_code == 0, res.output
    assert "no statistics file (map.stats.npz)" in caplog.text
    assert "not the ray-traced occupancy" in caplog.text


def test_warnings_have_one_style_in_export_and_report(
    processed: dict[str, Path], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """``report`` warns through the log, as ``export`` does (``WARNING: ...`` on stderr)."""
    import logging
    import shutil

    folder = tmp_path / "m"
    folder.mkdir()
    for name in ("map.yaml", "map.ppm"):
        shutil.copy(processed["doors"] / name, folder / name)
    caplog.set_level(logging.WARNING, logger="dynmap")
    res = CliRunner().invoke(main, ["areas", str(folder / "map.yaml")])
    assert res.exit_code == 0, res.output
    assert "Warning:" not in res.stderr
    warned = [r for r in caplog.records if "no statistics file (map.stats.npz)" in r.getMessage()]
    assert [r.levelno for r in warned] == [logging.WARNING]
    assert logging.Formatter("%(levelname)s: %(message)s").format(warned[0]).startswith("WARNING: ")
