"""Exact merging of sessions of one fixed frame (Markov statistics), on the union of their grids.

Additive layers are summed: the counting map (``visits``, ``hits``), the
observed times (``t_occ``, ``t_free``), the changes (``n_entry``, ``n_exit``) and
the change events (``events``).  Occupancy is recomputed from the summed
counting map; a cell no session observed keeps the most occupied value any input
knows (an imported map).  The filter state (``m_*``, ``laser_prev``) is taken per
cell from the session that observed the cell last, so a merged map resumes like
the latest session.  Sums, maxima and "latest" are associative and commutative,
so the order and the grouping of merges do not matter (ties on the time are
broken by the values themselves).  The observation pairs across gaps add, and
the tail of one session and the head of the next make one more pair
(:func:`~dynmap_cli.core.markov.pairs.merge_pairs`).

A merge equals one run over the sessions one after the other when they are more
than ``--max-gap`` apart: the Markov filter starts afresh after such a gap, so a
later session adds exactly what it adds as a separate run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.grid import GridGeometry, place
from dynmap_cli.core.markov.pairs import merge_pairs
from dynmap_cli.core.occupancy import L_CLAMP
from dynmap_cli.core.raycast import counting_map
from dynmap_cli.core.state import LAYERS, SLOT_PREFIX, MapState
from dynmap_cli.core.timeofday import SlotClock, add_slot_pairs, slot_layer_specs
from dynmap_cli.errors import DynmapError

#: additive counts that saturate at their dtype's maximum instead of refusing the merge (core/occupancy.PASS_MAX)
SATURATING = ("ray_passes", "ray_near_passes")
ADDITIVE = (
    "visits",
    "hits",
    "ray_visits",
    "ray_hits",
    "ray_passes",
    "ray_near_passes",
    "t_occ",
    "t_free",
    "n_entry",
    "n_exit",
    "events",
    "n_pass",
)
#: per-cell filter state, taken from the session that observed the cell last
LATEST = (
    "m_logodds",
    "m_state",
    "m_last_obs_ns",
    "m_last_flip_ns",
    "m_agree_ns",
    "m_contra_ns",
    "laser_prev",
    "tr_start_ns",
)


def union_geometry(geos: Sequence[GridGeometry], *, what: Sequence[str] | None = None) -> GridGeometry:
    """The smallest grid covering every grid of ``geos`` on their common cell lattice.

    Raises:
        DynmapError: the resolutions differ, or the grids' cells do not line up.
    """
    names = list(what) if what is not None else [f"map {i + 1}" for i in range(len(geos))]
    first = geos[0]
    res = first.resolution
    for g, name in zip(geos[1:], names[1:], strict=True):
        if not math.isclose(g.resolution, res, rel_tol=1e-9):
            raise DynmapError(f"{name}: resolution {g.resolution} differs from {res} ({names[0]}); maps must share it")
        for a, b, axis in ((g.x0, first.x0, "x"), (g.y0, first.y0, "y")):
            k = (a - b) / res
            if abs(k - round(k)) > 1e-6:
                off = abs(k - round(k)) * res
                raise DynmapError(
                    f"{name}: its cells are offset from those of {names[0]} by {off:.4f} m in {axis}; "
                    "the grids do not line up"
                )
    x0 = min(g.x0 for g in geos)
    y0 = min(g.y0 for g in geos)
    x1 = max(g.x1 for g in geos)
    y1 = max(g.y1 for g in geos)
    return GridGeometry(res, x0, y0, round((x1 - x0) / res), round((y1 - y0) / res))


def layer_fill(name: str) -> float:
    """The value of a cell never observed in layer ``name`` (per-slot statistics: 0)."""
    return 0 if name.startswith(SLOT_PREFIX) else LAYERS[name][1]


def _latest_key(layers: dict[str, NDArray[Any]]) -> NDArray[np.float64]:
    """A total order on a session's filter state per cell: time last observed, then the values."""
    return np.asarray(layers["m_last_obs_ns"], dtype=np.float64)


def merge_states(
    states: Sequence[MapState], *, what: Sequence[str] | None = None, clock: SlotClock | None = None
) -> MapState:
    """The merged live state of several sessions (see the module docstring).

    With a time profile, the per-slot statistics add too, and the pairs that join
    sessions go to the slot of their gap's midpoint under ``clock`` (of the sessions'
    profile and time zone).

    Raises:
        DynmapError: the grids do not share a resolution and a cell lattice, or the sessions'
            time profiles or time zones differ.
    """
    if not states:
        raise DynmapError("nothing to merge")
    names = list(what) if what is not None else [f"map {i + 1}" for i in range(len(states))]
    profile = (states[0].time_profile, states[0].timezone)
    for s, name in zip(states[1:], names[1:], strict=True):
        if (s.time_profile, s.timezone) != profile:
            raise DynmapError(
                f"{name}: time profile {s.time_profile} ({s.timezone}) differs from {profile[0]} ({profile[1]}) "
                f"of {names[0]}; their per-slot statistics do not add up"
            )
    if profile[0] != "none" and (clock is None or (clock.profile, clock.timezone) != profile):
        raise DynmapError(f"merging maps of time profile {profile[0]} needs its slot clock")
    geo = union_geometry([s.geometry for s in states], what=what)
    out = MapState.empty(geo)
    out.time_profile, out.timezone = profile
    placed = [{k: place(v, s.geometry, geo, layer_fill(k)) for k, v in s.layers.items()} for s in states]
    for k in ADDITIVE:
        dtype: Any = LAYERS[k][0]
        total: NDArray[Any] = np.zeros(geo.shape, np.float64 if np.issubdtype(dtype, np.floating) else np.uint64)
        for p in placed:
            total = total + p[k]
        if k in SATURATING:
            total = np.minimum(total, np.iinfo(dtype).max)
        if not np.issubdtype(dtype, np.floating) and total.max(initial=0) > np.iinfo(dtype).max:
            raise DynmapError(f"the merged {k!r} count overflows {np.dtype(dtype).name}")
        out.layers[k] = total.astype(dtype)
    # the navigation layer's clearing by beams without a return (it stops at cells held occupied, so a
    # joint run can differ): the sessions' counts add
    out.layers["ray_clear"] = np.minimum(
        sum(p["ray_clear"].astype(np.uint64) for p in placed), np.iinfo(np.uint32).max
    ).astype(np.uint32)
    # the navigation log-odds: independent evidence adds, within the clamp
    out.layers["ray_logodds"] = np.clip(
        sum(p["ray_logodds"].astype(np.float64) for p in placed), -L_CLAMP, L_CLAMP
    ).astype(np.float32)
    # the filter state of the session that observed each cell last (ties: larger log-odds, then state)
    key = np.stack([_latest_key(p) for p in placed])
    lo = np.stack([p["m_logodds"].astype(np.float64) for p in placed])
    st = np.stack([p["m_state"].astype(np.float64) for p in placed])
    order = np.lexsort((st, lo, key), axis=0)  # the last index along axis 0 is the largest (key, lo, st)
    best = order[-1]
    rows, cols = np.indices(geo.shape)
    for k in LATEST:
        stack = np.stack([p[k] for p in placed])
        out.layers[k] = stack[best, rows, cols]
    joins = merge_pairs(placed, out.layers)  # observation pairs across gaps, with the pair that joins two sessions
    if profile[0] != "none" and clock is not None:
        for k in slot_layer_specs(profile[0]):
            tot = sum(p[k].astype(np.int64) for p in placed)
            out.layers[k] = np.minimum(tot, np.iinfo(placed[0][k].dtype).max).astype(placed[0][k].dtype)
        add_slot_pairs(out.layers, clock, *joins)
    # occupancy: the summed counting map; elsewhere the most occupied value an input knows
    counted = np.empty(geo.shape, np.int8)
    counting_map(out.layers["visits"].reshape(-1), out.layers["hits"].reshape(-1), counted.reshape(-1))
    known = np.max(np.stack([p["data"] for p in placed]), axis=0)
    out.layers["data"] = np.where(out.layers["visits"] > 0, counted, known).astype(np.int8)
    out.scans = sum(s.scans for s in states)
    out.merges = sum(s.merges for s in states)
    last = [s.last_scan_ns for s in states if s.last_scan_ns is not None]
    out.last_scan_ns = max(last) if last else None
    return out


__all__ = ["ADDITIVE", "LATEST", "merge_states", "place", "union_geometry"]
