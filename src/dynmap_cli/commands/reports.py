"""``dynmap report`` and ``dynmap areas``: reports and areas of a map already written."""

from __future__ import annotations

import json
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

from dynmap_cli.bounds import DEFAULT_MAX_CELLS
from dynmap_cli.config import ProcessConfig
from dynmap_cli.core.areas import Area, dynamic_cells
from dynmap_cli.core.estimator import DEFAULT_REMOVE_TIME_MS, ThesisParams
from dynmap_cli.core.markov.moved import MovedArea
from dynmap_cli.errors import DynmapError, reason
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.outdir import add_to_manifest, apply_umask, map_files, output_lock, read_manifest, resolved
from dynmap_cli.io.report import write_reports
from dynmap_cli.mapping.report import build_report
from dynmap_cli.mapping.result import Analysis, MapSummary, RunResult, no_events
from dynmap_cli.mapping.stored import rebuilt_report


def map_areas(
    map_yaml: str | Path, *, max_cells: int = DEFAULT_MAX_CELLS
) -> tuple[LoadedMap, list[Area], list[MovedArea]]:
    """The dynamic areas of a map and its moved objects (with its statistics when ``map.stats.npz`` is beside it)."""
    m = load_map(map_yaml, max_cells=max_cells)
    analysis = _analysis(m)
    return m, list(analysis.areas), list(analysis.moved)


def _analysis(m: LoadedMap) -> Analysis:
    """The areas of a map read back (with the removal time it was made with)."""
    remove = int(m.meta.get("dynamic_remove_time", DEFAULT_REMOVE_TIME_MS))
    profile = m.state.time_profile if m.state is not None else "none"
    return Analysis.of(m.layers(), m.geometry, m.made_by, remove, time_profile=profile, event_log=m.events)


def _minimal_result(m: LoadedMap, analysis: Analysis) -> RunResult:
    """The result of a map that was not written by ``dynmap process`` (no report.json)."""
    remove = int(m.meta.get("dynamic_remove_time", DEFAULT_REMOVE_TIME_MS))
    dyn = dynamic_cells({"dynamic": m.dynamic, "data": m.data}, m.made_by, remove)
    cfg = ProcessConfig(thesis=replace(ThesisParams(), dynamic_time_max=m.dynamic_time_max, dynamic_remove_time=remove))
    return RunResult(
        command="report",
        inputs=(str(m.path),),
        estimator=m.made_by,
        config=cfg,
        geometry=m.geometry,
        layers=m.layers(),
        state=None,
        live=None,
        live_events=no_events(),
        shown_events=m.events or no_events(),
        summary=MapSummary.of(m.geometry, m.data, dyn, 0),
        analysis=analysis,
        storage=m.encoding,
    )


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
    analysis = _analysis(m)
    if previous.exists():
        try:
            stored = json.loads(previous.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise DynmapError(f"{previous}: cannot read the earlier report ({reason(err)})") from err
        report = rebuilt_report(m, analysis, stored, source=str(previous))
    else:
        report = build_report(_minimal_result(m, analysis))
    events = m.events
    inputs = {resolved(p) for p in map_files(m.path, m.meta)}
    if folder.exists() and not folder.is_dir():
        raise DynmapError(f"{folder}: exists and is not a folder")
    if resolved(folder) != resolved(m.path.parent) and (folder / "map.yaml").exists():
        raise DynmapError(
            f"{folder}: holds another map (map.yaml), whose report this would replace; "
            "leave out -o to write the report beside the map, or choose another folder"
        )
    with output_lock(folder, inside=True):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder, prefix=".report-") as tmp:
                names = write_reports(
                    Path(tmp),
                    report,
                    m.geometry,
                    m.layers(),
                    events or no_events(),
                    analysis.areas,
                    analysis.labels,
                    moved=analysis.moved if m.made_by == "markov" else None,
                )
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
