"""Calibration of the areas' 90% intervals: the "Calibration" section of docs/accuracy.md.

Every case is a door scenario simulated over :data:`SEEDS` seeds and processed with the
default (Markov) estimator.  For each door the area that holds most of the door leaf's cells
is its area; the door is *covered* when its true mean time between changes lies inside the
area's 90% interval of the time until change.  The true time is the chain's mean for the
Markov doors of ``doors-markov`` and ``patrol`` and the realised mean interval of the log for
the other scenarios.  Also reported: the mean relative interval width (high - low) / truth, so
that coverage is not bought with uselessly wide intervals, and the same for the few-change
doors (2-6 changes seen by the area: within small gaps and across them).

The patrol cases are the revisits: one log of the patrolling robot, and the same visits
written as one log per visit (``dynmap simulate patrol --split-visits``), each processed
alone and merged in time order as ``dynmap merge`` does (:func:`dynmap_cli.mapping.sessions.combine`
and :func:`~dynmap_cli.mapping.sessions.finish`, in memory: the per-visit map folders with their
figures would cost more than the mapping).  The section also shows the intervals of the areas
of a real log, the leg_tracker stationary demo.

``make accuracy`` writes the section with the rest of docs/accuracy.md;
``python -m benchmarks.calibration`` runs only the sweep and replaces only this section.
Runs go through a process pool of :data:`JOBS` workers.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.scenarios import DATA, ROOT
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.area_posterior import REGULAR_MIN_DOF, rate_posterior, time_until_change
from dynmap_cli.core.areas import find_areas
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.mapping.checkpoint import Checkpoint
from dynmap_cli.mapping.run import MappingRun
from dynmap_cli.mapping.sessions import Partial, combine, finish
from dynmap_cli.sim import simulate_to

CACHE = Path(__file__).resolve().parent / ".cache" / "calibration"
ROWS = CACHE / "rows"
SEEDS = 20
JOBS = 2
LEVEL_TARGET = (0.85, 0.95)
FEW_TARGET = 0.80
FEW = (2, 6)
HEADER = "## Calibration of the 90% intervals"
#: the fewest changes a cell for the regularity test of the dispersion: 2·(ν + 1) + 1, ν its least degrees of freedom
REGULAR_CHANGES = round(2 * (REGULAR_MIN_DOF + 1) + 1)

#: case, scenario, duration (s), scan rate (1/s; None: the scenario's), what, runs ("one log" or "visits merged")
CASES: list[tuple[str, str, float, float | None, str, str]] = [
    ("doors-markov-120s", "doors-markov", 120.0, 5.0, "Markov doors (20 s, 60 s), a short run: few changes", "one log"),
    ("doors-markov-300s", "doors-markov", 300.0, 5.0, "Markov doors (20 s, 60 s)", "one log"),
    ("doors-markov-1200s", "doors-markov", 1200.0, 5.0, "Markov doors (20 s, 60 s), a long run", "one log"),
    (
        "doors-60s",
        "doors",
        60.0,
        5.0,
        "the doors sample's office (about 6 s and 18 s, ±20%), a short run",
        "one log",
    ),
    ("doors-180s", "doors", 180.0, 5.0, "the doors sample's office (about 6 s and 18 s, ±20%)", "one log"),
    (
        "rooms-600s",
        "rooms",
        600.0,
        2.0,
        "thesis Figure 4.6 seen from room A (doors 120 s and 30 s, ±20%)",
        "one log",
    ),
    (
        "patrol-1h",
        "patrol",
        3600.0,
        None,
        "patrol: Markov doors (180 s, 600 s) seen 4 s every 90 s, one log",
        "one log",
    ),
    (
        "patrol-1h-visits",
        "patrol",
        3600.0,
        None,
        "the same patrol as one log per visit, merged",
        "visits merged",
    ),
]
#: the real log whose areas' intervals the section shows
REAL_LOG = DATA / "real" / "bags" / "leg_tracker" / "demos__demo_stationary_simple_environment.bag"


def _merged_visits(folder: Path, tmp: Path) -> tuple[dict[str, Any], Any, Any]:
    """The visit logs in ``folder``, each mapped alone, merged in time order as ``dynmap merge`` does."""
    cfg = build_config(estimator="markov")
    parts = []
    for log in sorted(p for p in folder.iterdir() if p.suffix == ".bag"):
        r = MappingRun([log], cfg, checkpoint=Checkpoint(tmp / "ckpt")).run()
        assert r.live is not None
        source = {"path": str(log), "parameters": cfg.as_dict(), "report": {}, "keys": [str(log)]}
        parts.append(Partial(r.live, r.live_events, [source]))
    parts.sort(key=lambda q: q.live.last_scan_ns or -1)
    whole = functools.reduce(combine, parts)
    merged, _cfg, _beside = finish(whole)
    return dict(merged.layers), merged.geometry, whole.events


def _one(job: tuple[str, str, float, float | None, str, int]) -> list[dict[str, Any]]:
    """Simulate and process one (case, seed); one row per door."""
    case, scenario, duration, rate, runs, seed = job
    with tempfile.TemporaryDirectory(dir=CACHE) as tmp:
        log = Path(tmp) / ("visits" if runs == "visits merged" else "run.bag")
        split = runs == "visits merged"
        simulate_to(scenario, log, fmt="ros1", duration=duration, scan_rate=rate, seed=seed, split_visits=split)
        truth = json.loads(Path(f"{log}.truth.json").read_text())
        if split:
            lay, geo, events = _merged_visits(log, Path(tmp))
        else:  # what `dynmap process` maps, without writing the folder and its figures
            r = MappingRun([log], build_config(estimator="markov"), checkpoint=Checkpoint(Path(tmp) / "ckpt")).run()
            assert r.state is not None
            lay, geo, events = dict(r.state.layers), r.state.geometry, r.live_events
        areas, labels = find_areas(lay, geo, "markov", 86_400_000, event_log=events)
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
            row: dict[str, Any] = {
                "case": case,
                "seed": seed,
                "door": d["name"],
                "true_s": true,
                "true_changes": d["changes"],
                "found": False,
            }
            if ids.size and true:
                a = areas[int(ids[np.argmax(counts)]) - 1]
                iv = a.time_until_change_interval_s
                if iv is not None and a.posterior is not None:
                    row.update(
                        found=True,
                        # the changes the area saw: within small gaps and across gaps (changed pairs)
                        changes=a.posterior["changes"] + a.posterior.get("changed_pairs", 0.0),
                        point_s=a.time_until_change_s,
                        low_s=iv[0],
                        high_s=iv[1],
                        covered=bool(iv[0] <= true <= iv[1]),
                        rel_width=(iv[1] - iv[0]) / true,
                        dispersion=a.posterior.get("dispersion", 1.0),
                    )
            rows.append(row)
    done = ROWS / f"{case}_{seed}.json"
    done.with_suffix(".tmp").write_text(json.dumps(rows))
    done.with_suffix(".tmp").replace(done)
    return rows


def run(seeds: int = SEEDS, jobs: int = JOBS, *, resume: bool = False) -> list[dict[str, Any]]:
    """Every case over ``seeds`` seeds; one row per (case, seed, door).

    Each (case, seed) keeps its rows in ``ROWS`` when it finishes; ``resume`` reuses those of
    an interrupted sweep of the same code, otherwise they are cleared first.  The long runs go last.
    """
    if not resume:
        shutil.rmtree(ROWS, ignore_errors=True)
    ROWS.mkdir(parents=True, exist_ok=True)
    todo = [(c, s, d, r, runs, seed) for c, s, d, r, _w, runs in CASES for seed in range(seeds)]
    todo.sort(key=lambda j: j[2] * (1.0 if j[3] is None else j[3]))  # scans to map
    left = [j for j in todo if not (ROWS / f"{j[0]}_{j[5]}.json").exists()]
    with ProcessPoolExecutor(jobs) as pool:
        list(pool.map(_one, left))
    order = {c: k for k, (c, *_rest) in enumerate(CASES)}
    rows = [
        row
        for j in sorted(todo, key=lambda j: (order[j[0]], j[5]))
        for row in json.loads((ROWS / f"{j[0]}_{j[5]}.json").read_text())
    ]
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


def _median(rows: list[dict[str, Any]], key: str) -> float:
    vals = [float(r[key]) for r in rows if r.get(key) is not None]
    return float(np.median(vals)) if vals else math.nan


def _same_as_one_log(rows: list[dict[str, Any]]) -> tuple[int, int]:
    """(equal, compared): door runs of the merged visits whose interval equals the one log's (same seed and door)."""
    one = {(r["seed"], r["door"]): r for r in rows if r["case"] == "patrol-1h" and r["found"]}
    merged = [r for r in rows if r["case"] == "patrol-1h-visits" and r["found"] and (r["seed"], r["door"]) in one]

    def same(a: dict[str, Any], b: dict[str, Any]) -> bool:
        return all(math.isclose(a[k], b[k], rel_tol=1e-9) for k in ("point_s", "low_s", "high_s"))

    return sum(same(r, one[(r["seed"], r["door"])]) for r in merged), len(merged)


def _oracle(rows: list[dict[str, Any]]) -> float:
    """Coverage of the interval an observer of every change would give: Gamma(n + 1/2, T), n the door's true changes.

    T is the case's duration.  Where the areas cover about as often as this, the estimator loses
    nothing to what it cannot see, and a shortfall from 90% is the chance of these seeds' chains.
    """
    duration = {c: d for c, _s, d, *_rest in CASES}
    hits = []
    for r in rows:
        if r.get("true_changes") is None or r["case"] not in duration:
            continue
        med, lo, hi = rate_posterior(np.array([float(r["true_changes"])]), np.array([duration[r["case"]]]))
        _t, iv = time_until_change((float(med[0]), float(lo[0]), float(hi[0])))
        hits.append(iv is not None and iv[0] <= r["true_s"] <= iv[1])
    return sum(hits) / len(hits) if hits else math.nan


def section(rows: list[dict[str, Any]], seeds: int = SEEDS, real: list[str] | None = None) -> list[str]:
    """The Markdown section of docs/accuracy.md; ``real``: the lines of :func:`real_lines`."""
    found = [r for r in rows if r["found"]]
    few = [r for r in found if FEW[0] <= r["changes"] <= FEW[1]]
    lines = [
        HEADER,
        "",
        f"Written by `benchmarks/calibration.py` (part of `make accuracy`). Each case is simulated with {seeds} "
        "seeds by `dynmap simulate` and processed with the default (Markov) estimator. A door's area is the "
        "dynamic area holding most of its leaf's cells; the door is covered when its true mean time between "
        "changes lies inside the area's 90% interval of the time until change (the chain's mean for the Markov "
        "doors of `doors-markov` and `patrol`; the realised mean interval for the other scenarios). Width: "
        "(high - low) / truth. Area changes: the changes the area's median cell saw within small gaps plus "
        f"those it saw across gaps (changed observation pairs); few changes: {FEW[0]}-{FEW[1]} of them. True "
        "changes: the door's changes in the log; area / true changes: their ratio per run. Point / truth: the "
        "area's time until change over the true time (median over the seeds). Oracle covered: how often the "
        "interval of an observer of every change covers (Gamma(n + 1/2, T) with n the door's true changes and T "
        "the log's duration): where the areas cover as often, they lose nothing to what the laser cannot see, "
        "and a shortfall from 90% is the chance of these seeds' chains. The area's posterior counts its "
        "median cell's changes and observed time, and its interval follows the dispersion φ of the dwell times "
        'its cells saw (docs/markov.md, "Dispersion"; φ: the median over the seeds). `patrol-1h-visits` is '
        "the log of "
        "`patrol-1h` written as one log per visit (`--split-visits`), each visit mapped alone and the maps "
        "merged in time order as `dynmap merge` does.",
        "",
        "| case | what | door | found / runs | area changes (median, range) | true changes (median) "
        "| area / true changes (median) | point / truth (median) | φ | covered | oracle covered | mean width "
        "| few changes: doors | covered | mean width |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    what = {c: w for c, _s, _d, _r, w, _runs in CASES}
    for case in [c for c, *_ in CASES] + sorted({r["case"] for r in rows} - set(what)):
        for door in sorted({r["door"] for r in rows if r["case"] == case}):
            mine = [r for r in rows if r["case"] == case and r["door"] == door]
            hit = [r for r in mine if r["found"]]
            cov, width, _n = _share(hit)
            fcov, fwidth, fn = _share([r for r in hit if FEW[0] <= r["changes"] <= FEW[1]])
            ch = [r["changes"] for r in hit]
            span = f"{np.median(ch):.0f} ({min(ch):.0f}-{max(ch):.0f})" if ch else "-"
            ratio = [r["point_s"] / r["true_s"] for r in hit if r.get("point_s") is not None]
            true_n = _median(mine, "true_changes")
            seen = [r["changes"] / r["true_changes"] for r in hit if r.get("true_changes")]
            phi = _median(hit, "dispersion")
            lines.append(
                f"| `{case}` | {what.get(case, '')} | {door} | {len(hit)} / {len(mine)} | {span} | "
                f"{'-' if math.isnan(true_n) else f'{true_n:.0f}'} | "
                f"{_x(float(np.median(seen))) if seen else '-'} | "
                f"{_x(float(np.median(ratio))) if ratio else '-'} | {_x(phi)} | {_pct(cov)} | {_pct(_oracle(hit))} | "
                f"{_x(width)} | {fn} | {_pct(fcov)} | {_x(fwidth)} |"
            )
    cov, width, n = _share(found)
    fcov, fwidth, fn = _share(few)
    markov = [r for r in found if r["case"].startswith(("doors-markov", "patrol"))]
    mcov, mwidth, mn = _share(markov)
    near = [r for r in found if not r["case"].startswith(("doors-markov", "patrol"))]
    ncov, nwidth, nn = _share(near)
    ok_all = LEVEL_TARGET[0] <= cov <= LEVEL_TARGET[1]
    ok_few = fcov >= FEW_TARGET
    lines += [
        "",
        f"- Overall: {_pct(cov)} of {n} found doors covered (target {_pct(LEVEL_TARGET[0])}-"
        f"{_pct(LEVEL_TARGET[1])}: {'met' if ok_all else 'NOT met'}), mean width {_x(width)}; "
        f"{len(rows) - n} door runs without an area.",
        f"- Few changes ({FEW[0]}-{FEW[1]} seen): {_pct(fcov)} of {fn} covered (target at least "
        f"{_pct(FEW_TARGET)}: {'met' if ok_few else 'NOT met'}), mean width {_x(fwidth)}.",
        f"- Markov-chain doors only (`doors-markov` and `patrol`: exponential dwells): {_pct(mcov)} "
        f"of {mn} covered, mean width {_x(mwidth)}. The other doors change nearly periodically (±20%): "
        f"{_pct(ncov)} of {nn} covered, mean width {_x(nwidth)}. Their counts vary far less than a Markov "
        f"chain's; where an area saw enough of their dwells ({REGULAR_CHANGES} changes or more) φ narrows its "
        "interval, with "
        "fewer the interval stays about that of a chain.",
    ]
    equal, compared = _same_as_one_log(rows)
    if compared:
        lines.append(
            f"- Merged visits against the one log (`patrol-1h-visits` against `patrol-1h`, same seed and door): "
            f"{equal} of {compared} door runs have the same point and interval."
        )
    lines += [
        "- Not in the sweep: the `drive` scenario (one run is an hour of a driving robot; its doors are "
        "scored in the sections above).",
        "",
    ]
    return lines + (real or [])


def real_areas(log: Path = REAL_LOG) -> list[dict[str, Any]] | None:
    """The areas (as ``dynmap areas --json`` lists them) of the real log, or None when it is absent."""
    if not log.exists():
        return None
    with tempfile.TemporaryDirectory(dir=CACHE) as tmp:
        out = Path(tmp) / "out"
        process([log], out, build_config(estimator="markov", fixed_frame="laser"))
        m = load_map(out / "map.yaml")
        areas, _labels = find_areas(m.layers(), m.geometry, "markov", 86_400_000, event_log=m.events)
    return [a.as_dict() for a in areas]


def real_lines(areas: list[dict[str, Any]] | None, log: Path = REAL_LOG) -> list[str]:
    """What the intervals look like on a real log: every area's point against its own interval."""
    head = ["### The intervals on a real log", ""]
    if areas is None:
        return [*head, f"The leg_tracker demo is absent ({log}); not run.", ""]
    with_iv = [a for a in areas if a.get("time_until_change_interval_s")]
    inside = [
        a
        for a in with_iv
        if a["time_until_change_interval_s"][0] <= a["time_until_change_s"] <= a["time_until_change_interval_s"][1]
    ]
    rates_inside = sum(
        all(
            r is None or r[0] is None or not math.isfinite(r[0]) or r[1] <= r[0] <= r[2]
            for r in (a["lambda_e"], a["lambda_x"])
        )
        for a in areas
    )
    lines = [
        *head,
        f"`dynmap process` of `{log.name}` (leg_tracker, `--fixed-frame laser`; people walking in front of a "
        f"standing laser): {len(areas)} dynamic areas, {len(with_iv)} with an interval of the time until change. "
        f"{len(inside)} of {len(with_iv)} points lie inside their own interval, and {rates_inside} of "
        f"{len(areas)} areas have λe and λx inside theirs (`tests/test_area_posterior_real.py` checks both). "
        "Width: (high - low) / point.",
        "",
        "| class | areas | counts | area changes (median) | observed s (median) | time until change s "
        "(median) | width (median, range) |",
        "|---|---|---|---|---|---|---|",
    ]
    for kind in sorted({a["kind"] for a in with_iv}):
        mine = [a for a in with_iv if a["kind"] == kind]
        w = [
            (a["time_until_change_interval_s"][1] - a["time_until_change_interval_s"][0]) / a["time_until_change_s"]
            for a in mine
        ]
        counts = sorted({a["posterior"]["counts"] for a in mine if a.get("posterior")})
        ch = [a["posterior"]["changes"] for a in mine if a.get("posterior")]
        obs = [a["posterior"]["observed_s"] for a in mine if a.get("posterior")]
        t = [a["time_until_change_s"] for a in mine]
        lines.append(
            f"| {kind} | {len(mine)} | {'; '.join(counts)} | {np.median(ch):.0f} | {np.median(obs):.1f} | "
            f"{np.median(t):.2f} | {np.median(w):.2f} ({min(w):.2f}-{max(w):.2f}) |"
        )
    big = max(areas, key=lambda a: a["cells"])
    iv = big.get("time_until_change_interval_s")
    if iv:
        p = big.get("posterior") or {}
        lines += [
            "",
            f"The largest area ({big['cells']} cells, {big['kind']}): time until change "
            f"{big['time_until_change_s']:.2f} s, 90% interval {iv[0]:.2f}-{iv[1]:.2f} s, from "
            f"{p.get('changes', math.nan):.0f} changes in {p.get('observed_s', math.nan):.1f} s observed "
            f"({p.get('counts', '')}).",
        ]
    return [*lines, ""]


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
    parser.add_argument(
        "--rows",
        type=Path,
        help="write the section from the rows (results.json) of an earlier sweep instead of running it",
    )
    parser.add_argument(
        "--resume", action="store_true", help="reuse the finished runs of an interrupted sweep of the same code"
    )
    args = parser.parse_args()
    rows = json.loads(args.rows.read_text()) if args.rows else run(args.seeds, resume=args.resume)
    splice(args.docs / "accuracy.md", section(rows, args.seeds, real_lines(real_areas())))
    print(f"wrote the calibration section of {args.docs / 'accuracy.md'}")
    shutil.rmtree(CACHE / "tmp", ignore_errors=True)


if __name__ == "__main__":
    main()
