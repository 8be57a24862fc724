"""A map folder from a :class:`~dynmap_cli.mapping.result.RunResult`, written atomically.

map.yaml + images, map.stats.npz, config.yaml, report.json/.md/.html and figures/ (docs/formats.md).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dynmap_cli import __version__
from dynmap_cli.config import write_config
from dynmap_cli.core.markov import rate_layers
from dynmap_cli.core.markov.moved import moved_layers
from dynmap_cli.core.occupancy import shown_occupancy
from dynmap_cli.core.traffic import traffic_layers, traffic_yaml
from dynmap_cli.errors import check_signal
from dynmap_cli.io.mapfile import save_state
from dynmap_cli.io.outdir import MANIFEST, atomic_folder
from dynmap_cli.io.outputs import dynamic_arrays, write_colour_map
from dynmap_cli.io.report import write_reports
from dynmap_cli.mapping.report import build_report
from dynmap_cli.mapping.result import RunResult


@dataclass(frozen=True)
class ProcessResult:
    """A map folder written: where, its typed result, and ``report.json`` as written."""

    out: Path
    report: dict[str, Any]
    run: RunResult


def write_map_folder(
    out: Path,
    run: RunResult,
    *,
    overwrite: bool,
    moved: dict[str, Path] | None = None,
    figures: bool = True,
) -> ProcessResult:
    """Every output of ``run`` into ``out``, atomically.

    ``run.live`` is the state to resume or merge from, ``run.state`` the map as written (final
    merge, finalized); ``moved`` are finished files moved into the folder under their names (the timeline).
    ``figures``: False leaves the report's figures out (``dynmap report`` draws them from the folder).
    """
    assert run.live is not None
    assert run.state is not None
    cfg = run.config
    t = cfg.thesis
    result = run.state
    extra = {
        "dynamic_estimator": cfg.estimator,
        "dynamic_remove_time": t.dynamic_remove_time,
        "stats": "map.stats.npz",
    }
    if run.live.time_profile != "none":  # the per-slot statistics' profile and local time (docs/markov.md)
        extra.update({"time_profile": run.live.time_profile, "timezone": run.live.timezone})
    report = build_report(run)
    with atomic_folder(out, overwrite=overwrite) as tmp:
        o = result.layers
        arrays = dynamic_arrays(
            o["dynamic"], o["dynamic_trend"], o["dynamic_time"], with_trend=cfg.trend, with_time=cfg.time
        )
        grid_layers = None
        if cfg.estimator == "markov":  # the traffic layer: passes per observed hour (core/traffic.py)
            arrays["dynamic_traffic"] = traffic_yaml(o)
            # moved objects (core/markov/moved.py): 1 appeared, -1 removed, 0 none
            grid_layers = {
                **traffic_layers(result.layers, result.geometry.resolution),
                **moved_layers(result.layers, result.geometry.resolution),
            }
            arrays["dynamic_moved"] = grid_layers["moved"].astype("int8")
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
            run.live,
            result,
            {"dynmap_version": __version__, "estimator": cfg.estimator, "parameters": cfg.as_dict()},
            events=run.live_events,
            rates=rate_layers(result.layers),
            grid_layers=grid_layers,
        )
        write_config(cfg, tmp / "config.yaml")
        files += ["map.stats.npz", "config.yaml"]
        for name, src in (moved or {}).items():
            shutil.move(str(src), str(tmp / name))
            files.append(name)
        report["outputs"] = [*files, "report.json", "report.md", "report.html", "figures/", MANIFEST]
        if not figures:
            report["outputs"].remove("figures/")
        write_reports(
            tmp,
            report,
            result.geometry,
            result.layers,
            run.shown_events,
            run.analysis.areas,
            run.analysis.labels,
            moved=run.analysis.moved if cfg.estimator == "markov" else None,
            figures=figures,
        )
        check_signal()  # stopped while writing: the temporary folder goes, the old output stays
    return ProcessResult(out, report, run)


__all__ = ["ProcessResult", "write_map_folder"]
