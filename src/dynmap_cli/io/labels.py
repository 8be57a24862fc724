"""Where the numbers of the dynamic areas go in ``figures/map_areas.png``.

Only the largest areas are numbered (``LABEL_MAX``); the others are drawn
without a number and listed in the report's table. A label sits on its area
when its box covers no dynamic cell, else beside it, on the nearest free place
on rings around the area's point (out to ``RINGS`` rings past the area's
extent), with a leader line to the area. A label box never
overlaps another one, and one that finds no free place is left out (the area
stays in the table). The boxes are written to ``figures/map_areas.json`` so
that a test or a reader can check them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.core.grid import GridGeometry

LABEL_MAX = 20
RINGS = 10
ANGLES = 16


@dataclass(frozen=True)
class Label:
    """A placed label: its box and the point of its area it names, in metres."""

    id: int
    box: tuple[float, float, float, float]
    anchor: tuple[float, float]
    leader: bool

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "id": self.id,
            "box": [round(v, 4) for v in self.box],
            "anchor": [round(v, 4) for v in self.anchor],
            "leader": self.leader,
        }


def box_cells(geo: GridGeometry, box: tuple[float, float, float, float]) -> tuple[int, int, int, int]:
    """The cells a box (x0, y0, x1, y1 in metres) touches: (row0, row1, col0, col1), ends exclusive, clipped."""
    c0 = math.floor((box[0] - geo.x0) / geo.resolution)
    c1 = math.ceil((box[2] - geo.x0) / geo.resolution)
    r0 = math.floor((box[1] - geo.y0) / geo.resolution)
    r1 = math.ceil((box[3] - geo.y0) / geo.resolution)
    return (
        min(max(r0, 0), geo.height),
        min(max(r1, 0), geo.height),
        min(max(c0, 0), geo.width),
        min(max(c1, 0), geo.width),
    )


def covered_cells(mask: NDArray[np.bool_], geo: GridGeometry, boxes: list[tuple[float, float, float, float]]) -> int:
    """How many cells of ``mask`` (H, W, row 0 = lowest y) lie under at least one of the boxes."""
    under = np.zeros(mask.shape, dtype=bool)
    for b in boxes:
        r0, r1, c0, c1 = box_cells(geo, b)
        under[r0:r1, c0:c1] = True
    return int((under & mask).sum())


def overlaps(a: tuple[float, float, float, float], b: tuple[float, float, float, float], pad: float = 0.0) -> bool:
    """Whether two boxes (x0, y0, x1, y1) overlap, with ``pad`` of room kept between them."""
    return a[0] < b[2] + pad and b[0] < a[2] + pad and a[1] < b[3] + pad and b[1] < a[3] + pad


def crosses(p: tuple[float, float], q: tuple[float, float], box: tuple[float, float, float, float]) -> bool:
    """Whether the segment p-q passes through the box (Liang-Barsky clipping)."""
    t0, t1 = 0.0, 1.0
    dx, dy = q[0] - p[0], q[1] - p[1]
    for den, num in ((-dx, p[0] - box[0]), (dx, box[2] - p[0]), (-dy, p[1] - box[1]), (dy, box[3] - p[1])):
        if den == 0:
            if num < 0:
                return False
            continue
        t = num / den
        if den < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return False
    return True


def anchors(labels: NDArray[np.int32], geo: GridGeometry, ids: list[int]) -> dict[int, tuple[float, float]]:
    """For each area id, the centre of its cell nearest to its centroid (a point on the area)."""
    out: dict[int, tuple[float, float]] = {}
    slices = ndimage.find_objects(labels, max_label=max(ids, default=0))
    for i in ids:
        sl = slices[i - 1]
        if sl is None:
            continue
        rows, cols = np.nonzero(labels[sl] == i)
        rows = rows + sl[0].start
        cols = cols + sl[1].start
        k = int(np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2))
        out[i] = (geo.x0 + (cols[k] + 0.5) * geo.resolution, geo.y0 + (rows[k] + 0.5) * geo.resolution)
    return out


def place_labels(
    geo: GridGeometry,
    mask: NDArray[np.bool_],
    points: dict[int, tuple[float, float]],
    sizes: dict[int, tuple[float, float]],
    radius: dict[int, float],
    bounds: tuple[float, float, float, float],
) -> list[Label]:
    """Place one label per area, in the order of ``points`` (largest area first).

    Args:
        geo: the grid.
        mask: the dynamic cells, (H, W) bool, row 0 = lowest y.
        points: area id -> the point of the area its label names (metres).
        sizes: area id -> the label box (width, height) in metres.
        radius: area id -> half the diagonal of the area's bounding box (metres): how far the rings reach
            beyond ``RINGS``.
        bounds: (x0, y0, x1, y1) the boxes must stay inside (the plot's limits).
    """
    integral = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1), dtype=np.int64)
    integral[1:, 1:] = np.cumsum(np.cumsum(mask, axis=0), axis=1)

    def cost(box: tuple[float, float, float, float]) -> int:
        r0, r1, c0, c1 = box_cells(geo, box)
        return int(integral[r1, c1] - integral[r0, c1] - integral[r1, c0] + integral[r0, c0])

    placed: list[Label] = []
    for i, (px, py) in points.items():
        w, h = sizes[i]
        pad = 0.15 * h
        step = max(w, h) * 0.8
        candidates = [(px, py)]
        for ring in range(1, math.ceil(radius[i] / step) + RINGS + 1):
            d = ring * step
            candidates += [
                (px + d * math.cos(2 * math.pi * k / ANGLES), py + d * math.sin(2 * math.pi * k / ANGLES))
                for k in range(ANGLES)
            ]
        best: tuple[tuple[int, int], tuple[float, float, float, float]] | None = None
        for cx, cy in candidates:
            box = (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
            if box[0] < bounds[0] or box[1] < bounds[1] or box[2] > bounds[2] or box[3] > bounds[3]:
                continue
            if any(overlaps(box, other.box, pad) for other in placed):
                continue
            # leader lines that cross another label, second to covering dynamic cells
            tangled = sum(crosses((px, py), (cx, cy), o.box) for o in placed) + sum(
                o.leader and crosses(o.anchor, ((o.box[0] + o.box[2]) / 2, (o.box[1] + o.box[3]) / 2), box)
                for o in placed
            )
            c = (cost(box), tangled)
            if best is None or c < best[0]:
                best = (c, box)
            if c == (0, 0):
                break
        if best is None:
            continue
        box = best[1]
        inside = box[0] <= px <= box[2] and box[1] <= py <= box[3]
        placed.append(Label(id=i, box=box, anchor=(px, py), leader=not inside))
    return placed
