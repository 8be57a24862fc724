"""The ``dynmap`` command line: parse, call one library function, print.

Exit codes: 0 success, 1 differences found (``diff``), 2 every error.
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import click

from dynmap_cli import __version__
from dynmap_cli.errors import DynmapError

EXIT_ERROR = 2
F = TypeVar("F", bound=Callable[..., Any])

log = logging.getLogger("dynmap")


class DynmapGroup(click.Group):
    """Turns every :class:`DynmapError` into ``Error: <one line>`` and exit code 2."""

    def invoke(self, ctx: click.Context) -> Any:
        """Run the command; report library errors on one line."""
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
            click.echo("Error: interrupted", err=True)
            ctx.exit(130)
        except Exception as err:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            message = " ".join(f"{type(err).__name__}: {err}".split())
            click.echo(f"Error: internal error ({message}); run with --debug for the traceback", err=True)
            ctx.exit(EXIT_ERROR)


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
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s: %(message)s", stream=sys.stderr)
    ctx.obj = {"debug": debug, "quiet": quiet, "verbose": verbose}


@main.command()
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object on stdout, nothing else.")
@click.option("--fixed-frame", metavar="FRAME", help="Fixed frame (default: map if present, else odom).")
@topic_options
def info(
    paths: tuple[str, ...],
    as_json: bool,
    fixed_frame: str | None,
    scan_topic: str | None,
    odom_topic: str | None,
    map_topic: str | None,
) -> None:
    """What is in a log and what dynmap would use.

    PATHS is one log (file or ROS 2 bag folder) or several ROS 1 .bag files read as one.
    """
    from dynmap_cli.info import format_info, log_info

    result = log_info(
        list(paths), scan_topic=scan_topic, odom_topic=odom_topic, map_topic=map_topic, fixed_frame=fixed_frame
    )
    if as_json:
        click.echo(json.dumps(result.as_dict(), indent=2))
    else:
        click.echo(format_info(result))


@main.command()
@click.argument("scenario", type=click.Choice(["box-removed", "box-placed", "walking", "doors", "drive"]))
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
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
def simulate(
    scenario: str,
    output: str,
    fmt: str | None,
    duration: float | None,
    scan_rate: float | None,
    beams: int | None,
    seed: int,
    overwrite: bool,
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
    )
    click.echo(f"wrote {output} ({truth['scans']} scans, {truth['duration']:.1f} s) and {truth['truth_file']}")


if __name__ == "__main__":  # pragma: no cover
    main()
