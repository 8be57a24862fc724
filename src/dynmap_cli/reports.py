"""``dynmap report`` and ``dynmap areas``: reports and areas of a map already written."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from dynmap_cli import __version__
from dynmap_cli.bounds import DEFAULT_MAX_CELLS
from dynmap_cli.config import ProcessConfig
from dynmap_cli.core.areas import Area, dynamic_cells, find_areas
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.outdir import add_to_manifest, apply_umask, map_files, output_lock, read_manifest, resolved
from dynmap_cli.io.report import map_summary, write_reports


def map_areas(map_yaml: str | Path, *, max_cells: int = DEFAULT_MAX_CELLS) -> tuple[LoadedMap, list[Area]]:
    """The dynamic areas of a map (with its statistics when ``map.stats.npz`` is beside it)."""
    m = load_map(map_yaml, max_cells=max_cells)
    remove = int(m.meta.get("dynamic_remove_time", 86_400_000))
    areas, _labels = find_areas(m.layers(), m.geometry, m.made_by, remove)
    return m, areas


def _minimal_report(m: LoadedMap) -> dict[str, Any]:
    """Report fields for a map that was not written by ``dynmap process`` (no report.json)."""
    geo = m.geometry
    remove = int(m.meta.get("dynamic_remove_time", 86_400_000))
    dyn = dynamic_cells({"dynamic": m.dynamic}, m.made_by, remove)
    params = ProcessConfig().as_dict()
    params["thesis"]["dynamic_time_max"] = m.dynamic_time_max
    params["thesis"]["dynamic_remove_time"] = remove
    return {
        "dynmap_version": __version__,
        "command": "report",
        "inputs": [str(m.path)],
        "format": "map",
        "storage": m.encoding,
        "topics": {"scan": None, "odom": None, "tf": [], "map": None},
        "fixed_frame": None,
        "pose_source": None,
        "messages": {},
        "scans": {"in_log": None, "used": 0, "skipped": {}, "skipped_total": 0},
        "beams": {"beams": 0, "hits": 0, "nan": 0, "inf": 0, "below_min": 0, "beyond_max": 0},
        "maps": {"used": 0, "skipped": {}, "merges": 0},
        "tf_problems": {},
        "time": {"log_start": None, "processed_from": None, "processed_to": None, "duration_s": 0.0},
        "map": map_summary(geo, m.data, dyn, 0),
        "import": None,
        "estimator": m.made_by,
        "parameters": params,
        "timing": {"wall_s": 0.0, "scans_per_s": None, "realtime_factor": None},
    }


def regenerate_report(map_yaml: str | Path, out: str | Path | None = None) -> list[Path]:
    """Write report.json/.md/.html and figures/ again for ``map_yaml`` (into its folder, or ``out``).

    The run's numbers come from the ``report.json`` beside the map when there is
    one; the areas and figures are computed from the map and its statistics.

    Raises:
        DynmapError: the map cannot be read, or the output cannot be written.
    """
    m = load_map(map_yaml)
    folder = Path(out) if out is not None else m.path.parent
    previous = m.path.parent / "report.json"
    report: dict[str, Any]
    if previous.exists():
        try:
            report = json.loads(previous.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise DynmapError(f"{previous}: cannot read the earlier report ({err})") from err
    else:
        report = _minimal_report(m)
    events = m.events
    inputs = {resolved(p) for p in map_files(m.path, m.meta)}
    if folder.exists() and not folder.is_dir():
        raise DynmapError(f"{folder}: exists and is not a folder")
    with output_lock(folder, inside=True):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder, prefix=".report-") as tmp:
                names = write_reports(Path(tmp), report, m.geometry, m.layers(), events or _no_events())
                _check_targets(folder, names, inputs)
                (folder / "figures").mkdir(exist_ok=True)
                for name in names:
                    apply_umask(Path(tmp) / name, folder=False)
                    (Path(tmp) / name).replace(folder / name)
                add_to_manifest(folder, names)
        except OSError as err:
            raise DynmapError(f"{folder}: cannot write the report ({err.strerror or err})") from err
    return [folder / n for n in names]


def _check_targets(folder: Path, names: list[str], inputs: set[Path]) -> None:
    """Refuse to replace an input, or a file in ``folder`` that dynmap did not write.

    Raises:
        DynmapError: naming the file.
    """
    listed = read_manifest(folder) or set()
    for name in names:
        target = folder / name
        if resolved(target) in inputs:
            raise DynmapError(f"{target}: is an input of this report; write the report elsewhere (-o)")
        if (target.exists() or target.is_symlink()) and name not in listed:
            raise DynmapError(f"{target}: exists and dynmap did not write it; move it away or write elsewhere (-o)")


def _no_events() -> Any:
    return (np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32))
