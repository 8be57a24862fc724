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
   static surface (no cell of rules 1-3, hit in at least :data:`SURFACE_SHARE` of the scans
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
from dynmap_cli.core.markov.pairs import NB
from dynmap_cli.core.state import PAIR_COUNTS

#: each state observed at least this long (s)
MIN_STATE_S = 2.0
#: the new state still seen this long (s) after the change
HOLD_S = 10.0
#: a cell of no candidate hit in at least this share of the scans that saw it is a static surface (rule 4;
#: the traffic layer's walking paths are never hit in more than 30 %)
SURFACE_SHARE = 0.3
#: a moved object has at least this many cells ...
MIN_CELLS = 5
#: ... and spans at least this much (m, the diagonal of its bounding box)
MIN_EXTENT_M = 0.25
#: direction codes of the ``moved`` layer
APPEARED, REMOVED = 1, -1
DIRECTION = {APPEARED: "appeared", REMOVED: "removed"}
_EIGHT = np.ones((3, 3), bool)
#: the layers the rule reads
MOVED_READS = (
    "n_entry",
    "n_exit",
    "t_occ",
    "t_free",
    "visits",
    "hits",
    "m_head_state",
    "m_head_ns",
    "m_tail_state",
    "m_tail_ns",
    "m_moved_from_ns",
    "m_moved_to_ns",
)
#: the masks of :func:`moved_stages`
STAGES = ("removed_held", "appeared_held", "removed_local", "appeared_local", "removed", "appeared")


def _neighbours(idx: NDArray[np.int64], shape: tuple[int, ...]) -> NDArray[np.int64]:
    """The flat indices of the 8 neighbours of each flat cell index ``idx``, shape (len(idx), 8); -1 off the grid."""
    h, w = shape
    y, x = np.divmod(idx, w)
    out = np.full((idx.size, 8), -1, np.int64)
    k = 0
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx or dy:
                ny, nx = y + dy, x + dx
                ok = (ny >= 0) & (ny < h) & (nx >= 0) & (nx < w)
                out[ok, k] = ny[ok] * w + nx[ok]
                k += 1
    return out


def _any_at(values: NDArray[np.bool_], nb: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Per row of neighbour indices ``nb``, whether any neighbour on the grid has ``values`` (flat) set."""
    hit = np.where(nb >= 0, values[np.maximum(nb, 0)], False)
    return np.asarray(hit.any(axis=1))


def moved_stages(
    layers: dict[str, NDArray[Any]], resolution: float, *, surface_share: float = SURFACE_SHARE
) -> dict[str, NDArray[np.bool_]]:
    """The cells that pass each step of the rule (module docstring), per direction.

    ``surface_share``: the hit share of a static surface (rule 4; ``math.inf`` leaves that test out, to measure it).

    ``removed_held`` / ``appeared_held``: rules 1-3; ``removed_local`` / ``appeared_local``: and rule 4 (the
    one-cell neighbourhood); ``removed`` / ``appeared``: and rule 5 (an object): the moved-object cells.
    The rule is evaluated on the cells that changed once only, so it costs little beyond the masks it returns.
    """
    shape = layers["n_entry"].shape
    out = {name: np.zeros(shape, bool) for name in STAGES}
    if "m_moved_to_ns" not in layers or PAIR_COUNTS[0] not in layers:
        return out
    flat = {k: layers[k].reshape(-1) for k in (*MOVED_READS, *PAIR_COUNTS)}
    # rule 1, cheaply: one counted change, or none counted and a changed pair (checked exactly below)
    counted = flat["n_entry"].astype(np.int64) + flat["n_exit"]
    idx = np.flatnonzero((counted <= 1) & (flat["m_moved_to_ns"] >= 0))
    across = sum(flat[f"pair_{b}_01"][idx].astype(np.int64) + flat[f"pair_{b}_10"][idx] for b in range(NB))
    idx = idx[counted[idx] + across == 1]
    head, tail = flat["m_head_state"][idx], flat["m_tail_state"][idx]
    to = flat["m_moved_to_ns"][idx]
    t_occ, t_free = flat["t_occ"][idx], flat["t_free"][idx]
    held_new = np.where(tail == 1, t_occ, t_free)
    held_old = np.where(tail == 1, t_free, t_occ)
    ok = (tail >= 0) & ((head < 0) | (head != tail))  # rule 2
    ok &= (held_new >= MIN_STATE_S) & (held_old >= MIN_STATE_S)  # rule 3
    ok &= flat["m_tail_ns"][idx] - to >= round(HOLD_S * 1e9)
    idx, tail = idx[ok], tail[ok]
    removed, appeared = idx[tail == 0], idx[tail == 1]
    out["removed_held"].reshape(-1)[removed] = True
    out["appeared_held"].reshape(-1)[appeared] = True
    # rule 4: a surface one cell off (pose error) is no move. The removed side still has the surface next to
    # it, the appeared side had it next to it before; neither lies next to a static surface (a cell of no
    # candidate that many scans hit), whose filter may never have confirmed a state
    candidate = out["removed_held"].reshape(-1) | out["appeared_held"].reshape(-1)
    visits, hits = flat["visits"], flat["hits"]

    def beside_surface(nb: NDArray[np.int64]) -> NDArray[np.bool_]:
        if not math.isfinite(surface_share):
            return np.zeros(nb.shape[0], bool)
        c = np.maximum(nb, 0)
        surface = (nb >= 0) & ~candidate[c] & (visits[c] > 0) & (hits[c] >= surface_share * visits[c])
        return np.asarray(surface.any(axis=1))

    nb = _neighbours(removed, shape)
    keep = ~_any_at(flat["m_tail_state"] == 1, nb) & ~beside_surface(nb)
    out["removed_local"].reshape(-1)[removed[keep]] = True
    nb = _neighbours(appeared, shape)
    c = np.maximum(nb, 0)
    first_occupied = (nb >= 0) & (flat["m_head_state"][c] == 1) & (flat["m_head_ns"][c] >= 0)
    before = first_occupied & (flat["m_head_ns"][c] < flat["m_moved_from_ns"][appeared][:, None])
    keep = ~before.any(axis=1) & ~beside_surface(nb)
    out["appeared_local"].reshape(-1)[appeared[keep]] = True
    # rule 5: an object, not a speckle
    for name in ("removed", "appeared"):
        mask = out[f"{name}_local"]
        if not mask.any():
            continue
        labels, n = ndimage.label(mask, structure=_EIGHT)
        sizes = np.asarray(ndimage.sum_labels(mask, labels, np.arange(1, n + 1))).reshape(n)
        good = np.zeros(n + 1, bool)
        for k, sl in enumerate(ndimage.find_objects(labels)):
            if sl is not None:
                extent = math.hypot(sl[0].stop - sl[0].start, sl[1].stop - sl[1].start) * resolution
                good[k + 1] = sizes[k] >= MIN_CELLS and extent >= MIN_EXTENT_M
        out[name] = np.asarray(good[labels])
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
    # each area's cells as (rows, cols) within its bounding box: no whole-grid pass per area
    found: list[tuple[int, NDArray[np.int64], NDArray[np.int64], int]] = []
    for c in (REMOVED, APPEARED):
        labels, _n = ndimage.label(code == c, structure=_EIGHT)
        for k, sl in enumerate(ndimage.find_objects(labels)):
            if sl is None:
                continue
            ys, xs = np.nonzero(labels[sl] == k + 1)
            found.append((int(ys.size), ys + sl[0].start, xs + sl[1].start, c))
    found.sort(key=lambda f: -f[0])
    res = geometry.resolution
    areas = []
    for i, (size, ys, xs, c) in enumerate(found):
        aid = first_id + i
        out[ys, xs] = aid
        to = layers["m_moved_to_ns"][ys, xs] / 1e9
        frm = layers["m_moved_from_ns"][ys, xs] / 1e9
        held = (layers["m_tail_ns"][ys, xs] - layers["m_moved_to_ns"][ys, xs]) / 1e9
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
