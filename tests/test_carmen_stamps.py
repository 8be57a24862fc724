"""A CARMEN log whose stamps go back: the lines stay in file order, and ``report.json`` counts the raised stamps."""

from __future__ import annotations

import json
from pathlib import Path

from dynmap_cli.config import build_config
from dynmap_cli.mapping.run import STAMPS_RAISED_NOTE, process_to_folder


def _log(path: Path, stamps: list[float]) -> Path:
    lines = ["# CARMEN Laser Message File"]
    for i, t in enumerate(stamps):
        ranges = " ".join(["2.0"] * 181)
        x = 0.01 * i
        lines.append(f"FLASER 181 {ranges} {x} 0.0 0.0 {x} 0.0 0.0 {t} host {t}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_raised_stamps_are_counted_in_the_report(tmp_path: Path) -> None:
    stamps = [10.0 + 0.1 * i for i in range(30)]
    stamps[12] = 5.0  # one line goes back in time
    stamps[20] = 5e9  # and one is garbage past the year 2116
    log = _log(tmp_path / "run.log", stamps)
    process_to_folder([log], tmp_path / "out", build_config(), overwrite=False, figures=False)
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["notes"][STAMPS_RAISED_NOTE] == 2
    # a raised stamp equals the one before: that scan is skipped as a duplicate, and counted
    assert report["scans"]["used"] == 28
    assert report["scans"]["skipped"] == {"duplicate stamp": 2}


def test_a_log_in_time_order_has_no_such_note(tmp_path: Path) -> None:
    log = _log(tmp_path / "run.log", [10.0 + 0.1 * i for i in range(30)])
    process_to_folder([log], tmp_path / "out", build_config(), overwrite=False, figures=False)
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert STAMPS_RAISED_NOTE not in (report.get("notes") or {})


def test_a_merge_of_two_windows_of_one_log_counts_its_raised_stamps_once(tmp_path: Path) -> None:
    from dynmap_cli.commands.merge import merge_maps

    stamps = [10.0 + 0.1 * i for i in range(60)]
    stamps[12] = 5.0
    log = _log(tmp_path / "run.log", stamps)
    process_to_folder([log], tmp_path / "a", build_config(end=3.0), overwrite=False, figures=False)
    process_to_folder([log], tmp_path / "b", build_config(start=3.0), overwrite=False, figures=False)
    for name in ("a", "b"):  # a fact of the log file: each session counts it
        assert json.loads((tmp_path / name / "report.json").read_text())["notes"][STAMPS_RAISED_NOTE] == 1
    merge_maps([tmp_path / "a" / "map.yaml", tmp_path / "b" / "map.yaml"], tmp_path / "m")
    merged = json.loads((tmp_path / "m" / "report.json").read_text())
    assert merged["notes"][STAMPS_RAISED_NOTE] == 1
    # the sessions' skips add up, but for the scans outside each session's window (the other session's)
    assert merged["scans"]["skipped"] == {"duplicate stamp": 1}
