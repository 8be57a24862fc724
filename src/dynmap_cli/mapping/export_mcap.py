"""``dynmap export --mcap`` and ``--ros2-bag``: a map, its layers and its areas for Foxglove and ROS tools."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.areas import find_areas
from dynmap_cli.core.estimator import DEFAULT_REMOVE_TIME_MS
from dynmap_cli.errors import DynmapError, reason
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.mcap_out import (
    FRAME_ID,
    NS,
    TOPIC_AREAS,
    TOPIC_GRID,
    TOPIC_MAP,
    McapSink,
    grid_cdr,
    grid_fields,
    occupancy_grid_cdr,
    scene_update_cdr,
    write_ros2_bag,
)
from dynmap_cli.io.outdir import atomic_file, atomic_folder
from dynmap_cli.io.single_file import check_file_output

#: map.stats.npz arrays named ``layer_NAME`` (shape of the grid) become the extra grid field ``NAME``
EXTRA_PREFIX = "layer_"
RATE_KEYS = ("lambda_e", "lambda_x", "mean_time_until_change", "occupancy_long_run")


@dataclass
class MapMessages:
    """The messages of one map: (topic, stamp ns, CDR bytes), and its report (or None)."""

    messages: list[tuple[str, int, bytes]]
    report: dict[str, Any] | None
    report_bytes: bytes | None
    stamp_ns: int
    frame_id: str = FRAME_ID


def _stats_arrays(loaded: LoadedMap) -> tuple[dict[str, NDArray[np.float32]] | None, dict[str, NDArray[Any]]]:
    """The Markov rate layers and the extra ``layer_*`` arrays stored in the map's statistics."""
    stats = loaded.meta.get("stats")
    if loaded.state is None or not isinstance(stats, str):
        return None, {}
    npz = loaded.path.parent / stats
    try:
        with np.load(npz, allow_pickle=False) as z:
            keys = set(z.files)
            rates = {k: z[f"rate_{k}"] for k in RATE_KEYS} if all(f"rate_{k}" in keys for k in RATE_KEYS) else None
            extra = {k[len(EXTRA_PREFIX) :]: z[k] for k in sorted(keys) if k.startswith(EXTRA_PREFIX)}
    except (OSError, KeyError, ValueError, EOFError) as err:
        raise DynmapError(f"{npz}: cannot read the map statistics ({reason(err)})") from err
    for name, arr in extra.items():
        if arr.shape != loaded.geometry.shape:
            raise DynmapError(f"{npz}: layer {name!r} has shape {arr.shape}, the map {loaded.geometry.shape}")
    return rates, extra


def _report(loaded: LoadedMap) -> tuple[dict[str, Any] | None, bytes | None]:
    path = loaded.path.parent / "report.json"
    if not path.is_file():
        return None, None
    try:
        raw = path.read_bytes()
        report = json.loads(raw)
    except (OSError, ValueError) as err:
        raise DynmapError(f"{path}: cannot read the report ({reason(err)})") from err
    return (report if isinstance(report, dict) else None), raw


def map_frame(meta: dict[str, Any], report: dict[str, Any] | None) -> str:
    """The map's fixed frame: ``fixed_frame`` of map.yaml, else of the report beside it, else ``map``."""
    for source in (meta, report or {}):
        frame = source.get("fixed_frame")
        if isinstance(frame, str) and frame.strip():
            return frame.strip()
    return FRAME_ID


def map_messages(map_yaml: str | Path) -> MapMessages:
    """``/map``, ``/dynmap/grid`` and ``/dynmap/areas`` of a map, stamped with the end of its run.

    The stamp is ``time.processed_to`` of the ``report.json`` beside the map, else 0; the
    frame is the map's fixed frame (:func:`map_frame`).

    Raises:
        DynmapError: an unreadable map, statistics or report.
    """
    loaded = load_map(map_yaml)
    geo, yaw = loaded.geometry, loaded.origin_yaw
    report, raw = _report(loaded)
    end = ((report or {}).get("time") or {}).get("processed_to")
    stamp = round(float(end) * NS) if isinstance(end, int | float) and end >= 0 else 0
    data, dynamic = loaded.data, loaded.dynamic
    if loaded.output is not None:
        data, dynamic = loaded.output["data"], loaded.output["dynamic"]
    rates, extra = _stats_arrays(loaded)
    fields = grid_fields(data, dynamic, rates, extra)
    remove = int(loaded.meta.get("dynamic_remove_time", DEFAULT_REMOVE_TIME_MS))
    areas, labels = find_areas(loaded.layers(), geo, loaded.made_by, remove, event_log=loaded.events)
    frame = map_frame(loaded.meta, report)
    messages = [
        (TOPIC_MAP, stamp, occupancy_grid_cdr(geo, yaw, data, stamp, frame)),
        (TOPIC_GRID, stamp, grid_cdr(geo, yaw, fields, stamp, frame)),
        (TOPIC_AREAS, stamp, scene_update_cdr(areas, labels, geo, yaw, stamp, frame)),
    ]
    return MapMessages(messages, report, raw, stamp, frame)


def _refuse_input(map_yaml: Path, out: Path) -> None:
    folder = map_yaml.resolve().parent
    target = out.resolve()
    if target == map_yaml.resolve() or (target.parent == folder and target.name in _map_files(map_yaml)):
        raise DynmapError(f"{out}: is a file of the map {map_yaml}; refused")
    if target == folder or target in folder.parents:
        raise DynmapError(f"{out}: holds the map {map_yaml}; refused")


def _map_files(map_yaml: Path) -> set[str]:
    names = {map_yaml.name, "map.stats.npz", "report.json", "report.md", "report.html", "config.yaml"}
    try:
        text = map_yaml.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return names
    for line in text.splitlines()[:40]:
        if line.startswith(("image:", "stats:")):
            names.add(line.split(":", 1)[1].strip().strip("'\""))
    return names


def export_mcap(map_yaml: str | Path, out: str | Path, *, overwrite: bool = False) -> list[Path]:
    """One MCAP file: the map's topics, ``report.json`` as an attachment; returns ``[out]``.

    Raises:
        DynmapError: an unreadable map, an existing ``out`` without ``overwrite``, ``out`` one of the map's files.
    """
    map_yaml, out = Path(map_yaml), Path(out)
    _refuse_input(map_yaml, out)
    if out.is_dir():
        raise DynmapError(f"{out}: is a folder; --mcap writes one file")
    check_file_output(out, overwrite=overwrite, inputs=[map_yaml])
    mm = map_messages(map_yaml)
    with atomic_file(out) as tmp, tmp.open("wb") as f:
        sink = McapSink(f)
        for topic, stamp, data in mm.messages:
            sink.write(topic, stamp, data)
        if mm.report_bytes is not None:
            sink.attach("report.json", "application/json", mm.report_bytes, mm.stamp_ns)
        sink.metadata("dynmap", {"map": map_yaml.name, "frame_id": mm.frame_id})
        sink.finish()
        tmp.chmod(0o644)  # like the other outputs (the temporary file is private)
    return [out]


def export_ros2_bag(map_yaml: str | Path, out: str | Path, *, overwrite: bool = False) -> list[Path]:
    """A ROS 2 bag folder (mcap storage) with the map's topics; ``report.json`` in ``custom_data``.

    Returns the bag's files (metadata.yaml and the storage file).

    Raises:
        DynmapError: an unreadable map, a non-empty ``out`` without ``overwrite``, ``out`` holding the map.
    """
    map_yaml, out = Path(map_yaml), Path(out)
    _refuse_input(map_yaml, out)
    mm = map_messages(map_yaml)
    custom = {"dynmap.report.json": mm.report_bytes.decode("utf-8")} if mm.report_bytes is not None else {}
    with atomic_folder(out, overwrite=overwrite) as tmp:
        inner = tmp / out.name
        try:
            write_ros2_bag(inner, mm.messages, custom)
        except OSError as err:
            raise DynmapError(f"{out}: cannot write the bag ({err})") from err
        for f in sorted(inner.iterdir()):
            shutil.move(str(f), str(tmp / f.name))
        inner.rmdir()
        names = sorted(f.name for f in tmp.iterdir())
    return [out / n for n in names]


__all__ = ["EXTRA_PREFIX", "MapMessages", "export_mcap", "export_ros2_bag", "map_frame", "map_messages"]
