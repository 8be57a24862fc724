"""``dynmap diff``: what changed between two maps, for people and for CI (exit 0 same, 1 different).

Both maps are put on the union of their extents (same resolution and cell
lattice, or ``--resample``: nearest neighbour onto the first map's lattice).
Occupancy classes follow each map's own YAML thresholds: occupied at
p >= ``occupied_thresh``, free at p <= ``free_thresh``, unknown where the map has
no value.  Reported (docs/diff.md):

- newly occupied (p crossed ``occupied_thresh`` upwards) and newly free (p
  crossed ``free_thresh`` downwards), both maps knowing the cell, and the change
  in p larger than ``--occupancy-tolerance``;
- newly known and newly unknown cells;
- dynamic areas added, removed and changed (matched by overlap; changed when the
  time until change moved by more than ``--rate-tolerance``, relative).

Connected regions of changed cells (8-neighbourhood) smaller than ``--min-area``
m² are ignored, and so are dynamic areas smaller than it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageDraw, ImageFont
from PIL.PngImagePlugin import PngInfo
from scipy import ndimage

from dynmap_cli import __version__
from dynmap_cli.bounds import DEFAULT_MAX_CELLS
from dynmap_cli.core.areas import Area, find_areas
from dynmap_cli.core.estimator import DEFAULT_REMOVE_TIME_MS
from dynmap_cli.core.grid import GridGeometry, place, resample_onto
from dynmap_cli.core.merge import union_geometry
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.outdir import atomic_file
from dynmap_cli.io.single_file import SOFTWARE

CLASSES = ("newly_occupied", "newly_free", "newly_known", "newly_unknown")
#: colours of the diff image (RGB)
COLOURS = {
    "newly_occupied": (220, 30, 30),
    "newly_free": (30, 170, 60),
    "newly_known": (40, 90, 230),
    "newly_unknown": (240, 160, 20),
    "area_added": (200, 0, 200),
    "area_removed": (0, 190, 200),
}
LABELS = {
    "newly_occupied": "newly occupied",
    "newly_free": "newly free",
    "newly_known": "newly known",
    "newly_unknown": "newly unknown",
    "area_added": "dynamic area added",
    "area_removed": "dynamic area removed",
}


_COMPARED = {"data", "dynamic", "events", "t_occ", "t_free", "n_entry", "n_exit"}


@dataclass
class Tolerances:
    """What does not count as a difference."""

    min_area: float = 0.0  # m²
    occupancy: float = 0.0  # change of p (0..1)
    rate: float = 0.5  # relative change of the time until change


@dataclass
class DiffResult:
    """The comparison, as written by ``--json``."""

    report: dict[str, Any]
    masks: dict[str, NDArray[np.bool_]] = field(default_factory=dict)
    geometry: GridGeometry | None = None
    background: NDArray[np.int8] | None = None

    @property
    def different(self) -> bool:
        """Whether anything differs beyond the tolerances."""
        return bool(self.report["different"])


def _thresholds(m: LoadedMap) -> tuple[float, float]:
    try:
        occ = float(m.meta.get("occupied_thresh", 0.65))
        free = float(m.meta.get("free_thresh", 0.196))
    except (TypeError, ValueError) as err:
        raise DynmapError(f"{m.path}: occupied_thresh / free_thresh are not numbers") from err
    return occ, free


def _drop_small(mask: NDArray[np.bool_], min_cells: float) -> tuple[NDArray[np.bool_], int]:
    """``mask`` without its 8-connected regions smaller than ``min_cells``; and the regions kept."""
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), bool))
    if n == 0:
        return mask, 0
    sizes = np.bincount(labels.reshape(-1))[1:]
    keep = np.concatenate([[False], sizes >= min_cells])
    return keep[labels], int(keep.sum())


def _area_dict(a: Area) -> dict[str, Any]:
    d = a.as_dict()
    return {k: d[k] for k in ("id", "cells", "area_m2", "centroid", "bbox", "time_until_change_s", "kind")}


def diff_maps(
    path_a: str | Path,
    path_b: str | Path,
    tol: Tolerances | None = None,
    *,
    resample: bool = False,
    max_cells: int = DEFAULT_MAX_CELLS,
) -> DiffResult:
    """Compare two maps (module docstring).

    Raises:
        DynmapError: a map cannot be read, or the grids do not fit (without ``resample``).
    """
    tol = tol or Tolerances()
    a, b = load_map(path_a, max_cells=max_cells), load_map(path_b, max_cells=max_cells)
    for m in (a, b):
        if abs(m.origin_yaw) > 1e-9:
            raise DynmapError(f"{m.path}: maps with a rotated origin (yaw {m.origin_yaw}) cannot be compared")
    ga, gb = a.geometry, b.geometry
    # only what the comparison reads (find_areas): not every layer of the statistics
    la, lb = ({k: v for k, v in m.layers().items() if k in _COMPARED} for m in (a, b))
    if resample:
        x0 = ga.x0 + math.floor((min(gb.x0, ga.x0) - ga.x0) / ga.resolution) * ga.resolution
        y0 = ga.y0 + math.floor((min(gb.y0, ga.y0) - ga.y0) / ga.resolution) * ga.resolution
        x1, y1 = max(ga.x1, gb.x1), max(ga.y1, gb.y1)
        geo = GridGeometry(
            ga.resolution,
            x0,
            y0,
            math.ceil((x1 - x0) / ga.resolution - 1e-9),
            math.ceil((y1 - y0) / ga.resolution - 1e-9),
        )
        pa = {k: place(v, ga, geo, -1 if k == "data" else 0) for k, v in la.items()}
        pb = {k: resample_onto(v, gb, geo, -1 if k == "data" else 0) for k, v in lb.items()}
    else:
        try:
            geo = union_geometry([ga, gb], what=[str(a.path), str(b.path)])
        except DynmapError as err:
            raise DynmapError(f"{err}; use --resample to compare them (nearest neighbour)") from err
        pa = {k: place(v, ga, geo, -1 if k == "data" else 0) for k, v in la.items()}
        pb = {k: place(v, gb, geo, -1 if k == "data" else 0) for k, v in lb.items()}
    cell_m2 = geo.resolution**2
    min_cells = tol.min_area / cell_m2 if tol.min_area > 0 else 0.0
    occ_a, free_a = _thresholds(a)
    occ_b, free_b = _thresholds(b)
    da, db = pa["data"].astype(np.int16), pb["data"].astype(np.int16)
    ka, kb = da >= 0, db >= 0
    p_a, p_b = da / 100.0, db / 100.0
    moved = np.abs(p_b - p_a) > tol.occupancy
    raw = {
        "newly_occupied": ka & kb & (p_a < occ_a) & (p_b >= occ_b) & moved,
        "newly_free": ka & kb & (p_a > free_a) & (p_b <= free_b) & moved,
        "newly_known": ~ka & kb,
        "newly_unknown": ka & ~kb,
    }
    masks: dict[str, NDArray[np.bool_]] = {}
    occupancy: dict[str, Any] = {}
    for name in CLASSES:
        mask, regions = _drop_small(raw[name], min_cells)
        masks[name] = mask
        n = int(mask.sum())
        occupancy[name] = {"cells": n, "m2": round(n * cell_m2, 4), "regions": regions}
    # dynamic areas, matched by overlap
    remove_a = int(a.meta.get("dynamic_remove_time", DEFAULT_REMOVE_TIME_MS))
    remove_b = int(b.meta.get("dynamic_remove_time", DEFAULT_REMOVE_TIME_MS))
    areas_a, lab_a = find_areas(pa, geo, a.made_by, remove_a, event_log=a.events)
    areas_b, lab_b = find_areas(pb, geo, b.made_by, remove_b, event_log=b.events)
    big_a = [x for x in areas_a if x.area_m2 >= tol.min_area]
    big_b = [x for x in areas_b if x.area_m2 >= tol.min_area]
    ids_b = {x.id for x in big_b}
    matched_b: set[int] = set()
    removed, changed, unchanged = [], [], 0
    for x in big_a:
        over = lab_b[(lab_a == x.id) & (lab_b > 0)]
        partners = [int(v) for v in np.unique(over) if int(v) in ids_b]
        if not partners:
            removed.append(_area_dict(x))
            continue
        best = max(partners, key=lambda v: int((over == v).sum()))
        matched_b.update(partners)
        y = next(z for z in big_b if z.id == best)
        ta, tb = x.time_until_change_s, y.time_until_change_s
        rel = (
            abs(tb - ta) / ta if ta > 0 and math.isfinite(ta) and math.isfinite(tb) else (0.0 if ta == tb else math.inf)
        )
        if rel > tol.rate:
            changed.append(
                {
                    "a": _area_dict(x),
                    "b": _area_dict(y),
                    "time_until_change_shift_s": round(tb - ta, 3),
                    "relative": round(rel, 4) if math.isfinite(rel) else None,
                }
            )
        else:
            unchanged += 1
    added = [_area_dict(y) for y in big_b if y.id not in matched_b]
    masks["area_added"] = np.isin(lab_b, [d["id"] for d in added]) if added else np.zeros(geo.shape, bool)
    masks["area_removed"] = np.isin(lab_a, [d["id"] for d in removed]) if removed else np.zeros(geo.shape, bool)
    different = any(occupancy[c]["cells"] > 0 for c in CLASSES) or bool(added or removed or changed)
    report = {
        "dynmap_version": __version__,
        "command": "diff",
        "a": {"path": str(a.path), "encoding": a.encoding, "estimator": a.made_by},
        "b": {"path": str(b.path), "encoding": b.encoding, "estimator": b.made_by},
        "grid": {"resolution": geo.resolution, "origin": [geo.x0, geo.y0], "width": geo.width, "height": geo.height},
        "resampled": resample,
        "tolerances": {"min_area_m2": tol.min_area, "occupancy": tol.occupancy, "rate": tol.rate},
        "occupancy": occupancy,
        "areas": {"added": added, "removed": removed, "changed": changed, "unchanged": unchanged},
        "different": different,
    }
    return DiffResult(report, masks, geo, pb["data"])


def format_diff(r: dict[str, Any]) -> str:
    """The text summary printed by ``dynmap diff``."""
    o, ar = r["occupancy"], r["areas"]
    lines = [f"{r['a']['path']} -> {r['b']['path']}: {'DIFFERENT' if r['different'] else 'same'}"]
    g = r["grid"]
    lines.append(f"  compared on {g['width']} x {g['height']} cells of {g['resolution']} m")
    for name in CLASSES:
        c = o[name]
        lines.append(f"  {LABELS[name]:<15} {c['cells']:>8} cells {c['m2']:>10.3f} m2 in {c['regions']} regions")
    lines.append(
        f"  dynamic areas: {len(ar['added'])} added, {len(ar['removed'])} removed, "
        f"{len(ar['changed'])} changed, {ar['unchanged']} unchanged"
    )
    for d in ar["added"]:
        lines.append(
            f"    + area at ({d['centroid'][0]:.2f}, {d['centroid'][1]:.2f}) m, {d['area_m2']:.3f} m2, {d['kind']}"
        )
    for d in ar["removed"]:
        lines.append(
            f"    - area at ({d['centroid'][0]:.2f}, {d['centroid'][1]:.2f}) m, {d['area_m2']:.3f} m2, {d['kind']}"
        )
    for c in ar["changed"]:
        x, y = c["a"], c["b"]
        lines.append(
            f"    ~ area at ({y['centroid'][0]:.2f}, {y['centroid'][1]:.2f}) m: time until change "
            f"{x['time_until_change_s']:.1f} s -> {y['time_until_change_s']:.1f} s"
        )
    t = r["tolerances"]
    lines.append(f"  tolerances: min area {t['min_area_m2']} m2, occupancy {t['occupancy']}, rate {t['rate']}")
    return "\n".join(lines)


def _software() -> PngInfo:
    """The PNG text chunk that marks the image as dynmap's (docs/robustness.md)."""
    info = PngInfo()
    info.add_text("Software", SOFTWARE)
    return info


def write_diff_image(result: DiffResult, path: str | Path) -> Path:
    """A PNG of the changes over the second map's occupancy, with a legend; written atomically.

    Raises:
        DynmapError: the image cannot be written.
    """
    assert result.background is not None
    data = result.background
    grey = np.where(data < 0, 205, 255 - np.clip(data, 0, 100).astype(np.int16) * 2).astype(np.uint8)
    rgb = np.repeat(grey[..., None], 3, axis=2)
    rgb[data < 0] = (200, 205, 215)
    for name in ("area_removed", "area_added", "newly_known", "newly_unknown", "newly_free", "newly_occupied"):
        rgb[result.masks[name]] = COLOURS[name]
    img = Image.fromarray(np.ascontiguousarray(rgb[::-1]))
    scale = max(1, min(4, 600 // max(img.width, img.height, 1)))
    if scale > 1:
        img = img.resize((img.width * scale, img.height * scale), Image.Resampling.NEAREST)
    font = ImageFont.load_default()
    row = 16
    legend_w, legend_h = 190, row * (len(COLOURS) + 1) + 8
    canvas = Image.new("RGB", (img.width + legend_w, max(img.height, legend_h)), "white")
    canvas.paste(img, (0, 0))
    draw = ImageDraw.Draw(canvas)
    x = img.width + 10
    draw.text((x, 4), "changes (first -> second)", fill="black", font=font)
    for i, (name, colour) in enumerate(COLOURS.items(), start=1):
        y = 4 + i * row
        draw.rectangle((x, y + 2, x + 12, y + 12), fill=colour, outline="black")
        draw.text((x + 18, y + 1), LABELS[name], fill="black", font=font)
    out = Path(path)
    try:
        with atomic_file(out) as tmp:
            canvas.save(tmp, format="PNG", pnginfo=_software())
    except OSError as err:  # raised by Pillow while writing
        raise DynmapError(f"{out}: cannot write the diff image ({err.strerror or err})") from err
    return out


__all__ = ["DiffResult", "Tolerances", "diff_maps", "format_diff", "write_diff_image"]
