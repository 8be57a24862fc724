"""Single-file outputs (``diff --image``, ``export --mcap``) never replace an input or a file dynmap did not write."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner
from PIL import Image

from dynmap_cli.cli import main
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.io.single_file import mcap_is_dynmap, png_is_dynmap
from tests.conftest import SAMPLES


@pytest.fixture(scope="module")
def maps(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("single")
    bag = SAMPLES / "box_removed.bag"
    process([bag], root / "A", build_config(end=10.0))
    process([bag], root / "B", build_config(start=40.0, end=50.0))
    return {"root": root, "A": root / "A" / "map.yaml", "B": root / "B" / "map.yaml"}


def _run(*args: str) -> tuple[int, str]:
    res = CliRunner().invoke(main, list(args))
    return res.exit_code, res.output


def _victims(maps: dict[str, Path]) -> list[Path]:
    a, b = maps["A"].parent, maps["B"].parent
    return [
        maps["A"],
        maps["B"],
        b / "map.ppm",
        a / "map.png",
        a / "map.stats.npz",
        b / "report.json",
        b / "dynmap-manifest.json",
    ]


def test_diff_image_never_writes_over_an_input(maps: dict[str, Path]) -> None:
    for victim in _victims(maps):
        before = victim.read_bytes()
        for extra in ([], ["--overwrite"]):
            code, out = _run("diff", str(maps["A"]), str(maps["B"]), "--image", str(victim), *extra)
            assert code == 2, out
            assert out.startswith("Error: "), out
            assert out.count("\n") == 1, out
            assert victim.read_bytes() == before


def test_export_mcap_never_writes_over_an_input(maps: dict[str, Path]) -> None:
    for victim in [*_victims(maps)[:1], maps["A"].parent / "map.png", maps["A"].parent / "report.md"]:
        before = victim.read_bytes()
        code, out = _run("export", str(maps["A"]), "-o", str(victim), "--mcap", "--overwrite")
        assert code == 2, out
        assert victim.read_bytes() == before


def test_overwrite_replaces_only_files_dynmap_wrote(maps: dict[str, Path], tmp_path: Path) -> None:
    recording = tmp_path / "mine.mcap"
    shutil.copyfile(SAMPLES / "doors.mcap", recording)
    carmen = tmp_path / "t2.log"
    carmen.write_text("FLASER 3 1.0 1.0 1.0 0 0 0 0 0 0 1.0 host 1.0\n")
    text = tmp_path / "notes.txt"
    text.write_text("mine\n")
    foreign_png = tmp_path / "photo.png"
    Image.new("RGB", (4, 4)).save(foreign_png)
    for victim in (recording, carmen, text, foreign_png):
        before = victim.read_bytes()
        code, out = _run("export", str(maps["A"]), "-o", str(victim), "--mcap", "--overwrite")
        assert code == 2, out
        assert "dynmap marker" in out, out
        code, out = _run("diff", str(maps["A"]), str(maps["B"]), "--image", str(victim), "--overwrite")
        assert code == 2, out
        assert "dynmap marker" in out, out
        assert victim.read_bytes() == before
    # what dynmap wrote carries its marker and is replaced with --overwrite only
    mcap, png = tmp_path / "map.mcap", tmp_path / "d.png"
    assert _run("export", str(maps["A"]), "-o", str(mcap), "--mcap")[0] == 0
    assert mcap_is_dynmap(mcap)
    assert not mcap_is_dynmap(recording)
    code, out = _run("export", str(maps["A"]), "-o", str(mcap), "--mcap")
    assert code == 2
    assert "--overwrite" in out
    assert _run("export", str(maps["A"]), "-o", str(mcap), "--mcap", "--overwrite")[0] == 0
    assert _run("diff", str(maps["A"]), str(maps["B"]), "--image", str(png))[0] == 1
    assert png_is_dynmap(png)
    assert not png_is_dynmap(foreign_png)
    code, out = _run("diff", str(maps["A"]), str(maps["B"]), "--image", str(png))
    assert code == 2
    assert "--overwrite" in out
    assert _run("diff", str(maps["A"]), str(maps["B"]), "--image", str(png), "--overwrite")[0] == 1


def test_a_file_of_another_output_folder_is_refused(maps: dict[str, Path], tmp_path: Path) -> None:
    other = tmp_path / "other"
    shutil.copytree(maps["B"].parent, other)
    code, out = _run("diff", str(maps["A"]), str(maps["B"]), "--image", str(other / "map.ppm"), "--overwrite")
    assert code == 2, out
    assert "output folder" in out, out


def test_simulate_overwrite_replaces_only_a_log_it_simulated(tmp_path: Path) -> None:
    mine = tmp_path / "mine.mcap"
    shutil.copyfile(SAMPLES / "doors.mcap", mine)  # a recording without its truth file
    folder = tmp_path / "home"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine\n")
    for victim in (mine, folder):
        code, out = _run("simulate", "doors", "-o", str(victim), "--duration", "5", "--overwrite")
        assert code == 2, out
        assert "replaces only a log dynmap simulated" in out
    assert mine.read_bytes() == (SAMPLES / "doors.mcap").read_bytes()
    assert (folder / "notes.txt").read_text() == "mine\n"
    log = tmp_path / "s.mcap"
    (tmp_path / "s.mcap.truth.json").write_text("not mine either\n")
    code, out = _run("simulate", "doors", "-o", str(log), "--duration", "5")
    assert code == 2, out
    assert "already exists" in out
    (tmp_path / "s.mcap.truth.json").unlink()
    assert _run("simulate", "doors", "-o", str(log), "--duration", "5")[0] == 0
    assert _run("simulate", "doors", "-o", str(log), "--duration", "5")[0] == 2
    code, out = _run("simulate", "doors", "-o", str(log), "--duration", "6", "--overwrite")
    assert code == 0, out


def test_simulate_overwrite_keeps_a_users_files_inside_a_simulated_bag_folder(tmp_path: Path) -> None:
    bag = tmp_path / "sim"
    assert _run("simulate", "doors", "-o", str(bag), "--duration", "5")[0] == 0
    assert bag.is_dir()  # a ROS 2 bag folder
    (bag / "notes").mkdir()
    (bag / "notes" / "a.txt").write_text("important\n")
    code, out = _run("simulate", "doors", "-o", str(bag), "--duration", "6", "--overwrite")
    assert code == 2, out
    assert "notes is not one of the files dynmap simulated there" in out
    assert (bag / "notes" / "a.txt").read_text() == "important\n"
    shutil.rmtree(bag / "notes")
    assert _run("simulate", "doors", "-o", str(bag), "--duration", "6", "--overwrite")[0] == 0
