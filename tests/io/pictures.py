"""Helpers for the picture tests: the colour bar in a screenshot or PNG, the label boxes of a report."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.io.labels import LABEL_MAX, Label, covered_cells, overlaps
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.io.picture import change_cmap, dynamic_mask, luminance

REMOVE = 86_400_000


def colour_bar_runs(pixels: NDArray[np.uint8], min_length: int = 80) -> list[tuple[int, int, int]]:
    """Vertical runs of colour-map colours that sweep the whole colour map, as (column, top row, length).

    A run is a stretch of one pixel column whose colours are all within a few
    levels of ``change_cmap`` and whose colour-map positions go monotonically from
    one end to the other (top = seldom, bottom = often), as a colour bar does.
    """
    lut = np.floor(change_cmap()(np.linspace(0.0, 1.0, 256))[:, :3] * 255.0 + 0.5)
    rgb = pixels[..., :3].astype(np.float64)
    warm = (rgb[..., 0] >= 100) & (rgb[..., 0] > rgb[..., 1]) & (rgb[..., 0] > rgb[..., 2])
    ys, xs = np.nonzero(warm)
    index = np.full(pixels.shape[:2], -1, dtype=np.int64)
    if ys.size == 0:
        return []
    for start in range(0, ys.size, 50_000):
        sel = slice(start, start + 50_000)
        d = ((rgb[ys[sel], xs[sel]][:, None, :] - lut[None, :, :]) ** 2).sum(axis=2)
        best = d.argmin(axis=1)
        ok = d[np.arange(best.size), best] <= 6.0**2 * 3
        index[ys[sel][ok], xs[sel][ok]] = best[ok]
    runs = []
    for x in np.unique(xs):
        col = index[:, x]
        y = 0
        while y < col.size:
            if col[y] < 0:
                y += 1
                continue
            top = y
            while y + 1 < col.size and col[y + 1] >= 0 and col[y + 1] <= col[y] + 2:
                y += 1
            length = y - top + 1
            if length >= min_length and col[top] >= 230 and col[y] <= 25:
                runs.append((int(x), top, length))
            y += 1
    return runs


def bar_luminance(pixels: NDArray[np.uint8], run: tuple[int, int, int]) -> NDArray[np.float64]:
    """Luminance along a colour-bar run, top to bottom."""
    x, top, length = run
    return luminance(pixels[top : top + length, x, :3].astype(np.float64) / 255.0)


def check_labels(folder: Path) -> dict[str, Any]:
    """The sidecar of a report folder agrees with its map; returns it."""
    side: dict[str, Any] = json.loads((folder / "figures" / "map_areas.json").read_text())
    report = json.loads((folder / "report.json").read_text())
    m = load_map(folder / "map.yaml")
    assert m.output is not None
    mask = dynamic_mask(m.output["data"], m.output["dynamic"], REMOVE)
    labels = [Label(x["id"], tuple(x["box"]), tuple(x["anchor"]), x["leader"]) for x in side["labels"]]
    ids = [lab.id for lab in labels]
    areas = report["areas"]
    assert set(ids) <= {a["id"] for a in areas[:LABEL_MAX]}  # only the largest are numbered
    assert len(ids) >= min(len(areas), LABEL_MAX) * 0.8
    assert sorted(ids + side["unlabelled"]) == [a["id"] for a in areas]
    for i, a in enumerate(labels):
        for b in labels[i + 1 :]:
            assert not overlaps(a.box, b.box), (a, b)
    under = covered_cells(mask, m.geometry, [lab.box for lab in labels])
    assert under == side["dynamic_cells_under_labels"]
    assert under < 0.1 * max(int(mask.sum()), 1)
    for lab in labels:  # a label off its area has a leader line to it
        inside = lab.box[0] <= lab.anchor[0] <= lab.box[2] and lab.box[1] <= lab.anchor[1] <= lab.box[3]
        assert lab.leader == (not inside)
        r = np.floor((lab.anchor[1] - m.geometry.y0) / m.geometry.resolution).astype(int)
        c = np.floor((lab.anchor[0] - m.geometry.x0) / m.geometry.resolution).astype(int)
        assert mask[r, c]  # the leader points at a dynamic cell of the area
    return side


def drawn_labels(
    pixels: NDArray[np.uint8], image_rect: tuple[float, float, float, float], folder: Path
) -> list[tuple[float, float, float, float]]:
    """The label boxes of ``map_areas.png`` as a browser drew them, checked against the picture.

    ``image_rect`` is where the page shows the figure (left, top, width, height in screenshot
    pixels). Each box the sidecar names must be drawn there: a dark frame (at least 80% of its
    edge) around a white inside (at least half; the rest is the number). Returns the boxes in
    screenshot pixels (x0, y0, x1, y1).
    """
    side = json.loads((folder / "figures" / "map_areas.json").read_text())
    left, top, width, height = image_rect
    sx, sy = width / side["image_px"][0], height / side["image_px"][1]
    lum = luminance(pixels[..., :3].astype(np.float64) / 255.0)
    boxes = []
    for lab in side["labels"]:
        x0, y0, x1, y1 = lab["box_px"]
        box = (left + x0 * sx, top + y0 * sy, left + x1 * sx, top + y1 * sy)
        c0, r0, c1, r1 = (round(v) for v in box)
        assert 0 <= c0 < c1 < pixels.shape[1], (lab, box)
        assert 0 <= r0 < r1 < pixels.shape[0], (lab, box)

        def edge_dark(line: NDArray[np.float64]) -> float:
            return float(np.mean(line.min(axis=0) < 0.45))  # across a band of 5 pixels (rounding, antialiasing)

        edges = [
            edge_dark(lum[r0 - 2 : r0 + 3, c0 + 3 : c1 - 2]),
            edge_dark(lum[r1 - 2 : r1 + 3, c0 + 3 : c1 - 2]),
            edge_dark(lum[r0 + 3 : r1 - 2, c0 - 2 : c0 + 3].T),
            edge_dark(lum[r0 + 3 : r1 - 2, c1 - 2 : c1 + 3].T),
        ]
        assert min(edges) >= 0.8, (lab["id"], edges)
        inside = pixels[r0 + 3 : r1 - 2, c0 + 3 : c1 - 2, :3]
        assert np.mean(np.all(inside >= 235, axis=2)) >= 0.5, lab["id"]
        boxes.append(box)
    return boxes


def hidden_dynamic_cells(
    pixels: NDArray[np.uint8], image_rect: tuple[float, float, float, float], folder: Path
) -> tuple[int, int, int]:
    """How many dynamic cells the browser's ``map_areas.png`` does not show in a colour of the colour map.

    Looks at the pixel at the centre of every dynamic cell of the map (where the page
    shows it); a cell under a label box or a leader line is hidden. Returns (hidden, under
    a drawn label box, dynamic cells).
    """
    side = json.loads((folder / "figures" / "map_areas.json").read_text())
    m = load_map(folder / "map.yaml")
    assert m.output is not None
    mask = dynamic_mask(m.output["data"], m.output["dynamic"], REMOVE)
    left, top, width, height = image_rect
    sx, sy = width / side["image_px"][0], height / side["image_px"][1]
    ax0, ay0, ax1, ay1 = side["axes_px"]
    mx0, my0, mx1, my1 = side["axes_m"]
    rows, cols = np.nonzero(mask)
    geo = m.geometry
    xm = geo.x0 + (cols + 0.5) * geo.resolution
    ym = geo.y0 + (rows + 0.5) * geo.resolution
    px = left + (ax0 + (xm - mx0) / (mx1 - mx0) * (ax1 - ax0)) * sx
    py = top + (ay1 - (ym - my0) / (my1 - my0) * (ay1 - ay0)) * sy
    seen = pixels[np.floor(py).astype(int), np.floor(px).astype(int), :3].astype(np.float64)
    lut = np.floor(change_cmap()(np.linspace(0.0, 1.0, 256))[:, :3] * 255.0 + 0.5)
    near = ((seen[:, None, :] - lut[None, :, :]) ** 2).sum(axis=2).min(axis=1) <= 6.0**2 * 3
    boxes = drawn_labels(pixels, image_rect, folder)
    under = np.zeros(rows.size, dtype=bool)
    for x0, y0, x1, y1 in boxes:
        under |= (px >= x0) & (px <= x1) & (py >= y0) & (py <= y1)
    return int((~near).sum()), int(under.sum()), int(rows.size)
