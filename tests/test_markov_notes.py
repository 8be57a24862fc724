"""What the Markov estimator could not learn from a log, said in the report's notes."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

from click.testing import CliRunner

from dynmap_cli.cli import main

NOTE = "scan intervals longer than --max-gap 1 s, most of them"


REACH = "hits beyond the free reach, most of them"


def _notes(tmp_path: Path, rate: str, *extra: str) -> dict[str, int]:
    run = CliRunner()
    log = tmp_path / f"doors-{rate}.bag"
    if not log.exists():
        res = run.invoke(main, ["simulate", "doors", "-o", str(log), "--duration", "60", "--scan-rate", rate])
        assert res.exit_code == 0, res.output
    out = tmp_path / f"out-{rate}-{'_'.join(extra)}"
    res = run.invoke(main, ["-q", "process", str(log), "-o", str(out), *extra])
    assert res.exit_code == 0, res.output
    notes = json.loads((out / "report.json").read_text()).get("notes") or {}
    assert isinstance(notes, dict)
    return notes


def test_a_log_scanning_every_two_seconds_gets_the_note(tmp_path: Path) -> None:
    notes = _notes(tmp_path, "0.5")
    [(key, count)] = [(k, v) for k, v in notes.items() if k.startswith(NOTE)]
    assert count == 29  # 30 scans, 29 intervals of 2 s
    assert "needs a --max-gap above most of its scan intervals" in key


def test_no_note_with_a_larger_max_gap_or_a_fast_log(tmp_path: Path) -> None:
    assert not any(k.startswith("scan intervals longer") for k in _notes(tmp_path, "0.5", "--max-gap", "3"))
    assert not any(k.startswith("scan intervals longer") for k in _notes(tmp_path, "10"))


def test_cells_finer_than_the_beams_resolve_get_the_free_reach_note(tmp_path: Path) -> None:
    """A 1.5 degree laser at 2.5 cm cells sees no cell free beyond 2.9 m; the doors are 3.8 m away."""
    notes = _notes(tmp_path, "5", "--resolution", "0.025")
    [(key, count)] = [(k, v) for k, v in notes.items() if k.startswith(REACH)]
    assert count > 0
    assert "a coarser --resolution reaches farther" in key
    assert not any(k.startswith(REACH) for k in _notes(tmp_path, "5"))


def test_a_merge_adds_up_its_sessions_notes(tmp_path: Path) -> None:
    """Two slow halves of one log merged keep what each could not learn."""
    run = CliRunner()
    log = tmp_path / "slow.bag"
    res = run.invoke(main, ["simulate", "doors", "-o", str(log), "--duration", "60", "--scan-rate", "0.5"])
    assert res.exit_code == 0, res.output
    counts = []
    for name, window in (("a", ["--end", "30"]), ("b", ["--start", "31"])):
        res = run.invoke(main, ["-q", "process", str(log), "-o", str(tmp_path / name), *window])
        assert res.exit_code == 0, res.output
        notes = json.loads((tmp_path / name / "report.json").read_text())["notes"]
        counts.append(next(v for k, v in notes.items() if k.startswith(NOTE)))
    res = run.invoke(
        main,
        ["-q", "merge", str(tmp_path / "a" / "map.yaml"), str(tmp_path / "b" / "map.yaml"), "-o", str(tmp_path / "m")],
    )
    assert res.exit_code == 0, res.output
    notes = json.loads((tmp_path / "m" / "report.json").read_text())["notes"]
    assert next(v for k, v in notes.items() if k.startswith(NOTE)) == sum(counts)


def test_a_merge_says_when_a_session_lacks_layers_of_a_newer_dynmap(tmp_path: Path) -> None:
    """A session written before the pass counts merges, and the report says what it lacked."""
    run = CliRunner()
    log = tmp_path / "doors.bag"
    res = run.invoke(main, ["simulate", "doors", "-o", str(log), "--duration", "40"])
    assert res.exit_code == 0, res.output
    for name, window in (("a", ["--end", "20"]), ("b", ["--start", "20"])):
        res = run.invoke(main, ["-q", "process", str(log), "-o", str(tmp_path / name), *window])
        assert res.exit_code == 0, res.output
    stats = tmp_path / "b" / "map.stats.npz"
    old = tmp_path / "old.npz"
    with zipfile.ZipFile(stats) as src, zipfile.ZipFile(old, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if item.filename not in ("state_ray_passes.npy", "state_ray_near_passes.npy"):
                dst.writestr(item, src.read(item))
    old.replace(stats)
    res = run.invoke(
        main,
        ["-q", "merge", str(tmp_path / "a" / "map.yaml"), str(tmp_path / "b" / "map.yaml"), "-o", str(tmp_path / "m")],
    )
    assert res.exit_code == 0, res.output
    notes = json.loads((tmp_path / "m" / "report.json").read_text())["notes"]
    said = [(k, v) for k, v in notes.items() if k.startswith("sessions written by an older dynmap")]
    assert len(said) == 1
    assert said[0][1] == 1
    assert "ray_near_passes, ray_passes" in said[0][0]
