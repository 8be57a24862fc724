"""The CI job of docs/ci.md, run on the sample bags: its ``run:`` lines, read from the page."""

from __future__ import annotations

import json
import re
import shlex
import shutil
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from dynmap_cli.cli import main
from tests.conftest import ROOT, SAMPLES


def job_commands() -> list[str]:
    """The dynmap commands of the GitHub Actions job in docs/ci.md."""
    text = (ROOT / "docs" / "ci.md").read_text(encoding="utf-8")
    block = re.search(r"```yaml\n(name: maps.*?)```", text, re.S)
    assert block is not None
    job = yaml.safe_load(block.group(1))
    steps = job["jobs"]["dynmap"]["steps"]
    return [s["run"] for s in steps if "run" in s and s["run"].startswith("dynmap ")]


def run(command: str, cwd: Path) -> int:
    """One command line as the shell would run it (``> file`` redirects stdout)."""
    words = shlex.split(command)
    target = None
    if ">" in words:
        i = words.index(">")
        words, target = words[:i], words[i + 1]
    words = [str(cwd / w) if "/" in w and not w.startswith("-") else w for w in words[1:]]
    res = CliRunner().invoke(main, words)
    if target is not None:
        (cwd / target).write_text(res.stdout, encoding="utf-8")
    return res.exit_code


@pytest.mark.slow
def test_the_ci_job_passes_on_the_same_bags_and_fails_on_a_change(tmp_path: Path) -> None:
    commands = job_commands()
    assert [c.split()[1] for c in commands] == ["batch", "diff"]
    bags = tmp_path / "bags"
    bags.mkdir()
    shutil.copy(SAMPLES / "box_removed.bag", bags)
    shutil.copytree(SAMPLES / "walking", bags / "walking")
    # first run: accept the fleet map (docs/ci.md, "Accepting a map")
    assert run(commands[0], tmp_path) == 0
    shutil.copytree(tmp_path / "out" / "fleet", tmp_path / "accepted")
    # the same bags again: the job passes
    shutil.rmtree(tmp_path / "out")
    assert run(commands[0], tmp_path) == 0
    assert run(commands[1], tmp_path) == 0
    same = json.loads((tmp_path / "out" / "diff.json").read_text())
    assert same["different"] is False
    for name in ("batch.json", "fleet/report.html", "diff.png"):
        assert (tmp_path / "out" / name).exists(), name
    # a new bag sees walls the accepted map does not have: the job fails, and says how much
    shutil.copy(SAMPLES / "doors.mcap", bags)
    shutil.rmtree(tmp_path / "out")
    assert run(commands[0], tmp_path) == 0
    assert run(commands[1], tmp_path) == 1
    changed = json.loads((tmp_path / "out" / "diff.json").read_text())
    assert changed["different"] is True
    assert changed["occupancy"]["newly_occupied"]["m2"] + changed["occupancy"]["newly_known"]["m2"] > 1.0
