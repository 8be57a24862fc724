"""``report.json`` from a :class:`~dynmap_cli.mapping.result.RunResult`: the one place it is built.

The key order is the file's (docs/formats.md); a new section is one line in :func:`build_report`
(and a field of ``RunResult``). The outputs, areas and figures are added when the folder is
written (:func:`dynmap_cli.mapping.folder.write_map_folder`, :func:`dynmap_cli.io.report.write_reports`).
"""

from __future__ import annotations

from typing import Any

from dynmap_cli import __version__
from dynmap_cli.mapping.result import MapSummary, RunResult


def map_section(m: MapSummary) -> dict[str, Any]:
    """The ``map`` section."""
    geo = m.geometry
    return {
        "width": geo.width,
        "height": geo.height,
        "resolution": geo.resolution,
        "origin": [geo.x0, geo.y0, 0.0],
        "cells": geo.cells,
        "known_cells": m.known_cells,
        "occupied_cells": m.occupied_cells,
        "dynamic_cells": m.dynamic_cells,
        "dynamic_area_m2": float(m.dynamic_cells * geo.resolution**2),
        "events": m.events,
        **(
            {}
            if m.navigation is None
            else {
                "navigation": {
                    "known_cells": m.navigation[0],
                    "occupied_cells": m.navigation[1],
                    "free_cells": m.navigation[2],
                }
            }
        ),
    }


def build_report(r: RunResult) -> dict[str, Any]:
    """``report.json`` of ``r`` without the sections the writers add (outputs, areas, figures)."""
    out: dict[str, Any] = {"dynmap_version": __version__, "command": r.command, "inputs": list(r.inputs)}
    if r.sessions is not None:
        out["sessions"] = [
            {
                "map": s.map,
                "inputs": s.inputs,
                "keys": s.keys,
                "scans": s.scans,
                "processed_from": s.processed_from,
                "processed_to": s.processed_to,
            }
            for s in r.sessions
        ]
    out |= {
        "format": r.format,
        "storage": r.storage,
        "topics": {"scan": r.topics.scan, "odom": r.topics.odom, "tf": list(r.topics.tf), "map": r.topics.map},
        "fixed_frame": r.fixed_frame,
        "pose_source": r.pose_source,
        "messages": dict(r.messages),
        "scans": {
            "in_log": r.scans.in_log,
            "used": r.scans.used,
            "skipped": dict(r.scans.skipped),
            "skipped_total": r.scans.skipped_total,
        },
        "beams": _beams(r),
        "maps": {"used": r.maps.used, "skipped": dict(r.maps.skipped), "merges": r.maps.merges},
        "tf_problems": dict(r.tf_problems),
    }
    if r.notes is not None:
        out["notes"] = dict(r.notes)
    out |= {
        "time": {
            "log_start": r.time.log_start,
            "processed_from": r.time.processed_from,
            "processed_to": r.time.processed_to,
            "duration_s": r.time.duration_s,
        },
        "map": map_section(r.summary),
        "import": None
        if r.imported is None
        else {"path": r.imported.path, "encoding": r.imported.encoding, "with_stats": r.imported.with_stats},
        "estimator": r.estimator,
        "parameters": r.config.as_dict(),
        "timing": {
            "wall_s": r.timing.wall_s,
            "scans_per_s": r.timing.scans_per_s,
            "realtime_factor": r.timing.realtime_factor,
            **({} if r.timing.threads is None else {"threads": r.timing.threads}),
        },
    }
    if r.command == "process":
        out["salvage"] = r.salvage
        out.update(r.poses or {})
        out["input_files"] = r.input_files
    if r.resumed_from_s is not None:
        out["resumed_from_s"] = r.resumed_from_s
    if r.timeline is not None:
        out["timeline"] = dict(r.timeline)
    return out


def _beams(r: RunResult) -> dict[str, int]:
    """The beam counts: all of them for a run over a log, the report's older six fields otherwise."""
    if r.command == "process":
        return r.beams.as_dict()
    return {"beams": 0, "hits": 0, "nan": 0, "inf": 0, "below_min": 0, "beyond_max": 0}


__all__ = ["build_report", "map_section"]
