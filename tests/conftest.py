"""Shared fixtures: the ``../shared`` data folder and simulated logs in ``tmp_path``."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = (ROOT / ".." / "shared").resolve()
DATA = SHARED / "data"
SAMPLES = ROOT / "sample_bags"
# Under CI (CI=true) nothing that the suite needs may be missing: absent data or browser fail the run.
IN_CI = os.environ.get("CI", "").strip().lower() in {"1", "true", "yes"}
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _absent(path: Path) -> str:
    return f"{path} is absent (the ../shared data folder is not beside this clone)"


def pytest_sessionstart(session: pytest.Session) -> None:
    """Under CI, refuse to run without ``../shared`` or without chromium instead of skipping."""
    if not IN_CI:
        return
    missing = [] if DATA.is_dir() else [_absent(DATA)]
    if CHROMIUM is None:
        missing.append("chromium is not installed ('make browser' installs it)")
    if missing:
        raise pytest.UsageError("CI=true, but " + "; ".join(missing))


def shared_path(*parts: str) -> Path:
    """A path below ``../shared/data``; the test is skipped when it is absent."""
    path = DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(_absent(path))
    return path


def shared_files(*parts: str, pattern: str = "*") -> list[Path]:
    """Files below a shared folder (empty when absent); parametrise with :func:`or_absent`."""
    folder = DATA.joinpath(*parts)
    return sorted(p for p in folder.rglob(pattern) if p.is_file()) if folder.exists() else []


def or_absent(items: list[Path], *parts: str) -> list[Any]:
    """Parameters for a test over shared files: ``items``, or, when there are none because
    ``../shared/data/PARTS`` is absent, one parameter skipped with that reason, so the tests show
    as skipped instead of vanishing at collection (and fail under CI, see pytest_sessionstart)."""
    folder = DATA.joinpath(*parts)
    if items or folder.exists():
        return list(items)
    return [pytest.param(folder, id="absent", marks=pytest.mark.skip(reason=_absent(folder)))]


@pytest.fixture(scope="session")
def processed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Each sample processed once (``--trend --time``): ``NAME`` with the default (Markov)
    estimator, ``NAME_thesis`` with the thesis estimator, and the box samples also as
    ``NAME_moved`` with ``--min-events 1`` (a moved object changes once)."""
    from dynmap_cli.commands.process import process
    from dynmap_cli.config import build_config

    root = tmp_path_factory.mktemp("processed")
    out = {}
    for name in ("box_removed.bag", "box_placed", "walking", "doors.mcap"):
        key = name.split(".")[0]
        runs: dict[str, dict[str, Any]] = {key: {}, f"{key}_thesis": {"estimator": "thesis"}}
        if key.startswith("box"):
            runs[f"{key}_moved"] = {"min_events": 1}
        for k, opts in runs.items():
            process([SAMPLES / name], root / k, build_config(trend=True, time=True, **opts))
            out[k] = root / k
    return out


@pytest.fixture(scope="session")
def sessions(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Three 20 s sessions of the walking scenario, 5 s apart (``a``, ``b``, ``c``), each processed
    (``A``, ``B``, ``C``), and ``a`` + ``b`` processed as one log (``AB``)."""
    from dynmap_cli.commands.process import process
    from dynmap_cli.config import build_config
    from dynmap_cli.sim import simulate_to

    root = tmp_path_factory.mktemp("sessions")
    out: dict[str, Path] = {}
    for i, key in enumerate("abc"):
        log = root / "logs" / f"{key}.bag"
        simulate_to("walking", log, duration=20.0, seed=i, time_offset=25.0 * i)
        out[key] = log
        process([log], root / key.upper(), build_config())
        out[key.upper()] = root / key.upper() / "map.yaml"
    process([out["a"], out["b"]], root / "AB", build_config())
    out["AB"] = root / "AB" / "map.yaml"
    return out


@pytest.fixture(scope="session")
def rooms_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Thesis Figure 4.6 as a learned map: ``dynmap simulate rooms``, ``rooms-b`` and ``rooms-c`` (a
    robot standing in room A, B or C for 40 min, one door schedule), each processed with the default
    options and merged; returns the merged ``map.yaml``."""
    from dynmap_cli.commands.merge import merge_maps
    from dynmap_cli.commands.process import process
    from dynmap_cli.config import build_config
    from dynmap_cli.sim import simulate_to

    root = tmp_path_factory.mktemp("rooms")
    maps = []
    for name in ("rooms", "rooms-b", "rooms-c"):
        simulate_to(name, root / f"{name}.mcap")
        process([root / f"{name}.mcap"], root / name, build_config())
        maps.append(root / name / "map.yaml")
    merge_maps(maps, root / "merged")
    return root / "merged" / "map.yaml"
