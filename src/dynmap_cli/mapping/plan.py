"""``dynmap plan``: a path through a dynamic map that weighs doors by their probability and change rate.

The graph and the search are in :mod:`dynmap_cli.core.plan`; this module reads the
map, turns its dynamic areas into gates, checks start and goal, and writes
``plan.json``, ``plan.md``, ``plan.png`` and ``plan.mcap`` (``nav_msgs/Path``).
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dynmap_cli import __version__
from dynmap_cli.core.markov.moved import moved_layer, moved_static
from dynmap_cli.core.plan import (
    FREE_THRESH,
    OCCUPIED_THRESH,
    Graph,
    Plan,
    build_graph,
    detours,
    search,
    with_observation,
)
from dynmap_cli.errors import DynmapError
from dynmap_cli.gates import GATE_MARGIN_M, grow_gates, map_gates
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.outdir import atomic_folder, check_output, map_files
from dynmap_cli.io.plan_outputs import write_path_mcap, write_plan_md, write_plan_png

CRITERIA = ("time", "probability")
NO_STATS_NOTE = (
    "the map has no map.stats.npz beside it: the gates' rates come from its dynamic layers (mean "
    "occupancy and time until change), not from its Markov statistics, and differ from those of the full map"
)
log = logging.getLogger("dynmap")
_OBSERVE = re.compile(r"^\s*(\d+)\s*=\s*(open|closed)\s*@\s*(.+?)\s*$", re.IGNORECASE)


@dataclass(frozen=True)
class PlanRequest:
    """What ``dynmap plan`` was asked."""

    start: tuple[float, float]
    goal: tuple[float, float]
    criterion: str = "time"
    speed: float = 0.5
    allow_unknown: bool = False
    slowdown: float = 1.0
    clearance: float = 0.0
    at: dt.datetime | None = None
    observe: tuple[str, ...] = ()
    gate_margin: float | None = None

    @property
    def margin(self) -> float:
        """How far (m) each gate grows over free cells: ``gate_margin``, by default max(clearance, 0.25 m)."""
        return self.gate_margin if self.gate_margin is not None else max(self.clearance, GATE_MARGIN_M)


def parse_time(text: str, at: dt.datetime | None) -> float:
    """A time of ``--observe`` as seconds on the plan's clock (0 = departure).

    A number is seconds from departure (``-20``: 20 s before leaving); ``HH:MM[:SS]`` is that
    time on the day of ``--at``; an ISO date and time is itself.  The last two need ``--at``.

    Raises:
        DynmapError: not a time, or a clock time without ``--at``.
    """
    try:
        t = float(text)
    except ValueError:
        pass
    else:
        if not math.isfinite(t):
            raise DynmapError(f"--observe time {text!r} is not a finite number of seconds")
        return t
    if at is None:
        raise DynmapError(f"--observe time {text!r} is a clock time; give --at (the departure) or seconds from it")
    try:
        if re.fullmatch(r"\d{1,2}:\d{2}(:\d{2}(\.\d+)?)?", text):
            when = dt.datetime.combine(at.date(), dt.time.fromisoformat(text), tzinfo=at.tzinfo)
        else:
            when = dt.datetime.fromisoformat(text)
    except ValueError as err:
        raise DynmapError(f"--observe time {text!r} is not a number, HH:MM[:SS] or an ISO date and time") from err
    if (when.tzinfo is None) != (at.tzinfo is None):
        raise DynmapError(f"--observe time {text!r} and --at must both have a time zone or both not")
    return (when - at).total_seconds()


def parse_observation(text: str, at: dt.datetime | None) -> tuple[int, bool, float]:
    """``AREA=open|closed@TIME`` as (area id, closed, plan time s).

    Raises:
        DynmapError: not in that form.
    """
    m = _OBSERVE.match(text)
    if not m:
        raise DynmapError(f"--observe {text!r} is not AREA=open|closed@TIME (e.g. 3=closed@-10 or 3=open@08:29:40)")
    return int(m.group(1)), m.group(2).lower() == "closed", parse_time(m.group(3), at)


def _check_numbers(request: PlanRequest) -> None:
    """Refuse non-finite or out-of-range numbers of ``request``.

    Raises:
        DynmapError: naming the option.
    """
    for name, value, positive in (
        ("--speed", request.speed, True),
        ("--slowdown", request.slowdown, False),
        ("--clearance", request.clearance, False),
        ("--gate-margin", request.gate_margin, False),
    ):
        if value is None:
            continue
        if not math.isfinite(value) or value < 0 or (positive and value == 0):
            want = "a positive" if positive else "a non-negative"
            raise DynmapError(f"{name} must be {want} finite number, not {value}")


def observations(texts: tuple[str, ...], at: dt.datetime | None, areas: set[int]) -> dict[int, tuple[bool, float]]:
    """The ``--observe`` options as {area: (closed, plan time s)}: the latest observation of each area.

    A gate uses one observation, the latest given (its state at that time is the best knowledge
    of the state at any later arrival).  Two different states of one area at the same time are refused.

    Raises:
        DynmapError: a malformed option, an unknown area, or a contradiction.
    """
    seen: dict[int, tuple[bool, float]] = {}
    for text in texts:
        area, closed, t = parse_observation(text, at)
        if area not in areas:
            raise DynmapError(f"--observe {text!r}: the map has no dynamic area {area} (dynmap areas lists them)")
        prev = seen.get(area)
        if prev is not None and prev[1] == t and prev[0] != closed:
            raise DynmapError(f"--observe {text!r}: area {area} is also observed the other way at the same time")
        if prev is None or t >= prev[1]:
            seen[area] = (closed, t)
    return seen


def _cell(
    m: LoadedMap,
    name: str,
    xy: tuple[float, float],
    graph: Graph,
    data: np.ndarray[Any, Any],
    *,
    allow_unknown: bool,
    clearance: float,
) -> tuple[int, int]:
    """The cell (row, col) of ``xy``; the error names ``name`` and why it cannot be used."""
    geo = m.geometry
    ix, iy = geo.world_to_cell(xy[0], xy[1])
    c, r = int(ix), int(iy)
    where = f"{name} ({xy[0]:g}, {xy[1]:g})"
    if not (0 <= c < geo.width and 0 <= r < geo.height):
        raise DynmapError(
            f"{m.path}: {where} is outside the map (x {geo.x0:.2f}..{geo.x1:.2f}, y {geo.y0:.2f}..{geo.y1:.2f} m)"
        )
    if not graph.passable[r, c]:
        v = int(data[r, c])
        if v > OCCUPIED_THRESH * 100:
            raise DynmapError(f"{m.path}: {where} is in an obstacle")
        if v >= 0 and (v < FREE_THRESH * 100 or allow_unknown):
            raise DynmapError(f"{m.path}: {where} is in an obstacle (within --clearance {clearance:g} m of one)")
        raise DynmapError(f"{m.path}: {where} is in unknown space (use --allow-unknown to plan through it)")
    return r, c


def _poses(m: LoadedMap, cells: list[tuple[int, int]]) -> list[dict[str, float]]:
    geo = m.geometry
    out = []
    for i, (r, c) in enumerate(cells):
        x, y = geo.cell_center(c, r)
        j = min(i + 1, len(cells) - 1)
        k = max(j - 1, 0)
        yaw = math.atan2(cells[j][0] - cells[k][0], cells[j][1] - cells[k][1]) if len(cells) > 1 else 0.0
        out.append({"x": round(float(x), 4), "y": round(float(y), 4), "yaw": round(yaw, 4)})
    return out


def _finite(v: float) -> float | None:
    return round(v, 4) if math.isfinite(v) else None


def _route(m: LoadedMap, plan: Plan) -> dict[str, Any]:
    return {
        "expected_time_s": _finite(plan.expected_time),
        "travel_time_s": _finite(plan.travel_time),
        "p_all_open": round(plan.p_all_open, 6),
        "length_m": round(_length(plan) * m.geometry.resolution, 3),
        "gates": [c.gate for c in plan.crossings],
    }


def _length(plan: Plan) -> float:
    a = np.asarray(plan.cells, dtype=np.float64)
    return float(np.hypot(*np.diff(a, axis=0).T).sum()) if len(a) > 1 else 0.0


def plan_route(
    map_yaml: str | Path, out: str | Path, request: PlanRequest, *, overwrite: bool = False
) -> dict[str, Any]:
    """Plan, write the outputs into the folder ``out``, return the content of ``plan.json``.

    Raises:
        DynmapError: unreadable map, bad option values, start or goal outside the map, in an
            obstacle or unknown space, or no path between them.
    """
    if request.criterion not in CRITERIA:
        raise DynmapError(f"unknown criterion {request.criterion!r} (time or probability)")
    _check_numbers(request)
    out = Path(out)
    check_output(out, overwrite=overwrite, inputs=[map_yaml])
    m = load_map(map_yaml)
    if abs(m.origin_yaw) > 1e-9:
        raise DynmapError(f"{m.path}: a rotated map origin (yaw {m.origin_yaw}) is not supported by plan")
    data = m.output["data"].astype(np.int8) if m.output is not None else m.data
    # a moved object is the new static state, not a gate: a box taken away is free, one put down occupied
    moved = moved_layer(m.layers(), m.geometry.resolution) if m.state is not None and m.made_by == "markov" else None
    if moved is not None:
        data = moved_static(data, moved)
    gates, core, areas = map_gates(m, margin=0.0, data=data)
    labels = grow_gates(core, data, request.margin, m.geometry.resolution)
    by_id = {g.id: g for g in gates}
    for area, (closed, t) in observations(request.observe, request.at, set(by_id)).items():
        by_id[area] = with_observation(by_id[area], closed, t)
    gates = [by_id[g.id] for g in gates]
    clock0 = 0.0
    if request.at is not None:
        midnight = request.at.replace(hour=0, minute=0, second=0, microsecond=0)
        clock0 = (request.at - midnight).total_seconds()
    res = m.geometry.resolution
    graph = build_graph(
        data,
        labels,
        gates,
        resolution=res,
        speed=request.speed,
        allow_unknown=request.allow_unknown,
        slowdown=request.slowdown,
        clearance_cells=math.ceil(request.clearance / res - 1e-9),
        clock0=clock0,
        core=core > 0,
    )
    unknown, clearance = request.allow_unknown, request.clearance
    start = _cell(m, "start", request.start, graph, data, allow_unknown=unknown, clearance=clearance)
    goal = _cell(m, "goal", request.goal, graph, data, allow_unknown=unknown, clearance=clearance)
    plans: dict[str, Plan] = {}
    for crit in (request.criterion, *(c for c in CRITERIA if c != request.criterion)):
        p = search(graph, start, goal, criterion=crit)
        if p is None and crit == request.criterion:
            raise DynmapError(
                f"{m.path}: no path from start {request.start} to goal {request.goal}"
                + ("" if request.allow_unknown else " through known free space (--allow-unknown may find one)")
            )
        if p is not None:
            plans[crit] = p
    plan = plans[request.criterion]
    other = detours(graph, plan, start, goal)
    crossings = []
    for cr in plan.crossings:
        d = other[cr.gate]
        detour = None
        if d is not None:
            detour = {
                "expected_time_s": _finite(d.expected_time),
                "extra_s": _finite(d.expected_time - plan.expected_time),
                "p_all_open": round(d.p_all_open, 6),
                "gates": [c.gate for c in d.crossings],
            }
        # the plan goes through every gate it crosses (waiting if it is blocked): under the time
        # criterion no detour is faster; under the probability criterion a faster one is less sure
        decision = "wait"
        crossings.append(
            {
                "gate": cr.gate,
                "arrival_s": round(cr.arrival, 3),
                "wait_before_try_s": round(cr.try_at - cr.arrival, 3),
                "p_blocked_at_arrival": round(cr.p_blocked, 6),
                "expected_wait_if_blocked_s": _finite(by_id[cr.gate].rates_at(clock0 + cr.try_at).expected_wait),
                "expected_delay_s": _finite(cr.delay),
                "decision": decision,
                "detour": detour,
            }
        )
    gate_rows = []
    for g, a in zip(gates, areas, strict=True):
        r = g.rates
        gate_rows.append(
            {
                "id": g.id,
                "class": g.kind,
                "cells": g.cells,
                "centroid": list(a.centroid),
                "p_blocked_long_run": round(r.occupancy, 6),
                "lambda_e": _finite(r.lambda_e),
                "lambda_x": _finite(r.lambda_x),
                "lambda_interval": [[_finite(v) for v in iv] for iv in g.rates_interval] if g.rates_interval else None,
                "expected_wait_s": _finite(r.expected_wait),
                "wait_1_over_mean_rate_s": _finite(r.plugin_wait),
                "slowdown_factor": round(1.0 + request.slowdown * r.occupancy, 4),
                "observation": None
                if g.observation is None
                else {"state": "closed" if g.observation.closed else "open", "t_s": g.observation.t},
            }
        )
    notes = []
    if m.state is None and gates:
        notes.append(NO_STATS_NOTE)
        log.warning("%s: %s", m.path, NO_STATS_NOTE)
    result: dict[str, Any] = {
        "dynmap_version": __version__,
        "map": str(m.path),
        "frame_id": "map",
        "criterion": request.criterion,
        "speed_m_s": request.speed,
        "slowdown": request.slowdown,
        "clearance_m": request.clearance,
        "allow_unknown": request.allow_unknown,
        "departure": request.at.isoformat() if request.at is not None else None,
        "rates": "whole day",
        "start": list(request.start),
        "goal": list(request.goal),
        "expected_time_s": _finite(plan.expected_time),
        "travel_time_s": _finite(plan.travel_time),
        "p_all_open": round(plan.p_all_open, 6),
        "length_m": round(_length(plan) * res, 3),
        "crossings": crossings,
        "routes": {k: _route(m, plans[k]) if k in plans else None for k in CRITERIA},
        "gates": gate_rows,
        "path": _poses(m, plan.cells),
        "notes": notes,
    }
    if moved is not None and moved.any():
        result["moved_objects"] = {
            "as": "the new static state",
            "removed_cells_free": int((moved < 0).sum()),
            "appeared_cells_occupied": int((moved > 0).sum()),
        }
    stamp_ns = int(request.at.timestamp() * 1e9) if request.at is not None else 0
    with atomic_folder(out, overwrite=overwrite, inputs=map_files(m.path, m.meta)) as tmp:
        (tmp / "plan.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        write_plan_md(tmp / "plan.md", result)
        write_plan_png(tmp / "plan.png", m, data, plans, request.criterion, result)
        write_path_mcap(tmp / "plan.mcap", result["path"], stamp_ns)
    return result
