"""Writing a processed map: YAML + colour image + statistics, and the grey exports."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli import __version__
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.images import encode_colour, write_png, write_pnm
from dynmap_cli.io.mapfile import write_map_yaml
from dynmap_cli.io.picture import write_map_png

GREY_MODES = ("trinary", "raw", "scale", "thesis")
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196


def base_meta(geo: GridGeometry, image: str) -> dict[str, Any]:
    """The map_server keys every map YAML starts with."""
    return {
        "image": image,
        "resolution": geo.resolution,
        "origin": [geo.x0, geo.y0, 0.0],
        "negate": 0,
        "occupied_thresh": OCCUPIED_THRESH,
        "free_thresh": FREE_THRESH,
        "map_array_size": geo.cells,
        "width": geo.width,
        "height": geo.height,
    }


def dynamic_arrays(
    dynamic: NDArray[np.uint32],
    trend: NDArray[np.int8] | None,
    time: NDArray[np.uint32] | None,
    *,
    with_trend: bool,
    with_time: bool,
) -> dict[str, NDArray[Any]]:
    """``dynamic`` always; ``dynamic_trend`` and ``dynamic_time`` when asked (and known)."""
    out: dict[str, NDArray[Any]] = {"dynamic": dynamic}
    for flag, key, arr in ((with_trend, "dynamic_trend", trend), (with_time, "dynamic_time", time)):
        if flag:
            if arr is None:
                raise DynmapError(f"the map has no {key} layer to write")
            out[key] = arr
    return out


def write_colour_map(
    folder: Path,
    geo: GridGeometry,
    data: NDArray[np.int8],
    arrays: dict[str, NDArray[Any]],
    *,
    dynamic_time_max: int,
    remove_time: int,
    extra: dict[str, Any],
    occupancy: NDArray[np.int8] | None = None,
) -> list[str]:
    """``map.yaml``, ``map.ppm`` (thesis colours, corrected) and ``map.png`` (io/picture.py); returns the names.

    ``occupancy`` is the grey of ``map.png`` (the navigation layer); ``map.ppm`` always shows ``data``.
    """
    rgb = encode_colour(data, arrays["dynamic"], dynamic_time_max, remove_time)
    write_pnm(folder / "map.ppm", rgb)
    write_map_png(
        folder / "map.png",
        geo,
        data,
        arrays["dynamic"],
        dynamic_time_max=dynamic_time_max,
        remove_time=remove_time,
        occupancy=occupancy,
    )
    meta = base_meta(geo, "map.ppm")
    meta.update({"dynamic_time_max": int(dynamic_time_max), "dynamic_map": True, "dynmap_encoding": "colour"})
    meta.update(extra)
    meta["dynmap_version"] = __version__
    write_map_yaml(folder / "map.yaml", meta, arrays)
    return ["map.yaml", "map.ppm", "map.png"]


def map_server_meta(geo: GridGeometry, image: str, mode: str) -> dict[str, Any]:
    """The keys of a map_server / nav2 map YAML, and only those (nav2 map_io, ROS 1 map_server)."""
    return {
        "image": image,
        "mode": mode,
        "resolution": geo.resolution,
        "origin": [geo.x0, geo.y0, 0.0],
        "negate": 0,
        "occupied_thresh": OCCUPIED_THRESH,
        "free_thresh": FREE_THRESH,
    }


def grey_pixels(data: NDArray[np.int8], mode: str) -> NDArray[np.uint8]:
    """Pixels of a grey export (formats.md table); (H, W) or (H, W, 2) for ``scale``."""
    d = data.astype(np.int16)
    if mode == "trinary":
        occ = d / 100.0
        px = np.full(d.shape, 205, np.uint8)
        px[(d >= 0) & (occ <= FREE_THRESH)] = 254
        px[(d >= 0) & (occ >= OCCUPIED_THRESH)] = 0
        return px
    if mode == "raw":
        return np.where(d >= 0, d, 255).astype(np.uint8)
    if mode == "scale":
        grey = np.floor(255.0 * (1.0 - d / 100.0) + 0.5)
        la = np.empty((*d.shape, 2), np.uint8)
        la[..., 0] = np.where(d >= 0, grey, 128).astype(np.uint8)
        la[..., 1] = np.where(d >= 0, 255, 0).astype(np.uint8)
        return la
    if mode == "thesis":
        return np.where(d < 0, 0, np.where(d == 0, 254, d + 100)).astype(np.uint8)
    raise DynmapError(f"unknown grey mode {mode!r} (one of {', '.join(GREY_MODES)})")


def write_grey_map(
    folder: Path,
    geo: GridGeometry,
    data: NDArray[np.int8],
    arrays: dict[str, NDArray[Any]],
    *,
    mode: str,
    extra: dict[str, Any],
) -> list[str]:
    """A map_server / nav2 loadable grey map: ``map.pgm`` (``map.png`` for scale) + ``map.yaml``.

    The YAML of the map_server modes (trinary, raw, scale) has map_server's keys
    only; the dynamic layers stay in dynmap's own map files.  The ``thesis`` mode
    is dynmap's own encoding and keeps its keys and layers.
    """
    px = grey_pixels(data, mode)
    image = "map.png" if mode == "scale" else "map.pgm"
    if mode == "scale":
        write_png(folder / image, px)
    else:
        write_pnm(folder / image, px)
    if mode != "thesis":  # a map_server / nav2 YAML: map_server's keys only
        write_map_yaml(folder / "map.yaml", map_server_meta(geo, image, mode), {})
        return ["map.yaml", image]
    meta = base_meta(geo, image)
    meta["dynmap_encoding"] = "thesis"
    meta.update(extra)
    meta["dynmap_version"] = __version__
    write_map_yaml(folder / "map.yaml", meta, arrays)
    return ["map.yaml", image]
