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
