"""``dynmap merge``: fuse maps of one fixed frame by adding their statistics (core/merge.py)."""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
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
from dynmap_cli.io.fingerprint import content_key, file_fingerprint
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.outdir import check_output, output_lock
from dynmap_cli.io.report import map_summary, read_report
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
    g, sg = m.geometry, m.state.geometry
    if not (
        math.isclose(g.resolution, sg.resolution, rel_tol=1e-9)
        and math.isclose(g.x0, sg.x0, rel_tol=0.0, abs_tol=1e-6 * g.resolution)
        and math.isclose(g.y0, sg.y0, rel_tol=0.0, abs_tol=1e-6 * g.resolution)
    ):
        raise MapFileError(
            f"{m.path}: its resolution and origin ({g.resolution}, {g.x0}, {g.y0}) disagree with its "
            f"map.stats.npz ({sg.resolution}, {sg.x0}, {sg.y0}); refused"
        )
    if m.made_by != "markov":
        raise MapFileError(
            f"{m.path}: made with --estimator {m.made_by}, whose moving average cannot be merged; "
            "process the logs with the Markov estimator (the default)"
        )
    return m


@dataclass
class Partial:
    """Merged so far: the live state, the joined event log, and where each session came from."""

    live: MapState
    events: Events
    sources: list[dict[str, Any]] = field(default_factory=list)  # path, parameters, report


def partial_from_map(path: str | Path) -> Partial:
    """One session as a :class:`Partial` (for merging).

    Raises:
        DynmapError: see :func:`load_session`.
    """
    m = load_session(path)
    assert m.state is not None
    params = m.info.get("parameters")
    cfg = config_from_dict(params, source=str(m.path)) if isinstance(params, dict) else ProcessConfig()
    events = m.events or (np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32))
    report = read_report(m.path.parent) or {}
    source = {"path": str(m.path), "parameters": cfg.as_dict(), "report": report, "keys": session_keys(m, report)}
    return Partial(m.state, events, [source])


def session_keys(m: LoadedMap, report: dict[str, Any]) -> list[str]:
    """What identifies the sessions in a map: a hash of each log's content (of the statistics when unknown)."""
    if report.get("command") == "merge":
        keys = [str(k) for s in report.get("sessions") or [] for k in s.get("keys") or []]
        if keys and len(keys) >= len(report.get("sessions") or []):
            return keys
    elif report.get("input_files"):
        return [content_key(report["input_files"])]
    stats = m.path.parent / str(m.meta.get("stats", "map.stats.npz"))
    return [content_key([file_fingerprint(stats)])]


def combine(a: Partial, b: Partial, *, allow_duplicates: bool = False) -> Partial:
    """``a`` and ``b`` merged (associative and commutative up to the order of ``sources``).

    Raises:
        DynmapError: the grids do not fit, the sessions were processed with different ``--max-gap``,
            or a session is in both (unless ``allow_duplicates``).
    """
    gap_a = a.sources[0]["parameters"]["max_gap"]
    for src in b.sources:
        if not math.isclose(src["parameters"]["max_gap"], gap_a):
            raise DynmapError(
                f"{src['path']}: processed with --max-gap {src['parameters']['max_gap']}, "
                f"{a.sources[0]['path']} with {gap_a}; their observed times do not add up"
            )
    live = merge_states([a.live, b.live], what=[a.sources[0]["path"], b.sources[0]["path"]])
    if not allow_duplicates:
        seen = {k: src["path"] for src in a.sources for k in src.get("keys", [])}
        for src in b.sources:
            both = [seen[k] for k in src.get("keys", []) if k in seen]
            if both:
                raise DynmapError(
                    f"{src['path']}: holds a session that {both[0]} holds too (the same log content); "
                    "merging would count it twice (--allow-duplicates merges it anyway)"
                )
    t = np.concatenate([a.events[0], b.events[0]])
    order = np.argsort(t, kind="stable")
    events: Events = (
        t[order],
        np.concatenate([a.events[1], b.events[1]])[order],
        np.concatenate([a.events[2], b.events[2]])[order],
    )
    return Partial(live, events, a.sources + b.sources)


def finish(
    part: Partial, *, min_events: int | None = None, area_size: int | None = None
) -> tuple[MapState, ProcessConfig]:
    """The merged map (finalized by the Markov estimator) and the parameters used."""
    first = config_from_dict(part.sources[0]["parameters"], source=part.sources[0]["path"])
    cfg = replace(
        first,
        min_events=first.min_events if min_events is None else min_events,
        markov_area_size=first.markov_area_size if area_size is None else area_size,
        resolution=part.live.geometry.resolution,
        start=None,
        end=None,
    )
    result = part.live.copy()
    params = MarkovParams(max_gap=cfg.max_gap, min_events=cfg.min_events, area_size=cfg.markov_area_size)
    MarkovEstimator(params).finalize(result, part.live.last_scan_ns or 0)
    return result, cfg


def _merge_report(part: Partial, result: MapState, cfg: ProcessConfig, wall: float) -> dict[str, Any]:
    geo = result.geometry
    dyn = dynamic_cells(result.layers, "markov", cfg.thesis.dynamic_remove_time)
    sessions = []
    starts, ends, used, duration = [], [], 0, 0.0
    for src in part.sources:
        prev = src["report"]
        t = prev.get("time") or {}
        scans = int((prev.get("scans") or {}).get("used") or 0)
        sessions.append(
            {
                "map": src["path"],
                "inputs": prev.get("inputs", []),
                "keys": src.get("keys", []),
                "scans": scans,
                "processed_from": t.get("processed_from"),
                "processed_to": t.get("processed_to"),
            }
        )
        used += scans
        duration += float(t.get("duration_s") or 0.0)
        if t.get("processed_from") is not None:
            starts.append(float(t["processed_from"]))
        if t.get("processed_to") is not None:
            ends.append(float(t["processed_to"]))
    return {
        "dynmap_version": __version__,
        "command": "merge",
        "inputs": [src["path"] for src in part.sources],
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


def write_partial(
    part: Partial,
    out: str | Path,
    *,
    min_events: int | None = None,
    area_size: int | None = None,
    overwrite: bool = False,
    started: float | None = None,
) -> ProcessResult:
    """Finalize ``part`` and write it as a map folder (like ``dynmap process``) into ``out``.

    Raises:
        DynmapError: the output cannot be written.
    """
    t0 = time.perf_counter() if started is None else started
    result, cfg = finish(part, min_events=min_events, area_size=area_size)
    report = _merge_report(part, result, cfg, time.perf_counter() - t0)
    write_map_folder(Path(out), part.live, result, cfg, report, part.events, part.events, overwrite=overwrite)
    return ProcessResult(Path(out), report)


def merge_maps(
    paths: Sequence[str | Path],
    out: str | Path,
    *,
    min_events: int | None = None,
    area_size: int | None = None,
    overwrite: bool = False,
    allow_duplicates: bool = False,
) -> ProcessResult:
    """Merge the maps at ``paths`` (map.yaml of dynmap outputs) into the folder ``out``.

    Raises:
        DynmapError: a map cannot be read or merged, a session given twice (unless ``allow_duplicates``),
            an output over an input, or the output cannot be written.
    """
    started = time.perf_counter()
    if not paths:
        raise DynmapError("merge needs at least one map")
    check_output(Path(out), overwrite=overwrite, inputs=paths)
    with output_lock(Path(out)):
        # in time order: the observation pairs that join sessions are then between neighbours (docs/markov.md)
        parts = sorted((partial_from_map(p) for p in paths), key=lambda q: q.live.last_scan_ns or -1)
        part = functools.reduce(functools.partial(combine, allow_duplicates=allow_duplicates), parts)
        return write_partial(
            part, out, min_events=min_events, area_size=area_size, overwrite=overwrite, started=started
        )


__all__ = [
    "Partial",
    "combine",
    "finish",
    "load_session",
    "merge_maps",
    "partial_from_map",
    "session_keys",
    "write_partial",
]
