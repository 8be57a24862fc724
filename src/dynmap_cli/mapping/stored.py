"""A :class:`~dynmap_cli.mapping.result.RunResult` read back: a map on disk and the ``report.json`` beside it.

``dynmap report`` rebuilds the report through :func:`dynmap_cli.mapping.report.build_report`
like every other command: the run's numbers come from the stored report's sections, the
layers, events and areas from the map.
"""

from __future__ import annotations

from typing import Any

from dynmap_cli.config import config_from_dict
from dynmap_cli.core.beams import BeamStats
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mapfile import LoadedMap
from dynmap_cli.mapping.report import build_report
from dynmap_cli.mapping.result import (
    Analysis,
    ImportInfo,
    MapInputs,
    MapSummary,
    RunResult,
    ScanCounts,
    Session,
    TimeSpan,
    Timing,
    Topics,
    no_events,
)

#: the sections the writers add: the folder's file list, then the areas and figures of the map
WRITER_SECTIONS = ("outputs", "areas", "moved_objects", "figures")
#: the sections ``--poses`` / ``--refine-poses`` add to a report of ``process``
POSE_SECTIONS = ("poses", "refine_poses")


def stored_result(m: LoadedMap, analysis: Analysis, report: dict[str, Any], *, source: str) -> RunResult:
    """The result of the run that wrote ``m`` and ``report`` (``source``: the report's path, for errors).

    Raises:
        KeyError, TypeError, ValueError: a section is missing or malformed.
        ConfigError: the stored parameters are not valid (naming ``source``).
    """
    cfg = config_from_dict(report["parameters"], source=source)
    section = report["map"]
    command = report["command"]
    topics = report["topics"]
    scans = report["scans"]
    maps = report["maps"]
    imported = report["import"]
    timing = report["timing"]
    process = command == "process"
    return RunResult(
        command=command,
        inputs=tuple(report["inputs"]),
        estimator=report["estimator"],
        config=cfg,
        geometry=m.geometry,
        layers=m.layers(),
        state=None,
        live=None,
        live_events=no_events(),
        shown_events=m.events or no_events(),
        summary=MapSummary(
            m.geometry,
            int(section["known_cells"]),
            int(section["occupied_cells"]),
            int(section["dynamic_cells"]),
            int(section["events"]),
            _navigation(section.get("navigation")),
        ),
        analysis=analysis,
        format=report["format"],
        storage=report["storage"],
        topics=Topics(topics["scan"], topics["odom"], tuple(topics["tf"]), topics["map"]),
        fixed_frame=report["fixed_frame"],
        pose_source=report["pose_source"],
        messages=dict(report["messages"]),
        scans=ScanCounts(scans["in_log"], scans["used"], dict(scans["skipped"])),
        beams=BeamStats.from_dict(report["beams"]) if process else BeamStats(),
        maps=MapInputs(maps["used"], dict(maps["skipped"]), maps["merges"]),
        tf_problems=dict(report["tf_problems"]),
        notes=None if report.get("notes") is None else dict(report["notes"]),
        time=TimeSpan(**report["time"]),
        imported=None if imported is None else ImportInfo(**imported),
        timing=Timing(
            timing["wall_s"],
            timing["scans_per_s"],
            timing["realtime_factor"],
            threads if isinstance(threads := timing.get("threads"), int) and not isinstance(threads, bool) else None,
        ),
        sessions=None if "sessions" not in report else tuple(Session(**s) for s in report["sessions"]),
        salvage=report.get("salvage") if process else None,
        input_files=report.get("input_files") if process else None,
        resumed_from_s=report.get("resumed_from_s"),
        timeline=report.get("timeline"),
        poses={k: report[k] for k in POSE_SECTIONS if k in report} if process else None,
    )


def rebuilt_report(m: LoadedMap, analysis: Analysis, stored: Any, *, source: str) -> dict[str, Any]:
    """``report.json`` of ``m`` built again from the ``stored`` one (before its areas and figures are added).

    The sections come from :func:`build_report` of :func:`stored_result`; sections that
    no field of the result holds (such as ``outputs``, which the map folder's writer adds)
    are kept as stored, after them.

    Raises:
        DynmapError: ``stored`` is not a report of a dynmap map (naming ``source``).
    """
    if not isinstance(stored, dict):
        raise DynmapError(f"{source}: not a report of dynmap (a JSON object is expected)")
    try:
        report = build_report(stored_result(m, analysis, stored, source=source))
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise DynmapError(f"{source}: not a report of dynmap (section {err} missing or malformed)") from err
    for key, value in stored.items():
        if key not in report and key not in WRITER_SECTIONS:
            report[key] = value
    if "outputs" in stored:
        report["outputs"] = stored["outputs"]
    return report


def _navigation(section: Any) -> tuple[int, int, int] | None:
    """The navigation layer's counts of a stored ``map`` section (None when it has none)."""
    if not isinstance(section, dict):
        return None
    return (int(section["known_cells"]), int(section["occupied_cells"]), int(section["free_cells"]))


__all__ = ["POSE_SECTIONS", "WRITER_SECTIONS", "rebuilt_report", "stored_result"]
