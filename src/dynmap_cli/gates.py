"""The gates of a map for planning and the nav2 filters: its dynamic areas with their per-cell statistics."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import ndimage

from dynmap_cli.core.areas import Area, find_areas
from dynmap_cli.core.plan import Gate, gate_from_area
from dynmap_cli.io.mapfile import LoadedMap


def map_gates(m: LoadedMap) -> tuple[list[Gate], np.ndarray[Any, np.dtype[np.int32]], list[Area]]:
    """The gates of a map (one per dynamic area), the area label image and the areas."""
    layers = m.layers()
    remove = int(m.meta.get("dynamic_remove_time", 86_400_000))
    areas, labels = find_areas(layers, m.geometry, m.made_by, remove)
    gates = []
    markov = m.made_by == "markov" and "t_occ" in layers
    if markov and areas:
        idx = np.arange(1, len(areas) + 1)
        sums = [
            ndimage.sum_labels(layers[key].astype(np.float64), labels, idx)
            for key in ("n_entry", "t_free", "n_exit", "t_occ")
        ]
    for k, a in enumerate(areas):
        if markov:
            ne, tf, nx, to = (float(v[k]) / a.cells for v in sums)
            gates.append(gate_from_area(a, (ne, tf, nx, to)))
        else:
            gates.append(gate_from_area(a))
    return gates, fill_holes(labels), areas


def fill_holes(labels: np.ndarray[Any, np.dtype[np.int32]]) -> np.ndarray[Any, np.dtype[np.int32]]:
    """The area labels with the holes of each area filled (cells of no area inside it join it).

    A path through an area with holes would leave and re-enter it and pay its gate
    again; one crossing of an area is one payment.
    """
    out = labels.copy()
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None:
            continue
        inside = ndimage.binary_fill_holes(labels[sl] == k)
        block = out[sl]
        block[inside & (block == 0)] = k
    return out
