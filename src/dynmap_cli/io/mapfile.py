"""Map files: ``map.yaml`` with its dynamic layers, the image, and ``map.stats.npz``.

``map.yaml`` is valid YAML; its large arrays are written and read as one flow
sequence per line without going through a generic YAML dump of Python lists.
"""

from __future__ import annotations

import math
import re
import warnings
import zipfile
import zlib
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from dynmap_cli.bounds import (
    DEFAULT_MAX_CELLS,
    NpzArrays,
    cut,
    load_yaml,
    npz_bytes,
    npz_members,
    require_regular_file,
    short,
    yaml_problem,
)
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.state import HEAD_TAIL, LAYERS, MOVED_TIMES, PAIR_LAYERS, SLOT_PREFIX, MapState
from dynmap_cli.core.timeofday import PROFILES, slot_layer_specs
from dynmap_cli.errors import MapFileError, reason
from dynmap_cli.io.images import decode_colour, read_image
from dynmap_cli.io.npz_checks import check_event_count, check_event_values, check_members, check_rates

ARRAY_KEYS = ("dynamic", "dynamic_trend", "dynamic_time", "dynamic_traffic", "dynamic_moved")
_ARRAY_LINE = re.compile(r"^(dynamic|dynamic_trend|dynamic_time|dynamic_traffic|dynamic_moved):\s*\[(.*)\]\s*$")
STATE_VERSION = 2
#: A map's resolution must lie in this range (m); outside it the grid arithmetic is meaningless.
MIN_RESOLUTION, MAX_RESOLUTION = 1e-4, 1e4
#: Largest origin coordinate accepted (m).
MAX_ORIGIN = 1e9
#: The members of ``timing`` in map.stats.npz.
_TIMING = ("next_tick_ns", "next_map_ns", "last_scan_ns", "scans", "merges")
#: Bytes the members of an npz other than the grid layers may take once loaded (event log, info, polygon).
MAX_NPZ_EXTRA_BYTES = 1 << 30


def _problem(err: BaseException) -> str:
    """A plain reason: an OSError's own text ("Permission denied"), else the exception's kind and text."""
    if isinstance(err, OSError) and err.strerror:
        return cut(reason(err))
    if isinstance(err, zipfile.BadZipFile):
        crc = re.search(r"Bad CRC-32 for file '([^']*)'", str(err))
        if crc:
            return f"member {short(crc.group(1))} is damaged: its CRC-32 does not match"
        return "not a zip archive: damaged or cut off"
    if isinstance(err, KeyError) and err.args and isinstance(err.args[0], str):
        missing = re.match(r"(.*) is not a file in the archive$", err.args[0])
        if missing:
            return f"the member {short(missing.group(1))} is missing"
    return cut(f"{type(err).__name__}: {err}")


def check_npz(
    path: Path, max_cells: int = DEFAULT_MAX_CELLS, *, checkpoint: bool = False
) -> dict[str, tuple[tuple[int, ...], np.dtype[Any]]]:
    """Refuse an npz whose arrays would be too large, from its ``.npy`` headers (before decompressing).

    The grid layers (``state_*``, ``out_*``, ``rate_*``) must all have one shape of at most
    ``max_cells`` cells; the other members together at most :data:`MAX_NPZ_EXTRA_BYTES`, each of
    the shape and size :func:`~dynmap_cli.io.npz_checks.check_members` accepts. Returns the members'
    shapes and dtypes.

    Raises:
        MapFileError: not an npz, a layer of another shape, or too large.
    """
    require_regular_file(path, "map statistics", MapFileError)
    try:
        members = npz_members(path)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise MapFileError(f"{path}: cannot read the map statistics ({_problem(err)})") from err
    grid = {k: v for k, v in members.items() if k.startswith(("state_", "out_", "rate_", "layer_"))}
    shapes = {shape for shape, _dtype in grid.values()}
    if any(len(shape) != 2 for shape in shapes):
        raise MapFileError(f"{path}: a grid layer is not two-dimensional")
    if len(shapes) > 1:
        odd = sorted(k for k, (shape, _d) in grid.items() if shape != grid.get("state_data", (None,))[0])[:3]
        names = f"; {', '.join(repr(k.split('_', 1)[1]) for k in odd)} differ" if odd else ""
        raise MapFileError(
            f"{path}: its layers have different shapes ({', '.join(map(str, sorted(shapes)[:4]))}){names}"
        )
    for shape in shapes:
        cells = shape[0] * shape[1]
        if cells > max_cells:
            raise MapFileError(
                f"{path}: its layers have {shape[0]} x {shape[1]} = {cells:,} cells, "
                f"more than --max-cells {max_cells:,}"
            )
    extra = npz_bytes({k: v for k, v in members.items() if k not in grid})
    if extra > MAX_NPZ_EXTRA_BYTES:
        raise MapFileError(f"{path}: its arrays other than the grid layers would take {extra:,} bytes; refused")
    check_members(path, members, checkpoint=checkpoint)
    return members


def _fmt(v: float) -> str:
    return f"{v:.6f}"


def write_map_yaml(path: Path, meta: dict[str, Any], arrays: dict[str, NDArray[np.integer[Any]]]) -> None:
    """Write ``meta`` (small values, in order) then each array as one flow sequence line."""
    lines = []
    for key, value in meta.items():
        if key == "origin":
            lines.append(f"origin: [{', '.join(_fmt(float(v)) for v in value)}]")
        elif key == "resolution":
            lines.append(f"resolution: {_fmt(float(value))}")
        else:
            lines.append(yaml.safe_dump({key: value}, default_flow_style=True, width=10_000).strip().strip("{}"))
    with path.open("w", encoding="utf-8") as f:
        f.write("\n".join(lines))
        for n, (key, arr) in enumerate(arrays.items()):
            flat = np.asarray(arr).reshape(-1)
            sep = "\n" if lines or n else ""
            f.write(f"{sep}{key}: [")
            # a slice at a time: the text of a large map never exists as Python objects all at once
            for a in range(0, flat.size, YAML_CHUNK):
                f.write(("," if a else "") + ",".join(map(str, flat[a : a + YAML_CHUNK].tolist())))
            f.write("]")
        f.write("\n")


#: values of one array that :func:`write_map_yaml` formats at a time
YAML_CHUNK = 1 << 16


def read_map_yaml(path: Path) -> tuple[dict[str, Any], dict[str, NDArray[np.int64]]]:
    """Metadata and integer arrays of a map YAML (fast for one-line flow sequences).

    Raises:
        MapFileError: not readable, not YAML, not a mapping, or an array with non-integer values.
    """
    if path.is_dir():
        hint = f"; give the map YAML inside it ({path / 'map.yaml'})" if (path / "map.yaml").is_file() else ""
        raise MapFileError(f"{path}: is a folder, not a map YAML{hint}")
    require_regular_file(path, "map YAML", MapFileError)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise MapFileError(f"{path}: cannot read the map YAML ({err.strerror or type(err).__name__})") from err
    except UnicodeDecodeError as err:
        raise MapFileError(f"{path}: cannot read the map YAML (not UTF-8 text at byte {err.start})") from err
    arrays: dict[str, NDArray[np.int64]] = {}
    rest = []
    for line in text.splitlines():
        m = _ARRAY_LINE.match(line)
        if m:
            key, body = m.group(1), m.group(2).strip()
            if key in arrays:
                raise MapFileError(f"{path}: not valid YAML (duplicate key {key!r})")
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("error")
                    values = np.fromstring(body, dtype=np.int64, sep=",") if body else np.zeros(0, np.int64)
            except (ValueError, DeprecationWarning) as err:
                raise MapFileError(f"{path}: {key!r} holds values that are not integers") from err
            if body and values.size != body.count(",") + 1:
                raise MapFileError(f"{path}: {key!r} holds values that are not integers")
            arrays[key] = values
        else:
            rest.append(line)
    try:
        meta = load_yaml("\n".join(rest)) or {}
    except yaml.YAMLError as err:
        raise MapFileError(f"{path}: not valid YAML ({yaml_problem(err)})") from err
    if not isinstance(meta, dict):
        raise MapFileError(f"{path}: a map YAML must be a mapping")
    for key in ARRAY_KEYS:  # written in another style (block sequence, several lines)
        if key in meta:
            try:
                arrays[key] = np.asarray(meta.pop(key), dtype=np.int64).reshape(-1)
            except (TypeError, ValueError) as err:
                raise MapFileError(f"{path}: {key!r} holds values that are not integers") from err
    return meta, arrays


@dataclass
class LoadedMap:
    """A map read back: geometry, occupancy, dynamic layers, and the full state when the npz is there."""

    path: Path
    geometry: GridGeometry
    data: NDArray[np.int8]
    dynamic: NDArray[np.uint32]
    dynamic_trend: NDArray[np.int8] | None
    dynamic_time: NDArray[np.uint32] | None
    dynamic_time_max: int
    estimator: str | None
    encoding: str
    meta: dict[str, Any] = field(default_factory=dict)
    state: MapState | None = None
    output: dict[str, NDArray[Any]] | None = None
    origin_yaw: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)  # the run's info from map.stats.npz (parameters, version)
    #: state layers the statistics were written without (by a dynmap before them), loaded empty
    absent_layers: tuple[str, ...] = ()

    @property
    def made_by(self) -> str:
        """The estimator that made the map: from the statistics, else the YAML, else the thesis module."""
        if self.output is not None and "estimator" in self.output:
            return str(self.output["estimator"])
        return self.estimator or "thesis"

    @property
    def events(self) -> tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]] | None:
        """The event log of the run that wrote the statistics (stamps ns, x, y), if any."""
        if self.output is None:
            return None
        o = self.output
        return (o["events_t"].astype(np.int64), o["events_x"].astype(np.float32), o["events_y"].astype(np.float32))

    def layers(self) -> dict[str, NDArray[Any]]:
        """Output layers plus the live statistics (what areas and reports read)."""
        out: dict[str, NDArray[Any]] = {}
        if self.state is not None:
            out.update(self.state.layers)
        out.update({"data": self.data, "dynamic": self.dynamic, "events": np.zeros(self.data.shape, np.uint32)})
        if self.output is not None:
            out.update({k: v for k, v in self.output.items() if k in OUTPUT_LAYERS})
        return out


def _number(meta: dict[str, Any], key: str, path: Path, default: float | None = None) -> float:
    if key not in meta:
        if default is None:
            raise MapFileError(f"{path}: missing key {key!r}")
        return default
    try:
        value = float(meta[key])
    except OverflowError as err:  # an integer of hundreds of digits
        raise MapFileError(f"{path}: {key!r} is out of range ({short(meta[key])})") from err
    except (TypeError, ValueError) as err:
        raise MapFileError(f"{path}: {key!r} is not a number ({short(meta[key])})") from err
    if not math.isfinite(value):
        raise MapFileError(f"{path}: {key!r} is not finite")
    return value


def _mapserver(
    grey: NDArray[np.uint8], alpha: NDArray[np.uint8] | None, meta: dict[str, Any], path: Path
) -> NDArray[np.int8]:
    """Occupancy of a plain map_server image (nav2 map_io rules, strict comparisons)."""
    mode = str(meta.get("mode", "trinary")).lower()
    negate = bool(int(_number(meta, "negate", path, 0)))
    occ_t = _number(meta, "occupied_thresh", path, 0.65)
    free_t = _number(meta, "free_thresh", path, 0.196)
    shade = grey.astype(np.float64) / 255.0
    occ = shade if negate else 1.0 - shade
    if mode == "raw":
        v = grey.astype(np.int64)
        return np.where(v <= 100, v, -1).astype(np.int8)
    if mode not in {"trinary", "scale"}:
        raise MapFileError(f"{path}: unknown map mode {short(mode)} (trinary, scale or raw)")
    out = np.full(grey.shape, -1, dtype=np.int16)
    out[occ > occ_t] = 100
    out[occ < free_t] = 0
    if mode == "scale":
        mid = (occ >= free_t) & (occ <= occ_t)
        out[mid] = np.rint((occ[mid] - free_t) / (occ_t - free_t) * 100.0).astype(np.int16)
        if alpha is not None:
            out[alpha < 255] = -1
    return out.astype(np.int8)


def decode_grey(
    grey: NDArray[np.uint8], alpha: NDArray[np.uint8] | None, meta: dict[str, Any], path: Path
) -> tuple[NDArray[np.int8], str]:
    """Occupancy 0..100/-1 of a grey image by the map's encoding (formats.md, "Reading maps back")."""
    enc = meta.get("dynmap_encoding")
    mode = meta.get("mode")
    if enc == "thesis" or (mode is None and meta.get("dynamic_map") is True):
        g = grey.astype(np.int16)
        out = np.where(g == 0, -1, np.where(g == 254, 0, g - 100))
        return np.clip(out, -1, 100).astype(np.int8), "thesis"
    if enc == "raw" or (mode is not None and str(mode).lower() == "raw"):
        return _mapserver(grey, alpha, {**meta, "mode": "raw"}, path), "raw"
    if mode is not None and str(mode).lower() == "scale" and enc == "scale":
        g = grey.astype(np.float64)
        out = np.rint(100.0 * (1.0 - g / 255.0)).astype(np.int16)
        if alpha is not None:
            out[alpha < 255] = -1
        return out.astype(np.int8), "scale"
    return _mapserver(grey, alpha, meta, path), f"map_server {str(mode or 'trinary').lower()}"


def load_map(
    path: str | Path,
    *,
    use_stats: bool = True,
    max_cells: int = DEFAULT_MAX_CELLS,
    layers: Collection[str] | None = None,
) -> LoadedMap:
    """Read a map YAML written by dynmap, by the original ROS module, or by map_server.

    ``layers``: only these state layers of the statistics are read (see :func:`load_state`).

    Raises:
        MapFileError: missing keys, wrong array lengths, an unreadable or mismatched image,
            an ``image`` that points outside the map's folder, or more than ``max_cells`` cells
            (checked from the image header and the npz headers, before anything is decoded).
    """
    path = Path(path)
    meta, arrays = read_map_yaml(path)
    if "image" not in meta:
        raise MapFileError(f"{path}: missing key 'image'")
    folder = path.parent.resolve()
    image = (folder / str(meta["image"])).resolve()
    if folder not in image.parents:
        raise MapFileError(f"{path}: image {short(meta['image'])} points outside the map's folder; refused")
    resolution = _number(meta, "resolution", path)
    if not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        raise MapFileError(
            f"{path}: 'resolution' {resolution:g} is not between {MIN_RESOLUTION:g} and {MAX_RESOLUTION:g} m"
        )
    origin = meta.get("origin")
    if not isinstance(origin, list) or len(origin) < 2:
        raise MapFileError(f"{path}: 'origin' must be a list [x, y, yaw]")
    try:
        ox, oy = float(origin[0]), float(origin[1])
        oyaw = float(origin[2]) if len(origin) > 2 else 0.0
    except (TypeError, ValueError) as err:
        raise MapFileError(f"{path}: 'origin' holds values that are not numbers") from err
    if not all(math.isfinite(v) and abs(v) <= MAX_ORIGIN for v in (ox, oy, oyaw)):
        raise MapFileError(f"{path}: 'origin' must hold finite numbers of at most {MAX_ORIGIN:g} m")
    pixels, alpha, colour = read_image(image, max_cells=max_cells)
    h, w = pixels.shape[:2]
    for key, expect in (("width", w), ("height", h), ("map_array_size", w * h)):
        if key in meta and int(_number(meta, key, path)) != expect:
            raise MapFileError(f"{path}: {key} {short(meta[key])} disagrees with the image {image.name} ({w} x {h})")
    for key, arr in arrays.items():
        if arr.size != w * h:
            raise MapFileError(f"{path}: {key!r} has {arr.size} entries, the map has {w} x {h} = {w * h} cells")
    if colour and meta.get("mode") is None:
        data = decode_colour(pixels)
        encoding = "colour"
    else:
        grey = pixels if pixels.ndim == 2 else np.rint(pixels.astype(np.float64).mean(axis=2)).astype(np.uint8)
        data, encoding = decode_grey(grey, alpha, meta, path)
    shape = (h, w)

    def layer(key: str, dtype: type[np.generic], lo: int, hi: int) -> NDArray[Any] | None:
        arr = arrays.get(key)
        if arr is None:
            return None
        if arr.size and (arr.min() < lo or arr.max() > hi):
            raise MapFileError(f"{path}: {key!r} has values outside {lo}..{hi}")
        return arr.astype(dtype).reshape(shape)

    dynamic = layer("dynamic", np.uint32, 0, 2**32 - 1)
    loaded = LoadedMap(
        path=path,
        geometry=GridGeometry(resolution, ox, oy, w, h),
        data=data,
        dynamic=dynamic if dynamic is not None else np.zeros(shape, np.uint32),
        dynamic_trend=layer("dynamic_trend", np.int8, -1, 1),
        dynamic_time=layer("dynamic_time", np.uint32, 0, 2**32 - 1),
        dynamic_time_max=int(_number(meta, "dynamic_time_max", path, 600_000)),
        estimator=str(meta["dynamic_estimator"]) if "dynamic_estimator" in meta else None,
        encoding=encoding,
        meta=meta,
        origin_yaw=oyaw,
    )
    stats = meta.get("stats")
    if use_stats and isinstance(stats, str):
        npz = (folder / stats).resolve()
        if folder not in npz.parents:
            raise MapFileError(f"{path}: stats {short(stats)} points outside the map's folder; refused")
        if npz.exists():
            loaded.state, loaded.output, loaded.info = read_state(npz, max_cells=max_cells, only=layers)
            loaded.absent_layers = absent_layers(npz)
            if loaded.state.geometry.shape != shape:
                raise MapFileError(f"{npz}: its grid disagrees with {path.name}")
    return loaded


OUTPUT_LAYERS = ("data", "dynamic", "dynamic_trend", "dynamic_time", "events")
#: state layers :func:`load_state` always reads: the event count and the rate checks use them
CHECKED_LAYERS = ("events", "t_occ", "t_free", "n_entry", "n_exit")
#: layers added after STATE_VERSION was set: statistics written before them load with the layer empty
_LATER_LAYERS = (
    "ray_visits",
    "ray_hits",
    "ray_clear",
    "ray_logodds",
    "ray_passes",
    "ray_near_passes",
    "n_pass",
    "tr_start_ns",
    *PAIR_LAYERS,
    *HEAD_TAIL,
    *MOVED_TIMES,
)


def absent_layers(npz: Path) -> tuple[str, ...]:
    """The layers of :data:`_LATER_LAYERS` that ``npz`` lacks (it was written before them); only its index is read."""
    with zipfile.ZipFile(npz) as z:
        names = {n.removesuffix(".npy") for n in z.namelist()}
    return tuple(name for name in _LATER_LAYERS if f"state_{name}" not in names)


#: zlib level of the arrays in ``map.stats.npz`` and checkpoints: level 1 writes a 1000 x 1000 map's
#: statistics in under half the time of numpy's default (6), for a file about 3% larger
#: (docs/formats.md, "map.stats.npz")
NPZ_LEVEL = 1


def write_npz(path: Path, **arrays: Any) -> None:
    """``np.savez_compressed`` at zlib level :data:`NPZ_LEVEL`: the same members (``NAME.npy``), read by ``np.load``."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=NPZ_LEVEL, allowZip64=True) as zf:
        for name, value in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)


def save_state(
    path: Path,
    state: MapState,
    output: MapState,
    extra: dict[str, Any],
    *,
    events: tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]] | None = None,
    rates: dict[str, NDArray[Any]],
    grid_layers: dict[str, NDArray[Any]] | None = None,
) -> None:
    """Every layer, lossless: the live state (for resume and merge), the output layers, the event log.

    The Markov rate layers ``rates`` (λe, λx with intervals, mean time until change, long-run
    occupancy, wait to clear: :func:`dynmap_cli.core.markov.rate_layers` of ``output``) are stored
    too, as ``rate_*``; further grid fields of an export (the traffic layer,
    :func:`dynmap_cli.core.traffic.traffic_layers`) as ``layer_*``.
    """
    geo = state.geometry
    arrays: dict[str, Any] = {f"state_{k}": v for k, v in state.layers.items()}
    arrays.update({f"out_{k}": output.layers[k] for k in OUTPUT_LAYERS})
    arrays.update({f"rate_{k}": v for k, v in rates.items()})
    arrays.update({f"layer_{k}": v for k, v in (grid_layers or {}).items()})
    empty = (np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32))
    t, x, y = events if events is not None else empty
    arrays.update({"events_t": t, "events_x": x, "events_y": y})
    if state.time_profile != "none":  # the per-slot layers (state_tod_*) are of this profile and time zone
        arrays["time_profile"] = np.array([state.time_profile, state.timezone])
    write_npz(
        path,
        version=np.int64(STATE_VERSION),
        geometry=np.array([geo.resolution, geo.x0, geo.y0, geo.width, geo.height], dtype=np.float64),
        timing=np.array(
            [
                -1 if state.next_tick_ns is None else state.next_tick_ns,
                -1 if state.next_map_ns is None else state.next_map_ns,
                -1 if state.last_scan_ns is None else state.last_scan_ns,
                state.scans,
                state.merges,
            ],
            dtype=np.int64,
        ),
        polygon=state.polygon,
        info=np.array(yaml.safe_dump(extra)),
        **arrays,
    )


def load_info(path: Path) -> dict[str, Any]:
    """The ``info`` mapping :func:`save_state` stored (version, estimator, parameters); empty if none.

    Raises:
        MapFileError: unreadable.
    """
    check_npz(path)
    try:
        with NpzArrays(path) as z:
            info = load_yaml(str(z["info"])) if "info" in z else {}
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise MapFileError(f"{path}: cannot read the map statistics ({_problem(err)})") from err
    except yaml.YAMLError as err:
        raise MapFileError(f"{path}: its info is not valid YAML ({yaml_problem(err)})") from err
    return info if isinstance(info, dict) else {}


def load_state(
    path: Path, *, max_cells: int = DEFAULT_MAX_CELLS, checkpoint: bool = False, only: Collection[str] | None = None
) -> tuple[MapState, dict[str, NDArray[Any]]]:
    """The live state and the output layers of :func:`read_state` (which see).

    Raises:
        MapFileError: as :func:`read_state`.
    """
    state, output, _info = read_state(path, max_cells=max_cells, checkpoint=checkpoint, only=only)
    return state, output


def read_state(
    path: Path, *, max_cells: int = DEFAULT_MAX_CELLS, checkpoint: bool = False, only: Collection[str] | None = None
) -> tuple[MapState, dict[str, NDArray[Any]], dict[str, Any]]:
    """The live state saved by :func:`save_state`, its output layers and its ``info`` mapping.

    The output layers come with ``events_t/x/y`` and ``estimator``; ``info`` is what
    :func:`load_info` returns, read with the rest in one pass over the npz.

    With ``only``, the state holds only those layers and the ones the checks below read
    (``CHECKED_LAYERS``): a reader that needs a few layers (the grey export) does not pay for
    all of them.  The headers of every layer are checked either way.

    Raises:
        MapFileError: unreadable, of another version, with missing or mismatched layers (checked
            from the npz headers before decompressing), more than ``max_cells`` cells, or non-finite values.
    """
    members = check_npz(path, max_cells, checkpoint=checkpoint)
    try:
        with NpzArrays(path) as z:
            if int(z["version"]) != STATE_VERSION:
                raise MapFileError(f"{path}: stats version {int(z['version'])} is not {STATE_VERSION}")
            g = z["geometry"]
            geo = GridGeometry(float(g[0]), float(g[1]), float(g[2]), int(g[3]), int(g[4]))
            wanted = None if only is None else {*only, *CHECKED_LAYERS}
            layers = {}
            for name, (dtype, fill) in LAYERS.items():
                key = f"state_{name}"
                if wanted is not None and name not in wanted:  # not read: its header is checked
                    if key not in members:
                        if name in _LATER_LAYERS:
                            continue  # statistics written before these layers
                        z[key]
                    got, got_dtype = members[key]
                    if got != geo.shape or got_dtype != dtype:
                        raise MapFileError(
                            f"{path}: layer {name!r} has shape {got} {got_dtype}, "
                            f"expected {geo.shape} {np.dtype(dtype)}"
                        )
                    continue
                if name in _LATER_LAYERS and f"state_{name}" not in z:
                    layers[name] = np.full(geo.shape, fill, dtype=dtype)  # statistics written before these layers
                    continue
                arr = z[f"state_{name}"]
                if arr.shape != geo.shape or arr.dtype != dtype:
                    raise MapFileError(
                        f"{path}: layer {name!r} has shape {arr.shape} {arr.dtype}, "
                        f"expected {geo.shape} {np.dtype(dtype)}"
                    )
                if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                    raise MapFileError(f"{path}: layer {name!r} holds NaN or infinite values")
                layers[name] = arr  # a new array, read from the file
            output = {k: z[f"out_{k}"].copy() for k in OUTPUT_LAYERS}
            if any(v.shape != geo.shape for v in output.values()):
                raise MapFileError(f"{path}: an output layer does not match the grid {geo.shape}")
            counted = max(int(layers["events"].sum(dtype=np.int64)), int(output["events"].sum(dtype=np.int64)))
            check_event_count(path, members, counted)
            for key in ("events_t", "events_x", "events_y"):
                output[key] = z[key].copy() if key in z else np.zeros(0)
            check_event_values(path, output["events_x"], output["events_y"])
            check_rates(path, z, layers, geo.shape)
            info = load_yaml(str(z["info"])) if "info" in z else {}
            if not isinstance(info, dict):
                info = {}
            output["estimator"] = np.array(str(info.get("estimator", "thesis")))
            t = [int(v) for v in z["timing"]]
            if len(t) != len(_TIMING):
                raise MapFileError(f"{path}: 'timing' has {len(t)} values, not {len(_TIMING)}")
            polygon = z["polygon"].astype(np.float64)
            profile, timezone = _slot_layers(path, z, layers, geo.shape)
    except MapFileError:
        raise
    except (OSError, KeyError, ValueError, EOFError, TypeError, IndexError, zipfile.BadZipFile, zlib.error) as err:
        raise MapFileError(f"{path}: cannot read the map statistics ({_problem(err)})") from err
    except yaml.YAMLError as err:
        raise MapFileError(f"{path}: its info is not valid YAML ({yaml_problem(err)})") from err
    state = MapState(
        geo,
        layers,
        next_tick_ns=None if t[0] < 0 else t[0],
        next_map_ns=None if t[1] < 0 else t[1],
        last_scan_ns=None if t[2] < 0 else t[2],
        scans=t[3],
        merges=t[4],
        polygon=polygon,
        time_profile=profile,
        timezone=timezone,
    )
    return state, output, info


def _slot_layers(path: Path, z: Any, layers: dict[str, NDArray[Any]], shape: tuple[int, ...]) -> tuple[str, str]:
    """The time profile of a statistics file and its per-slot layers (into ``layers``); ("none", "UTC") if none.

    Raises:
        MapFileError: an unknown profile, or a per-slot layer missing or of another shape or type.
    """
    if "time_profile" not in z:
        if any(k.startswith(f"state_{SLOT_PREFIX}") for k in z.files):
            raise MapFileError(f"{path}: per-slot layers without a 'time_profile'")
        return "none", "UTC"
    tp = z["time_profile"]
    if tp.shape != (2,) or tp.dtype.kind != "U" or str(tp[0]) not in PROFILES or str(tp[0]) == "none":
        raise MapFileError(f"{path}: 'time_profile' is not a known profile and a time zone")
    profile, timezone = str(tp[0]), str(tp[1])
    specs = slot_layer_specs(profile)
    for name, (dtype, _fill) in specs.items():
        key = f"state_{name}"
        if key not in z:
            raise MapFileError(f"{path}: layer {name!r} of --time-profile {profile} is missing")
        arr = z[key]
        if arr.shape != shape or arr.dtype != dtype:
            raise MapFileError(
                f"{path}: layer {name!r} has shape {arr.shape} {arr.dtype}, expected {shape} {np.dtype(dtype)}"
            )
        layers[name] = arr.copy()
    extra = [k for k in z.files if k.startswith(f"state_{SLOT_PREFIX}") and k[6:] not in specs]
    if extra:
        raise MapFileError(f"{path}: layer {extra[0][6:]!r} is not one of --time-profile {profile}")
    return profile, timezone
