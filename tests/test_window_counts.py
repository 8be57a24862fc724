"""Scans outside --start/--end are counted, also those after --end that were never read."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from dynmap_cli.cli import main


def test_every_scan_of_the_log_is_used_or_counted_with_an_end(tmp_path: Path) -> None:
    run = CliRunner()
    log = tmp_path / "doors.bag"
    res = run.invoke(main, ["simulate", "doors", "-o", str(log), "--duration", "30"])
    assert res.exit_code == 0, res.output
    for window in (["--end", "10"], ["--start", "5", "--end", "12"], ["--start", "20"]):
        out = tmp_path / "_".join(window)
        res = run.invoke(main, ["-q", "process", str(log), "-o", str(out), *window])
        assert res.exit_code == 0, res.output
        scans = json.loads((out / "report.json").read_text())["scans"]
        assert scans["used"] + sum(scans["skipped"].values()) == scans["in_log"], (window, scans)
        assert scans["skipped"]["outside --start/--end"] > 0
