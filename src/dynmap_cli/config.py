"""Parameters of a run: frozen dataclasses; defaults < ``--config FILE`` < command-line flags.

The effective configuration is written next to the results (``config.yaml``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from dynmap_cli.bounds import (
    DEFAULT_MAX_CELLS,
    DEFAULT_MAX_MEMORY_MB,
    MAX_CELLS_LIMIT,
    MAX_MEMORY_LIMIT,
    cut,
    load_yaml,
    require_regular_file,
    short,
    yaml_problem,
)
from dynmap_cli.core.estimator import ThesisParams
from dynmap_cli.core.timeofday import PROFILES
from dynmap_cli.errors import ConfigError, DynmapError, reason
from dynmap_cli.localtime import zone

#: Largest coordinate of ``--extent`` (m), the bound of a map's origin.
MAX_EXTENT = 1e9


@dataclass(frozen=True)
class ProcessConfig:
    """Everything ``dynmap process`` needs besides the input and output paths."""

    estimator: str = "markov"
    max_gap: float = 1.0
    min_events: int = 2
    markov_area_size: int = 3
    resolution: float | None = None
    max_urange: float | None = None
    max_range: float | None = None
    no_return_range: float = 10.0
    map_update_interval: float = 2.0
    fixed_frame: str | None = None
    tf_tolerance: float = 0.1
    laser_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    clock: str = "log"
    extent: tuple[float, float, float, float] | None = None
    max_cells: int = DEFAULT_MAX_CELLS
    max_memory: int = DEFAULT_MAX_MEMORY_MB
    scan_topic: str | None = None
    odom_topic: str | None = None
    map_topic: str | None = None
    start: float | None = None
    end: float | None = None
    initial_pose: tuple[float, float, float] | None = None
    resample: bool = False
    trend: bool = False
    time: bool = False
    thesis: ThesisParams = field(default_factory=ThesisParams)
    #: the statistics also per slot of local time (core/timeofday.py); ``none``: not
    time_profile: str = "none"
    timezone: str = "UTC"

    def as_dict(self) -> dict[str, Any]:
        """Plain data for ``config.yaml`` and the report (without a time profile: as before there was one)."""
        out = dataclasses.asdict(self)
        if self.time_profile == "none" and self.timezone == "UTC":
            del out["time_profile"], out["timezone"]
        for key, value in list(out.items()):
            if isinstance(value, tuple):
                out[key] = list(value)
        return out


_THESIS_KEYS = {f.name for f in fields(ThesisParams)}
_TOP_KEYS = {f.name for f in fields(ProcessConfig)} - {"thesis"}
_TUPLES = {"laser_offset": 3, "extent": 4, "initial_pose": 3}


_STRINGS = ("estimator", "clock", "fixed_frame", "scan_topic", "odom_topic", "map_topic", "time_profile", "timezone")


def _check(cfg: ProcessConfig) -> ProcessConfig:
    t = cfg.thesis
    problems = []
    for key in _STRINGS:
        value = getattr(cfg, key)
        if value is not None and not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, not {short(value)}")
    if not isinstance(t.events, str):
        raise ConfigError(f"events must be a string, not {short(t.events)}")
    for key in (
        "max_gap",
        "resolution",
        "max_urange",
        "max_range",
        "no_return_range",
        "map_update_interval",
        "tf_tolerance",
        "start",
        "end",
    ):
        value = getattr(cfg, key)
        if value is not None and not math.isfinite(value):
            problems.append(f"{key} must be a finite number, not {value}")
    for key in ("laser_offset", "extent", "initial_pose"):
        value = getattr(cfg, key)
        if value is not None and not all(math.isfinite(v) for v in value):
            problems.append(f"{key} must hold finite numbers, not {short(value)}")
    for key in ("map_weight", "dynamic_weight"):
        if not math.isfinite(getattr(t, key)):
            problems.append(f"{key} must be a finite number, not {getattr(t, key)}")
    if cfg.estimator not in {"markov", "thesis"}:
        problems.append(f"estimator must be 'markov' or 'thesis', not {short(cfg.estimator)}")
    if not cfg.max_gap > 0:
        problems.append(f"max_gap must be positive, not {short(cfg.max_gap)}")
    if cfg.markov_area_size < 1:
        problems.append(f"markov_area_size must be at least 1, not {short(cfg.markov_area_size)}")
    if cfg.min_events < 1:
        problems.append(f"min_events must be at least 1, not {short(cfg.min_events)}")
    if cfg.resolution is not None and not cfg.resolution > 0:
        problems.append(f"resolution must be positive, not {short(cfg.resolution)}")
    if cfg.max_urange is not None and not cfg.max_urange > 0:
        problems.append(f"max_urange must be positive, not {short(cfg.max_urange)}")
    if cfg.max_range is not None and not cfg.max_range > 0:
        problems.append(f"max_range must be positive, not {short(cfg.max_range)}")
    if not cfg.no_return_range >= 0:
        problems.append(f"no_return_range must not be negative, not {short(cfg.no_return_range)}")
    if not cfg.map_update_interval > 0:
        problems.append(f"map_update_interval must be positive, not {short(cfg.map_update_interval)}")
    if cfg.tf_tolerance < 0:
        problems.append(f"tf_tolerance must not be negative, not {short(cfg.tf_tolerance)}")
    if cfg.time_profile not in PROFILES:
        problems.append(f"time_profile must be one of {', '.join(PROFILES)}, not {short(cfg.time_profile)}")
    elif cfg.time_profile != "none" and cfg.estimator != "markov":
        problems.append("time_profile needs the Markov estimator (--estimator markov)")
    try:
        zone(cfg.timezone)
    except DynmapError:
        problems.append(f"timezone {short(cfg.timezone)} is not an IANA time zone (such as UTC or Europe/Berlin)")
    else:
        if cfg.time_profile == "none" and cfg.timezone != "UTC":
            # the zone is the profile's local time only: without a profile it would change nothing
            problems.append(
                f"timezone {short(cfg.timezone)} has no effect without a time profile "
                "(add --time-profile day-parts, hours or weekday-hours)"
            )
    if cfg.clock not in {"log", "header"}:
        problems.append(f"clock must be 'log' or 'header', not {short(cfg.clock)}")
    if not 1 <= cfg.max_cells <= MAX_CELLS_LIMIT:
        problems.append(f"max_cells must be between 1 and {MAX_CELLS_LIMIT:,}, not {short(cfg.max_cells)}")
    if not 1 <= cfg.max_memory <= MAX_MEMORY_LIMIT:
        problems.append(f"max_memory must be between 1 and {MAX_MEMORY_LIMIT:,} (MB), not {short(cfg.max_memory)}")
    if cfg.start is not None and cfg.end is not None and not cfg.start < cfg.end:
        problems.append(f"start ({cfg.start:g} s) must be before end ({cfg.end:g} s)")
    if cfg.extent is not None and not (cfg.extent[0] < cfg.extent[2] and cfg.extent[1] < cfg.extent[3]):
        problems.append(f"extent must be x0,y0,x1,y1 with x0 < x1 and y0 < y1, not {short(cfg.extent)}")
    if cfg.extent is not None and not all(abs(v) <= MAX_EXTENT for v in cfg.extent):
        problems.append(f"extent must lie within ±{MAX_EXTENT:g} m, not {short(cfg.extent)}")
    if not 0 <= t.map_weight <= 1:
        problems.append(f"map_weight must be between 0 and 1, not {short(t.map_weight)}")
    if not 0 <= t.dynamic_weight <= 1:
        problems.append(f"dynamic_weight must be between 0 and 1, not {short(t.dynamic_weight)}")
    if t.area_size < 1 or t.dilate_size < 1:
        problems.append("area_size and dilate_size must be at least 1")
    if t.time_period < 1 or t.dynamic_time_max < 1 or t.dynamic_remove_time < 1:
        problems.append("time_period, dynamic_time_max and dynamic_remove_time must be positive (ms)")
    if t.hysteresis < 0:
        problems.append(f"hysteresis must not be negative, not {short(t.hysteresis)}")
    if t.events not in {"laser", "extrema"}:
        problems.append(f"events must be 'laser' or 'extrema', not {short(t.events)}")
    if problems:
        raise ConfigError("; ".join(problems))
    return cfg


def build_config(file: str | Path | None = None, **flags: Any) -> ProcessConfig:
    """Defaults, then the YAML ``file`` (flat keys, or thesis keys under ``thesis:``), then ``flags``.

    Flags whose value is ``None`` are not given.

    Raises:
        ConfigError: an unknown key (named), a wrong type or a value out of range.
    """
    values: dict[str, Any] = {}
    if file is not None:
        path = Path(file)
        try:
            require_regular_file(path, "configuration", ConfigError)
            loaded = load_yaml(path.read_text(encoding="utf-8")) or {}
        except (OSError, UnicodeDecodeError) as err:
            raise ConfigError(f"{path}: cannot read the configuration ({reason(err)})") from err
        except yaml.YAMLError as err:
            raise ConfigError(f"{path}: cannot read the configuration ({yaml_problem(err)})") from err
        if not isinstance(loaded, dict):
            raise ConfigError(f"{path}: a configuration file must be a mapping of keys to values")
        nested = loaded.pop("thesis", {}) or {}
        if not isinstance(nested, dict):
            raise ConfigError(f"{path}: 'thesis' must be a mapping")
        for key, value in {**loaded, **nested}.items():
            if key not in _THESIS_KEYS and key not in _TOP_KEYS:
                known = ", ".join(sorted(_THESIS_KEYS | _TOP_KEYS))
                raise ConfigError(f"{path}: unknown key {short(key)} (known keys: {known})")
            values[key] = value
    values.update({k: v for k, v in flags.items() if v is not None})
    thesis_values = {k: values.pop(k) for k in list(values) if k in _THESIS_KEYS}
    unknown = set(values) - _TOP_KEYS
    if unknown:
        raise ConfigError(f"unknown parameter {short(sorted(map(str, unknown))[0])}")
    try:
        for key, n in _TUPLES.items():
            if key in values and values[key] is not None:
                seq = values[key]
                if isinstance(seq, str):
                    seq = [float(x) for x in seq.split(",")]
                if len(seq) != n:
                    raise ConfigError(f"{key} needs {n} numbers, got {short(seq)}")
                values[key] = tuple(float(x) for x in seq)
        thesis = ThesisParams(**{**dataclasses.asdict(ThesisParams()), **thesis_values})
        thesis = ThesisParams(
            area_size=int(thesis.area_size),
            map_weight=float(thesis.map_weight),
            dilate_size=int(thesis.dilate_size),
            dynamic_weight=float(thesis.dynamic_weight),
            dynamic_time_max=int(thesis.dynamic_time_max),
            dynamic_remove_time=int(thesis.dynamic_remove_time),
            time_period=int(thesis.time_period),
            hysteresis=int(thesis.hysteresis),
            events=str(thesis.events),
        )
        for key in (
            "resolution",
            "map_update_interval",
            "tf_tolerance",
            "max_urange",
            "max_range",
            "no_return_range",
            "start",
            "end",
            "max_gap",
        ):
            if values.get(key) is not None:
                values[key] = float(values[key])
        for key in ("max_cells", "max_memory", "min_events", "markov_area_size"):
            if key in values:
                values[key] = int(values[key])
    except (TypeError, ValueError, OverflowError) as err:
        raise ConfigError(f"invalid parameter value: {cut(str(err))}") from err
    return _check(ProcessConfig(**values, thesis=thesis))


def config_from_dict(data: dict[str, Any], *, source: str) -> ProcessConfig:
    """The configuration saved with a map (``config.yaml``, the statistics' info), keys as written.

    Raises:
        ConfigError: an unknown key or a bad value (naming ``source``).
    """
    flat = dict(data)
    nested = flat.pop("thesis", {}) or {}
    if not isinstance(nested, dict):
        raise ConfigError(f"{source}: 'thesis' must be a mapping")
    try:
        return build_config(None, **{**flat, **nested})
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from err


def write_config(cfg: ProcessConfig, path: Path) -> None:
    """``config.yaml``: the effective parameters, loadable again with ``--config``."""
    data = cfg.as_dict()
    text = yaml.safe_dump(data, sort_keys=True, default_flow_style=None)
    path.write_text(text, encoding="utf-8")
