"""``dynmap process``: read a log, replay it into the dynamic-map core, write the results."""

from __future__ import annotations

import json
import math
import shutil
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli import __version__, refine
from dynmap_cli.bags import open_bag
from dynmap_cli.bounds import BYTES_PER_CELL, memory_budget_mb
from dynmap_cli.config import ProcessConfig, write_config
from dynmap_cli.core.areas import dynamic_cells
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.mapper import Mapper, MapperParams
from dynmap_cli.core.markov import MarkovEstimator, MarkovParams
from dynmap_cli.core.occupancy import shown_occupancy
from dynmap_cli.core.state import MapState
from dynmap_cli.core.thesis import ThesisEstimator
from dynmap_cli.errors import DynmapError, MapFileError, TopicError
from dynmap_cli.io.fingerprint import changed, input_fingerprints
from dynmap_cli.io.mapfile import LoadedMap, load_map, load_state, save_state
from dynmap_cli.io.outdir import (
    MANIFEST,
    atomic_folder,
    check_not_input,
    check_output,
    foreign_file,
    output_lock,
    read_manifest,
)
from dynmap_cli.io.outputs import dynamic_arrays, write_colour_map
from dynmap_cli.io.report import map_summary, write_reports
from dynmap_cli.io.timeline import TIMELINE_NAME, Timeline, timeline_file
from dynmap_cli.records import Grid
from dynmap_cli.replay import PosedScan, Replay

NS = 1_000_000_000
DEFAULT_RESOLUTION = 0.05


@dataclass
class ProcessResult:
    """What a run produced (also written as ``report.json``)."""

    out: Path
    report: dict[str, Any] = field(default_factory=dict)


def resample_nearest(arr: NDArray[Any], src: GridGeometry, dst_res: float) -> tuple[NDArray[Any], GridGeometry]:
    """Nearest-neighbour resampling of a layer to another resolution (same extent)."""
    w = max(1, round(src.width * src.resolution / dst_res))
    h = max(1, round(src.height * src.resolution / dst_res))
    geo = GridGeometry(dst_res, src.x0, src.y0, w, h)
    ix = np.floor((np.arange(w) + 0.5) * dst_res / src.resolution).astype(np.int64)
    iy = np.floor((np.arange(h) + 0.5) * dst_res / src.resolution).astype(np.int64)
    ix = np.clip(ix, 0, src.width - 1)
    iy = np.clip(iy, 0, src.height - 1)
    return arr[np.ix_(iy, ix)], geo


def state_from_import(loaded: LoadedMap, resolution: float | None, *, resample: bool) -> MapState:
    """The starting state of a run that imports a map (thesis §5.5.3)."""
    if loaded.state is not None:
        state = loaded.state
    else:
        state = MapState.empty(loaded.geometry)
        state.layers["data"] = loaded.data.copy()
        state.layers["dynamic"] = loaded.dynamic.copy()
        if loaded.dynamic_trend is not None:
            state.layers["dynamic_trend"] = loaded.dynamic_trend.copy()
        if loaded.dynamic_time is not None:
            state.layers["dynamic_time"] = loaded.dynamic_time.copy()
    if abs(loaded.origin_yaw) > 1e-9:
        raise MapFileError(
            f"{loaded.path}: maps with a rotated origin (yaw {loaded.origin_yaw}) cannot be imported; "
            "rotate the map or give its pose with --initial-pose"
        )
    if resolution is not None and not math.isclose(resolution, state.geometry.resolution, rel_tol=1e-9):
        if not resample:
            raise MapFileError(
                f"{loaded.path}: resolution {state.geometry.resolution} differs from --resolution {resolution}; "
                "use --resample to resample the imported map (nearest neighbour)"
            )
        src = state.geometry
        layers = {}
        geo = src
        for name, arr in state.layers.items():
            layers[name], geo = resample_nearest(arr, src, resolution)
        fresh = MapState(geo, layers, merges=state.merges)
        fresh.layers["visits"][:] = 0
        fresh.layers["hits"][:] = 0
        fresh.layers["laser_prev"][:] = -1
        state = fresh
    return state


def regrid(grid: Grid, geo: GridGeometry) -> NDArray[np.int8]:
    """An OccupancyGrid message on this grid's cells (nearest cell centre), -1 outside it."""
    out = np.full(geo.shape, -1, np.int8)
    c, s = math.cos(grid.origin.yaw), math.sin(grid.origin.yaw)
    corners_u = np.array([0.0, grid.width, 0.0, grid.width]) * grid.resolution
    corners_v = np.array([0.0, 0.0, grid.height, grid.height]) * grid.resolution
    wx = grid.origin.x + c * corners_u - s * corners_v
    wy = grid.origin.y + s * corners_u + c * corners_v
    ix0 = max(0, math.floor((wx.min() - geo.x0) / geo.resolution))
    ix1 = min(geo.width, math.ceil((wx.max() - geo.x0) / geo.resolution))
    iy0 = max(0, math.floor((wy.min() - geo.y0) / geo.resolution))
    iy1 = min(geo.height, math.ceil((wy.max() - geo.y0) / geo.resolution))
    if ix1 <= ix0 or iy1 <= iy0:
        return out
    xs = geo.x0 + (np.arange(ix0, ix1) + 0.5) * geo.resolution - grid.origin.x
    ys = geo.y0 + (np.arange(iy0, iy1) + 0.5) * geo.resolution - grid.origin.y
    gx, gy = np.meshgrid(xs, ys)
    u = (c * gx + s * gy) / grid.resolution
    v = (-s * gx + c * gy) / grid.resolution
    iu = np.floor(u).astype(np.int64)
    iv = np.floor(v).astype(np.int64)
    inside = (iu >= 0) & (iu < grid.width) & (iv >= 0) & (iv < grid.height)
    data = grid.data.reshape(grid.height, grid.width)
    window = np.full(iu.shape, -1, np.int8)
    window[inside] = data[iv[inside], iu[inside]]
    window[(window < -1) | (window > 100)] = -1
    out[iy0:iy1, ix0:ix1] = window
    return out


def _grid_bounds(grid: Grid) -> tuple[float, float, float, float]:
    c, s = math.cos(grid.origin.yaw), math.sin(grid.origin.yaw)
    u = np.array([0.0, grid.width, 0.0, grid.width]) * grid.resolution
    v = np.array([0.0, 0.0, grid.height, grid.height]) * grid.resolution
    wx = grid.origin.x + c * u - s * v
    wy = grid.origin.y + s * u + c * v
    return float(wx.min()), float(wy.min()), float(wx.max()), float(wy.max())


def process(
    inputs: Sequence[str | Path],
    out: str | Path,
    cfg: ProcessConfig,
    *,
    import_map: str | Path | None = None,
    overwrite: bool = False,
    progress: Callable[[int, int | None], None] | None = None,
    salvage: bool = False,
    checkpoint_every: float | None = None,
    resume: bool = False,
    timeline: float | None = None,
    poses: str | None = None,
    refine_poses: bool = False,
) -> ProcessResult:
    """Process one log (or several ROS 1 bags read as one) into ``out``, holding the output's lock.

    The output (and its checkpoint) may not be, hold or lie inside an input; see :func:`_process`.
    ``timeline`` (s of log time) adds ``timeline.mcap``.

    Raises:
        DynmapError: see :func:`_process`; also an output over an input, or one another run is writing.
    """
    out = Path(out)
    refine.check_options(refine_poses, checkpoint=checkpoint_every is not None, resume=resume)
    sources = [*inputs, *([import_map] if import_map is not None else []), *([poses] if poses else [])]
    check_output(out, overwrite=overwrite, inputs=sources)
    check_not_input(Checkpoint(out).folder, sources)
    if checkpoint_every is not None:
        check_output(Checkpoint(out).folder, overwrite=True, inputs=sources)
    with (
        output_lock(out),
        timeline_file(out, timeline, cfg.estimator, cfg.thesis.dynamic_remove_time) as tl,
    ):
        return _process(
            inputs,
            out,
            cfg,
            import_map=import_map,
            overwrite=overwrite,
            progress=progress,
            salvage=salvage,
            checkpoint_every=checkpoint_every,
            resume=resume,
            timeline=tl,
            poses=poses,
            refine_poses=refine_poses,
        )


def _process(
    inputs: Sequence[str | Path],
    out: str | Path,
    cfg: ProcessConfig,
    *,
    import_map: str | Path | None = None,
    overwrite: bool = False,
    progress: Callable[[int, int | None], None] | None = None,
    salvage: bool = False,
    checkpoint_every: float | None = None,
    resume: bool = False,
    timeline: Timeline | None = None,
    poses: str | None = None,
    refine_poses: bool = False,
) -> ProcessResult:
    """Process one log (or several ROS 1 bags read as one) into ``out``.

    ``checkpoint_every`` (s of log time): write the live state to ``OUT.checkpoint/``
    that often; ``resume``: continue from that checkpoint (the same final map as an
    uninterrupted run). The checkpoint is removed when the run completes.

    Raises:
        DynmapError: bad input, a missing topic, an import that does not fit, an output that cannot be written.
    """
    started = time.perf_counter()
    out = Path(out)
    check_output(out, overwrite=overwrite)
    trajectory = refine.trajectory(poses)
    ckpt = Checkpoint(out)
    resumed: dict[str, Any] | None = None
    if resume:
        if import_map is not None:
            raise DynmapError("--resume continues a run from its checkpoint; it cannot be combined with --import")
        resumed = ckpt.load(inputs, cfg)
        loaded = None
        state: MapState | None = resumed["state"]
    else:
        loaded = load_map(import_map, max_cells=cfg.max_cells) if import_map is not None else None
        state = state_from_import(loaded, cfg.resolution, resample=cfg.resample) if loaded is not None else None
    if state is not None and import_map is not None:
        try:
            state.geometry.check(cfg.max_cells, (memory_budget_mb(cfg.max_memory), BYTES_PER_CELL[cfg.estimator]))
        except DynmapError as err:
            raise MapFileError(f"{import_map}: {err}") from err
    res = state.geometry.resolution if state is not None else (cfg.resolution or DEFAULT_RESOLUTION)
    t = cfg.thesis
    params = MapperParams(
        resolution=res,
        max_urange=_max_range(cfg),
        no_return_range=cfg.no_return_range,
        map_update_interval_ns=round(cfg.map_update_interval * NS),
        time_period_ms=t.time_period,
        extent=cfg.extent if state is None else None,
        max_cells=cfg.max_cells,
        own_slam_map=cfg.map_topic is None,
        memory=(memory_budget_mb(cfg.max_memory), BYTES_PER_CELL[cfg.estimator]),
        source=", ".join(str(p) for p in inputs),
    )
    estimator: ThesisEstimator | MarkovEstimator = (
        ThesisEstimator(t)
        if cfg.estimator == "thesis"
        else MarkovEstimator(
            MarkovParams(max_gap=cfg.max_gap, min_events=cfg.min_events, area_size=cfg.markov_area_size)
        )
    )
    mapper = Mapper(params, estimator, state)
    pose_refiner = refine.refiner(refine_poses, res)
    skip_to: int | None = None
    if resumed is not None:
        skip_to = int(resumed["stamp_ns"])
        estimator.event_log.parts = list(resumed["events"])
        for key, value in resumed["beams"].items():
            setattr(mapper.beam_stats, key, int(value))
        mapper.external_maps = int(resumed["external_maps"])
    every_ns = round(checkpoint_every * NS) if checkpoint_every else None
    next_ckpt: int | None = None
    grid_skips: Counter[str] = Counter()
    with open_bag(
        inputs, scan_topic=cfg.scan_topic, odom_topic=cfg.odom_topic, map_topic=cfg.map_topic, salvage=salvage
    ) as bag:
        sel = bag.selection()
        if sel.problems:
            raise TopicError(sel.problems[0])
        log_start = None
        topics_info = {ti.name: ti for ti in bag.topics}
        replay = Replay(
            fixed_frame=cfg.fixed_frame,
            tf_tolerance_ns=round(cfg.tf_tolerance * NS),
            laser_offset=cfg.laser_offset,
            clock=cfg.clock,
            start_ns=None,
            end_ns=None,
            initial_pose=cfg.initial_pose,
            trajectory=trajectory,
        )
        records = bag.records()
        first = next(records, None)
        if first is None:
            raise DynmapError(f"{bag.display}: the log has no messages on the topics used")
        log_start = first.header_stamp if cfg.clock == "header" else first.stamp
        if cfg.start is not None:
            replay.start_ns = log_start + round(cfg.start * NS)
        if cfg.end is not None:
            replay.end_ns = log_start + round(cfg.end * NS)

        stop_after = None if replay.end_ns is None else replay.end_ns + round(cfg.tf_tolerance * NS)

        def stream() -> Any:
            yield first
            for rec in records:
                if stop_after is not None and (rec.header_stamp if cfg.clock == "header" else rec.stamp) > stop_after:
                    break  # everything that can still matter for scans before --end has been read
                yield rec

        total = topics_info[sel.scan].count if sel.scan else None
        for item in replay.feed(stream()):
            if progress is not None:
                progress(replay.stats.records.get("Scan", 0), total)
            if isinstance(item, PosedScan):
                if skip_to is not None and item.stamp <= skip_to:
                    continue  # mapped before the checkpoint; the replay still saw it (TF, odometry)
                item = refine.refined(pose_refiner, item, replay)  # noqa: PLW2901 (the scan with its refined pose)
                s = item.scan
                mapper.add_scan(
                    item.stamp, (item.pose[0], item.pose[1]), item.beam_angles(), s.ranges, s.range_min, s.range_max
                )
                if timeline is not None:
                    timeline.scan(item.stamp, item.pose, mapper.state, replay.fixed_frame)
                if every_ns is not None:
                    if next_ckpt is None:
                        next_ckpt = item.stamp + every_ns
                    elif item.stamp >= next_ckpt:
                        ckpt.save(inputs, cfg, mapper, estimator.event_log.parts, item.stamp)
                        next_ckpt = item.stamp + every_ns
            else:
                stamp, grid = item
                if skip_to is not None and stamp <= skip_to:
                    continue
                if grid.data.size != grid.width * grid.height:
                    grid_skips["data length differs from width x height"] += 1
                    continue
                if not grid.resolution > 0:
                    grid_skips["resolution not positive"] += 1
                    continue
                if not all(map(math.isfinite, (grid.resolution, grid.origin.x, grid.origin.y, grid.origin.yaw))):
                    grid_skips["origin or resolution not finite"] += 1
                    continue
                geo = mapper.ensure_bounds(_grid_bounds(grid))
                mapper.add_slam_map(stamp, regrid(grid, geo))
        stats = replay.stats
        if mapper.state is None or mapper.state.scans == 0:
            reasons = "; ".join(f"{n} {why}" for why, n in stats.skipped.most_common()) or "no scans in the log"
            if mapper.skipped_scans:
                reasons = f"{mapper.skipped_scans} scans with no valid beam (all NaN, -Inf or below range_min)"
            raise DynmapError(f"{bag.display}: no scan could be used ({reasons})")
        end_ns = stats.last_ns if replay.end_ns is None else min(stats.last_ns or 0, replay.end_ns)
        result = mapper.result(end_ns, share=True)
        if timeline is not None:
            timeline.finish(result, end_ns or 0)
        fmt, storage, paths = bag.format, bag.storage, [str(p) for p in bag.paths]
        salvaged = bag.salvage
        scan_total = total
    wall = time.perf_counter() - started
    pose_keys = refine.pose_report(replay, pose_refiner)
    report = _report(
        cfg, paths, fmt, storage, sel, replay, mapper, result, scan_total, grid_skips, loaded, log_start, end_ns, wall
    )
    report["salvage"] = salvaged
    report.update(pose_keys)
    report["input_files"] = input_fingerprints(inputs)
    live = estimator.event_log.arrays()
    shown = estimator.event_log.arrays(mapper.final_events)
    if loaded is not None and loaded.events is not None:
        live = _concat_events(loaded.events, live)
        shown = _concat_events(loaded.events, shown)
    assert mapper.state is not None
    if resumed is not None:
        report["resumed_from_s"] = int(resumed["stamp_ns"]) / NS
    if timeline is not None:
        report["timeline"] = timeline.summary()
    files = {TIMELINE_NAME: timeline.path} if timeline is not None else None
    write_map_folder(out, mapper.state, result, cfg, report, live, shown, overwrite=overwrite, moved=files)
    ckpt.remove()
    return ProcessResult(out, report)


def _max_range(cfg: ProcessConfig) -> float | None:
    """The range up to which hits are used: the smaller of --max-range and --max-urange, if any."""
    given = [v for v in (cfg.max_range, cfg.max_urange) if v is not None]
    return min(given) if given else None


class Checkpoint:
    """``OUT.checkpoint/``: the live state of a run at a scan, to resume from (docs/robustness.md)."""

    def __init__(self, out: Path) -> None:
        self.folder = out.with_name(out.name + ".checkpoint")

    def save(
        self, inputs: Sequence[str | Path], cfg: ProcessConfig, mapper: Mapper, parts: list[Any], stamp_ns: int
    ) -> None:
        """Write the checkpoint atomically (a new folder renamed over the old one).

        Raises:
            DynmapError: it cannot be written.
        """
        assert mapper.state is not None
        mapper.sync()
        t = np.array([p[0] for p in parts], np.int64)
        sizes = np.array([p[1].size for p in parts], np.int64)
        x = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.float32)
        y = np.concatenate([p[2] for p in parts]) if parts else np.zeros(0, np.float32)
        meta = {
            "dynmap_version": __version__,
            "inputs": [str(Path(p).resolve()) for p in inputs],
            "input_files": input_fingerprints(inputs),
            "parameters": cfg.as_dict(),
            "stamp_ns": int(stamp_ns),
            "beams": mapper.beam_stats.as_dict(),
            "external_maps": mapper.external_maps,
        }
        # interrupted or failing while writing: the previous checkpoint stays as it was
        with atomic_folder(self.folder, overwrite=True) as tmp:
            save_state(tmp / "state.npz", mapper.state, mapper.state, {"checkpoint": True}, events=(t, x, y))
            np.save(tmp / "event_sizes.npy", sizes)
            (tmp / "checkpoint.json").write_text(json.dumps(meta, indent=1), encoding="utf-8")

    def load(self, inputs: Sequence[str | Path], cfg: ProcessConfig) -> dict[str, Any]:
        """The checkpoint, checked against this run's inputs and parameters.

        Raises:
            DynmapError: no checkpoint, an unreadable one, or one of another run.
        """
        meta_path = self.folder / "checkpoint.json"
        if not meta_path.exists():
            raise DynmapError(f"{self.folder}: no checkpoint to resume from (run with --checkpoint-every first)")
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
            state, output = load_state(self.folder / "state.npz", checkpoint=True)
            sizes = np.load(self.folder / "event_sizes.npy")
        except (OSError, ValueError) as err:
            raise DynmapError(f"{self.folder}: cannot read the checkpoint ({err})") from err
        here = [str(Path(p).resolve()) for p in inputs]
        if meta.get("inputs") != here:
            raise DynmapError(
                f"{self.folder}: the checkpoint is of {', '.join(meta.get('inputs', []))}, not of {', '.join(here)}"
            )
        what = changed(meta.get("input_files"), input_fingerprints(inputs))
        if what is not None:
            raise DynmapError(
                f"{self.folder}: the log is not the one the checkpoint was made of ({what}); run again without --resume"
            )
        if meta.get("parameters") != cfg.as_dict():
            theirs, ours = meta.get("parameters", {}), cfg.as_dict()
            diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
            raise DynmapError(f"{self.folder}: the checkpoint was made with other parameters ({', '.join(diff)})")
        t, x, y = output["events_t"], output["events_x"], output["events_y"]
        parts, k = [], 0
        for stamp, n in zip(t.tolist(), sizes.tolist(), strict=True):
            parts.append((int(stamp), x[k : k + n].astype(np.float32), y[k : k + n].astype(np.float32)))
            k += n
        return {**meta, "state": state, "events": parts}

    def remove(self) -> None:
        """Delete the checkpoint (the run it belongs to is complete); never a folder dynmap did not write."""
        if self.folder.is_dir() and read_manifest(self.folder) is not None and foreign_file(self.folder) is None:
            shutil.rmtree(self.folder, ignore_errors=True)


Events = tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]]


def _concat_events(a: Events, b: Events) -> Events:
    return (np.concatenate([a[0], b[0]]), np.concatenate([a[1], b[1]]), np.concatenate([a[2], b[2]]))


def write_map_folder(
    out: Path,
    live: MapState,
    result: MapState,
    cfg: ProcessConfig,
    report: dict[str, Any],
    live_events: Events,
    shown_events: Events,
    *,
    overwrite: bool,
    moved: dict[str, Path] | None = None,
) -> None:
    """Every output of a map into ``out``, atomically: map.yaml + images, map.stats.npz, config.yaml, reports.

    ``live`` is the state to resume or merge from, ``result`` the map as written (final merge, finalized);
    ``moved`` are finished files moved into the folder under their names (the timeline).
    """
    t = cfg.thesis
    extra = {
        "dynamic_estimator": cfg.estimator,
        "dynamic_remove_time": t.dynamic_remove_time,
        "stats": "map.stats.npz",
    }
    with atomic_folder(out, overwrite=overwrite) as tmp:
        o = result.layers
        arrays = dynamic_arrays(
            o["dynamic"], o["dynamic_trend"], o["dynamic_time"], with_trend=cfg.trend, with_time=cfg.time
        )
        files = write_colour_map(
            tmp,
            result.geometry,
            o["data"],
            arrays,
            dynamic_time_max=t.dynamic_time_max,
            remove_time=t.dynamic_remove_time,
            extra=extra,
            occupancy=shown_occupancy(o, o["data"]),
        )
        save_state(
            tmp / "map.stats.npz",
            live,
            result,
            {"dynmap_version": __version__, "estimator": cfg.estimator, "parameters": cfg.as_dict()},
            events=live_events,
        )
        write_config(cfg, tmp / "config.yaml")
        files += ["map.stats.npz", "config.yaml"]
        for name, src in (moved or {}).items():
            shutil.move(str(src), str(tmp / name))
            files.append(name)
        report["outputs"] = [*files, "report.json", "report.md", "report.html", "figures/", MANIFEST]
        write_reports(tmp, report, result.geometry, result.layers, shown_events)


def _report(
    cfg: ProcessConfig,
    paths: list[str],
    fmt: str,
    storage: str,
    sel: Any,
    replay: Replay,
    mapper: Mapper,
    result: MapState,
    scan_total: int | None,
    grid_skips: Counter[str],
    loaded: LoadedMap | None,
    log_start: int | None,
    end_ns: int | None,
    wall: float,
) -> dict[str, Any]:
    st = replay.stats
    geo = result.geometry
    data = result.layers["data"]
    dyn = dynamic_cells(result.layers, cfg.estimator, cfg.thesis.dynamic_remove_time)
    first = st.first_ns if replay.start_ns is None else max(st.first_ns or 0, replay.start_ns)
    duration = ((end_ns or 0) - (first or 0)) / NS if first is not None and end_ns is not None else 0.0
    used = st.scans_used
    return {
        "dynmap_version": __version__,
        "command": "process",
        "inputs": paths,
        "format": fmt,
        "storage": storage,
        "topics": {"scan": sel.scan, "odom": sel.odom, "tf": list(sel.tf), "map": sel.map},
        "fixed_frame": replay.fixed_frame,
        "pose_source": replay.source,
        "messages": dict(st.records),
        "scans": {
            "in_log": scan_total,
            "used": used,
            "skipped": dict(st.skipped),
            "skipped_total": sum(st.skipped.values()),
        },
        "beams": mapper.beam_stats.as_dict(),
        "maps": {"used": mapper.external_maps, "skipped": dict(grid_skips), "merges": result.merges},
        "tf_problems": dict(replay.tf.conflicts),
        "notes": {
            **dict(st.notes),
            **({"clock jumps (gaps over 10 min between scans)": mapper.clock_jumps} if mapper.clock_jumps else {}),
        },
        "time": {
            "log_start": None if log_start is None else log_start / NS,
            "processed_from": None if first is None else first / NS,
            "processed_to": None if end_ns is None else end_ns / NS,
            "duration_s": duration,
        },
        "map": map_summary(geo, data, dyn, int(result.layers["events"].sum())),
        "import": None
        if loaded is None
        else {"path": str(loaded.path), "encoding": loaded.encoding, "with_stats": loaded.state is not None},
        "estimator": cfg.estimator,
        "parameters": cfg.as_dict(),
        "timing": {
            "wall_s": round(wall, 3),
            "scans_per_s": round(used / wall, 1) if wall > 0 else None,
            "realtime_factor": round(duration / wall, 1) if wall > 0 else None,
        },
    }


__all__ = ["Events", "ProcessResult", "process", "regrid", "write_map_folder"]
