"""The time-of-day section of ``docs/accuracy.md`` (``python -m benchmarks.accuracy --section time-of-day``).

``dynmap simulate office-days`` (a standing robot sees the doors office 4 s every 10 min
for 4 days from Monday 00:00 Europe/Berlin; ``door_office`` follows office hours,
``door_chain`` is a stationary chain) is processed with ``--time-profile hours
--timezone Europe/Berlin``, once as one log and once as one log per day merged.

- *Profile*: the office door's model (the candidate the held-out days chose among the flat
  mean, FreMEn-like harmonics, runs of hours at one level each and the pooled slots alone),
  averaged over each local hour, against the truth per hour: the door model's *expected*
  closed share (``.truth.json``, ``hourly.occupancy_per_hour``); target within 0.15 in every
  hour.  The realised share of these days is shown beside it.
- *Flat*: the stationary door's model is the flat mean and lies within the 90% interval of
  at least 20 of the 24 hourly slots (with calibrated intervals and a flat truth each holds
  it with probability 0.9; 20 of 24 or more has probability 0.91).
- *Prediction*: the maps of days 1-3 (merged) predict day 4: after each visit of day 4
  (the door's state then is what the robot saw), the door's state 30 min and 1 h later
  by the periodic model relaxed from that state (``predict``'s rule), by the stationary
  chain of the whole-day rates, and as last seen; the misclassification of each (a
  predicted occupancy of 0.5 or more is "closed"); target: the model below both.
- *Exactness*: every per-slot layer of the four day maps merged against the one run.
- *Real logs*: ``--time-profile hours`` on the leg_tracker demo and a CARMEN log, the
  largest per-slot rate of their areas against their whole-day rate.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.accuracy import CACHE
from benchmarks.scenarios import DATA
from benchmarks.sections import splice_marked
from dynmap_cli.commands.merge import merge_maps
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.state import SLOT_PREFIX
from dynmap_cli.core.timeofday import area_profile, relax
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.localtime import LocalClock
from dynmap_cli.mapping.predict import predict_map
from dynmap_cli.mapping.result import Analysis
from dynmap_cli.sim import simulate_to
from dynmap_cli.sim.scenarios import OFFICE_DOORS, OFFICE_TIMEZONE

BEGIN = "<!-- time-of-day: written by python -m benchmarks.accuracy --section time-of-day -->"
END = "<!-- /time-of-day -->"
PROFILE = "hours"
TARGET_HOUR_ERROR = 0.15
FLAT_MIN_SLOTS = 20
HORIZONS_S = (1800.0, 3600.0)
#: name, log, options (the leg_tracker laser does not move: its own frame is the fixed frame)
REAL: tuple[tuple[str, Path, dict[str, Any]], ...] = (
    (
        "leg_tracker demo",
        DATA / "real" / "bags" / "leg_tracker" / "demos__demo_stationary_simple_environment.bag",
        {"fixed_frame": "laser"},
    ),
    ("CARMEN aces", DATA / "real" / "carmen" / "aces-corrected.log.gz", {}),
)


def _cfg() -> Any:
    return build_config(time_profile=PROFILE, timezone=OFFICE_TIMEZONE)


def _simulated() -> tuple[Path, Path, dict[str, Any]]:
    """The whole log, the folder of day logs, the truth (simulated once, cached)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    whole = CACHE / "office-days.mcap"
    split = CACHE / "office-days-split"
    if not (whole.exists() and (CACHE / "office-days.mcap.truth.json").exists()):
        simulate_to("office-days", whole, overwrite=True)
    if not (split.is_dir() and (CACHE / "office-days-split.truth.json").exists()):
        simulate_to("office-days", split, split_days=True, overwrite=True)
    truth = json.loads((CACHE / "office-days.mcap.truth.json").read_text())
    return whole, split, truth


def _door_area(m: Any, analysis: Analysis, name: str) -> Any:
    """The dynamic area nearest to a door's middle."""
    a, b = next((d[1], d[2]) for d in OFFICE_DOORS if d[0] == name)
    mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
    return min(analysis.areas, key=lambda ar: math.dist(ar.centroid, mid))


def _profiles(map_yaml: Path) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """The map, and per door its area and its area profile."""
    m = load_map(map_yaml)
    layers = m.layers()
    analysis = Analysis.of(layers, m.geometry, "markov", int(m.meta.get("dynamic_remove_time", 86_400_000)))
    areas, profs = {}, {}
    flat = analysis.labels.reshape(-1)
    for name, _a, _b in OFFICE_DOORS:
        ar = _door_area(m, analysis, name)
        assert ar.lambda_e is not None
        assert ar.lambda_x is not None
        areas[name] = ar
        profs[name] = area_profile(layers, np.flatnonzero(flat == ar.id), PROFILE, ar.lambda_e[0], ar.lambda_x[0])
    return m, areas, profs


def _exactness(one: Path, merged: Path) -> dict[str, Any]:
    """Per-slot (and pair) layers of the merged day maps against the one run."""
    a = np.load(one.parent / "map.stats.npz")
    b = np.load(merged.parent / "map.stats.npz")
    names = sorted(k for k in a.files if k.startswith((f"state_{SLOT_PREFIX}", "state_pair_")))
    differ = [k for k in names if k not in b.files or not np.array_equal(a[k], b[k])]
    cells = sum(int((a[k] != b[k]).sum()) for k in differ if k in b.files)
    t_diff = max(float(np.abs(a[f"state_{k}"] - b[f"state_{k}"]).max()) for k in ("t_occ", "t_free"))
    return {"layers": len(names), "differ": len(differ), "cells": cells, "t_diff_s": t_diff, "first": differ[:3]}


def _door_closed(toggles: list[float], t: float) -> int:
    return int(sum(1 for x in toggles if x <= t) % 2 == 0)


def _prediction(map3: Path, truth: dict[str, Any]) -> dict[str, Any]:
    """Misclassification on day 4 of the three predictors (module docstring), per door and horizon."""
    _m, _areas, profs = _profiles(map3)
    clock = LocalClock(PROFILE, OFFICE_TIMEZONE)
    epoch_s = truth["epoch_ns"] / 1e9
    visits = [v for v in truth["visits"] if v[0] >= 3 * 86400.0 and v[1] + max(HORIZONS_S) <= truth["duration"]]
    out: dict[str, Any] = {"visits": len(visits)}
    for d in truth["doors"]:
        name = d["name"]
        ap = profs[name]
        pi_d, kd = ap.occupancy_day, ap.kappa_day
        rows: dict[str, dict[str, float]] = {}
        for h in HORIZONS_S:
            wrong = {"model": 0, "stationary chain": 0, "as last seen": 0}
            for v in visits:
                seen = _door_closed(d["toggles"], v[1])
                t = v[1] + h
                ns = round((epoch_s + t) * 1e9)
                p_per = float(ap.model.at(clock.hour_of_week(ns)))
                kappa = float(ap.est.kappa[0, clock.slot(ns)])
                p_model = float(
                    relax(np.asarray([p_per]), np.asarray([float(seen)]), np.asarray([kappa]), np.asarray([h]))[0]
                )
                p_chain = pi_d + (seen - pi_d) * math.exp(-kd * h)
                actual = _door_closed(d["toggles"], t)
                wrong["model"] += int((p_model >= 0.5) != bool(actual))
                wrong["stationary chain"] += int((p_chain >= 0.5) != bool(actual))
                wrong["as last seen"] += int(seen != actual)
            rows[f"{h / 60:.0f} min"] = {k: v / len(visits) for k, v in wrong.items()}
        out[name] = rows
    # one end-to-end dynmap predict on the same map: its door occupancy equals this evaluation's rule
    v = visits[len(visits) // 2]
    at = f"{(np.datetime64(round((epoch_s + v[1] + HORIZONS_S[0]) * 1e3), 'ms')).astype(str)}Z"
    pred = predict_map(map3, at, CACHE / "office-days-predict", overwrite=True)
    out["predict_e2e"] = {"at": pred.summary["at"], "areas": pred.summary["areas"][:2]}
    return out


def _real(reuse: bool = False) -> list[dict[str, Any]]:
    """``--time-profile hours`` on real logs: areas and the spread of their per-slot rates."""
    rows: list[dict[str, Any]] = []
    for name, log, opts in REAL:
        if not log.exists():
            rows.append({"name": name, "absent": str(log)})
            continue
        out = CACHE / f"tod-real-{log.name.split('.')[0]}"
        if not (reuse and (out / "map.yaml").exists()):
            process([log], out, build_config(time_profile=PROFILE, **opts), overwrite=True)
        m = load_map(out / "map.yaml")
        layers = m.layers()
        analysis = Analysis.of(layers, m.geometry, "markov", 86_400_000, time_profile=PROFILE)
        ratio, slots_with_data, kappa_ok = 0.0, 0, True
        for ar in analysis.areas:
            tod = ar.time_of_day
            if tod is None:
                continue
            kd = tod["whole_day"]["kappa"]
            for s in tod["slots"]:
                if s["looks"] and s["looks"] > 0:
                    slots_with_data += 1
                k = (s["lambda_e"] or 0) + (s["lambda_x"] or 0)
                if kd and kd > 0 and k > 0:
                    ratio = max(ratio, k / kd)
                kappa_ok &= s["occupancy"] is not None and 0 <= s["occupancy"] <= 1
        rows.append(
            {
                "name": name,
                "areas": len(analysis.areas),
                "profiled": sum(1 for a in analysis.areas if a.time_of_day is not None),
                "slots_with_data": slots_with_data,
                "max_rate_ratio": ratio,
                "occupancy_in_range": kappa_ok,
            }
        )
    return rows


def run(*, reuse: bool = False) -> dict[str, Any]:
    """Simulate (cached), process, merge and measure (module docstring); ``reuse``: keep maps already made."""
    whole, split, truth = _simulated()
    cfg = _cfg()

    def made(o: Path, build: Any) -> None:
        if not (reuse and (o / "map.yaml").exists()):
            build()

    one = CACHE / "office-days-one"
    made(one, lambda: process([whole], one, cfg, overwrite=True))
    days = sorted(p for p in split.iterdir() if p.suffix == ".mcap")
    day_maps = []
    for p in days:
        o = CACHE / f"office-days-{p.stem}"
        made(o, lambda p=p, o=o: process([p], o, cfg, overwrite=True))
        day_maps.append(o / "map.yaml")
    merged = CACHE / "office-days-merged"
    made(merged, lambda: merge_maps(day_maps, merged, overwrite=True))
    first3 = CACHE / "office-days-first3"
    made(first3, lambda: merge_maps(day_maps[:3], first3, overwrite=True))
    _m, areas, profs = _profiles(one / "map.yaml")
    hourly = truth["hourly"]["occupancy_per_hour"]
    seen = truth["hourly"]["occupancy_per_hour_these_days"]
    res: dict[str, Any] = {"days": len(days), "truth_hourly": hourly, "truth_seen": seen, "doors": {}}
    for name in profs:
        ap = profs[name]
        fine = np.arange(12) / 12 + 1 / 24  # 12 points within each hour
        model_h = [float(np.mean(ap.model.at(h + fine))) for h in range(24)]
        est = ap.est
        inside = int(
            np.sum(
                (est.occupancy_lo[0] <= ap.model.at(np.arange(24) + 0.5))
                & (ap.model.at(np.arange(24) + 0.5) <= est.occupancy_hi[0])
            )
        )
        res["doors"][name] = {
            "area": areas[name].id,
            "cells": areas[name].cells,
            "model_hourly": model_h,
            "slot_hourly": [float(v) for v in est.occupancy[0]],
            "errors": [abs(a - b) for a, b in zip(model_h, hourly[name], strict=True)],
            "errors_seen": [abs(a - b) for a, b in zip(model_h, seen[name], strict=True)],
            "harmonics": ap.model.harmonics,
            "kind": ap.model.kind,
            "chosen": ap.model.name or ap.model.kind,
            "candidates": list(ap.model.candidates),
            "periods_h": list(ap.model.periods_h),
            "heldout": list(ap.model.heldout),
            "inside": inside,
            "occupancy_day": ap.occupancy_day,
            "kappa_day": ap.kappa_day,
        }
    res["exact"] = _exactness(one / "map.yaml", merged / "map.yaml")
    res["prediction"] = _prediction(first3 / "map.yaml", truth)
    res["real"] = _real(reuse)
    return res


def _cands(door: dict[str, Any]) -> str:
    """The candidates with their held-out log-likelihood."""
    return ", ".join(f"{n} {v:.1f}" for n, v in zip(door["candidates"], door["heldout"], strict=True)) or "none"


def _p(v: float) -> str:
    return f"{100 * v:.1f}%"


def section(res: dict[str, Any]) -> list[str]:
    """The Markdown section, between its markers."""
    office, chain = res["doors"]["door_office"], res["doors"]["door_chain"]
    worst = max(office["errors"])
    worst_h = int(np.argmax(office["errors"]))
    flat_ok = chain["kind"] == "flat" and chain["inside"] >= FLAT_MIN_SLOTS
    lines = [
        BEGIN,
        "## Time of day: office hours and a stationary door",
        "",
        f"`dynmap simulate office-days`: a standing robot sees the doors office 4 s every 10 min for "
        f"{res['days']} days from Monday 00:00 {OFFICE_TIMEZONE}; `door_office` is closed at night, opened about "
        "08:00 and closed about 18:00 (±20 min), by day a chain (mean closed 12 min, open 48 min); `door_chain` "
        "is a stationary chain (mean closed 30 min, open 30 min). Processed with `--time-profile hours "
        f'--timezone {OFFICE_TIMEZONE}` (docs/markov.md, "Time of day"). Occupancy is the share of the hour a '
        "door is closed; the truth per hour is the door model's expectation (`.truth.json`, `hourly`).",
        "",
        f"**Office-hours door** (area {office['area']}, {office['cells']} cells): the model chosen is "
        f"**{office['chosen']}**. The candidates, simplest first, and their held-out log-likelihood (fitted on the "
        "even local dates, scored on the odd ones and back; the simplest within one standard error of the best "
        f"wins): {_cands(office)}. Largest error of its hourly occupancy against the expected occupancy "
        f"{worst:.3f} (at {worst_h:02d}:00), target ≤ {TARGET_HOUR_ERROR}: "
        f"{'met' if worst <= TARGET_HOUR_ERROR else '**not met**'}.",
        "",
        "| hour | " + " | ".join(f"{h:02d}" for h in range(24)) + " |",
        "|---|" + "---|" * 24,
        "| truth | " + " | ".join(f"{v:.2f}" for v in res["truth_hourly"]["door_office"]) + " |",
        "| model | " + " | ".join(f"{v:.2f}" for v in office["model_hourly"]) + " |",
        "| these 4 days | " + " | ".join(f"{v:.2f}" for v in res["truth_seen"]["door_office"]) + " |",
        "| slot (pooled) | " + " | ".join(f"{v:.2f}" for v in office["slot_hourly"]) + " |",
        "",
        'The truth a predictor is measured against is the *expected* occupancy of each hour (row "truth": the '
        "door model's closed share of that hour over 2000 simulated days): what a prediction for a future day "
        'should say. The row "these 4 days" is the *realised* closed share of each hour over the simulated days: '
        "four draws of a door that changes about every 10 to 50 minutes by day, so an hour's realised share scatters "
        f"around the expectation. Against it the model's largest error is {max(office['errors_seen']):.3f} (at "
        f"{int(np.argmax(office['errors_seen'])):02d}:00). The pooled slots alone (each hour on its own, pooled "
        "toward the whole day) are off the expected occupancy by up to "
        f"{max(abs(a - b) for a, b in zip(office['slot_hourly'], res['truth_hourly']['door_office'], strict=True)):.3f}"
        " and the realised one by up to "
        f"{max(abs(a - b) for a, b in zip(office['slot_hourly'], res['truth_seen']['door_office'], strict=True)):.3f}: "
        "a few effective looks an hour are too few for one hour alone; runs of hours share their looks.",
        "",
        f"**Stationary door** (area {chain['area']}): the model chosen is **{chain['chosen']}** ({_cands(chain)}); "
        f"its occupancy {chain['occupancy_day']:.3f} lies within the 90% interval of {chain['inside']} of the 24 "
        f"hourly slots (target: flat, and within at least {FLAT_MIN_SLOTS}): {'met' if flat_ok else '**not met**'}. "
        "The intervals count effective looks: successive looks of a chain are correlated, and the pairs of a slot "
        'count as n·(1 − ρ)/(1 + ρ) independent ones (docs/markov.md, "Effective looks"). With well-calibrated 90% '
        "intervals about 21.6 of 24 slots hold a flat truth; the bar of 20 fails a calibrated profile with "
        "probability 0.09 (binomial, 24 slots at 0.9).",
        "",
        "| hour | " + " | ".join(f"{h:02d}" for h in range(24)) + " |",
        "|---|" + "---|" * 24,
        "| truth | " + " | ".join(f"{v:.2f}" for v in res["truth_hourly"]["door_chain"]) + " |",
        "| these 4 days | " + " | ".join(f"{v:.2f}" for v in res["truth_seen"]["door_chain"]) + " |",
        "| slot (pooled) | " + " | ".join(f"{v:.2f}" for v in chain["slot_hourly"]) + " |",
        "",
    ]
    pr = res["prediction"]
    lines += [
        f"**Prediction** from the maps of days 1-3 merged, after each of the {pr['visits']} visits of day 4 "
        "(the door's state at the visit is what the robot saw): misclassification of the door's state later.",
        "",
        "| door | after | model (periodic, relaxed from the last state) | stationary chain | as last seen | "
        "model below both |",
        "|---|---|---|---|---|---|",
    ]
    met_all = True
    for name in ("door_office", "door_chain"):
        for hz, row in pr[name].items():
            below = row["model"] < row["stationary chain"] and row["model"] < row["as last seen"]
            if name == "door_office":
                met_all &= below
            lines.append(
                f"| `{name}` | {hz} | {_p(row['model'])} | {_p(row['stationary chain'])} | "
                f"{_p(row['as last seen'])} | {'yes' if below else 'no'} |"
            )
    e2e = pr["predict_e2e"]
    lines += [
        "",
        f"Target (office door, both horizons): {'met' if met_all else '**not met**'}. For the stationary door "
        "no predictor can beat chance by much past the chain's memory (a flat model relaxed from the last state is "
        "a stationary chain, at the slot's rate here); the target is the office door's. `dynmap predict` on the "
        "same map at "
        f"{e2e['at']} gives the doors' areas "
        + ", ".join(f"{a['id']}: {a['occupancy']:.3f} (periodic {a['periodic_occupancy']:.3f})" for a in e2e["areas"])
        + ".",
        "",
    ]
    ex = res["exact"]
    lines += [
        f"**Exactness**: the {res['days']} day logs processed one by one and merged against one run over the whole "
        f"log: {ex['layers'] - ex['differ']} of {ex['layers']} per-slot and pair layers identical"
        + (f" ({ex['cells']} cells differ; first: {', '.join(ex['first'])})" if ex["differ"] else "")
        + f"; observed times within {ex['t_diff_s']:.1e} s. Target: {'met' if ex['differ'] == 0 else '**not met**'}.",
        "",
        "**Real logs** (no multi-day real log is at hand: this checks that the profile works end to end and "
        "stays sane, with every slot pooled toward the whole day):",
        "",
        "| log | dynamic areas | with a profile | slots with data | largest slot rate / whole-day rate | "
        "occupancies within 0..1 |",
        "|---|---|---|---|---|---|",
    ]
    for r in res["real"]:
        if "absent" in r:
            lines.append(f"| {r['name']} | absent ({r['absent']}) | | | | |")
            continue
        lines.append(
            f"| {r['name']} | {r['areas']} | {r['profiled']} | {r['slots_with_data']} | "
            f"{r['max_rate_ratio']:.2f} | {'yes' if r['occupancy_in_range'] else 'no'} |"
        )
    lines += ["", END]
    return lines


def splice(doc: Path, lines: list[str]) -> None:
    """Put the section into ``doc`` (replacing the one between the markers, or at the end)."""
    splice_marked(doc, lines, BEGIN, END)
