"""Every file of ../shared/data/readers and ../shared/data/real through ``info`` and, where it has
scans, ``process`` (the first 10 s): exit 0 or one ``Error:`` line with exit 2, never a traceback.

The full runs, with their outcomes, are in docs/robustness.md (``make robustness``).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from tests.conftest import DATA, or_absent


def _units() -> list[Path]:
    out: list[Path] = []
    for top in (DATA / "readers", DATA / "real"):
        if top.exists():
            out += [p for p in sorted(top.rglob("*")) if p.is_file() or (p / "metadata.yaml").is_file()]
    return out


UNITS = _units()


def _clean(res: object, what: str) -> None:
    code = res.exit_code  # type: ignore[attr-defined]
    out = res.output  # type: ignore[attr-defined]
    assert code in (0, 2), f"{what}: exit {code}\n{out}"
    assert "Traceback" not in out
    assert "internal error" not in out, out
    if code == 2:
        errors = [line for line in out.splitlines() if line.startswith("Error: ")]
        assert len(errors) == 1, out


@pytest.mark.slow
@pytest.mark.parametrize("unit", or_absent(UNITS, "real"), ids=lambda p: str(p.relative_to(DATA)))
def test_info_and_process(unit: Path, tmp_path: Path) -> None:
    res = CliRunner().invoke(main, ["info", "--json", str(unit)])
    _clean(res, "info")
    if res.exit_code != 0:
        return
    data = json.loads(res.stdout)
    if not data["use"]["scan_topic"]:
        return
    args = ["-q", "process", str(unit), "-o", str(tmp_path / "o"), "--end", "10"]
    if not data["use"]["pose_source"]:
        args += ["--fixed-frame", data["scans"][0]["frame"] or "laser"]
    res = CliRunner().invoke(main, args)
    _clean(res, "process")


def test_the_shared_data_is_there() -> None:
    if not UNITS:
        pytest.skip(f"{DATA} is absent (the ../shared data folder is not beside this clone)")
    assert len(UNITS) > 100
