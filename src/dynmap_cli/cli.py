"""The ``dynmap`` command line: parse, call one library function, print.

Exit codes: 0 success, 1 differences found (``diff``), 2 every error.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import click

from dynmap_cli import __version__
from dynmap_cli.errors import PENDING_SIGNAL, DynmapError, Terminated

#: the names of core.timeofday.PROFILES (not imported here: the command line starts without numpy)
TIME_PROFILES = ("none", "day-parts", "hours", "weekday-hours")

EXIT_ERROR = 2
F = TypeVar("F", bound=Callable[..., Any])

log = logging.getLogger("dynmap")


GLOBAL_FLAGS = re.compile(r"^(-q|--quiet|--debug|-v+|--verbose)$")


class DynmapGroup(click.Group):
    """Turns every :class:`DynmapError` into ``Error: <one line>`` and exit code 2."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        """Accept ``-v``, ``-q`` and ``--debug`` after the subcommand too, as users type them."""
        end = args.index("--") if "--" in args else len(args)
        moved = [a for a in args[:end] if GLOBAL_FLAGS.match(a)]
        rest = [a for a in args[:end] if not GLOBAL_FLAGS.match(a)]
        return super().parse_args(ctx, [*moved, *rest, *args[end:]])

    def invoke(self, ctx: click.Context) -> Any:
        """Run the command; report library errors on one line; SIGINT and SIGTERM end it cleanly."""
        previous = previous_int = None
        if threading.current_thread() is threading.main_thread():
            PENDING_SIGNAL.clear()
            previous = signal.signal(signal.SIGTERM, _terminate)
            previous_int = signal.signal(signal.SIGINT, _interrupt)
        try:
            return super().invoke(ctx)
        except DynmapError as err:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            message = " ".join(str(err).split())
            click.echo(f"Error: {message}", err=True)
            ctx.exit(EXIT_ERROR)
        except (click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except KeyboardInterrupt:
            click.echo("Error: interrupted; no partial output is left", err=True)
            ctx.exit(130)
        except Terminated:
            click.echo("Error: terminated by SIGTERM; no partial output is left", err=True)
            ctx.exit(143)
        except Exception as err:
            signalled = _signal_in(err)
            if signalled is not None:  # a signal inside a numba kernel comes out as a SystemError
                click.echo(f"Error: {signalled}; no partial output is left", err=True)
                ctx.exit(143 if "SIGTERM" in signalled else 130)
            if ctx.obj and ctx.obj.get("debug"):
                raise
            message = " ".join(f"{type(err).__name__}: {err}".split())
            click.echo(f"Error: internal error ({message}); run with --debug for the traceback", err=True)
            ctx.exit(EXIT_ERROR)
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
                signal.signal(signal.SIGINT, previous_int)


def moved_note(moved: Sequence[object]) -> str:
    """``", 1 moved object"`` for a summary line (empty when the map has none)."""
    n = len(moved)
    return f", {n} moved object{'s' if n != 1 else ''}" if n else ""


def _no_statistics(map_yaml: str) -> None:
    """Say that a map without its statistics gives only what its image and YAML hold.

    Through the log, as every warning of dynmap, so that it reads ``WARNING: ...`` like
    those of ``export`` and ``process``, and ``--quiet`` hides it.
    """
    log.warning(
        "%s: no statistics file (map.stats.npz) beside it: areas from the image and YAML "
        "only (no rates, intervals or changes; estimator as the YAML says)",
        map_yaml,
    )


def _terminate(signum: int, frame: object) -> None:
    PENDING_SIGNAL.append("SIGTERM")
    raise Terminated


def _interrupt(signum: int, frame: object) -> None:
    PENDING_SIGNAL.append("SIGINT")
    raise KeyboardInterrupt


def _signal_in(err: BaseException) -> str | None:
    """The signal (SIGTERM or SIGINT) that caused ``err``, if any: numba wraps it in a SystemError."""
    seen: set[int] = set()
    cur: BaseException | None = err
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        if isinstance(cur, Terminated):
            return "terminated by SIGTERM"
        if isinstance(cur, KeyboardInterrupt):
            return "interrupted"
        cur = cur.__cause__ or cur.__context__
    return None


def topic_options(func: F) -> F:
    """``--scan-topic``, ``--odom-topic``, ``--map-topic``: shared by every command reading logs."""
    func = click.option("--map-topic", metavar="TOPIC", help="OccupancyGrid topic to use as the occupancy input.")(func)
    func = click.option("--odom-topic", metavar="TOPIC", help="Odometry topic (when several fit).")(func)
    return click.option("--scan-topic", metavar="TOPIC", help="LaserScan topic (when several fit).")(func)


@click.group(cls=DynmapGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="dynmap")
@click.option("-v", "--verbose", count=True, help="More log output on stderr (repeat for more).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors on stderr; no progress.")
@click.option("--debug", is_flag=True, help="Show the traceback of an error.")
@click.pass_context
def main(ctx: click.Context, verbose: int, quiet: bool, debug: bool) -> None:
    """Dynamic probabilistic maps from recorded robot logs.

    Reads ROS 1 bags, ROS 2 bags (sqlite3 or mcap), MCAP files and CARMEN logs.
    """
    from dynmap_cli.bounds import return_freed_arrays  # here: importing cli (and --help) does not import numpy

    return_freed_arrays()
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s: %(message)s", stream=sys.stderr)
    # library warnings (Pillow, numpy, matplotlib) go to the log, shown with -vv only, not raw onto stderr
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.DEBUG if verbose >= 2 else logging.CRITICAL)
    ctx.obj = {"debug": debug, "quiet": quiet, "verbose": verbose}


@main.command()
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout, nothing else.")
@click.option("--fixed-frame", metavar="FRAME", help="Fixed frame (default: map if present, else odom).")
@click.option("--salvage", is_flag=True, help="Read a damaged log as far as it goes, and say what was lost.")
@topic_options
def info(
    paths: tuple[str, ...],
    as_json: bool,
    fixed_frame: str | None,
    salvage: bool,
    scan_topic: str | None,
    odom_topic: str | None,
    map_topic: str | None,
) -> None:
    """What is in a log and what dynmap would use.

    PATHS is one log (file or ROS 2 bag folder) or several ROS 1 .bag files read as one.
    """
    from dynmap_cli.commands.info import format_info, log_info

    result = log_info(
        list(paths),
        scan_topic=scan_topic,
        odom_topic=odom_topic,
        map_topic=map_topic,
        fixed_frame=fixed_frame,
        salvage=salvage,
    )
    if as_json:
        click.echo(json.dumps(result.as_dict(), indent=2))
    else:
        click.echo(format_info(result))


def _floats(n: int) -> Callable[[click.Context, click.Parameter, str | None], tuple[float, ...] | None]:
    """A callback parsing ``a,b,c`` into ``n`` finite floats."""

    def parse(ctx: click.Context, param: click.Parameter, value: str | None) -> tuple[float, ...] | None:
        if value is None:
            return None
        try:
            out = tuple(float(v) for v in value.split(","))
        except ValueError:
            raise click.BadParameter(f"expected {n} numbers separated by commas, got {value!r}") from None
        if len(out) != n or not all(math.isfinite(v) for v in out):
            raise click.BadParameter(f"expected {n} finite numbers separated by commas, got {value!r}")
        return out

    return parse


def _duration(ctx: click.Context, param: click.Parameter, value: str | None) -> float | None:
    """``30``, ``500ms``, ``30s``, ``5m``, ``1.5min``, ``1h`` as seconds (:mod:`dynmap_cli.durations`)."""
    if value is None:
        return None
    from dynmap_cli.durations import parse_duration

    try:
        return parse_duration(value)
    except ValueError as err:
        raise click.BadParameter(str(err)) from None


def _timeline_duration(ctx: click.Context, param: click.Parameter, value: str | None) -> float | None:
    """A ``--timeline`` interval: a duration of at least :data:`~dynmap_cli.io.timeline.MIN_EVERY_S`."""
    if value is None:
        return None
    from dynmap_cli.durations import parse_duration
    from dynmap_cli.io.timeline import MIN_EVERY_S

    try:
        seconds = parse_duration(value)
    except ValueError as err:
        raise click.BadParameter(str(err)) from None
    if seconds < MIN_EVERY_S:
        raise click.BadParameter(f"at least {MIN_EVERY_S:g} s (each frame holds the whole grid), got {value!r}")
    return seconds


def process_options(func: F) -> F:
    """The mapping options shared by ``process`` and ``batch``."""
    for option in reversed(_PROCESS_OPTIONS):
        func = option(func)
    return func


_PROCESS_OPTIONS: list[Callable[[F], F]] = [
    click.option(
        "--config", "config_file", type=click.Path(exists=True, dir_okay=False), help="YAML file of parameters."
    ),
    click.option(
        "--estimator", type=click.Choice(["markov", "thesis"]), default=None, help="Change estimator (default markov)."
    ),
    click.option(
        "--max-gap",
        type=click.FloatRange(min=0.001),
        default=None,
        help="Markov: longest gap (s) between observations that counts as observed time (default 1).",
    ),
    click.option(
        "--min-events",
        type=click.IntRange(min=1),
        default=None,
        help="Markov: changes a cell needs to be dynamic (default 2).",
    ),
    click.option(
        "--time-profile",
        type=click.Choice(list(TIME_PROFILES)),
        default=None,
        help="Markov: also keep the statistics per slot of local time: day-parts (4), hours (24), "
        "weekday-hours (48: Monday-Friday and weekend hours); default none (docs/markov.md).",
    ),
    click.option(
        "--timezone",
        metavar="TZ",
        default=None,
        help="IANA time zone of the time profile's local time (default UTC; written in the map).",
    ),
    click.option(
        "--markov-area-size",
        type=click.IntRange(min=1),
        default=None,
        help="Markov: side of the area rule's square (cells, default 3).",
    ),
    click.option(
        "--events",
        type=click.Choice(["laser", "extrema"]),
        default=None,
        help="Change events from laser maps or slam-map extrema.",
    ),
    click.option(
        "--resolution",
        type=click.FloatRange(min=0.001, max=10.0),
        default=None,
        help="Cell size in m (default 0.05, or the imported map's).",
    ),
    click.option(
        "--max-urange",
        type=click.FloatRange(min=0.01, min_open=False),
        default=None,
        help="Use beams up to this range (m); the same as --max-range.",
    ),
    click.option(
        "--max-range",
        type=click.FloatRange(min=0.01),
        default=None,
        help="Hits are used up to this range (m; default the scan's range_max); farther readings only clear space.",
    ),
    click.option(
        "--no-return-range",
        type=click.FloatRange(min=0.0),
        default=None,
        help="Free space along a beam with no return (+Inf, >= range_max, CARMEN caps) up to this length "
        "(m, default 10; 0: none). Larger clears open space farther out and makes the grid larger.",
    ),
    click.option(
        "--map-update-interval",
        type=click.FloatRange(min=0.01),
        default=None,
        help="Seconds between own slam maps (default 2).",
    ),
    click.option(
        "--fixed-frame", metavar="FRAME", default=None, help="Fixed frame (default map if present, else odom)."
    ),
    click.option(
        "--tf-tolerance",
        type=click.FloatRange(min=0.0),
        default=None,
        help="Seconds a transform may be away from a scan (default 0.1).",
    ),
    click.option(
        "--laser-offset",
        callback=_floats(3),
        metavar="X,Y,YAW",
        help="Laser pose on the robot when poses come from odometry.",
    ),
    click.option(
        "--clock", type=click.Choice(["log", "header"]), default=None, help="Log time (default) or header stamps."
    ),
    click.option(
        "--extent", callback=_floats(4), metavar="X0,Y0,X1,Y1", help="Fix the map extent (m) instead of growing it."
    ),
    click.option(
        "--max-cells",
        type=click.IntRange(min=1),
        default=None,
        help="Refuse grids larger than this (default 50 000 000).",
    ),
    click.option(
        "--max-memory",
        type=click.IntRange(min=1),
        default=None,
        metavar="MB",
        help="Refuse grids whose cells would cost more than this at peak (MB, default 8192; about 340 bytes per cell).",
    ),
    click.option("--start", type=float, default=None, help="Seconds after the log start to begin mapping."),
    click.option("--end", type=float, default=None, help="Seconds after the log start to stop mapping."),
    click.option("--trend", is_flag=True, default=None, help="Write dynamic_trend into map.yaml."),
    click.option("--time", "with_time", is_flag=True, default=None, help="Write dynamic_time into map.yaml."),
    click.option("--area-size", type=click.IntRange(min=1), default=None, help="Thesis area_size (cells, default 10)."),
    click.option(
        "--map-weight", type=click.FloatRange(0.0, 1.0), default=None, help="Thesis map_weight (default 0.8)."
    ),
    click.option(
        "--dilate-size", type=click.IntRange(min=1), default=None, help="Thesis dilate_size (cells, default 7)."
    ),
    click.option(
        "--dynamic-weight", type=click.FloatRange(0.0, 1.0), default=None, help="Thesis dynamic_weight (default 0.8)."
    ),
    click.option(
        "--dynamic-time-max", type=click.IntRange(min=1), default=None, help="Colour reference (ms, default 600000)."
    ),
    click.option(
        "--dynamic-remove-time",
        type=click.IntRange(min=1),
        default=None,
        help="Not dynamic above (ms, default 86400000).",
    ),
    click.option(
        "--time-period", type=click.IntRange(min=1), default=None, help="Thesis clock period (ms, default 5000)."
    ),
    click.option("--hysteresis", type=click.IntRange(min=0), default=None, help="Thesis trend hysteresis (default 0)."),
]


@main.command()
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output folder.")
@process_options
@click.option(
    "--import", "import_map", type=click.Path(exists=True, dir_okay=False), help="Start from this map (YAML)."
)
@click.option(
    "--initial-pose", callback=_floats(3), metavar="X,Y,YAW", help="Pose of this log's fixed frame in the imported map."
)
@click.option("--resample", is_flag=True, default=None, help="Resample an imported map of another resolution.")
@click.option("--salvage", is_flag=True, help="Read a damaged log as far as it goes; the report says what was lost.")
@click.option(
    "--checkpoint-every",
    callback=_duration,
    metavar="DURATION",
    help="Save the state to OUTPUT.checkpoint/ every DURATION of log time (30s, 5m, 1h).",
)
@click.option("--resume", is_flag=True, help="Continue an interrupted run from OUTPUT.checkpoint/.")
@click.option(
    "--timeline",
    callback=_timeline_duration,
    metavar="DURATION",
    help="Also write OUTPUT/timeline.mcap: the map every DURATION of log time (10s, 1.5min; at least 100ms) "
    "and the scan poses.",
)
@click.option(
    "--poses",
    type=click.Path(dir_okay=False, path_type=str),
    default=None,
    metavar="FILE",
    help="Scan poses from this trajectory (TUM: timestamp tx ty tz qx qy qz qw), interpolated at the scans.",
)
@click.option(
    "--refine-poses",
    is_flag=True,
    help="Correct small pose errors (a few cm and degrees) by matching each scan to a map of the log's scans "
    "(all of them when the poses do not drift; the scans before when they come from odometry alone).",
)
@click.option("--overwrite", is_flag=True, help="Replace a non-empty output folder.")
@topic_options
def process(
    paths: tuple[str, ...],
    output: str,
    config_file: str | None,
    import_map: str | None,
    salvage: bool,
    checkpoint_every: float | None,
    resume: bool,
    timeline: float | None,
    poses: str | None,
    refine_poses: bool,
    overwrite: bool,
    **opts: Any,
) -> None:
    """Build a dynamic map from a log (or several ROS 1 bags read as one) into OUTPUT.

    Writes map.yaml, map.ppm, map.png, map.stats.npz, report.json, report.md and config.yaml.
    """
    from dynmap_cli.commands.process import process as run
    from dynmap_cli.config import build_config
    from dynmap_cli.progress import Progress

    opts["time"] = opts.pop("with_time")
    cfg = build_config(config_file, **opts)
    quiet = bool((click.get_current_context().obj or {}).get("quiet"))
    bar = Progress("scans", enabled=False if quiet else None)
    try:
        result = run(
            list(paths),
            output,
            cfg,
            import_map=import_map,
            overwrite=overwrite,
            progress=bar,
            salvage=salvage,
            checkpoint_every=checkpoint_every,
            resume=resume,
            timeline=timeline,
            poses=poses,
            refine_poses=refine_poses,
        )
    finally:
        bar.close()
    r = result.run
    if not (click.get_current_context().obj or {}).get("quiet"):
        m = r.summary
        click.echo(
            f"{r.scans.used} scans used ({r.scans.skipped_total} skipped), "
            f"{m.geometry.width} x {m.geometry.height} cells, {m.dynamic_cells} dynamic"
            f"{moved_note(r.analysis.moved)}, {r.timing.realtime_factor}x real time",
            err=True,
        )
        from dynmap_cli.commands.info import salvage_lines

        for line in salvage_lines(r.salvage):
            click.echo(line, err=True)
        if r.timeline:
            tl = r.timeline
            click.echo(
                f"timeline: {tl['frames']} frames, {tl['poses']} poses, {tl['file_bytes']} bytes "
                f"(frames of {tl['last_frame_cells']} cells, {tl['last_frame_bytes_uncompressed']} bytes each "
                "before compression)",
                err=True,
            )
            if tl.get("warning"):
                click.echo(f"warning: timeline: {tl['warning']}", err=True)
    click.echo(str(result.out / "map.png"))


@main.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output folder (one per log).")
@click.option("--jobs", type=click.IntRange(min=1), default=None, help="Logs processed at once (default: the cores).")
@click.option("--scheduler", metavar="ADDRESS", default=None, help="Run on this Dask scheduler (tcp://host:8786).")
@click.option(
    "--scheduler-timeout",
    type=click.FloatRange(min=0.1, max=3600.0),
    default=10.0,
    show_default=True,
    help="Seconds to wait for the Dask scheduler to answer.",
)
@click.option("--merge", "merge_name", metavar="NAME", default=None, help="Also merge every result into OUTPUT/NAME.")
@process_options
@click.option("--salvage", is_flag=True, help="Read damaged logs as far as they go (reported per log).")
@click.option("--overwrite", is_flag=True, help="Process logs again even when their output is complete.")
@click.option(
    "--figures/--no-figures",
    default=True,
    show_default=True,
    help="Draw the report figures of each log and of the --merge map (--no-figures: later, with dynmap report).",
)
@topic_options
def batch(
    inputs: tuple[str, ...],
    output: str,
    jobs: int | None,
    scheduler: str | None,
    scheduler_timeout: float,
    merge_name: str | None,
    config_file: str | None,
    salvage: bool,
    overwrite: bool,
    figures: bool,
    **opts: Any,
) -> None:
    """Process many logs with the same options: OUTPUT/<name>/ for each, and OUTPUT/batch.json.

    INPUTS are logs, folders (searched recursively for .bag, .mcap, ROS 2 bag folders and CARMEN logs)
    or glob patterns. One failing log does not stop the others; exit 2 if any failed. Logs whose output
    is complete are skipped (an interrupted batch resumes) unless --overwrite.
    """
    if scheduler is None and (jobs or os.cpu_count() or 1) > 1:
        from dynmap_cli.mapping.workers import start_early

        start_early()  # its imports run beside those below
    from dynmap_cli.commands.batch import format_table, run_batch
    from dynmap_cli.config import build_config

    opts["time"] = opts.pop("with_time")
    cfg = build_config(config_file, **opts)
    quiet = bool((click.get_current_context().obj or {}).get("quiet"))

    def progress(entry: Any) -> None:
        if not quiet:
            click.echo(f"{entry.status:>7}  {entry.name}" + (f": {entry.error}" if entry.error else ""), err=True)

    result = run_batch(
        list(inputs),
        output,
        cfg,
        jobs=jobs,
        scheduler=scheduler,
        merge=merge_name,
        overwrite=overwrite,
        on_entry=progress,
        salvage=salvage,
        scheduler_timeout=scheduler_timeout,
        figures=figures,
    )
    if not quiet:
        for note in result.notes:
            click.echo(f"   note  {note}", err=True)
    click.echo(format_table(result))
    if result.failed or result.merge_error:
        click.get_current_context().exit(EXIT_ERROR)


@main.command()
@click.argument("map_yaml", type=click.Path(path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output folder.")
@click.option("--grey", is_flag=True, help="A grey map that map_server and nav2 load (default: the colour map).")
@click.option(
    "--grey-mode", type=click.Choice(["trinary", "raw", "scale", "thesis"]), default="trinary", show_default=True
)
@click.option("--trend", is_flag=True, help="Write dynamic_trend into map.yaml.")
@click.option("--time", "with_time", is_flag=True, help="Write dynamic_time into map.yaml.")
@click.option("--dynamic-time-max", type=click.IntRange(min=1), default=None, help="Colour reference in ms.")
@click.option("--nav2-filters", is_flag=True, help="Also nav2 speed and keepout masks and their parameters.")
@click.option("--mcap", "as_mcap", is_flag=True, help="One MCAP file OUTPUT for Foxglove: map, layers, areas.")
@click.option("--ros2-bag", "as_ros2_bag", is_flag=True, help="A ROS 2 bag folder OUTPUT (mcap storage), same topics.")
@click.option("--overwrite", is_flag=True, help="Replace a non-empty output folder.")
def export(
    map_yaml: str,
    output: str,
    grey: bool,
    grey_mode: str,
    trend: bool,
    with_time: bool,
    dynamic_time_max: int | None,
    nav2_filters: bool,
    as_mcap: bool,
    as_ros2_bag: bool,
    overwrite: bool,
) -> None:
    """Re-export MAP_YAML: grey for map_server / nav2, the colour map with other settings, MCAP or a ROS 2 bag."""
    from dynmap_cli.commands.export import export_map

    if as_mcap or as_ros2_bag:
        from dynmap_cli.commands.export_mcap import export_mcap, export_ros2_bag

        if as_mcap and as_ros2_bag:
            raise click.UsageError("--mcap and --ros2-bag write different outputs; give one of them")
        if grey or trend or with_time or dynamic_time_max is not None or nav2_filters:
            raise click.UsageError(
                "--grey, --trend, --time, --dynamic-time-max and --nav2-filters are for image exports"
            )
        write = export_mcap if as_mcap else export_ros2_bag
        for f in write(map_yaml, output, overwrite=overwrite):
            click.echo(str(f))
        return
    files = export_map(
        map_yaml,
        output,
        grey=grey,
        grey_mode=grey_mode,
        trend=trend,
        time=with_time,
        dynamic_time_max=dynamic_time_max,
        overwrite=overwrite,
        nav2_filters=nav2_filters,
    )
    for f in files:
        click.echo(str(f))


@main.command()
@click.argument("map_yaml", type=click.Path(path_type=str))
@click.option("-o", "--output", type=click.Path(path_type=str), default=None, help="Folder (default: the map's).")
def report(map_yaml: str, output: str | None) -> None:
    """Regenerate report.md, report.html, report.json and figures/ of MAP_YAML."""
    from dynmap_cli.commands.reports import regenerate_report

    if not (Path(map_yaml).parent / "map.stats.npz").is_file():
        _no_statistics(map_yaml)
    for f in regenerate_report(map_yaml, output):
        click.echo(str(f))


@main.command()
@click.argument("map_yaml", type=click.Path(path_type=str))
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list on stdout, nothing else.")
@click.option(
    "--max-cells",
    type=click.IntRange(min=1),
    default=50_000_000,
    help="Refuse maps larger than this (default 50 000 000).",
)
def areas(map_yaml: str, as_json: bool, max_cells: int) -> None:
    """The dynamic areas of MAP_YAML: id, size, centroid, bounding box, time until change, class.

    Moved objects (cells that changed once and held the new state) follow, with their direction and
    when they changed; in the JSON list every entry has a "layer": "rate" for the dynamic areas, "moved" for the
    moved objects (which also have a "direction").
    """
    from dynmap_cli.commands.reports import map_areas
    from dynmap_cli.io.report import areas_table, moved_table, read_report

    m, found, moved = map_areas(map_yaml, max_cells=max_cells)
    if m.state is None:
        _no_statistics(map_yaml)
    rows = [a.as_dict() for a in found]
    moved_rows = [a.as_dict() for a in moved]
    if as_json:  # "layer" tells the two apart: a rate area can be of class "moved object" too (one change per cell)
        listed = [{**a, "layer": "rate"} for a in rows] + [{**a, "layer": "moved"} for a in moved_rows]
        click.echo(json.dumps(listed, indent=2))
        return
    click.echo("\n".join(areas_table(rows)) if rows else "no dynamic area")
    if moved_rows:
        click.echo(f"\nmoved objects ({len(moved_rows)}):")
        rep = read_report(Path(map_yaml).parent)
        start = None if rep is None else (rep.get("time") or {}).get("log_start")
        click.echo("\n".join(moved_table(moved_rows, start)))


@main.command()
@click.argument("map_yaml", type=click.Path(path_type=str))
@click.option(
    "--at", "at", required=True, metavar="TIME", help="ISO 8601 time: 2027-01-11T03:00 (local), or with +01:00 / Z."
)
@click.option(
    "--timezone", metavar="TZ", default=None, help="IANA time zone of a TIME without offset (default: the map's)."
)
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output folder.")
@click.option("--overwrite", is_flag=True, help="Replace a non-empty output folder.")
def predict(map_yaml: str, at: str, timezone: str | None, output: str, overwrite: bool) -> None:
    """The map of MAP_YAML predicted for the time TIME (a map made with --time-profile).

    Writes map.yaml + map.pgm (map_server), dynmap/ (dynmap's colour map of that time), layers.npz
    (occupancy, lambda_e, lambda_x, mean_time_until_change) and predict.json.
    """
    from dynmap_cli.commands.predict import predict_map

    result = predict_map(map_yaml, at, output, timezone=timezone, overwrite=overwrite)
    s = result.summary
    if not (click.get_current_context().obj or {}).get("quiet"):
        click.echo(f"{s['at']} ({s['time_profile']} slot {s['slot']}, {len(s['areas'])} dynamic areas)", err=True)
        for note in s["notes"]:
            click.echo(f"note: {note}", err=True)
    click.echo(str(result.out / "map.yaml"))


@main.command()
@click.argument("map_a", metavar="OLD", type=click.Path(path_type=str))
@click.argument("map_b", metavar="NEW", type=click.Path(path_type=str))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout instead of the summary.")
@click.option("--image", type=click.Path(path_type=str), default=None, help="Write a colour-coded PNG of the changes.")
@click.option("--overwrite", is_flag=True, help="Replace an existing --image that dynmap wrote.")
@click.option(
    "--min-area", type=click.FloatRange(min=0.0), default=0.0, show_default=True, help="Ignore changes smaller (m²)."
)
@click.option(
    "--occupancy-tolerance",
    type=click.FloatRange(0.0, 1.0),
    default=0.0,
    show_default=True,
    help="Ignore occupancy changes up to this (probability 0..1).",
)
@click.option(
    "--rate-tolerance",
    type=click.FloatRange(min=0.0),
    default=0.5,
    show_default=True,
    help="A matched area changed when its time until change moved by more than this (relative).",
)
@click.option("--resample", is_flag=True, help="Resample NEW onto OLD's grid when resolutions or cells differ.")
@click.option(
    "--max-cells",
    type=click.IntRange(min=1),
    default=50_000_000,
    help="Refuse maps larger than this (default 50 000 000).",
)
def diff(
    map_a: str,
    map_b: str,
    as_json: bool,
    image: str | None,
    overwrite: bool,
    min_area: float,
    occupancy_tolerance: float,
    rate_tolerance: float,
    resample: bool,
    max_cells: int,
) -> None:
    """What changed from map OLD to map NEW.

    Exit 0 when nothing differs beyond the tolerances, 1 when something does, 2 on an error (like diff(1)).
    """
    from dynmap_cli.commands.diff import Tolerances, diff_maps, format_diff, write_diff_image

    if image is not None:
        from pathlib import Path

        from dynmap_cli.io.single_file import check_file_output

        check_file_output(Path(image), overwrite=overwrite, inputs=[map_a, map_b])
    result = diff_maps(
        map_a,
        map_b,
        Tolerances(min_area=min_area, occupancy=occupancy_tolerance, rate=rate_tolerance),
        resample=resample,
        max_cells=max_cells,
    )
    if image is not None:
        result.report["image"] = str(write_diff_image(result, image))
    click.echo(json.dumps(result.report, indent=2) if as_json else format_diff(result.report))
    click.get_current_context().exit(1 if result.different else 0)


@main.command()
@click.argument("maps", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output folder.")
@click.option("--min-events", type=click.IntRange(min=1), default=None, help="Changes a cell needs to be dynamic.")
@click.option("--markov-area-size", type=click.IntRange(min=1), default=None, help="Side of the area rule's square.")
@click.option("--overwrite", is_flag=True, help="Replace a non-empty output folder.")
@click.option("--allow-duplicates", is_flag=True, help="Merge a session given twice (its counts then add twice).")
@click.option(
    "--time-profile",
    type=click.Choice(list(TIME_PROFILES)),
    default=None,
    help="Refuse maps of another time profile (default: the maps' own, which must agree).",
)
@click.option("--timezone", metavar="TZ", default=None, help="Refuse maps of another time zone of the profile.")
def merge(
    maps: tuple[str, ...],
    output: str,
    min_events: int | None,
    markov_area_size: int | None,
    overwrite: bool,
    allow_duplicates: bool,
    time_profile: str | None,
    timezone: str | None,
) -> None:
    """Fuse MAPS (map.yaml written by dynmap process, same fixed frame) by adding their statistics.

    Exact and commutative: the order of the maps does not matter. Grouping does not either, but
    for the navigation layer's clamped log-odds (docs/batch.md, "Exact and associative").
    """
    from dynmap_cli.commands.merge import merge_maps

    result = merge_maps(
        list(maps),
        output,
        min_events=min_events,
        area_size=markov_area_size,
        overwrite=overwrite,
        allow_duplicates=allow_duplicates,
        time_profile=time_profile,
        timezone=timezone,
    )
    m = result.run.summary
    if not (click.get_current_context().obj or {}).get("quiet"):
        click.echo(
            f"{len(maps)} maps merged, {m.geometry.width} x {m.geometry.height} cells, {m.dynamic_cells} dynamic"
            f"{moved_note(result.run.analysis.moved)}",
            err=True,
        )
    click.echo(str(result.out / "map.yaml"))


@main.command()
@click.argument(
    "scenario",
    type=click.Choice(
        [
            "box-removed",
            "box-placed",
            "walking",
            "doors",
            "doors-markov",
            "drive",
            "rooms",
            "rooms-b",
            "rooms-c",
            "patrol",
            "office-days",
        ]
    ),
)
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Log to write.")
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["ros1", "ros2-mcap", "ros2-sqlite3", "mcap"]),
    default=None,
    help="Output format (default from the suffix: .bag ros1, .mcap mcap, else a ROS 2 folder with mcap).",
)
@click.option("--duration", type=click.FloatRange(min=1.0), default=None, help="Seconds of log (scenario default).")
@click.option("--scan-rate", type=click.FloatRange(min=0.1, max=200.0), default=None, help="Scans per second.")
@click.option("--beams", type=click.IntRange(min=3, max=4000), default=None, help="Beams per scan.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (range noise, drift).")
@click.option(
    "--time-offset", type=float, default=0.0, show_default=True, help="Seconds added to the log's clock (sessions)."
)
@click.option(
    "--pose-noise",
    type=click.Choice(["amcl"]),
    default=None,
    help="map -> odom jitters and jumps as a particle-filter localiser's does (3 cm, 0.5 deg, 4 Hz).",
)
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option("--split-visits", is_flag=True, help="OUTPUT is a folder with one log per visit of the robot (patrol).")
@click.option(
    "--solid-walls",
    is_flag=True,
    help="Walls 0.1 m thick and the world moved 0.025 m off the cell boundaries, as in the bundled samples.",
)
@click.option(
    "--split-days", is_flag=True, help="OUTPUT is a folder with one log per day of visits (patrol, office-days)."
)
def simulate(
    scenario: str,
    output: str,
    fmt: str | None,
    duration: float | None,
    scan_rate: float | None,
    beams: int | None,
    seed: int,
    time_offset: float,
    pose_noise: str | None,
    overwrite: bool,
    split_visits: bool,
    solid_walls: bool,
    split_days: bool,
) -> None:
    """Write a simulated log of a SCENARIO with its ground truth (OUTPUT.truth.json)."""
    from dynmap_cli.sim import simulate_to

    truth = simulate_to(
        scenario,
        output,
        fmt=fmt,
        duration=duration,
        scan_rate=scan_rate,
        beams=beams,
        seed=seed,
        overwrite=overwrite,
        time_offset=time_offset,
        split_visits=split_visits,
        pose_noise=pose_noise,
        solid_walls=solid_walls,
        split_days=split_days,
    )
    click.echo(f"wrote {output} ({truth['scans']} scans, {truth['duration']:.1f} s) and {truth['truth_file']}")


def _point(ctx: click.Context, param: click.Parameter, value: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"{value!r} is not X,Y in metres (e.g. 1.0,-2.5)") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise click.BadParameter(f"{value!r} is not finite")
    return x, y


def _datetime(ctx: click.Context, param: click.Parameter, value: str | None) -> Any:
    import datetime as dt

    if value is None:
        return None
    try:
        return dt.datetime.fromisoformat(value)
    except ValueError:
        raise click.BadParameter(f"{value!r} is not an ISO date and time (e.g. 2027-01-11T08:30)") from None


@main.command()
@click.argument("map_yaml", type=click.Path(path_type=str))
@click.option("--start", required=True, callback=_point, metavar="X,Y", help="Start in the map frame (m).")
@click.option("--goal", required=True, callback=_point, metavar="X,Y", help="Goal in the map frame (m).")
@click.option("-o", "--output", required=True, type=click.Path(path_type=str), help="Output folder.")
@click.option(
    "--criterion",
    type=click.Choice(["time", "probability"]),
    default="time",
    show_default=True,
    help="Least expected time, or greatest probability that every door passed is open.",
)
@click.option("--speed", type=click.FloatRange(min=0.0, min_open=True), default=0.5, show_default=True, help="m/s.")
@click.option(
    "--slowdown",
    type=click.FloatRange(min=0.0),
    default=1.0,
    show_default=True,
    help="Travel time in a dynamic area times 1 + SLOWDOWN x P(blocked).",
)
@click.option("--clearance", type=click.FloatRange(min=0.0), default=0.0, show_default=True, help="Robot radius (m).")
@click.option(
    "--gate-margin",
    type=float,
    default=None,
    metavar="M",
    help="A gate covers the free cells within M m of its area, and gaps up to 2M to the walls beside it "
    "[default: max(clearance, 0.25)].",
)
@click.option("--allow-unknown", is_flag=True, help="Plan through unknown cells.")
@click.option("--at", callback=_datetime, default=None, metavar="TIME", help="Departure, ISO date and time.")
@click.option(
    "--observe",
    multiple=True,
    metavar="AREA=open|closed@TIME",
    help="A door seen open or closed; TIME: seconds from departure, HH:MM[:SS] or ISO (repeatable).",
)
@click.option("--overwrite", is_flag=True, help="Replace a non-empty output folder.")
def plan(
    map_yaml: str,
    start: tuple[float, float],
    goal: tuple[float, float],
    output: str,
    criterion: str,
    speed: float,
    slowdown: float,
    clearance: float,
    gate_margin: float | None,
    allow_unknown: bool,
    at: Any,
    observe: tuple[str, ...],
    overwrite: bool,
) -> None:
    """A path from START to GOAL through MAP_YAML weighing its doors: plan.json, plan.md, plan.png, plan.mcap."""
    from dynmap_cli.commands.plan import PlanRequest, plan_route

    request = PlanRequest(start, goal, criterion, speed, allow_unknown, slowdown, clearance, at, observe, gate_margin)
    result = plan_route(map_yaml, output, request, overwrite=overwrite)
    click.echo(
        f"expected {result['expected_time_s']} s, P(all open) {result['p_all_open']:.3f}, "
        f"{len(result['crossings'])} gate(s); {output}/plan.json"
    )


if __name__ == "__main__":  # pragma: no cover
    main()
