"""Sessions merged: maps of one fixed frame fused by adding their statistics (core/merge.py)."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dynmap_cli.bags.carmen import STAMPS_RAISED_NOTE
from dynmap_cli.config import ProcessConfig, config_from_dict
from dynmap_cli.core.areas import dynamic_cells
from dynmap_cli.core.markov import MarkovEstimator
from dynmap_cli.core.markov.surface import BESIDE_NOTE
from dynmap_cli.core.merge import merge_states
from dynmap_cli.core.nearhit import NEAR_NOTE
from dynmap_cli.core.occupancy import shown_occupancy
from dynmap_cli.core.state import MapState
from dynmap_cli.errors import DynmapError, MapFileError
from dynmap_cli.io.fingerprint import content_key, file_fingerprint
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.report import read_report
from dynmap_cli.localtime import LocalClock
from dynmap_cli.mapping.folder import ProcessResult, write_map_folder
from dynmap_cli.mapping.result import (
    Analysis,
    Events,
    MapInputs,
    MapSummary,
    RunResult,
    ScanCounts,
    Session,
    TimeSpan,
    Timing,
)
from dynmap_cli.mapping.run import markov_params
from dynmap_cli.replay import OUTSIDE_WINDOW

NS = 1_000_000_000
#: the notes a merge counts again on the merged statistics instead of adding up the sessions' counts
FINALIZE_NOTES = (BESIDE_NOTE, NEAR_NOTE)
#: the note of a merge that took sessions written before some statistics layers (a count of sessions)
OLD_SESSION_NOTE = (
    "sessions written by an older dynmap without the statistics layers {layers}: they were merged as "
    "empty, so what reads them (the navigation layer, the near-hit rule, traffic, changes across gaps) "
    "has only the other sessions' evidence"
)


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
    keys = session_keys(m, report, cfg)
    source = {
        "path": str(m.path),
        "parameters": cfg.as_dict(),
        "report": report,
        "keys": keys,
        "absent_layers": list(m.absent_layers),
    }
    return Partial(m.state, events, [source])


def session_spans(source: dict[str, Any]) -> list[tuple[float, float, list[str]]]:
    """The (first, last) scan times (s) and keys of the sessions in a map: a merged map's report's, else its own.

    A map processed from one log is one session from its first scan to its last, whatever gaps it holds.
    """
    report = source.get("report") or {}
    rows = report.get("sessions") if report.get("command") == "merge" else None
    if not rows:
        rows = [{**(report.get("time") or {}), "keys": source.get("keys", [])}]
    out = []
    for row in rows:
        a, b = row.get("processed_from"), row.get("processed_to")
        if a is not None and b is not None:
            out.append((float(a), float(b), [str(k) for k in row.get("keys") or []]))
    return out


def check_interleaved(parts: Sequence[Partial]) -> None:
    """Refuse a map whose sessions lie between two sessions of a merged map given with it.

    The merged map has already counted, at each cell, the pair that joined its two sessions; the one
    between them would need that pair replaced by two (docs/markov.md, "Revisits"), which the merged
    statistics cannot undo.

    Raises:
        DynmapError: naming both maps and the session's times.
    """
    spans = [[(src["path"], sp) for src in q.sources for sp in session_spans(src)] for q in parts]
    for i, outer in enumerate(spans):
        if len(outer) < 2:
            continue
        keys = [k for _p, (_a, _b, ks) in outer for k in ks]
        for j, inner in enumerate(spans):
            if i == j:
                continue
            for path, (a, b, own) in inner:
                if any(same_session(k, key) for k in own for key in keys):
                    continue  # the same session in both: the duplicate check names it
                if any(t1 < a for _p, (_t0, t1, _k) in outer) and any(t0 > b for _p, (t0, _t1, _k) in outer):
                    raise DynmapError(
                        f"{path}: its session ({a:.3f} .. {b:.3f} s) lies between two sessions of "
                        f"{outer[0][0]}, whose statistics already join them, so the merge would not be exact; "
                        "merge the maps of the sessions in one command"
                    )


def session_keys(m: LoadedMap, report: dict[str, Any], cfg: ProcessConfig | None = None) -> list[str]:
    """What identifies the sessions in a map: a hash of each log's content (of the statistics when unknown).

    A map of a time window of its log (``--start`` / ``--end``) carries the window after the hash
    (``HASH@START:END``, seconds, empty for an open end), so that windows of one log that do not overlap
    are different sessions (:func:`same_session`).
    """
    if report.get("command") == "merge":
        keys = [str(k) for s in report.get("sessions") or [] for k in s.get("keys") or []]
        if keys and len(keys) >= len(report.get("sessions") or []):
            return keys
    elif report.get("input_files"):
        key = content_key(report["input_files"])
        if cfg is not None and (cfg.start is not None or cfg.end is not None):
            key += f"@{'' if cfg.start is None else repr(cfg.start)}:{'' if cfg.end is None else repr(cfg.end)}"
        return [key]
    stats = m.path.parent / str(m.meta.get("stats", "map.stats.npz"))
    return [content_key([file_fingerprint(stats)])]


def same_session(a: str, b: str) -> bool:
    """Whether two session keys hold scans of the same log in common: the same content, windows that overlap."""
    ha, _, wa = a.partition("@")
    hb, _, wb = b.partition("@")
    if ha != hb:
        return False
    (sa, ea), (sb, eb) = _window(wa), _window(wb)
    return max(sa, sb) < min(ea, eb)


def _window(text: str) -> tuple[float, float]:
    """The (start, end) seconds of a key's window; the whole log when it has none."""
    if not text:
        return -math.inf, math.inf
    lo, _, hi = text.partition(":")
    try:
        return (float(lo) if lo else -math.inf), (float(hi) if hi else math.inf)
    except ValueError:
        return -math.inf, math.inf


def check_profile(part: Partial, profile: str | None, timezone: str | None) -> None:
    """Refuse sessions whose time profile or time zone is not the one asked for (``merge --time-profile``).

    Raises:
        DynmapError: naming the first map of another profile.
    """
    live = part.live
    if timezone is not None and profile is None and live.time_profile == "none":
        raise DynmapError(
            f"{part.sources[0]['path']}: made without --time-profile; --timezone {timezone} has no effect "
            "on maps without a time profile"
        )
    if (profile is not None and live.time_profile != profile) or (timezone is not None and live.timezone != timezone):
        asked = " ".join(f"--{k} {v}" for k, v in (("time-profile", profile), ("timezone", timezone)) if v is not None)
        raise DynmapError(
            f"{part.sources[0]['path']}: made with time profile {live.time_profile} ({live.timezone}), not "
            f"{asked}; its per-slot statistics cannot be made into those"
        )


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
    tp = a.live.time_profile
    clock = LocalClock(tp, a.live.timezone) if tp != "none" else None
    live = merge_states([a.live, b.live], what=[a.sources[0]["path"], b.sources[0]["path"]], clock=clock)
    if not allow_duplicates:
        seen = [(k, src["path"]) for src in a.sources for k in src.get("keys", [])]
        for src in b.sources:
            both = [path for k in src.get("keys", []) for key, path in seen if same_session(k, key)]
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
) -> tuple[MapState, ProcessConfig, dict[str, int]]:
    """The merged map (finalized by the Markov estimator), its parameters and the notes of its rules.

    The notes count the cells the rules kept from being dynamic (:meth:`MarkovEstimator.kept_notes`).
    """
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
    est = MarkovEstimator(markov_params(cfg))
    est.finalize(result, part.live.last_scan_ns or 0)
    return result, cfg, est.kept_notes()


def _merged_notes(part: Partial, kept: dict[str, int]) -> dict[str, int] | None:
    """The sessions' notes added up (what each could not use or learn), and the merged map's own counts."""
    total: dict[str, int] = {}
    per_log: dict[tuple[str, ...], int] = {}  # a fact of the log file: once per log, not once per session of it
    for src in part.sources:
        report = src.get("report") or {}
        for why, n in (report.get("notes") or {}).items():
            if why == STAMPS_RAISED_NOTE and isinstance(n, int):
                per_log[tuple(report.get("inputs") or ())] = n
            elif why not in FINALIZE_NOTES and isinstance(n, int):
                total[why] = total.get(why, 0) + n
    if per_log:
        total[STAMPS_RAISED_NOTE] = sum(per_log.values())
    total.update(kept)
    absent = sorted({name for src in part.sources for name in src.get("absent_layers") or ()})
    if absent:
        shown = ", ".join(absent[:4]) + (f" and {len(absent) - 4} more" if len(absent) > 4 else "")
        total[OLD_SESSION_NOTE.format(layers=shown)] = sum(1 for src in part.sources if src.get("absent_layers"))
    return total or None


def merged_result(
    part: Partial,
    live: MapState,
    result: MapState,
    cfg: ProcessConfig,
    wall: float,
    kept: dict[str, int] | None = None,
) -> RunResult:
    """The typed result of a merge: the sessions' scans and times added up."""
    sessions = []
    starts, ends, used, duration = [], [], 0, 0.0
    skipped: dict[str, int] = {}  # what each session skipped in its window: they add up
    for src in part.sources:
        prev = src["report"]
        t = prev.get("time") or {}
        scans = int((prev.get("scans") or {}).get("used") or 0)
        for why, n in ((prev.get("scans") or {}).get("skipped") or {}).items():
            # outside a session's --start/--end lie the scans of the other sessions: no skip of the merged map
            if isinstance(n, int) and why != OUTSIDE_WINDOW:
                skipped[why] = skipped.get(why, 0) + n
        sessions.append(
            Session(
                map=src["path"],
                inputs=prev.get("inputs", []),
                keys=src.get("keys", []),
                scans=scans,
                processed_from=t.get("processed_from"),
                processed_to=t.get("processed_to"),
            )
        )
        used += scans
        duration += float(t.get("duration_s") or 0.0)
        if t.get("processed_from") is not None:
            starts.append(float(t["processed_from"]))
        if t.get("processed_to") is not None:
            ends.append(float(t["processed_to"]))
    layers = result.layers
    remove = cfg.thesis.dynamic_remove_time
    return RunResult(
        notes=_merged_notes(part, kept or {}),
        command="merge",
        inputs=tuple(src["path"] for src in part.sources),
        estimator="markov",
        config=cfg,
        geometry=result.geometry,
        layers=layers,
        state=result,
        live=live,
        live_events=part.events,
        shown_events=part.events,
        summary=MapSummary.of(
            result.geometry,
            layers["data"],
            dynamic_cells(layers, "markov", remove),
            int(layers["events"].sum()),
            shown_occupancy(layers, layers["data"]),
        ),
        analysis=Analysis.of(
            layers, result.geometry, "markov", remove, time_profile=result.time_profile, event_log=part.events
        ),
        sessions=tuple(sessions),
        scans=ScanCounts(None, used, skipped),
        maps=MapInputs(0, {}, result.merges),
        time=TimeSpan(
            min(starts) if starts else None,
            min(starts) if starts else None,
            max(ends) if ends else None,
            duration,
        ),
        timing=Timing(round(wall, 3), None, None),
    )


def write_partial(
    part: Partial,
    out: str | Path,
    *,
    min_events: int | None = None,
    area_size: int | None = None,
    overwrite: bool = False,
    started: float | None = None,
    figures: bool = True,
) -> ProcessResult:
    """Finalize ``part`` and write it as a map folder (like ``dynmap process``) into ``out``.

    ``figures``: False leaves the report's figures out (``dynmap report`` draws them later).

    Raises:
        DynmapError: the output cannot be written.
    """
    t0 = time.perf_counter() if started is None else started
    result, cfg, kept = finish(part, min_events=min_events, area_size=area_size)
    run = merged_result(part, part.live, result, cfg, time.perf_counter() - t0, kept)
    return write_map_folder(Path(out), run, overwrite=overwrite, figures=figures)


__all__ = [
    "Partial",
    "check_profile",
    "combine",
    "finish",
    "load_session",
    "merged_result",
    "partial_from_map",
    "session_keys",
    "write_partial",
]
