"""``dynmap export``: re-export a processed (or any readable) map."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.estimator import DEFAULT_REMOVE_TIME_MS
from dynmap_cli.core.occupancy import NAVIGATION_LAYERS, shown_occupancy
from dynmap_cli.errors import DynmapError
from dynmap_cli.gates import map_gates
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.nav2_filters import write_nav2_filters
from dynmap_cli.io.outdir import atomic_folder, check_output, map_files
from dynmap_cli.io.outputs import GREY_MODES, dynamic_arrays, write_colour_map, write_grey_map

log = logging.getLogger("dynmap")


def navigation_layer(loaded: LoadedMap, data: NDArray[np.int8]) -> NDArray[np.int8]:
    """The occupancy a grey export shows: the ray-traversal layer when the statistics have it, else ``data``."""
    if loaded.state is None:
        log.warning(
            "%s: no statistics file (map.stats.npz) beside it: the export shows the thesis map, "
            "not the ray-traced occupancy whose walls are closed",
            loaded.path,
        )
        return data
    return shown_occupancy(loaded.state.layers, data)


def export_map(
    map_yaml: str | Path,
    out: str | Path,
    *,
    grey: bool = False,
    grey_mode: str = "trinary",
    trend: bool = False,
    time: bool = False,
    dynamic_time_max: int | None = None,
    remove_time: int | None = None,
    overwrite: bool = False,
    nav2_filters: bool = False,
) -> list[Path]:
    """Write the map again into the folder ``out``; returns the files written.

    The layers come from ``map.stats.npz`` when it is beside the YAML (lossless),
    else from the YAML and its image.  A grey export (but ``grey_mode="thesis"``)
    shows the navigation occupancy (``core/occupancy.py``) when the statistics
    have it, the map's ``data`` otherwise.  ``nav2_filters`` adds the nav2 speed and keepout
    masks and their parameters (:mod:`dynmap_cli.io.nav2_filters`).

    Raises:
        DynmapError: unreadable map, unknown mode, a layer asked for that the map does not have.
    """
    out = Path(out)
    check_output(out, overwrite=overwrite, inputs=[map_yaml])
    if grey_mode not in GREY_MODES:
        raise DynmapError(f"unknown grey mode {grey_mode!r} (one of {', '.join(GREY_MODES)})")
    # the exports read the navigation layer's statistics only; the nav2 filters find the map's areas in all
    loaded = load_map(map_yaml, layers=None if nav2_filters else NAVIGATION_LAYERS)
    if nav2_filters and abs(loaded.origin_yaw) > 1e-9:
        raise DynmapError(
            f"{loaded.path}: a rotated map origin (yaw {loaded.origin_yaw}) is not supported by --nav2-filters"
        )
    data, dynamic, trend_l, time_l = loaded.data, loaded.dynamic, loaded.dynamic_trend, loaded.dynamic_time
    if loaded.output is not None:
        data = loaded.output["data"]
        dynamic = loaded.output["dynamic"]
        trend_l = loaded.output["dynamic_trend"]
        time_l = loaded.output["dynamic_time"]
    dtm = int(dynamic_time_max if dynamic_time_max is not None else loaded.dynamic_time_max)
    if dtm < 1:
        raise DynmapError(f"--dynamic-time-max must be positive, not {dtm}")
    remove = int(
        remove_time if remove_time is not None else loaded.meta.get("dynamic_remove_time", DEFAULT_REMOVE_TIME_MS)
    )
    arrays = dynamic_arrays(dynamic, trend_l, time_l, with_trend=trend, with_time=time)
    extra: dict[str, Any] = {k: loaded.meta[k] for k in ("dynamic_estimator",) if k in loaded.meta}
    extra["dynamic_time_max"] = dtm
    with atomic_folder(out, overwrite=overwrite, inputs=map_files(loaded.path, loaded.meta)) as tmp:
        if grey:
            shown = data if grey_mode == "thesis" else navigation_layer(loaded, data)
            names = write_grey_map(tmp, loaded.geometry, shown, arrays, mode=grey_mode, extra=extra)
        else:
            names = write_colour_map(
                tmp,
                loaded.geometry,
                data,
                arrays,
                dynamic_time_max=dtm,
                remove_time=remove,
                extra=extra,
                occupancy=navigation_layer(loaded, data),
            )
        if nav2_filters:
            gates, labels, _areas = map_gates(loaded)
            names += write_nav2_filters(tmp, out, loaded.geometry, data, labels, gates)
    return [out / n for n in names]
