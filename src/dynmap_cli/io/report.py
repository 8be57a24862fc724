"""Reports people read and CI parses: ``report.json``, ``report.md``, ``report.html`` and ``figures/``.

The figures are drawn with matplotlib (Agg, no display needed) and embedded in
``report.html`` as data URIs, so the HTML file stands alone.
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import json
import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LogNorm
from matplotlib.font_manager import FontProperties
from matplotlib.patches import Patch
from numpy.typing import NDArray
from PIL import Image

from dynmap_cli.core.areas import Area
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.markov.moved import APPEARED, REMOVED, MovedArea, moved_layer
from dynmap_cli.core.occupancy import shown_occupancy
from dynmap_cli.core.traffic import passes_per_hour, walking_path
from dynmap_cli.io.labels import LABEL_MAX, anchors, covered_cells, place_labels
from dynmap_cli.io.picture import (
    change_cmap,
    dynamic_mask,
    legend_handles,
    picture_rgb,
    pyplot,
    tick_label,
    time_norm,
    time_ticks,
)
from dynmap_cli.io.tod_figure import draw_time_of_day

MAX_AREA_PLOTS = 12
LABEL_FONT = 8
LABELS_FILE = "map_areas.json"
#: colours of the moved-object cells in map_areas.png (code -> RGB, legend label): blue and green, apart from the
#: orange-red time-until-change colours and from the greys of occupied, free and unknown
MOVED_COLOURS: dict[int, tuple[tuple[int, int, int], str]] = {
    REMOVED: ((31, 95, 208), "moved object: removed"),
    APPEARED: ((26, 158, 58), "moved object: appeared"),
}
FIGURES = ("map_areas", "change_rate", "coverage", "time_hist", "area_events")


def read_report(folder: Path) -> dict[str, Any] | None:
    """The ``report.json`` in ``folder``, or None when there is none or it cannot be read."""
    path = folder / "report.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _extent(geo: GridGeometry) -> tuple[float, float, float, float]:
    return (geo.x0, geo.x1, geo.y0, geo.y1)


#: a map figure shows at most this many cells along its longer side (a figure is about 900 pixels wide)
FIGURE_CELLS = 1000


def _shrink(a: NDArray[Any], fill: float, how: str = "max") -> NDArray[Any]:
    """``a`` (H, W) reduced by whole blocks to at most FIGURE_CELLS a side (block max or first cell), for drawing.

    Large maps would otherwise be resampled by matplotlib at full size (several
    float copies of every cell); small maps are returned as they are.
    """
    k = -(-max(a.shape) // FIGURE_CELLS)
    if k <= 1:
        return a
    if how == "first":
        return a[::k, ::k]
    h, w = -(-a.shape[0] // k) * k, -(-a.shape[1] // k) * k
    pad = np.full((h, w), fill, dtype=a.dtype)
    pad[: a.shape[0], : a.shape[1]] = a
    blocks = pad.reshape(h // k, k, w // k, k)
    if np.issubdtype(a.dtype, np.floating):
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN blocks stay NaN
            return np.asarray(np.nanmax(blocks, axis=(1, 3)))
    return np.asarray(blocks.max(axis=(1, 3)))


#: the figures' resolution and the margin kept around their tight box (matplotlib's default pad)
SAVE_DPI = 110
SAVE_PAD_INCHES = 0.1


def _save(fig: Any, path: Path, tight: Any = None) -> None:
    """Save cut to the figure's tight box (``tight``, padded, when already measured: no second layout pass)."""
    fig.savefig(path, dpi=SAVE_DPI, bbox_inches="tight" if tight is None else tight, pad_inches=SAVE_PAD_INCHES)
    pyplot().close(fig)


def draw_map_areas(
    path: Path,
    geo: GridGeometry,
    data: NDArray[np.int8],
    dyn: NDArray[np.uint32],
    areas: list[Area],
    labels: NDArray[np.int32],
    size: tuple[float, float],
    dynamic_time_max: int,
    remove_time: int,
    occupancy: NDArray[np.int8] | None = None,
    moved: NDArray[np.int8] | None = None,
    moved_areas: int = 0,
) -> dict[str, Any]:
    """``map_areas.png``: map.png's colours, the ``LABEL_MAX`` largest areas numbered (io/labels.py).

    ``occupancy`` is the navigation layer ``map.png`` draws (``shown_occupancy``), so
    both pictures show the same walls. ``moved`` is the moved-object layer (1 appeared,
    -1 removed; :func:`~dynmap_cli.core.markov.moved.moved_layer`), drawn in
    :data:`MOVED_COLOURS`, and ``moved_areas`` the number of moved-object areas (for the
    title). Writes the placed label boxes beside it (``map_areas.json``) and returns them.
    """
    mask = dynamic_mask(data, dyn, remove_time)
    norm = time_norm(dyn[mask].astype(np.float64) / 1000.0, dynamic_time_max)
    fig, ax = pyplot().subplots(figsize=size)
    rgb = picture_rgb(data, dyn, norm, remove_time, occupancy)
    shown_moved = [] if moved is None else [(c, d) for c, d in MOVED_COLOURS.items() if (moved == c).any()]
    for c, (colour, _label) in shown_moved:
        rgb[moved == c] = colour
    k = -(-max(rgb.shape[:2]) // FIGURE_CELLS)
    if k > 1:  # a large map: every k-th cell, as matplotlib's nearest resampling would show (without its copies)
        rgb = np.ascontiguousarray(rgb[::k, ::k])
    ax.imshow(rgb, origin="lower", extent=_extent(geo), interpolation="nearest")
    del rgb
    if mask.any():  # no colour bar without a dynamic cell: it would claim times no cell has
        bar = fig.colorbar(ScalarMappable(norm=norm, cmap=change_cmap()), ax=ax, shrink=0.7, pad=0.02)
        ticks = time_ticks(norm)
        bar.set_ticks(ticks, labels=[tick_label(t) for t in ticks])
        bar.minorticks_off()
        bar.set_label("time until change (s)\nlight: often, dark: seldom")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    numbered = areas[:LABEL_MAX]
    if len(areas) > len(numbered):
        title = f"{len(areas)} dynamic areas: the {len(numbered)} largest numbered, the others listed in the table"
    elif areas:
        title = f"{len(areas)} dynamic area{'s' if len(areas) != 1 else ''}, numbered as in the table"
    else:
        title = "No dynamic area"
    if moved_areas:
        title += f"; {moved_areas} moved object{'s' if moved_areas != 1 else ''}"
    ax.set_title(title, fontsize=10)
    fig.canvas.draw()
    below = 42.0 * fig.dpi / 100.0 / ax.get_window_extent().height  # under the x label
    handles = legend_handles() + [
        Patch(facecolor="#{:02x}{:02x}{:02x}".format(*colour), edgecolor="0.4", label=label)
        for _c, (colour, label) in shown_moved
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.0, -below), ncol=4, fontsize=8, frameon=False)
    to_px = ax.transData
    px_per_m = abs(to_px.transform((1.0, 0.0))[0] - to_px.transform((0.0, 0.0))[0])
    renderer = fig.canvas.get_renderer()
    font = FontProperties(size=LABEL_FONT)
    pad_px = 0.3 * LABEL_FONT * fig.dpi / 72.0
    sizes: dict[int, tuple[float, float]] = {}
    for a in numbered:
        w, h, _d = renderer.get_text_width_height_descent(str(a.id), font, ismath=False)
        sizes[a.id] = ((w + 2 * pad_px + 2) / px_per_m, (h + 2 * pad_px + 2) / px_per_m)
    points = anchors(labels, geo, [a.id for a in numbered])
    radius = {a.id: 0.5 * math.hypot(a.bbox[2] - a.bbox[0], a.bbox[3] - a.bbox[1]) for a in numbered}
    xl, yl = ax.get_xlim(), ax.get_ylim()
    placed = place_labels(geo, mask, points, sizes, radius, (xl[0], yl[0], xl[1], yl[1]))
    drawn = []
    for lab in placed:
        cx, cy = (lab.box[0] + lab.box[2]) / 2, (lab.box[1] + lab.box[3]) / 2
        note = ax.annotate(
            str(lab.id),
            lab.anchor,
            xytext=(cx, cy),
            textcoords="data",
            color="black",
            fontsize=LABEL_FONT,
            ha="center",
            va="center",
            bbox={"boxstyle": "square,pad=0.3", "fc": "white", "ec": "black", "lw": 0.6},
            arrowprops={"arrowstyle": "-", "color": "black", "lw": 0.7, "shrinkA": 0, "shrinkB": 1}
            if lab.leader
            else None,
        )
        drawn.append(note)
    ax.set_xlim(xl)
    ax.set_ylim(yl)
    # where the boxes and the map are in the PNG: drawn at the PNG's resolution and cut to the tight box, as
    # savefig does it
    fig.set_dpi(SAVE_DPI)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    tight = fig.get_tightbbox(renderer).padded(SAVE_PAD_INCHES)

    def png_box(extent: Any) -> list[float]:
        (x0, y0), (x1, y1) = extent.get_points() / fig.dpi
        return [round(v * SAVE_DPI, 1) for v in (x0 - tight.x0, tight.y1 - y1, x1 - tight.x0, tight.y1 - y0)]

    boxes_px = [png_box(note.get_bbox_patch().get_window_extent(renderer)) for note in drawn]
    axes_px = png_box(ax.get_window_extent(renderer))
    _save(fig, path, tight)
    with Image.open(path) as img:
        image = img.size
    labels_out = [{**lab.as_dict(), "box_px": b} for lab, b in zip(placed, boxes_px, strict=True)]
    sidecar = {
        "figure": path.name,
        "label_max": LABEL_MAX,
        "areas": len(areas),
        "image_px": list(image),
        "axes_px": axes_px,
        "axes_m": [round(v, 4) for v in (xl[0], yl[0], xl[1], yl[1])],
        "labels": labels_out,
        "unlabelled": [a.id for a in areas if a.id not in {lab.id for lab in placed}],
        "dynamic_cells": int(mask.sum()),
        "dynamic_cells_under_labels": covered_cells(mask, geo, [lab.box for lab in placed]),
    }
    (path.parent / LABELS_FILE).write_text(json.dumps(sidecar, indent=1) + "\n", encoding="utf-8")
    return sidecar


def make_figures(
    folder: Path,
    geo: GridGeometry,
    layers: dict[str, NDArray[Any]],
    areas: list[Area],
    labels: NDArray[np.int32],
    events: tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]],
    *,
    estimator: str,
    dynamic_time_max: int,
    remove_time: int,
    start_ns: int | None,
    moved_areas: int = 0,
) -> dict[str, Path]:
    """Draw the five figures (six with the Markov traffic layer) into ``folder``; returns their paths by name."""
    folder.mkdir(parents=True, exist_ok=True)
    out: dict[str, Path] = {}
    data = layers["data"]
    dyn = layers["dynamic"]
    size = (8, 8 * geo.height / max(geo.width, 1) + 0.6)
    size = (size[0], min(max(size[1], 3.0), 12.0))
    stats = estimator == "markov" and "t_occ" in layers

    # 1. the map with the largest areas numbered
    out["map_areas"] = folder / "map_areas.png"
    nav = shown_occupancy(layers, data)  # the occupancy of map.png
    moved_grid = moved_layer(layers, geo.resolution) if estimator == "markov" and "m_moved_to_ns" in layers else None
    draw_map_areas(
        out["map_areas"],
        geo,
        data,
        dyn,
        areas,
        labels,
        size,
        dynamic_time_max,
        remove_time,
        nav,
        moved=moved_grid,
        moved_areas=moved_areas,
    )
    del nav

    # 2. change rate, log scale
    fig, ax = pyplot().subplots(figsize=size)
    if stats:
        n = layers["n_entry"].astype(np.float64) + layers["n_exit"]
        t = layers["t_occ"] + layers["t_free"]
        with np.errstate(divide="ignore", invalid="ignore"):
            rate = np.where((dyn > 0) & (t > 0), n / np.where(t > 0, t, 1), np.nan)
            # cells whose changes were seen across gaps only, and walking-path cells (traffic): one change
            # per time until change (the rate their ``dynamic`` holds)
            rate = np.where((dyn > 0) & ~(rate > 0), 1000.0 / np.maximum(dyn, 1), rate)
    else:  # thesis, or a map without statistics: one change per time until change
        with np.errstate(divide="ignore"):
            rate = np.where((dyn > 0) & (dyn <= remove_time), 1000.0 / np.maximum(dyn, 1), np.nan)
    ax.imshow(
        _shrink(np.where(data >= 0, 0.85, 1.0), 1.0, "first"),
        origin="lower",
        extent=_extent(geo),
        cmap="gray",
        vmin=0,
        vmax=1,
    )
    rate = _shrink(rate, np.nan)
    finite = rate[np.isfinite(rate)]
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        im = ax.imshow(
            rate,
            origin="lower",
            extent=_extent(geo),
            cmap="viridis",
            interpolation="nearest",
            norm=LogNorm(vmin=lo, vmax=max(hi, lo * 1.0001)),
        )
        fig.colorbar(im, ax=ax, label="changes per second (log scale)", shrink=0.8)
    ax.set_title("Change rate of the dynamic cells")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    out["change_rate"] = folder / "change_rate.png"
    _save(fig, out["change_rate"])

    # 3. coverage: how long (Markov) or how often (thesis) each cell was observed
    fig, ax = pyplot().subplots(figsize=size)
    if stats:
        cover = layers["t_occ"] + layers["t_free"]
        label = "observed time (s)"
    elif "visits" in layers:
        cover = layers["visits"].astype(np.float64)
        label = "scans that observed the cell"
    else:
        cover = np.where(data >= 0, 1.0, 0.0)
        label = "known (no statistics beside this map)"
    cover = _shrink(np.where(cover > 0, cover, np.nan), np.nan)
    if np.isfinite(cover).any():
        im = ax.imshow(cover, origin="lower", extent=_extent(geo), cmap="magma", interpolation="nearest")
        fig.colorbar(im, ax=ax, label=label, shrink=0.8)
    ax.set_title("Observation coverage")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    out["coverage"] = folder / "coverage.png"
    _save(fig, out["coverage"])

    # 4. histogram of time until change
    fig, ax = pyplot().subplots(figsize=(7, 3.5))
    mask = dynamic_mask(data, dyn, remove_time)  # the cells map.png draws and the report counts
    values = dyn[mask].astype(np.float64) / 1000.0
    if values.size:
        lo, hi = max(values.min(), 1e-3), max(values.max(), 1e-3)
        bins = list(np.logspace(math.log10(lo), math.log10(hi * 1.001), 30)) if hi > lo else 10
        ax.hist(values, bins=bins, color="tab:red")
        if hi > lo:
            ax.set_xscale("log")
    ax.set_xlabel("time until change (s)")
    ax.set_ylabel("dynamic cells")
    ax.set_title(f"Time until change of {values.size} dynamic cells")
    out["time_hist"] = folder / "time_hist.png"
    _save(fig, out["time_hist"])

    # 5. per area: its events over time
    shown = areas[:MAX_AREA_PLOTS]
    fig, ax = pyplot().subplots(figsize=(8, 0.45 * max(len(shown), 1) + 1.5))
    t, ex, ey = events
    if t.size and shown:
        ix = np.floor((ex - geo.x0) / geo.resolution).astype(np.int64)
        iy = np.floor((ey - geo.y0) / geo.resolution).astype(np.int64)
        inside = (ix >= 0) & (ix < geo.width) & (iy >= 0) & (iy < geo.height)
        which = np.zeros(t.size, np.int32)
        which[inside] = labels[iy[inside], ix[inside]]
        t0 = start_ns if start_ns is not None else int(t.min())
        for row, a in enumerate(shown):
            sel = which == a.id
            ts = (t[sel] - t0) / 1e9
            ax.scatter(ts, np.full(ts.size, row), s=6, marker="|", color="tab:red")
        ax.set_yticks(range(len(shown)), [f"area {a.id} ({a.kind})" for a in shown])
        ax.invert_yaxis()
    ax.set_xlabel("time since the start of the log (s)")
    ax.set_title("Change events per area")
    out["area_events"] = folder / "area_events.png"
    _save(fig, out["area_events"])

    # 6. traffic (Markov): passes per observed hour, the walking paths outlined
    if stats and "n_pass" in layers:
        out["traffic"] = folder / "traffic.png"
        draw_traffic(out["traffic"], geo, layers, size)
    # 7. with a time profile: occupancy of the largest areas against the local hour (io/tod_figure.py)
    if draw_time_of_day(folder / "time_of_day.png", areas):
        out["time_of_day"] = folder / "time_of_day.png"
    return out


def draw_traffic(path: Path, geo: GridGeometry, layers: dict[str, NDArray[Any]], size: tuple[float, float]) -> None:
    """Passes per observed hour (log colour scale) over the known cells, walking-path cells outlined."""
    fig, ax = pyplot().subplots(figsize=size)
    data = layers["data"]
    ax.imshow(
        _shrink(np.where(data >= 0, 0.85, 1.0), 1.0, "first"),
        origin="lower",
        extent=_extent(geo),
        cmap="gray",
        vmin=0,
        vmax=1,
    )
    rate = passes_per_hour(layers).astype(np.float64)
    rate = _shrink(np.where(rate > 0, rate, np.nan), np.nan)
    finite = rate[np.isfinite(rate)]
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        im = ax.imshow(
            rate,
            origin="lower",
            extent=_extent(geo),
            cmap="plasma",
            interpolation="nearest",
            norm=LogNorm(vmin=lo, vmax=max(hi, lo * 1.0001)),
        )
        fig.colorbar(im, ax=ax, label="passes per observed hour (log scale)", shrink=0.8)
    walk = _shrink(walking_path(layers, geo.resolution).astype(np.float64), 0.0)
    if walk.any():
        ax.contour(walk, levels=[0.5], origin="lower", extent=_extent(geo), colors="tab:cyan", linewidths=0.8)
    ax.set_title("Traffic: brief passes over free cells, walking paths outlined")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    _save(fig, path)


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def areas_table(areas: list[dict[str, Any]]) -> list[str]:
    """Markdown table rows of the areas."""
    rows = [
        "| id | class | cells | m² | centroid (m) | time until change (s) | 90% interval (s) "
        "| area changes / observed (s) | occupancy | changes/cell |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for a in areas:
        iv = a["time_until_change_interval_s"]
        post = a.get("posterior")
        counts = "-" if post is None else f"{_fmt(post['changes'], 1)} / {_fmt(post['observed_s'], 1)}"
        if post is not None and "pairs" in post:  # changes seen across gaps drive the estimate
            counts += f"; {_fmt(post['changed_pairs'], 1)} of {_fmt(post['pairs'], 1)} pairs across gaps changed"
        phi = None if post is None else post.get("dispersion")
        if phi is not None and phi != 1.0:  # the interval follows how regular the dwells are
            counts += f"; dispersion {_fmt(phi, 3)}"
        rows.append(
            f"| {a['id']} | {a['kind']} | {a['cells']} | {_fmt(a['area_m2'], 3)} | "
            f"({a['centroid'][0]:.2f}, {a['centroid'][1]:.2f}) | {_fmt(a['time_until_change_s'])} | "
            f"{'-' if iv is None else _fmt(iv[0]) + ' - ' + _fmt(iv[1])} | {counts} | {_fmt(a['mean_occupancy'])} | "
            f"{_fmt(a['changes_per_cell'], 1)} |"
        )
    return rows


def _utc(t: float) -> str:
    """A time stamp (s since the epoch) as UTC date and time."""
    return dt.datetime.fromtimestamp(t, dt.UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-5]


#: 2000-01-01 UTC (s since the epoch): a change time before it is no wall time but a log clock counting from about
#: 0 (a CARMEN log, a simulator), shown as seconds from the start of the log
WALL_CLOCK_FROM_S = 946684800.0


def moved_table(areas: list[dict[str, Any]], start_s: float | None = None) -> list[str]:
    """Markdown table rows of the moved-object areas.

    The change times are UTC dates when they are wall time; when one is before :data:`WALL_CLOCK_FROM_S`,
    all are seconds from ``start_s`` (the log's first stamp; None: from the log clock's 0).
    """
    wall = all(min(a["changed_after_s"], a["changed_by_s"]) >= WALL_CLOCK_FROM_S for a in areas)
    unit = "UTC" if wall else "s from the start of the log"
    t0 = 0.0 if start_s is None else start_s

    def when(t: float) -> str:
        return _utc(t) if wall else f"{t - t0:.1f}"

    rows = [
        f"| id | direction | cells | m² | centroid (m) | changed after ({unit}) | changed by ({unit}) "
        "| new state held for (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for a in areas:
        rows.append(
            f"| {a['id']} | {a['direction']} | {a['cells']} | {_fmt(a['area_m2'], 3)} | "
            f"({a['centroid'][0]:.2f}, {a['centroid'][1]:.2f}) | {when(a['changed_after_s'])} | "
            f"{when(a['changed_by_s'])} | {_fmt(a['held_s'], 1)} |"
        )
    return rows


#: what the moved-objects table is (report.md and report.html)
MOVED_NOTE = (
    "Cells that changed once and held their new state (a box taken away or put down): no rate, so they are "
    "not dynamic areas. The change happened between the two times (the median cell's last sight of the old "
    "state and first sight of the new one), and how long the new state was seen after the change."
)


def moved_section(moved: Sequence[MovedArea]) -> dict[str, Any]:
    """The ``moved_objects`` section of ``report.json``."""
    return {
        "areas": len(moved),
        "cells": int(sum(a.cells for a in moved)),
        "appeared": sum(1 for a in moved if a.direction == "appeared"),
        "removed": sum(1 for a in moved if a.direction == "removed"),
        "list": [a.as_dict() for a in moved],
    }


#: what the areas table's numbers are (report.md and report.html)
AREAS_NOTE = (
    "Time until change and its 90% interval are the area's posterior (median and 5-95% quantiles); it counts "
    "the area's changes and the seconds it was observed (its median cell's, not a sum over cells: one door "
    "opening is one change however many cells saw it). Where the area's dwells are more or less regular than a "
    "memoryless door's, the interval is that of n/φ changes in T/φ seconds, with φ their dispersion (shown "
    'where it is not 1; docs/markov.md, "Dispersion"). Per-cell intervals are in map.stats.npz '
    "(rate_lambda_e_lo, ...), one per cell."
)


def _code(v: object) -> str:
    """``v`` as Markdown code, or ``-`` when there is none (a CARMEN log has no frames or map topic)."""
    return "-" if v is None else f"`{v}`"


def _log_start(r: dict[str, Any]) -> float | None:
    """The first stamp of the log of a report (s), or where its processing started; None if it has neither."""
    t = r.get("time") or {}
    v = t.get("log_start")
    v = t.get("processed_from") if v is None else v
    return None if v is None else float(v)


def _dash(v: object) -> str:
    """``v`` as it is, or ``-`` when a merged map has none (no log, no timing of its own)."""
    return "-" if v is None else str(v)


def pose_source_text(source: str | None) -> str:
    """``report.json`` ``pose_source`` for people: ``poses`` is the trajectory of ``--poses``."""
    if not source:
        return "-"
    return "the trajectory file (--poses)" if source == "poses" else source


def pose_lines(r: dict[str, Any]) -> list[str]:
    """What ``--poses`` and ``--refine-poses`` did, one line each (none without them)."""
    out = []
    p = r.get("poses")
    if p:
        out.append(
            f"poses from the trajectory {p['file']} ({p['format'].upper()}, {p['poses']} poses): "
            f"{p['scans_outside']} scans outside it, {p['scans_in_gaps']} in its gaps"
        )
    c = r.get("refine_poses")
    if c:
        tr, rot = c.get("translation_m"), c.get("rotation_deg")
        size = (
            f"; corrections median / p95 / max {100 * tr['median']:.1f} / {100 * tr['p95']:.1f} / "
            f"{100 * tr['max']:.1f} cm, {rot['median']:.2f} / {rot['p95']:.2f} / {rot['max']:.2f} deg"
            if isinstance(tr, dict) and isinstance(rot, dict)
            else ""
        )
        kept = sum(c["scans_kept"].values())
        out.append(
            f"poses refined (--refine-poses, matched against {c['matched_against']}): {c['scans_refined']} "
            f"scans refined, {kept} kept as they were{size}"
        )
    return out


def navigation_lines(m: dict[str, Any]) -> list[str]:
    """The navigation layer's counts of a ``map`` section (none for a map without its ray layers)."""
    nv = m.get("navigation")
    if not isinstance(nv, dict):
        return []
    return [
        f"navigation layer (map.png, export --grey): {nv['known_cells']} known, "
        f"{nv['occupied_cells']} occupied (>= 65), {nv['free_cells']} free (<= 19)"
    ]


def beams_line(r: dict[str, Any]) -> str:
    """The beam counts of a run over a log; a merged map read none (each session's report counts its own)."""
    command = r.get("command", "process")
    if command != "process":
        return f"beams: none read ({command} reads maps, not logs; each session's report counts its own)"
    b = r["beams"]
    return (
        f"beams: {b['beams']}, with a hit: {b['hits']}, NaN: {b['nan']}, inf: {b['inf']}, "
        f"below range_min: {b['below_min']}, beyond range limit: {b['beyond_max']}"
        + (f", no return (free space only, REP 117): {b['no_return']}" if "no_return" in b else "")
    )


def session_lines(r: dict[str, Any]) -> list[str]:
    """One line per session of a merged map: its map, its logs, its window and scans (none for a run over a log)."""
    out = []
    for k, sn in enumerate(r.get("sessions") or [], 1):
        a, b = sn.get("processed_from"), sn.get("processed_to")
        if not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
            window = "-"
        elif a < WALL_CLOCK_FROM_S:  # a log clock counting from about 0 (a CARMEN log, a simulator): no date
            window = f"{a:.1f} to {b:.1f} s ({b - a:.1f} s)"
        else:
            window = f"{_utc(a)} to {_utc(b)} UTC ({b - a:.1f} s)"
        out.append(
            f"session {k}: {sn.get('map')} (from {', '.join(sn.get('inputs') or []) or '-'}; log time {window}; "
            f"{sn.get('scans')} scans)"
        )
    return out


def report_markdown(r: dict[str, Any], figures: dict[str, str] | None = None) -> str:
    """``report.md``: the numbers of ``report.json`` for people."""
    m, s, t = r["map"], r["scans"], r["timing"]
    lines = [
        f"# dynmap {r.get('command', 'process')} report",
        "",
        f"- input: {', '.join(r['inputs'])} ({r['format']}, {r['storage']})",
        *(f"- {line}" for line in session_lines(r)),
        f"- topics: scan {_code(r['topics']['scan'])}, odometry {_code(r['topics']['odom'])}, "
        f"tf {', '.join('`' + x + '`' for x in r['topics']['tf']) or '-'}, map {_code(r['topics']['map'])}",
        f"- fixed frame: {_code(r['fixed_frame'])}, poses from: {pose_source_text(r['pose_source'])}",
        *(f"- {line}" for line in pose_lines(r)),
        f"- processed: {r['time']['duration_s']:.1f} s of log",
        f"- estimator: {r['estimator']}",
        "",
        "## Scans",
        "",
        f"- in the log: {_dash(s['in_log'])}, used: {s['used']}, skipped: {s['skipped_total']}",
    ]
    lines += [f"  - {n} {why}" for why, n in sorted(s["skipped"].items(), key=lambda kv: -kv[1])]
    lines += [
        f"- {beams_line(r)}",
        f"- messages read: {', '.join(f'{k} {v}' for k, v in sorted(r['messages'].items())) or '-'}",
    ]
    if r["tf_problems"]:
        lines += ["- TF problems (transforms ignored):"] + [f"  - {n} x {why}" for why, n in r["tf_problems"].items()]
    if r["maps"]["skipped"]:
        lines += ["- map messages skipped:"] + [f"  - {n} {why}" for why, n in r["maps"]["skipped"].items()]
    if r.get("notes"):
        lines += ["- used, but worth knowing:"] + [f"  - {n} {why}" for why, n in r["notes"].items()]
    for sv in r.get("salvage") or []:
        lines.append(
            f"- salvaged `{sv['path']}`: {sv['messages']} messages from {sv['bytes_read']} of {sv['bytes_total']} "
            f"bytes; {'stopped: ' + sv['stopped'] if sv['stopped'] else 'read to the end'}"
        )
        lines += [f"  - skipped {x}" for x in sv["chunks_skipped"] + sv["skipped_bytes"]]
    lines += [
        "",
        "## Map",
        "",
        f"- {m['width']} x {m['height']} cells at {m['resolution']} m, "
        f"origin ({m['origin'][0]:.2f}, {m['origin'][1]:.2f})",
        f"- known cells: {m['known_cells']}, occupied (>= 65): {m['occupied_cells']} (the thesis map `data`)",
        *(f"- {line}" for line in navigation_lines(m)),
        f"- dynamic cells: {m['dynamic_cells']} ({m['dynamic_area_m2']:.2f} m²), change events: {m['events']}",
        f"- slam-map merges: {r['maps']['merges']}",
        "",
        f"## Dynamic areas ({len(r.get('areas', []))})",
        "",
    ]
    areas = r.get("areas", [])
    if areas and r.get("estimator") == "markov":
        lines += [AREAS_NOTE, ""]
    lines += areas_table(areas[:50]) if areas else ["No dynamic area."]
    if len(areas) > 50:
        lines.append(f"\n{len(areas) - 50} smaller areas are in report.json.")
    if "moved_objects" in r:
        mv = r["moved_objects"]["list"]
        lines += ["", f"## Moved objects ({len(mv)})", ""]
        lines += [MOVED_NOTE, "", *moved_table(mv[:50], _log_start(r))] if mv else ["No moved object."]
        if len(mv) > 50:
            lines.append(f"\n{len(mv) - 50} smaller moved objects are in report.json.")
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{name}]({p})" for name, p in figures.items()]
    lines += [
        "",
        "## Timing",
        "",
        f"- wall time {_dash(t['wall_s'])} s (reading, replay and the finished map; writing the outputs "
        f"comes after), {_dash(t['scans_per_s'])} scans/s, {_dash(t['realtime_factor'])}x real time",
        "",
        "## Parameters",
        "",
        "```yaml",
        yaml.safe_dump(r["parameters"], sort_keys=True).rstrip(),
        "```",
        "",
    ]
    return "\n".join(lines)


def _md_to_html_table(rows: list[str]) -> str:
    head = [c.strip() for c in rows[0].strip("|").split("|")]
    body = [[c.strip() for c in row.strip("|").split("|")] for row in rows[2:]]
    out = ["<table><thead><tr>", *[f"<th>{html.escape(h)}</th>" for h in head], "</tr></thead><tbody>"]
    for row in body:
        out.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>")
    out.append("</tbody></table>")
    return "".join(out)


#: report.html of a folder written without figures (``dynmap batch --no-figures``)
NO_FIGURES_HTML = "<p>Not drawn (<code>--no-figures</code>); <code>dynmap report MAP_YAML</code> draws them.</p>"


def report_html(r: dict[str, Any], figures: dict[str, Path]) -> str:
    """A self-contained ``report.html`` (figures embedded as PNG data URIs)."""
    m, s = r["map"], r["scans"]
    titles = {
        "map_areas": f"Map with the {min(len(r.get('areas', [])), LABEL_MAX)} largest dynamic areas numbered",
        "change_rate": "Change rate",
        "coverage": "Observation coverage",
        "time_hist": "Time until change",
        "area_events": "Events over time per area",
    }
    imgs = []
    for name, path in figures.items():
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        imgs.append(
            f'<figure><img alt="{html.escape(titles.get(name, name))}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(titles.get(name, name))}</figcaption></figure>"
        )
    skipped = "".join(f"<li>{n} {html.escape(why)}</li>" for why, n in s["skipped"].items())
    notes = "".join(f"<li>{n} {html.escape(why)}</li>" for why, n in (r.get("notes") or {}).items())
    areas = r.get("areas", [])
    table = _md_to_html_table(areas_table(areas[:50])) if areas else "<p>No dynamic area.</p>"
    if len(areas) > 50:
        table += (
            f"<details><summary>{len(areas) - 50} smaller areas</summary>"
            f"{_md_to_html_table(areas_table(areas[50:]))}</details>"
        )
    esc = html.escape
    moved = ""
    if "moved_objects" in r:
        mv = r["moved_objects"]["list"]
        table = _md_to_html_table(moved_table(mv, _log_start(r)))
        body = f"<p>{esc(MOVED_NOTE)}</p>{table}" if mv else "<p>No moved object.</p>"
        moved = f"<h2>Moved objects ({len(mv)})</h2>\n{body}"
    title = esc(f"dynmap {r.get('command', 'process')} report: {', '.join(r['inputs'])}")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 70em; }}
table {{ border-collapse: collapse; }} td, th {{ border: 1px solid #ccc; padding: 0.2em 0.5em; }}
figure {{ display: inline-block; margin: 1em; vertical-align: top; }} img {{ max-width: 100%; }}
</style></head><body>
<h1>dynmap {esc(str(r.get("command", "process")))} report</h1>
<ul>
<li>input: {esc(", ".join(r["inputs"]))} ({esc(str(r["format"]))}, {esc(str(r["storage"]))})</li>
{"".join(f"<li>{esc(line)}</li>" for line in session_lines(r))}
<li>estimator: {esc(r["estimator"])}; fixed frame <code>{esc(str(r["fixed_frame"] or "-"))}</code>;
poses from {esc(pose_source_text(r["pose_source"]))}</li>
{"".join(f"<li>{esc(line)}</li>" for line in pose_lines(r))}
<li>processed {r["time"]["duration_s"]:.1f} s of log; scans used {s["used"]} of {_dash(s["in_log"])},
skipped {s["skipped_total"]}</li>
<li>{esc(beams_line(r))}</li>
<li>map {m["width"]} x {m["height"]} cells at {m["resolution"]} m; {m["known_cells"]} known,
{m["dynamic_cells"]} dynamic ({m["dynamic_area_m2"]:.2f} m²)</li>
{"".join(f"<li>{esc(line)}</li>" for line in navigation_lines(m))}
<li>wall time {_dash(r["timing"]["wall_s"])} s (reading, replay and the finished map; writing the outputs comes
after), {_dash(r["timing"]["realtime_factor"])}x real time</li>
</ul>
{"<h2>Skipped scans</h2><ul>" + skipped + "</ul>" if skipped else ""}
{"<h2>Used, but worth knowing</h2><ul>" + notes + "</ul>" if notes else ""}
<h2>Dynamic areas ({len(areas)})</h2>
{"<p>" + esc(AREAS_NOTE) + "</p>" if areas and r.get("estimator") == "markov" else ""}
{table}
{moved}
<h2>Figures</h2>
{"".join(imgs) or NO_FIGURES_HTML}
<h2>Parameters</h2>
<pre>{esc(json.dumps(r["parameters"], indent=1))}</pre>
</body></html>
"""


def write_reports(
    folder: Path,
    report: dict[str, Any],
    geo: GridGeometry,
    layers: dict[str, NDArray[Any]],
    events: tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]],
    areas: Sequence[Area],
    labels: NDArray[np.int32],
    *,
    moved: Sequence[MovedArea] | None = None,
    figures: bool = True,
) -> list[str]:
    """Draw the figures, write report.json/.md/.html; returns the file names written.

    ``areas`` are the map's dynamic areas and ``labels`` their label image (found by the caller);
    ``moved`` its moved-object areas (Markov maps; None: no such section). ``figures``: False draws
    no figure (``report.json`` then has ``"figures": {}``, the report no figure section, no ``figures/``).
    """
    estimator = report["estimator"]
    params = report["parameters"]["thesis"]
    remove = int(params["dynamic_remove_time"])
    report["areas"] = [a.as_dict() for a in areas]
    if moved is not None:
        report["moved_objects"] = moved_section(moved)
    if not figures:
        report["figures"] = {}
        (folder / "report.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        (folder / "report.md").write_text(report_markdown(report, {}), encoding="utf-8")
        (folder / "report.html").write_text(report_html(report, {}), encoding="utf-8")
        return ["report.json", "report.md", "report.html"]
    figs = make_figures(
        folder / "figures",
        geo,
        layers,
        list(areas),
        labels,
        events,
        estimator=estimator,
        dynamic_time_max=int(params["dynamic_time_max"]),
        remove_time=remove,
        start_ns=None if report["time"]["processed_from"] is None else round(report["time"]["processed_from"] * 1e9),
        moved_areas=0 if moved is None else len(moved),
    )
    rel = {name: f"figures/{p.name}" for name, p in figs.items()}
    report["figures"] = rel
    (folder / "report.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    (folder / "report.md").write_text(report_markdown(report, rel), encoding="utf-8")
    (folder / "report.html").write_text(report_html(report, figs), encoding="utf-8")
    return ["report.json", "report.md", "report.html", *rel.values(), f"figures/{LABELS_FILE}"]
