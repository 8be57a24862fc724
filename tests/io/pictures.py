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
