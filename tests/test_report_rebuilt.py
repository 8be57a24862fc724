"""``dynmap report`` builds report.json through ``build_report`` from the map and the stored report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.mapping.result import Analysis
from dynmap_cli.mapping.stored import stored_result
from tests.conftest import SAMPLES


@pytest.fixture(scope="module")
def doors(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("rebuilt") / "doors"
    process([SAMPLES / "doors.mcap"], out, build_config())
    return out


def _report(map_yaml: Path, out: Path) -> tuple[int, str]:
    res = CliRunner().invoke(main, ["-q", "report", str(map_yaml), "-o", str(out)])
    return res.exit_code, res.output


def test_the_rebuilt_report_is_the_one_process_wrote(doors: Path, tmp_path: Path) -> None:
    code, output = _report(doors / "map.yaml", tmp_path / "again")
    assert code == 0, output
    for name in ("report.json", "report.md", "report.html"):
        assert (tmp_path / "again" / name).read_bytes() == (doors / name).read_bytes(), name


def test_the_stored_sections_become_typed_fields(doors: Path) -> None:
    stored = json.loads((doors / "report.json").read_text(encoding="utf-8"))
    m = load_map(doors / "map.yaml")
    analysis = Analysis.of(m.layers(), m.geometry, m.made_by, stored["parameters"]["thesis"]["dynamic_remove_time"])
    r = stored_result(m, analysis, stored, source="report.json")
    assert r.command == "process"
    assert r.scans.used == stored["scans"]["used"]
    assert r.beams.as_dict() == stored["beams"]
    assert r.config.as_dict() == stored["parameters"]
    assert r.time.duration_s == stored["time"]["duration_s"]


def test_a_report_without_a_section_is_one_error_line(doors: Path, tmp_path: Path) -> None:
    folder = tmp_path / "copy"
    folder.mkdir()
    for p in doors.iterdir():
        if p.is_file():
            (folder / p.name).write_bytes(p.read_bytes())
    stored = json.loads((folder / "report.json").read_text(encoding="utf-8"))
    del stored["scans"]
    (folder / "report.json").write_text(json.dumps(stored), encoding="utf-8")
    code, output = _report(folder / "map.yaml", tmp_path / "out")
    assert code == 2
    expected = f"Error: {folder / 'report.json'}: not a report of dynmap (section 'scans' missing or malformed)"
    assert output.strip().splitlines() == [expected]
    assert not (tmp_path / "out").exists()


def test_a_report_is_never_written_over_another_maps_folder(doors: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"
    other.mkdir()
    for name in ("map.yaml", "report.json"):
        (other / name).write_text(f"{name} of another map\n")
    code, output = _report(doors / "map.yaml", other)
    assert code == 2
    assert f"{other}: holds another map (map.yaml)" in output
    assert (other / "report.json").read_text() == "report.json of another map\n"  # untouched
    code, _output = _report(doors / "map.yaml", doors)  # the map's own folder, given with -o: fine
    assert code == 0
