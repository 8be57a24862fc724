"""``dynmap predict``: the map for a given time, from a map's per-slot statistics (docs/markov.md, "Prediction").

Per dynamic area the periodic model (core/timeofday.py) gives the occupancy at the
local time; near the last observation each cell starts from its last filtered
state and relaxes toward it at the chain's rate of that slot,
p(t) = p_per(t) + (δ − p_per(t))·e^(−κ_slot·Δ).  The area's rates for the time are
λe = p_per·κ_slot and λx = (1 − p_per)·κ_slot.  Cells outside the dynamic areas keep
the map's occupancy and their whole-day rates.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli import __version__
from dynmap_cli.core.estimator import DEFAULT_REMOVE_TIME_MS
from dynmap_cli.core.markov import rate_layers
from dynmap_cli.core.markov.posterior import mean_time_until_change
from dynmap_cli.core.timeofday import area_profile, layer_name, relax, slot_names
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.io.outdir import atomic_folder, check_output, map_files
from dynmap_cli.io.outputs import write_colour_map, write_grey_map
from dynmap_cli.localtime import LocalClock, format_local, parse_time, zone
from dynmap_cli.mapping.result import Analysis

#: the float layers of ``layers.npz``
PREDICTED_LAYERS = ("occupancy", "lambda_e", "lambda_x", "mean_time_until_change")


@dataclass(frozen=True)
class Prediction:
    """What ``predict`` wrote: the folder, its files and the summary (``predict.json``)."""

    out: Path
    files: list[Path]
    summary: dict[str, Any]


def predict_map(
    map_yaml: str | Path, at: str, out: str | Path, *, timezone: str | None = None, overwrite: bool = False
) -> Prediction:
    """Write the map of ``map_yaml`` predicted for the time ``at`` into the folder ``out``.

    ``at`` is ISO 8601; without an offset it is local time in ``timezone`` (default: the map's
    time zone).  Writes ``map.yaml`` + ``map.pgm`` (map_server keys only, trinary), ``dynmap/``
    (dynmap's colour map of the predicted occupancy, ``dynamic`` = the mean time until change for
    that time), ``layers.npz`` (:data:`PREDICTED_LAYERS`, float32) and ``predict.json``.

    Raises:
        DynmapError: an unreadable map, one without statistics or a time profile, a bad time or
            time zone, or an output that cannot be written.
    """
    out = Path(out)
    # the arguments first, before the map is read: a bad time, zone or folder is said at once
    if timezone is not None:
        zone(timezone)
    parse_time(at, timezone or "UTC")  # the syntax (the map's zone checks the local time again below)
    check_output(out, overwrite=overwrite, inputs=[map_yaml])
    m = load_map(map_yaml)
    if m.state is None or m.output is None:
        raise DynmapError(f"{m.path}: no map.stats.npz beside it; predict needs dynmap's statistics")
    state = m.state
    if state.time_profile == "none":
        raise DynmapError(
            f"{m.path}: made without --time-profile; predict needs statistics per slot of local time "
            "(process the logs with --time-profile hours, day-parts or weekday-hours)"
        )
    t_ns = parse_time(at, timezone or state.timezone)
    clock = LocalClock(state.time_profile, state.timezone)
    slot = clock.slot(t_ns)
    how = clock.hour_of_week(t_ns)
    layers = m.layers()
    geo = m.geometry
    remove = int(m.meta.get("dynamic_remove_time", DEFAULT_REMOVE_TIME_MS))
    analysis = Analysis.of(layers, geo, "markov", remove, event_log=m.events)
    rates = rate_layers(layers)
    data = m.output["data"]
    occ = np.where(data >= 0, data.astype(np.float64) / 100.0, np.nan)
    le = np.asarray(rates["lambda_e"], np.float64).copy()
    lx = np.asarray(rates["lambda_x"], np.float64).copy()
    tail = state.layers["m_tail_state"].astype(np.float64)
    last = np.where(tail >= 0, tail, np.nan)
    dt_s = (t_ns - state.layers["m_tail_ns"].astype(np.float64)) / 1e9
    last_scan = state.last_scan_ns
    notes: list[str] = []
    if last_scan is not None and t_ns < last_scan:
        notes.append("the time is before the map's last scan: the periodic model, without the last states")
    if not _slot_observed(layers, slot):
        notes.append(
            f"slot {slot_names(state.time_profile)[slot]!r} ({state.time_profile}) was never observed in this map: "
            "each area's occupancy is its periodic model's (fitted to the other slots) and its rate the whole-day one"
        )
    flat_labels = analysis.labels.reshape(-1)
    areas = []
    for a in analysis.areas:
        if a.lambda_e is None or a.lambda_x is None:
            continue
        cells = np.flatnonzero(flat_labels == a.id)
        ap = area_profile(layers, cells, state.time_profile, a.lambda_e[0], a.lambda_x[0])
        p_per = float(ap.model.at(how))
        kappa = float(ap.est.kappa[0, slot])
        d = dt_s.reshape(-1)[cells] if last_scan is None or t_ns >= last_scan else np.full(cells.size, -1.0)
        p = relax(np.full(cells.size, p_per), last.reshape(-1)[cells], np.full(cells.size, kappa), d)
        occ.reshape(-1)[cells] = p
        le.reshape(-1)[cells] = p_per * kappa
        lx.reshape(-1)[cells] = (1 - p_per) * kappa
        areas.append(
            {
                "id": a.id,
                "cells": a.cells,
                "centroid": list(a.centroid),
                "kind": a.kind,
                "periodic_occupancy": round(p_per, 4),
                "occupancy": round(float(np.mean(p)), 4),
                "slot_occupancy": round(float(ap.est.occupancy[0, slot]), 4),
                "kappa": kappa,
                "lambda_e": p_per * kappa,
                "lambda_x": (1 - p_per) * kappa,
                "mean_time_until_change_s": float(mean_time_until_change(p_per * kappa, (1 - p_per) * kappa)),
                "model": ap.model.name or ap.model.kind,
                "model_kind": ap.model.kind,
                "model_size": ap.model.size,  # harmonics, runs (steps) or slots; 0 flat
                # the time asked minus the cells' last observation (median), negative before it as since_last_scan_s
                "since_last_seen_s": float(
                    np.nanmedian(np.where(np.isnan(last.reshape(-1)[cells]), np.nan, dt_s.reshape(-1)[cells]))
                )
                if np.isfinite(last.reshape(-1)[cells]).any()
                else None,
            }
        )
    mttc = mean_time_until_change(le, lx)
    pred = {
        "occupancy": occ.astype(np.float32),
        "lambda_e": le.astype(np.float32),
        "lambda_x": lx.astype(np.float32),
        "mean_time_until_change": mttc.astype(np.float32),
    }
    shown = np.where(np.isnan(occ), -1, np.clip(np.floor(100.0 * occ + 0.5), 0, 100)).astype(np.int8)
    dyn_ms = np.where(
        analysis.labels > 0, np.clip(np.nan_to_num(1000.0 * mttc, nan=0.0, posinf=0.0), 0, np.iinfo(np.uint32).max), 0
    ).astype(np.uint32)
    summary = {
        "dynmap_version": __version__,
        "map": str(m.path),
        "at": format_local(t_ns, timezone or state.timezone),
        "at_map_time": format_local(t_ns, state.timezone),
        "at_ns": int(t_ns),
        "time_profile": state.time_profile,
        "timezone": state.timezone,
        "slot": slot_names(state.time_profile)[slot],
        "last_scan": None if last_scan is None else format_local(last_scan, state.timezone),
        "since_last_scan_s": None if last_scan is None else round((t_ns - last_scan) / 1e9, 3),
        "areas": [{k: _num(v) for k, v in a.items()} for a in areas],
        "notes": notes,
        "layers": list(PREDICTED_LAYERS),
    }
    with atomic_folder(out, overwrite=overwrite, inputs=map_files(m.path, m.meta)) as tmp:
        names = write_grey_map(tmp, geo, shown, {}, mode="trinary", extra={})
        (tmp / "dynmap").mkdir()
        extra = {"dynamic_estimator": "markov", "dynamic_remove_time": remove, "predicted_for": summary["at"]}
        names += [
            f"dynmap/{n}"
            for n in write_colour_map(
                tmp / "dynmap",
                geo,
                shown,
                {"dynamic": dyn_ms},
                dynamic_time_max=m.dynamic_time_max,
                remove_time=remove,
                extra=extra,
            )
        ]
        layers_out = _checked(pred)
        np.savez_compressed(
            tmp / "layers.npz",
            occupancy=layers_out["occupancy"],
            lambda_e=layers_out["lambda_e"],
            lambda_x=layers_out["lambda_x"],
            mean_time_until_change=layers_out["mean_time_until_change"],
        )
        (tmp / "predict.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n", encoding="utf-8")
        names += ["layers.npz", "predict.json"]
    return Prediction(out, [out / n for n in names], summary)


def _slot_observed(layers: dict[str, NDArray[Any]], slot: int) -> bool:
    """Whether any cell was observed (watched or looked at across a gap) in ``slot``."""
    names = ("occ_ms", "free_ms", "p00", "p01", "p10", "p11")
    return any(bool(np.any(layers[layer_name(slot, k)])) for k in names)


def _num(v: Any) -> Any:
    """A JSON value: floats rounded, non-finite ones None."""
    if isinstance(v, float):
        return round(v, 8) if math.isfinite(v) else None
    return v


def _checked(layers: dict[str, NDArray[np.float32]]) -> dict[str, NDArray[np.float32]]:
    """The layers as stored (NaN where a cell is unknown or a rate undefined)."""
    return {k: np.ascontiguousarray(v, np.float32) for k, v in layers.items()}


__all__ = ["PREDICTED_LAYERS", "Prediction", "predict_map"]
