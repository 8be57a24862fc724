"""The mapping pipeline: a log (or several ROS 1 bags read as one) into a :class:`RunResult`.

:class:`MappingRun` runs named stages, each one thing (docs/architecture.md)::

    start      the state to begin from: empty, an imported map, or a checkpoint
    estimator  the estimator and the mapper around it
    replay     the log in time order through the replay (clock, TF, poses), each posed scan and
               slam map into the mapper; checkpoints and timeline frames on the way
    finish     the map as of the end of the processed time and its dynamic areas (found once)
    result     the typed RunResult: layers, events, statistics, configuration, timing

Units are converted here, at the start of the run: the configuration's seconds into the
integer nanoseconds of the replay clock and the mapper.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from dynmap_cli import refine
from dynmap_cli.bags import Bag, Selection, open_bag
from dynmap_cli.bags.carmen import STAMPS_RAISED_NOTE
from dynmap_cli.bounds import BYTES_PER_CELL, memory_budget_mb
from dynmap_cli.config import ProcessConfig
from dynmap_cli.core.areas import dynamic_cells
from dynmap_cli.core.estimator import Estimator
from dynmap_cli.core.mapper import Mapper, MapperParams
from dynmap_cli.core.markov import MarkovEstimator, MarkovParams
from dynmap_cli.core.markov.kernel import FREE_SPACING_CELLS
from dynmap_cli.core.markov.moved import moved_layers
from dynmap_cli.core.occupancy import shown_occupancy
from dynmap_cli.core.registration import PoseRefiner
from dynmap_cli.core.state import MapState
from dynmap_cli.core.thesis import ThesisEstimator
from dynmap_cli.core.timeofday import BYTES_PER_SLOT, n_slots
from dynmap_cli.core.traffic import traffic_layers
from dynmap_cli.errors import DynmapError, MapFileError, TopicError, check_signal
from dynmap_cli.io.fingerprint import input_fingerprints
from dynmap_cli.io.mapfile import LoadedMap, load_map
from dynmap_cli.io.outdir import check_not_input, check_output, output_lock
from dynmap_cli.io.timeline import TIMELINE_NAME, Timeline, timeline_file
from dynmap_cli.localtime import LocalClock
from dynmap_cli.mapping.checkpoint import Checkpoint, Resumed
from dynmap_cli.mapping.folder import ProcessResult, write_map_folder
from dynmap_cli.mapping.imports import grid_bounds, grid_problem, regrid, state_from_import
from dynmap_cli.mapping.result import (
    Analysis,
    Events,
    ImportInfo,
    MapInputs,
    MapSummary,
    RunResult,
    ScanCounts,
    TimeSpan,
    Timing,
    Topics,
    concat_events,
)
from dynmap_cli.records import Grid, Record
from dynmap_cli.replay import OUTSIDE_WINDOW, PosedScan, Replay

NS = 1_000_000_000
DEFAULT_RESOLUTION = 0.05
#: the skip reason of a scan read and posed whose beams are all NaN, -Inf or below range_min (REP 117)
NO_VALID_BEAM = "no valid beam (all NaN, -Inf or below range_min)"


def max_range(cfg: ProcessConfig) -> float | None:
    """The range up to which hits are used: the smaller of --max-range and --max-urange, if any."""
    given = [v for v in (cfg.max_range, cfg.max_urange) if v is not None]
    return min(given) if given else None


def make_estimator(cfg: ProcessConfig) -> ThesisEstimator | MarkovEstimator:
    """The estimator ``cfg`` names, with its parameters."""
    if cfg.estimator == "thesis":
        return ThesisEstimator(cfg.thesis)
    return MarkovEstimator(markov_params(cfg), slot_clock(cfg))


def cell_bytes(cfg: ProcessConfig) -> int:
    """Bytes a cell of the live state takes: the estimator's layers and the time profile's per-slot statistics."""
    return BYTES_PER_CELL[cfg.estimator] + n_slots(cfg.time_profile) * BYTES_PER_SLOT


def slot_clock(cfg: ProcessConfig) -> LocalClock | None:
    """The slot clock of ``cfg``'s time profile (None without one)."""
    return None if cfg.time_profile == "none" else LocalClock(cfg.time_profile, cfg.timezone)


def markov_params(cfg: ProcessConfig) -> MarkovParams:
    """The Markov estimator's parameters of ``cfg`` (``max_gap`` from seconds to nanoseconds)."""
    return MarkovParams(max_gap_ns=round(cfg.max_gap * 1e9), min_events=cfg.min_events, area_size=cfg.markov_area_size)


@dataclass
class _Opened:
    """An opened log: its topics, the scan count, the first stamp and the replay's items."""

    bag: Bag
    sel: Selection
    total: int | None
    log_start: int
    replay: Replay
    items: Iterable[PosedScan | tuple[int, Grid]]
    #: set when reading stopped at --end (the records after it were not read)
    stopped: list[bool] = field(default_factory=lambda: [False])


@dataclass
class _Read:
    """What the replay stage hands on."""

    replay: Replay
    paths: list[str]
    format: str
    storage: str
    topics: Topics
    scan_total: int | None
    salvage: list[dict[str, object]] | None
    log_start: int
    end_ns: int | None
    grid_skips: Counter[str]


def live_events(estimator: ThesisEstimator | MarkovEstimator, loaded: LoadedMap | None) -> Events:
    """The change events of a run: those of the imported map (if it has any), then the run's own."""
    live = estimator.event_log.arrays()
    if loaded is not None and loaded.events is not None:
        live = concat_events(loaded.events, live)
    return live


class MappingRun:
    """One run of ``dynmap process`` over ``inputs`` with ``cfg`` (see the module docstring).

    ``checkpoint_every`` (s of log time): write the live state to ``checkpoint`` that often;
    ``resume``: continue from that checkpoint (the same final map as an uninterrupted run).
    """

    def __init__(
        self,
        inputs: Sequence[str | Path],
        cfg: ProcessConfig,
        *,
        checkpoint: Checkpoint,
        import_map: str | Path | None = None,
        progress: Callable[[int, int | None], None] | None = None,
        salvage: bool = False,
        checkpoint_every: float | None = None,
        resume: bool = False,
        timeline: Timeline | None = None,
        poses: str | None = None,
        refine_poses: bool = False,
    ) -> None:
        self.inputs = list(inputs)
        self.cfg = cfg
        self.checkpoint = checkpoint
        self.import_map = import_map
        self.progress = progress
        self.salvage = salvage
        self.every_ns = round(checkpoint_every * NS) if checkpoint_every else None
        self.resume = resume
        self.timeline = timeline
        self.trajectory = refine.trajectory(poses)
        self.refine_poses = refine_poses
        self.pose_refiner: PoseRefiner | None = None

    def run(self) -> RunResult:
        """All stages in order.

        Raises:
            DynmapError: bad input, a missing topic, an import that does not fit, no usable scan.
        """
        started = time.perf_counter()
        state, loaded, resumed = self.start()
        estimator, mapper = self.estimator(state, resumed)
        self.reference_pass()
        read = self.replay(mapper, estimator, resumed)
        result, analysis = self.finish(mapper, read, live_events(estimator, loaded))
        return self.result(estimator, mapper, result, analysis, read, loaded, resumed, time.perf_counter() - started)

    # -- stages -------------------------------------------------------------------------------
    def start(self) -> tuple[MapState | None, LoadedMap | None, Resumed | None]:
        """The state to begin from: None (empty), an imported map's, or the checkpoint's."""
        cfg = self.cfg
        if self.resume:
            if self.import_map is not None:
                raise DynmapError("--resume continues a run from its checkpoint; it cannot be combined with --import")
            resumed = self.checkpoint.load(self.inputs, cfg)
            return resumed.state, None, resumed
        if self.import_map is None:
            return None, None, None
        loaded = load_map(self.import_map, max_cells=cfg.max_cells)
        state = state_from_import(loaded, cfg.resolution, resample=cfg.resample)
        if (state.time_profile, state.timezone) != (cfg.time_profile, cfg.timezone) and (
            state.time_profile != "none" or cfg.time_profile != "none"
        ):
            theirs = (
                "no time profile"
                if state.time_profile == "none"
                else f"--time-profile {state.time_profile} --timezone {state.timezone}"
            )
            raise MapFileError(
                f"{self.import_map}: made with {theirs}; its statistics continue only with the same "
                f"--time-profile and --timezone (this run: {cfg.time_profile}, {cfg.timezone})"
            )
        try:
            state.geometry.check(cfg.max_cells, (memory_budget_mb(cfg.max_memory), cell_bytes(cfg)))
        except DynmapError as err:
            raise MapFileError(f"{self.import_map}: {err}") from err
        return state, loaded, None

    def estimator(
        self, state: MapState | None, resumed: Resumed | None
    ) -> tuple[ThesisEstimator | MarkovEstimator, Mapper]:
        """The estimator and the mapper feeding it (restored from ``resumed``)."""
        cfg = self.cfg
        res = state.geometry.resolution if state is not None else (cfg.resolution or DEFAULT_RESOLUTION)
        params = MapperParams(
            resolution=res,
            max_urange=max_range(cfg),
            no_return_range=cfg.no_return_range,
            map_update_interval_ns=round(cfg.map_update_interval * NS),
            time_period_ms=cfg.thesis.time_period,
            extent=cfg.extent if state is None else None,
            max_cells=cfg.max_cells,
            own_slam_map=cfg.map_topic is None,
            memory=(memory_budget_mb(cfg.max_memory), cell_bytes(cfg)),
            source=", ".join(str(p) for p in self.inputs),
        )
        estimator = make_estimator(cfg)
        mapper = Mapper(params, estimator, state)
        self.pose_refiner = refine.refiner(self.refine_poses, res)
        if resumed is not None:
            mapper.restore(resumed.beams, resumed.external_maps, resumed.events, resumed.counts)
        return estimator, mapper

    @contextmanager
    def _opened(self) -> Iterator[_Opened]:
        """The log opened, its first record read and the replay that poses its scans."""
        cfg = self.cfg
        tol_ns = round(cfg.tf_tolerance * NS)
        with open_bag(
            self.inputs,
            scan_topic=cfg.scan_topic,
            odom_topic=cfg.odom_topic,
            map_topic=cfg.map_topic,
            salvage=self.salvage,
        ) as bag:
            sel = bag.selection()
            if sel.problems:
                raise TopicError(sel.problems[0])
            topics_info = {ti.name: ti for ti in bag.topics}
            records = bag.records()
            first = next(records, None)
            if first is None:
                raise DynmapError(f"{bag.display}: the log has no messages on the topics used")
            log_start = first.header_stamp if cfg.clock == "header" else first.stamp
            replay = Replay(
                fixed_frame=cfg.fixed_frame,
                tf_tolerance_ns=tol_ns,
                laser_offset=cfg.laser_offset,
                clock=cfg.clock,
                start_ns=None if cfg.start is None else log_start + round(cfg.start * NS),
                end_ns=None if cfg.end is None else log_start + round(cfg.end * NS),
                initial_pose=cfg.initial_pose,
                trajectory=self.trajectory,
            )
            stop_after = None if replay.end_ns is None else replay.end_ns + tol_ns
            total = topics_info[sel.scan].count if sel.scan else None
            stopped = [False]
            yield _Opened(
                bag,
                sel,
                total,
                log_start,
                replay,
                replay.feed(_until(first, records, stop_after, cfg.clock, stopped)),
                stopped,
            )

    def reference_pass(self) -> None:
        """With ``--refine-poses`` on poses that do not drift: the matcher's map of the whole log first.

        Every scan's hits at its input pose (refine.py, :func:`~dynmap_cli.refine.reference`); poses from
        odometry alone drift, and their scans are matched against the map so far instead.
        """
        if self.pose_refiner is None:
            return
        with self._opened() as o:
            for item in o.items:
                check_signal()
                if isinstance(item, PosedScan) and not refine.reference(self.pose_refiner, item, o.replay):
                    return
        self.pose_refiner.freeze()

    def replay(self, mapper: Mapper, estimator: Estimator, resumed: Resumed | None) -> _Read:
        """The log through the replay into the mapper."""
        cfg = self.cfg
        skip_to = resumed.stamp_ns if resumed is not None else None
        next_ckpt: int | None = None
        grid_skips: Counter[str] = Counter()
        with self._opened() as o:
            bag, sel, total, log_start, replay = o.bag, o.sel, o.total, o.log_start, o.replay
            if skip_to is not None and mapper.skipped_scans:  # those before the checkpoint, as the loop counts them
                replay.stats.scans_used -= mapper.skipped_scans
                replay.stats.skipped[NO_VALID_BEAM] += mapper.skipped_scans
            for item in o.items:
                check_signal()  # a stop signal whose exception a library's cleanup swallowed
                if self.progress is not None:
                    self.progress(replay.stats.records.get("Scan", 0), total)
                if isinstance(item, PosedScan):
                    if skip_to is not None and item.stamp <= skip_to:
                        continue  # mapped before the checkpoint; the replay still saw it (TF, odometry)
                    item = refine.refined(self.pose_refiner, item, replay)  # noqa: PLW2901 (the scan, its refined pose)
                    s = item.scan
                    before = mapper.skipped_scans
                    mapper.add_scan(
                        item.stamp, (item.pose[0], item.pose[1]), item.beam_angles(), s.ranges, s.range_min, s.range_max
                    )
                    if mapper.skipped_scans > before:  # read and posed, but not a beam of evidence (REP 117): not used
                        replay.stats.scans_used -= 1
                        replay.stats.skipped[NO_VALID_BEAM] += 1
                    if self.timeline is not None:
                        self.timeline.scan(item.stamp, item.pose, mapper.state, replay.fixed_frame)
                    if self.every_ns is not None:
                        if next_ckpt is None:
                            next_ckpt = item.stamp + self.every_ns
                        elif item.stamp >= next_ckpt:
                            self.checkpoint.save(self.inputs, cfg, mapper, estimator.event_log, item.stamp)
                            next_ckpt = item.stamp + self.every_ns
                else:
                    stamp, grid = item
                    if skip_to is not None and stamp <= skip_to:
                        continue
                    problem = grid_problem(grid)
                    if problem is not None:
                        grid_skips[problem] += 1
                        continue
                    geo = mapper.ensure_bounds(grid_bounds(grid))
                    mapper.add_slam_map(stamp, regrid(grid, geo))
            _check_used(bag, replay, mapper)
            stats = replay.stats
            raised = getattr(bag.backend, "stamps_raised", 0) if bag.format == "carmen" else 0
            if raised:  # the reader keeps the lines in file order: a stamp that goes back takes the one before
                stats.notes[STAMPS_RAISED_NOTE] = raised
            if o.stopped[0] and total is not None:  # the scans after --end, not read: outside the window too
                unread = total - stats.records.get("Scan", 0)
                if unread > 0:
                    stats.skipped[OUTSIDE_WINDOW] += unread
            end_ns = stats.last_ns if replay.end_ns is None else min(stats.last_ns or 0, replay.end_ns)
            return _Read(
                replay=replay,
                paths=[str(p) for p in bag.paths],
                format=bag.format,
                storage=bag.storage,
                topics=Topics(sel.scan, sel.odom, tuple(sel.tf), sel.map),
                scan_total=total,
                salvage=bag.salvage,
                log_start=log_start,
                end_ns=end_ns,
                grid_skips=grid_skips,
            )

    def finish(self, mapper: Mapper, read: _Read, events: Events | None = None) -> tuple[MapState, Analysis]:
        """The map as of the end of the processed time, its areas (and the timeline's last frame).

        ``events``: the run's change events (those of an imported map first), which the areas read.
        """
        cfg = self.cfg
        result = mapper.result(read.end_ns, share=True)
        mapper.release()  # no scan follows: the outputs get the per-scan work arrays' memory
        analysis = Analysis.of(
            result.layers,
            result.geometry,
            cfg.estimator,
            cfg.thesis.dynamic_remove_time,
            time_profile=result.time_profile,
            event_log=events,
        )
        if self.timeline is not None:
            traffic = None
            if cfg.estimator == "markov":  # the grid layers of map.stats.npz: traffic and moved objects
                res = result.geometry.resolution
                traffic = {**traffic_layers(result.layers, res), **moved_layers(result.layers, res)}
            self.timeline.finish(result, read.end_ns or 0, (list(analysis.areas), analysis.labels), traffic)
        return result, analysis

    def result(
        self,
        estimator: ThesisEstimator | MarkovEstimator,
        mapper: Mapper,
        result: MapState,
        analysis: Analysis,
        read: _Read,
        loaded: LoadedMap | None,
        resumed: Resumed | None,
        wall: float,
    ) -> RunResult:
        """The typed result of the run."""
        cfg = self.cfg
        replay, st = read.replay, read.replay.stats
        end_ns = read.end_ns
        first = st.first_ns if replay.start_ns is None else max(st.first_ns or 0, replay.start_ns)
        duration = ((end_ns or 0) - (first or 0)) / NS if first is not None and end_ns is not None else 0.0
        live = estimator.event_log.arrays()
        shown = estimator.event_log.arrays(mapper.final_events)
        if loaded is not None and loaded.events is not None:
            live = concat_events(loaded.events, live)
            shown = concat_events(loaded.events, shown)
        assert mapper.state is not None
        layers = result.layers
        pose_keys = refine.pose_report(replay, self.pose_refiner)  # before the notes: it may add one
        notes = dict(st.notes)
        if mapper.clock_jumps:
            notes["clock jumps (gaps over 10 min between scans)"] = mapper.clock_jumps
        if isinstance(estimator, MarkovEstimator):
            notes.update(estimator.kept_notes())
        beyond = getattr(estimator, "hits_beyond_reach", 0)
        if beyond and 2 * beyond > getattr(estimator, "hits", 0):
            # most hits lie where neighbouring beams are more than FREE_SPACING_CELLS apart: no cell is observed there
            notes[
                "hits beyond the free reach, most of them (neighbouring beams more than "
                f"{FREE_SPACING_CELLS:g} cells apart there: the Markov estimator observes no cell that far out; "
                "a coarser --resolution reaches farther)"
            ] = beyond
        slow = getattr(estimator, "long_intervals", 0)
        if slow and 2 * slow > getattr(estimator, "intervals", 0):
            # most scans farther apart than --max-gap: the filter confirms few states, the map learns little
            notes[
                f"scan intervals longer than --max-gap {cfg.max_gap:g} s, most of them (the Markov filter "
                "starts afresh after each, so few cells reach a state and little is learnt: a log that "
                "scans this slowly needs a --max-gap above most of its scan intervals; dynmap info shows the rate)"
            ] = slow
        return RunResult(
            command="process",
            inputs=tuple(read.paths),
            estimator=cfg.estimator,
            config=cfg,
            geometry=result.geometry,
            layers=layers,
            state=result,
            live=mapper.state,
            live_events=live,
            shown_events=shown,
            summary=MapSummary.of(
                result.geometry,
                layers["data"],
                dynamic_cells(layers, cfg.estimator, cfg.thesis.dynamic_remove_time),
                int(layers["events"].sum()),
                shown_occupancy(layers, layers["data"]),
            ),
            analysis=analysis,
            format=read.format,
            storage=read.storage,
            topics=read.topics,
            fixed_frame=replay.fixed_frame,
            pose_source=replay.source,
            messages=dict(st.records),
            scans=ScanCounts(read.scan_total, st.scans_used, dict(st.skipped)),
            beams=mapper.beam_stats,
            maps=MapInputs(mapper.external_maps, dict(read.grid_skips), result.merges),
            tf_problems=dict(replay.tf.conflicts),
            notes=notes,
            time=TimeSpan(
                None if read.log_start is None else read.log_start / NS,
                None if first is None else first / NS,
                None if end_ns is None else end_ns / NS,
                duration,
            ),
            imported=None
            if loaded is None
            else ImportInfo(str(loaded.path), loaded.encoding, loaded.state is not None),
            timing=Timing.of(wall, st.scans_used, duration, 2 if mapper.side_scans else 1),
            salvage=read.salvage,
            input_files=input_fingerprints(self.inputs),
            resumed_from_s=None if resumed is None else resumed.stamp_ns / NS,
            timeline=None if self.timeline is None else self.timeline.summary(),
            poses=pose_keys or None,
        )


def _until(
    first: Record, records: Iterator[Record], stop_after: int | None, clock: str, stopped: list[bool]
) -> Iterator[Record]:
    """``first``, then ``records`` up to ``stop_after`` (everything that can still matter for scans before --end).

    ``stopped[0]`` is set when a record past ``stop_after`` ended the reading.
    """
    yield first
    for rec in records:
        if stop_after is not None and (rec.header_stamp if clock == "header" else rec.stamp) > stop_after:
            stopped[0] = True
            break
        yield rec


def _check_used(bag: Bag, replay: Replay, mapper: Mapper) -> None:
    """Refuse a run in which no scan could be mapped, naming why.

    Raises:
        DynmapError: no scan used.
    """
    if mapper.state is None or mapper.state.scans == 0:
        stats = replay.stats
        reasons = "; ".join(f"{n} {why}" for why, n in stats.skipped.most_common()) or "no scans in the log"
        if mapper.skipped_scans:
            reasons = f"{mapper.skipped_scans} scans with no valid beam (all NaN, -Inf or below range_min)"
        raise DynmapError(f"{bag.display}: no scan could be used ({reasons})")


def process_to_folder(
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
    figures: bool = True,
) -> ProcessResult:
    """Process one log (or several ROS 1 bags read as one) into ``out``, holding the output's lock.

    The output (and its checkpoint) may not be, hold or lie inside an input. ``timeline``
    (s of log time) adds ``timeline.mcap``; ``checkpoint_every`` / ``resume``: see
    :class:`~dynmap_cli.mapping.run.MappingRun`. The checkpoint is removed when the run completes.
    ``figures``: False writes the reports without their figures (``dynmap batch --no-figures``).

    Raises:
        DynmapError: bad input, a missing topic, an import that does not fit, an output over an
            input, one another run is writing, or one that cannot be written.
    """
    out = Path(out)
    refine.check_options(refine_poses, checkpoint=checkpoint_every is not None, resume=resume)
    sources = [*inputs, *([import_map] if import_map is not None else []), *([poses] if poses else [])]
    check_output(out, overwrite=overwrite, inputs=sources)
    ckpt = Checkpoint(out)
    check_not_input(ckpt.folder, sources)
    if checkpoint_every is not None:
        check_output(ckpt.folder, overwrite=True, inputs=sources)
    with (
        output_lock(out),
        timeline_file(out, timeline) as tl,
    ):
        check_output(out, overwrite=overwrite)
        run = MappingRun(
            inputs,
            cfg,
            checkpoint=ckpt,
            import_map=import_map,
            progress=progress,
            salvage=salvage,
            checkpoint_every=checkpoint_every,
            resume=resume,
            timeline=tl,
            poses=poses,
            refine_poses=refine_poses,
        ).run()
        moved = {TIMELINE_NAME: tl.path} if tl is not None else None
        result = write_map_folder(out, run, overwrite=overwrite, moved=moved, figures=figures)
        ckpt.remove()
        return result


__all__ = ["DEFAULT_RESOLUTION", "STAMPS_RAISED_NOTE", "MappingRun", "make_estimator", "max_range", "process_to_folder"]
