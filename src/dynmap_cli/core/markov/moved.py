"""Moved objects: cells that changed once and then held their new state (docs/markov.md, "Moved objects").

A box taken away or put down changes its cells once.  That is no rate: a
two-state chain fitted to one change says nothing about the next, so such cells
are not dynamic (no time until change); they are a *moved object*, with the time
of the change and its direction (appeared: free -> occupied; removed: occupied ->
free).  A cell is a moved-object cell when

1. it changed exactly once: n_entry + n_exit + the changed pairs across gaps is 1
   (a change seen while watching, or one that happened while nobody watched);
2. its first confirmed state is the old one and its latest confirmed state the
   new one (``m_head_state``, ``m_tail_state``);
3. both states were held: each observed at least :data:`MIN_STATE_S` seconds
   (``t_free``, ``t_occ``; with one change, the time in the old state is before the
   change and the time in the new one after it), and the new state was still seen
   at least :data:`HOLD_S` after the change (``m_tail_ns - m_moved_to_ns``);
4. the evidence one cell around it does not explain the change as the same surface
   seen one cell off (a pose error): a *removed* cell has no neighbour (8-neighbourhood)
   whose latest confirmed state is occupied, an *appeared* cell no neighbour that was
   first confirmed occupied before the change, and neither has a neighbour that is a
   static surface (never changed, hit in at least :data:`SURFACE_SHARE` of the scans
   that saw it: the filter of a wall seen in sparse scans may never confirm a state);
5. it lies in a connected group (8-neighbourhood) of such cells of the same direction
   that is an object, not a speckle: at least :data:`MIN_CELLS` cells and
   :data:`MIN_EXTENT_M` across.

Everything is computed from the additive statistics, the head and tail of each
cell and the time of its latest change, which ``merge`` and ``--import`` keep
exactly, so a merged or resumed map has the moved objects of one run.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.markov.pairs import changed_pairs
from dynmap_cli.core.state import PAIR_COUNTS

#: each state observed at least this long (s)
MIN_STATE_S = 2.0
#: the new state still seen this long (s) after the change
HOLD_S = 10.0
#: a cell that never changed and was hit in at least this share of the scans that saw it is a static surface
#: (as the traffic layer's walking paths, which are never hit in more than 30 %)
SURFACE_SHARE = 0.3
#: a moved object has at least this many cells ...
MIN_CELLS = 5
#: ... and spans at least this much (m, the diagonal of its bounding box)
MIN_EXTENT_M = 0.25
#: direction codes of the ``moved`` layer
APPEARED, REMOVED = 1, -1
DIRECTION = {APPEARED: "appeared", REMOVED: "removed"}
_EIGHT = np.ones((3, 3), bool)
#: the masks of :func:`moved_stages`
STAGES = ("removed_held", "appeared_held", "removed_local", "appeared_local", "removed", "appeared")


def _any_neighbour(mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Cells with at least one of their 8 neighbours in ``mask`` (the cell itself not counted)."""
    ring = _EIGHT.copy()
    ring[1, 1] = False
    return np.asarray(ndimage.binary_dilation(mask, structure=ring) if mask.any() else np.zeros_like(mask))


def _earlier_neighbour(
    occupied_at: NDArray[np.int64], when: NDArray[np.int64], candidates: NDArray[np.bool_]
) -> NDArray[np.bool_]:
    """Candidate cells with a neighbour whose ``occupied_at`` (>= 0) lies before the cell's own ``when``."""
    h, w = occupied_at.shape
    big = np.iinfo(np.int64).max
    pad = np.pad(np.where(occupied_at >= 0, occupied_at, big), 1, constant_values=big)
    first = np.full((h, w), big, np.int64)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx or dy:
                first = np.minimum(first, pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w])
    return np.asarray(candidates & (first < when))


def moved_stages(
    layers: dict[str, NDArray[Any]], resolution: float, *, surface_share: float = SURFACE_SHARE
) -> dict[str, NDArray[np.bool_]]:
    """The cells that pass each step of the rule (module docstring), per direction.

    ``surface_share``: the hit share of a static surface (rule 4; ``math.inf`` leaves that test out, to measure it).

    ``removed_held`` / ``appeared_held``: rules 1-3; ``removed_local`` / ``appeared_local``: and rule 4 (the
    one-cell neighbourhood); ``removed`` / ``appeared``: and rule 5 (an object): the moved-object cells.
    """
    shape = layers["n_entry"].shape
    none = np.zeros(shape, bool)
    if "m_moved_to_ns" not in layers or PAIR_COUNTS[0] not in layers:
        return dict.fromkeys(STAGES, none)
    changes = layers["n_entry"].astype(np.float64) + layers["n_exit"] + changed_pairs(layers)
    head, tail = layers["m_head_state"], layers["m_tail_state"]
    to, tail_ns = layers["m_moved_to_ns"], layers["m_tail_ns"]
    once = (changes == 1) & (to >= 0) & (tail >= 0) & ((head < 0) | (head != tail))
    held_new = np.where(tail == 1, layers["t_occ"], layers["t_free"])
    held_old = np.where(tail == 1, layers["t_free"], layers["t_occ"])
    held = (held_new >= MIN_STATE_S) & (held_old >= MIN_STATE_S) & (tail_ns - to >= round(HOLD_S * 1e9))
    out = {"removed_held": once & held & (tail == 0), "appeared_held": once & held & (tail == 1)}
    # a surface one cell off (pose error) is no move: the removed side still has the surface next to it,
    # the appeared side had it next to it before; and neither lies next to a static surface (a cell of
    # no candidate that many scans hit), whose filter may never have confirmed a state
    visits = layers["visits"].astype(np.float64)
    candidate = out["removed_held"] | out["appeared_held"]
    static = np.zeros(shape, bool)
    if math.isfinite(surface_share):
        static = ~candidate & (visits > 0) & (layers["hits"] >= surface_share * visits)
    beside = _any_neighbour(static)
    out["removed_local"] = out["removed_held"] & ~_any_neighbour(tail == 1) & ~beside
    first_occupied = np.where(head == 1, layers["m_head_ns"], -1)
    appeared = out["appeared_held"]
    earlier = _earlier_neighbour(first_occupied, layers["m_moved_from_ns"], appeared)
    out["appeared_local"] = appeared & ~earlier & ~beside
    for name in ("removed", "appeared"):
        mask = out[f"{name}_local"]
        labels, n = ndimage.label(mask, structure=_EIGHT)
        keep = np.zeros(n + 1, bool)
        if n:
            sizes = np.asarray(ndimage.sum_labels(mask, labels, np.arange(1, n + 1))).reshape(n)
            for k, sl in enumerate(ndimage.find_objects(labels)):
                if sl is not None:
                    extent = math.hypot(sl[0].stop - sl[0].start, sl[1].stop - sl[1].start) * resolution
                    keep[k + 1] = sizes[k] >= MIN_CELLS and extent >= MIN_EXTENT_M
        out[name] = np.asarray(keep[labels])
    return out


def moved_layer(layers: dict[str, NDArray[Any]], resolution: float) -> NDArray[np.int8]:
    """The moved-object cells of a map's Markov layers: :data:`APPEARED`, :data:`REMOVED` or 0 (module docstring)."""
    st = moved_stages(layers, resolution)
    out = np.zeros(layers["n_entry"].shape, np.int8)
    out[st["removed"]] = REMOVED
    out[st["appeared"]] = APPEARED
    return out


@dataclass
class MovedArea:
    """One moved-object area: a connected group of moved-object cells that changed the same way."""

    id: int
    cells: int
    area_m2: float
    centroid: tuple[float, float]
    bbox: tuple[float, float, float, float]
    direction: str
    #: the median cell's change happened after this time (the old state last seen), s since the epoch
    changed_after_s: float
    #: ... and by this one (the new state first seen)
    changed_by_s: float
    #: the earliest and latest of the cells' ``changed_by_s``
    changed_by_range_s: tuple[float, float]
    #: the median cell's new state was still seen this long after the change (s)
    held_s: float
    kind: str = "moved object"

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


def moved_layers(layers: dict[str, NDArray[Any]], resolution: float) -> dict[str, NDArray[Any]]:
    """The moved-object grid layer of ``map.stats.npz`` (``layer_moved``): 1 appeared, -1 removed, 0 none.

    float32, as the other grid fields of an export; when each cell changed is in the statistics
    (``state_m_moved_from_ns``, ``state_m_moved_to_ns``).
    """
    return {"moved": moved_layer(layers, resolution).astype(np.float32)}


def moved_static(data: NDArray[np.int8], code: NDArray[np.int8]) -> NDArray[np.int8]:
    """Occupancy ``data`` (0..100, -1 unknown) with each moved object in its new state: removed free, appeared 100."""
    out = np.where(code == REMOVED, 0, data)
    return np.asarray(np.where(code == APPEARED, 100, out), np.int8)


def find_moved_areas(
    layers: dict[str, NDArray[Any]], geometry: GridGeometry, first_id: int = 1
) -> tuple[list[MovedArea], NDArray[np.int32]]:
    """Moved-object areas, largest first (ids from ``first_id``), and their label image (0 = none)."""
    code = moved_layer(layers, geometry.resolution)
    out = np.zeros(code.shape, np.int32)
    found: list[tuple[int, NDArray[np.bool_], int]] = []
    for c in (REMOVED, APPEARED):
        labels, n = ndimage.label(code == c, structure=_EIGHT)
        for k in range(1, n + 1):
            part = labels == k
            found.append((int(part.sum()), part, c))
    found.sort(key=lambda f: -f[0])
    res = geometry.resolution
    areas = []
    for i, (size, part, c) in enumerate(found):
        aid = first_id + i
        out[part] = aid
        ys, xs = np.nonzero(part)
        to = layers["m_moved_to_ns"][part] / 1e9
        frm = layers["m_moved_from_ns"][part] / 1e9
        held = (layers["m_tail_ns"][part] - layers["m_moved_to_ns"][part]) / 1e9
        areas.append(
            MovedArea(
                id=aid,
                cells=size,
                area_m2=size * res * res,
                centroid=(
                    round(geometry.x0 + (float(xs.mean()) + 0.5) * res, 3),
                    round(geometry.y0 + (float(ys.mean()) + 0.5) * res, 3),
                ),
                bbox=(
                    round(geometry.x0 + int(xs.min()) * res, 3),
                    round(geometry.y0 + int(ys.min()) * res, 3),
                    round(geometry.x0 + (int(xs.max()) + 1) * res, 3),
                    round(geometry.y0 + (int(ys.max()) + 1) * res, 3),
                ),
                direction=DIRECTION[c],
                changed_after_s=round(float(np.median(frm)), 3),
                changed_by_s=round(float(np.median(to)), 3),
                changed_by_range_s=(round(float(to.min()), 3), round(float(to.max()), 3)),
                held_s=round(float(np.median(held)), 3),
            )
        )
    return areas, out
