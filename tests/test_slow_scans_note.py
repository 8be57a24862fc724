"""A log that scans more slowly than --max-gap learns little from the Markov filter, and the report says so."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from dynmap_cli.cli import main

NOTE = "scan intervals longer than --max-gap 1 s, most of them"


def _notes(tmp_path: Path, rate: str, *extra: str) -> dict[str, int]:
    run = CliRunner()
    log = tmp_path / f"doors-{rate}.bag"
    res = run.invoke(main, ["simulate", "doors", "-o", str(log), "--duration", "60", "--scan-rate", rate])
    assert res.exit_code == 0, res.output
    out = tmp_path / f"out-{rate}-{len(extra)}"
    res = run.invoke(main, ["-q", "process", str(log), "-o", str(out), *extra])
    assert res.exit_code == 0, res.output
    notes = json.loads((out / "report.json").read_text()).get("notes") or {}
    assert isinstance(notes, dict)
    return notes


def test_a_log_scanning_every_two_seconds_gets_the_note(tmp_path: Path) -> None:
    notes = _notes(tmp_path, "0.5")
    [(key, count)] = [(k, v) for k, v in notes.items() if k.startswith(NOTE)]
    assert count == 29  # 30 scans, 29 intervals of 2 s
    assert "needs a larger --max-gap" in key


def test_no_note_with_a_larger_max_gap_or_a_fast_log(tmp_path: Path) -> None:
    assert not any(k.startswith("scan intervals longer") for k in _notes(tmp_path, "0.5", "--max-gap", "3"))
    assert not any(k.startswith("scan intervals longer") for k in _notes(tmp_path, "10"))
