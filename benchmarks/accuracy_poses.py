"""The imperfect-poses section of ``docs/accuracy.md`` (``python -m benchmarks.accuracy --section poses``).

The driving scenario is simulated with the localisation-noise model on
(``dynmap simulate drive --pose-noise amcl``) and processed by the Markov
estimator without and with ``--refine-poses``; measured as the rest of
``make accuracy`` (wall false positives, door interval errors), plus the dynamic
areas along a static wall: areas (``report.json``) whose centroid lies within
0.3 m of a wall and farther than 0.5 m from every door, box and person's path.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.accuracy import CACHE, TARGETS, _f, _seg_distance, measure
from benchmarks.sections import splice_marked
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.sim import simulate_to
from dynmap_cli.sim.localisation import MODELS

BEGIN = "<!-- poses: written by python -m benchmarks.accuracy --section poses -->"
END = "<!-- /poses -->"
#: name, scenario, duration (s), scan rate, noise model
NOISY = [("drive-noise-600s", "drive", 600.0, 10.0, "amcl"), ("drive-noise-3600s", "drive", 3600.0, 10.0, "amcl")]
RUNS = {"markov": False, "markov --refine-poses": True}


def wall_areas(report: dict[str, Any], truth: dict[str, Any]) -> int:
    """Dynamic areas along a static wall (module docstring)."""
    moving = [(d["a"], d["b"]) for d in truth["doors"]]
    for bx in truth["boxes"]:
        x0, y0, x1, y1 = bx["rect"]
        c = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
        moving += [(c[i], c[(i + 1) % 4]) for i in range(4)]
    for p in truth["people"]:
        moving += [(p["path"][i], p["path"][i + 1]) for i in range(len(p["path"]) - 1)]
    n = 0
    for area in report.get("areas", []):
        px, py = np.array([area["centroid"][0]]), np.array([area["centroid"][1]])
        near_wall = min(float(_seg_distance(px, py, a, b)[0]) for a, b in truth["walls"]) <= 0.3
        near_moving = min((float(_seg_distance(px, py, a, b)[0]) for a, b in moving), default=math.inf) <= 0.5
        n += int(near_wall and not near_moving)
    return n


def run() -> dict[str, dict[str, Any]]:
    """Simulate (cached), process and measure every noisy scenario."""
    CACHE.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    for name, scenario, duration, rate, noise in NOISY:
        log = CACHE / f"{name}.bag"
        truth_file = CACHE / f"{name}.bag.truth.json"
        if not (log.exists() and truth_file.exists()):
            simulate_to(scenario, log, fmt="ros1", duration=duration, scan_rate=rate, pose_noise=noise, overwrite=True)
        truth = json.loads(truth_file.read_text())
        results[name] = {}
        for run_name, refine in RUNS.items():
            out = CACHE / f"{name}-{'refined' if refine else 'plain'}"
            r = process([log], out, build_config(), overwrite=True, refine_poses=refine).report
            res = measure(out, truth, "markov", scenario)
            res["wall_areas"] = wall_areas(r, truth)
            res["rtf"] = r["timing"]["realtime_factor"]
            res["corrections"] = r.get("refine_poses")
            results[name][run_name] = res
            print(name, run_name, res["wall_fp"], res["wall_areas"], flush=True)
    return results


def section(results: dict[str, dict[str, Any]]) -> list[str]:
    """The Markdown section, between its markers."""
    m = MODELS["amcl"]
    lines = [
        BEGIN,
        "## Imperfect poses: localisation noise",
        "",
        f"The driving scenario with `--pose-noise amcl`: `map -> odom` carries a localiser's errors "
        f"({100 * m.sigma_xy:.0f} cm and {math.degrees(m.sigma_yaw):.1f} deg per axis, new errors "
        f"{m.rate:g} times a second, a jump of {m.jump_sigmas:g} sigma with probability {m.jump_probability:g} "
        "per update). Targets: wall false positives <= 0.5%, door errors <= 10% (doors seen changing at least "
        "4 times), no dynamic area along a static wall (an area of `report.json` whose centroid is within "
        "0.3 m of a wall and farther than 0.5 m from every door, box and path). The drive of 600 s sees "
        "the east door change about 40 times: the spread of a rate estimated from 40 changes is about "
        "16% (1/sqrt(40)), more than the door target; the drive of 3600 s is the driving scenario of "
        "`drive-3600s` with the noise on.",
        "",
        "| scenario | run | wall cells | wall false positives | largest door error | lowest door recall | "
        "areas along a wall | corrections median / p95 / max (cm) | (deg) | real-time factor | targets met |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, runs in results.items():
        for run_name, res in runs.items():
            doors = [d for d in res["doors"] if d["observed_changes"] >= 4]
            err = max((d["rel_error"] for d in doors), default=math.nan)
            rec = min((d["recall"] for d in doors), default=math.nan)
            c = res.get("corrections") or {}
            tr, rot = c.get("translation_m"), c.get("rotation_deg")
            cm = "/".join(f"{100 * tr[k]:.1f}" for k in ("median", "p95", "max")) if tr else "-"
            deg = "/".join(f"{rot[k]:.2f}" for k in ("median", "p95", "max")) if rot else "-"
            ok = res["wall_fp"] <= TARGETS["wall_fp"] and err <= TARGETS["rel_error"] and res["wall_areas"] == 0
            lines.append(
                f"| `{name}` | {run_name} | {res['wall_cells']} | {_f(res['wall_fp'], True)} | {_f(err, True)} | "
                f"{_f(rec)} | {res['wall_areas']} | {cm} | {deg} | {res['rtf']} | {'yes' if ok else '**no**'} |"
            )
    lines += ["", END]
    return lines


def splice(doc: Path, lines: list[str]) -> None:
    """Put the section into ``doc`` (replacing the one between the markers, or at the end)."""
    splice_marked(doc, lines, BEGIN, END)
