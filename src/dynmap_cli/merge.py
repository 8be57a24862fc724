"""``dynmap merge``: fuse maps of one fixed frame by adding their statistics (core/merge.py)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from dynmap_cli import __version__
from dynmap_cli.config import ProcessConfig, config_from_dict
from dynmap_cli.core.areas import dynamic_cells
from dynmap_cli.core.markov import MarkovEstimator, MarkovParams
from dynmap_cli.core.merge import merge_states
from dynmap_cli.core.state import MapState
from dynmap_cli.errors import DynmapError, MapFileError
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.report import map_summary
from dynmap_cli.process import Events, ProcessResult, write_map_folder

NS = 1_000_000_000


def load_session(path: str | Path) -> LoadedMap:
    """A map written by ``dynmap process`` (or ``merge``) with its Markov statistics.

    Raises:
        DynmapError: not readable, no ``map.stats.npz``, or made by the thesis estimator.
    """
    m = load_map(path)
    if m.state is None or m.output is None:
        raise MapFileError(
            f"{m.path}: no map.stats.npz beside it; merge adds dynmap's statistics, which only maps written "
            "by dynmap process have"
        )
    est = str(m.output.get("estimator", "thesis"))
    if est != "markov":
        raise MapFileError(
            f"{m.path}: made with --estimator {est}, whose moving average cannot be merged; "
            "process the logs with the Markov estimator (the default)"
        )
    return m


def _config(m: LoadedMap) -> ProcessConfig:
    params = m.info.get("parameters")
    if isinstance(params, dict):
        return config_from_dict(params, source=str(m.path))
    return ProcessConfig()


def _previous_report(m: LoadedMap) -> dict[str, Any] | None:
    path = m.path.parent / "report.json"
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def merge_loaded(
    maps: Sequence[LoadedMap], *, min_events: int | None = None, area_size: int | None = None
) -> tuple[MapState, MapState, ProcessConfig, Events]:
    """The merged live state, the merged map (finalized), the parameters used, and the joined event log.

    Raises:
        DynmapError: the maps cannot be merged (resolution, lattice, ``--max-gap`` differ).
    """
    cfgs = [_config(m) for m in maps]
    first = cfgs[0]
    for m, c in zip(maps[1:], cfgs[1:], strict=True):
        if not math.isclose(c.max_gap, first.max_gap):
            raise DynmapError(
                f"{m.path}: processed with --max-gap {c.max_gap}, {maps[0].path} with {first.max_gap}; "
                "their observed times do not add up"
            )
    cfg = replace(
        first,
        min_events=first.min_events if min_events is None else min_events,
        markov_area_size=first.markov_area_size if area_size is None else area_size,
        resolution=maps[0].geometry.resolution,
    )
    states = [m.state for m in maps if m.state is not None]
    live = merge_states(states, what=[str(m.path) for m in maps])
    result = live.copy()
    MarkovEstimator(
        MarkovParams(max_gap=cfg.max_gap, min_events=cfg.min_events, area_size=cfg.markov_area_size)
    ).finalize(result, live.last_scan_ns or 0)
    parts = [m.events for m in maps if m.events is not None]
    if parts:
        order = np.argsort(np.concatenate([p[0] for p in parts]), kind="stable")
        events: Events = (
            np.concatenate([p[0] for p in parts])[order],
            np.concatenate([p[1] for p in parts])[order],
            np.concatenate([p[2] for p in parts])[order],
        )
    else:
        events = (np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32))
    return live, result, cfg, events


def _merge_report(maps: Sequence[LoadedMap], result: MapState, cfg: ProcessConfig, wall: float) -> dict[str, Any]:
    geo = result.geometry
    dyn = dynamic_cells(result.layers, "markov", cfg.thesis.dynamic_remove_time)
    sessions = []
    starts, ends, used, duration = [], [], 0, 0.0
    for m in maps:
        prev = _previous_report(m) or {}
        t = prev.get("time") or {}
        scans = (prev.get("scans") or {}).get("used", m.state.scans if m.state is not None else 0)
        sessions.append(
            {
                "map": str(m.path),
                "inputs": prev.get("inputs", []),
                "scans": scans,
                "processed_from": t.get("processed_from"),
                "processed_to": t.get("processed_to"),
            }
        )
        used += int(scans or 0)
        duration += float(t.get("duration_s") or 0.0)
        if t.get("processed_from") is not None:
            starts.append(float(t["processed_from"]))
        if t.get("processed_to") is not None:
            ends.append(float(t["processed_to"]))
    return {
        "dynmap_version": __version__,
        "command": "merge",
        "inputs": [str(m.path) for m in maps],
        "sessions": sessions,
        "format": "map",
        "storage": "dynmap",
        "topics": {"scan": None, "odom": None, "tf": [], "map": None},
        "fixed_frame": None,
        "pose_source": None,
        "messages": {},
        "scans": {"in_log": None, "used": used, "skipped": {}, "skipped_total": 0},
        "beams": {"beams": 0, "hits": 0, "nan": 0, "inf": 0, "below_min": 0, "beyond_max": 0},
        "maps": {"used": 0, "skipped": {}, "merges": result.merges},
        "tf_problems": {},
        "time": {
            "log_start": min(starts) if starts else None,
            "processed_from": min(starts) if starts else None,
            "processed_to": max(ends) if ends else None,
            "duration_s": duration,
        },
        "map": map_summary(geo, result.layers["data"], dyn, int(result.layers["events"].sum())),
        "import": None,
        "estimator": "markov",
        "parameters": cfg.as_dict(),
        "timing": {"wall_s": round(wall, 3), "scans_per_s": None, "realtime_factor": None},
    }


def merge_maps(
    paths: Sequence[str | Path],
    out: str | Path,
    *,
    min_events: int | None = None,
    area_size: int | None = None,
    overwrite: bool = False,
) -> ProcessResult:
    """Merge the maps at ``paths`` (map.yaml of dynmap outputs) into the folder ``out``.

    Raises:
        DynmapError: a map cannot be read or merged, or the output cannot be written.
    """
    started = time.perf_counter()
    if not paths:
        raise DynmapError("merge needs at least one map")
    maps = [load_session(p) for p in paths]
    live, result, cfg, events = merge_loaded(maps, min_events=min_events, area_size=area_size)
    report = _merge_report(maps, result, cfg, time.perf_counter() - started)
    write_map_folder(Path(out), live, result, cfg, report, events, events, overwrite=overwrite)
    return ProcessResult(Path(out), report)


__all__ = ["load_session", "merge_loaded", "merge_maps"]
