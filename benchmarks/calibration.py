"""Calibration of the areas' 90% intervals: the "Calibration" section of docs/accuracy.md.

Every case is a door scenario simulated over :data:`SEEDS` seeds and processed with the
default (Markov) estimator.  For each door the area that holds most of the door leaf's cells
is its area; the door is *covered* when its true mean time between changes lies inside the
area's 90% interval of the time until change.  The true time is the chain's mean for the
Markov doors of ``doors-markov`` and the realised mean interval of the log for the other
scenarios.  Also reported: the mean relative interval width (high - low) / truth, so that
coverage is not bought with uselessly wide intervals, and the same for the few-change doors
(2-6 changes seen by the area).

``make accuracy`` writes the section with the rest of docs/accuracy.md;
``python -m benchmarks.calibration`` runs only the sweep and replaces only this section.
Runs go through a process pool of :data:`JOBS` workers.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.scenarios import ROOT
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.areas import find_areas
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.sim import simulate_to

CACHE = Path(__file__).resolve().parent / ".cache" / "calibration"
SEEDS = 20
JOBS = 2
LEVEL_TARGET = (0.85, 0.95)
FEW_TARGET = 0.80
FEW = (2, 6)
HEADER = "## Calibration of the 90% intervals"

#: case, scenario, duration (s), scan rate (1/s), what
CASES = [
    ("doors-markov-120s", "doors-markov", 120.0, 5.0, "Markov doors (20 s, 60 s), a short run: few changes"),
    ("doors-markov-300s", "doors-markov", 300.0, 5.0, "Markov doors (20 s, 60 s)"),
    ("doors-markov-1200s", "doors-markov", 1200.0, 5.0, "Markov doors (20 s, 60 s), a long run"),
    ("doors-60s", "doors", 60.0, 5.0, "the doors sample's office (about 6 s and 18 s, ±20%), a short run"),
    ("doors-180s", "doors", 180.0, 5.0, "the doors sample's office (about 6 s and 18 s, ±20%)"),
    ("rooms-600s", "rooms", 600.0, 2.0, "thesis Figure 4.6 seen from room A (doors 120 s and 30 s, ±20%)"),
]


def _one(job: tuple[str, str, float, float, int]) -> list[dict[str, Any]]:
    """Simulate and process one (case, seed); one row per door."""
    case, scenario, duration, rate, seed = job
    with tempfile.TemporaryDirectory(dir=CACHE) as tmp:
        log = Path(tmp) / "run.bag"
        simulate_to(scenario, log, fmt="ros1", duration=duration, scan_rate=rate, seed=seed)
        truth = json.loads(Path(f"{log}.truth.json").read_text())
        out = Path(tmp) / "out"
        process([log], out, build_config(estimator="markov"))
        m = load_map(out / "map.yaml")
        lay = m.layers()
        areas, labels = find_areas(lay, m.geometry, m.made_by, 86_400_000)
        geo = m.geometry
        xs = geo.x0 + (np.arange(geo.width) + 0.5) * geo.resolution
        ys = geo.y0 + (np.arange(geo.height) + 0.5) * geo.resolution
        gx, gy = np.meshgrid(xs, ys)
        rows = []
        for d in truth["doors"]:
            true = d.get("model_mean_interval_s", d["true_mean_interval_s"])
            (ax, ay), (bx, by) = d["a"], d["b"]
            dx, dy = bx - ax, by - ay
            t = np.clip(((gx - ax) * dx + (gy - ay) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
            leaf = np.hypot(gx - (ax + t * dx), gy - (ay + t * dy)) <= geo.resolution
            if not ((lay["t_occ"] + lay["t_free"])[leaf] > 0).any():
                continue  # a door the robot never sees (rooms: the door between B and C)
            ids, counts = np.unique(labels[leaf & (labels > 0)], return_counts=True)
            row: dict[str, Any] = {"case": case, "seed": seed, "door": d["name"], "true_s": true, "found": False}
            if ids.size and true:
                a = areas[int(ids[np.argmax(counts)]) - 1]
                iv = a.time_until_change_interval_s
                if iv is not None and a.posterior is not None:
                    row.update(
                        found=True,
                        changes=a.posterior["changes"],
                        point_s=a.time_until_change_s,
                        low_s=iv[0],
                        high_s=iv[1],
                        covered=bool(iv[0] <= true <= iv[1]),
                        rel_width=(iv[1] - iv[0]) / true,
                    )
            rows.append(row)
        return rows


def run(seeds: int = SEEDS, jobs: int = JOBS) -> list[dict[str, Any]]:
    """Every case over ``seeds`` seeds; one row per (case, seed, door)."""
    CACHE.mkdir(parents=True, exist_ok=True)
    todo = [(c, s, d, r, seed) for c, s, d, r, _w in CASES for seed in range(seeds)]
    with ProcessPoolExecutor(jobs) as pool:
        rows = [row for part in pool.map(_one, todo) for row in part]
    (CACHE / "results.json").write_text(json.dumps(rows, indent=1))
    return rows


def _share(rows: list[dict[str, Any]]) -> tuple[float, float, int]:
    """(coverage, mean relative width, doors) of the found rows."""
    if not rows:
        return math.nan, math.nan, 0
    return (
        sum(r["covered"] for r in rows) / len(rows),
        float(np.mean([r["rel_width"] for r in rows])),
        len(rows),
    )


def _pct(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{100 * v:.0f}%"


def _x(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{v:.2f}"


def section(rows: list[dict[str, Any]], seeds: int = SEEDS) -> list[str]:
    """The Markdown section of docs/accuracy.md."""
    found = [r for r in rows if r["found"]]
    few = [r for r in found if FEW[0] <= r["changes"] <= FEW[1]]
    lines = [
        HEADER,
        "",
        f"Written by `benchmarks/calibration.py` (part of `make accuracy`). Each case is simulated with {seeds} "
        "seeds by `dynmap simulate` and processed with the default (Markov) estimator. A door's area is the "
        "dynamic area holding most of its leaf's cells; the door is covered when its true mean time between "
        "changes lies inside the area's 90% interval of the time until change (the Markov doors' chain mean; "
        "the realised mean interval for the other scenarios). Width: (high - low) / truth. Few changes: the "
        f"area counted {FEW[0]}-{FEW[1]} changes. The area's posterior counts its median cell's changes and "
        "observed time (docs/markov.md).",
        "",
        "| case | what | door | found / runs | area changes (median, range) | covered | mean width "
        "| few changes: doors | covered | mean width |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    what = {c: w for c, _s, _d, _r, w in CASES}
    for case, *_ in CASES:
        for door in sorted({r["door"] for r in rows if r["case"] == case}):
            mine = [r for r in rows if r["case"] == case and r["door"] == door]
            hit = [r for r in mine if r["found"]]
            cov, width, _n = _share(hit)
            fcov, fwidth, fn = _share([r for r in hit if FEW[0] <= r["changes"] <= FEW[1]])
            ch = [r["changes"] for r in hit]
            span = f"{np.median(ch):.0f} ({min(ch):.0f}-{max(ch):.0f})" if ch else "-"
            lines.append(
                f"| `{case}` | {what[case]} | {door} | {len(hit)} / {len(mine)} | {span} | {_pct(cov)} | "
                f"{_x(width)} | {fn} | {_pct(fcov)} | {_x(fwidth)} |"
            )
    cov, width, n = _share(found)
    fcov, fwidth, fn = _share(few)
    markov = [r for r in found if r["case"].startswith("doors-markov")]
    mcov, mwidth, mn = _share(markov)
    ok_all = LEVEL_TARGET[0] <= cov <= LEVEL_TARGET[1]
    ok_few = fcov >= FEW_TARGET
    lines += [
        "",
        f"- Overall: {_pct(cov)} of {n} found doors covered (target {_pct(LEVEL_TARGET[0])}-"
        f"{_pct(LEVEL_TARGET[1])}: {'met' if ok_all else 'NOT met'}), mean width {_x(width)}; "
        f"{len(rows) - n} door runs without an area.",
        f"- Few changes ({FEW[0]}-{FEW[1]} seen): {_pct(fcov)} of {fn} covered (target at least "
        f"{_pct(FEW_TARGET)}: {'met' if ok_few else 'NOT met'}), mean width {_x(fwidth)}.",
        f"- Markov doors only (the model the interval assumes): {_pct(mcov)} of {mn} covered, mean width "
        f"{_x(mwidth)}. The other doors change nearly periodically (±20%), so their counts vary less than a "
        "Markov chain's and their intervals cover more often than 90%.",
        "- Not in the sweep: the `drive` scenario (one run is an hour of a driving robot) and a patrol "
        "scenario (none in this version of `dynmap simulate`).",
        "",
    ]
    return lines


def splice(doc: Path, lines: list[str]) -> None:
    """Replace this section of ``doc`` (or insert it before the leg_tracker section, else at the end)."""
    text = doc.read_text(encoding="utf-8").split("\n")
    if HEADER in text:
        start = text.index(HEADER)
        end = next((i for i in range(start + 1, len(text)) if text[i].startswith("## ")), len(text))
    else:
        anchor = "## Real people: the leg_tracker stationary demo"
        start = end = text.index(anchor) if anchor in text else len(text)
    doc.write_text("\n".join(text[:start] + lines + text[end:]), encoding="utf-8")


def main() -> None:
    """Run the sweep and replace its section of docs/accuracy.md."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--docs", type=Path, default=ROOT / "docs")
    parser.add_argument("--seeds", type=int, default=SEEDS)
    args = parser.parse_args()
    rows = run(args.seeds)
    splice(args.docs / "accuracy.md", section(rows, args.seeds))
    print(f"wrote the calibration section of {args.docs / 'accuracy.md'}")
    shutil.rmtree(CACHE / "tmp", ignore_errors=True)


if __name__ == "__main__":
    main()
