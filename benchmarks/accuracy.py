"""``make accuracy``: both estimators on every scenario against its ground truth -> docs/accuracy.md.

Scenarios are simulated into ``benchmarks/.cache`` (not the bundled samples: longer, so
that every door changes many times).  Measures, per door: the true mean interval
between changes, each estimator's estimate (median over the door's cells) and its
relative error; door-cell recall; box and path detection; the false-positive rate on
wall cells and on free space away from moving things.  Also runs both estimators on
the leg_tracker stationary demo and draws them side by side, and the calibration sweep
of the areas' 90% intervals (:mod:`benchmarks.calibration`).
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from benchmarks import calibration
from benchmarks.scenarios import DATA, ROOT
from dynmap_cli.commands.batch import run_batch
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.areas import find_areas
from dynmap_cli.core.estimator import DEFAULT_REMOVE_TIME_MS
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.markov.moved import APPEARED, REMOVED, moved_layer
from dynmap_cli.core.markov.pairs import NB, changed_pairs
from dynmap_cli.core.markov.posterior import combined_estimates, mean_time_until_change
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.replay import compose
from dynmap_cli.sim import simulate_to
from dynmap_cli.sim.scenarios import ground_truth, make_scenario
from dynmap_cli.sim.world import Person, World, cast

CACHE = Path(__file__).resolve().parent / ".cache" / "accuracy"
REMOVE = DEFAULT_REMOVE_TIME_MS
TARGETS = {"rel_error": 0.10, "recall": 0.9, "wall_fp": 0.005}
#: people's paths (Markov, with its traffic layer): share of the swept and of the seen path cells that are dynamic
PATH_TARGETS = {"swept": 0.6, "seen": 0.9}
PATH_SCENARIOS = ("walking-120s", "drive-3600s")
#: moved objects (Markov, default parameters): share of the seen box outline in a moved-object area of the
#: right direction (docs/markov.md, "Moved objects")
MOVED_TARGET = 0.8
MOVED_SCENARIOS = ("box-removed-60s", "box-placed-60s")
#: and the driving robot with a localiser's pose errors (``--section poses``): no wall may become a moved object
MOVED_NOISY = ("drive-noise-600s", "drive", 600.0, 10.0, "amcl")

#: name, scenario, duration (s), scan rate, what it exercises
SCENARIOS = [
    ("doors-600s", "doors", 600.0, 5.0, "standing robot, two doors about 6 s and 18 s apart (3x)"),
    (
        "drive-3600s",
        "drive",
        3600.0,
        10.0,
        "robot driving a loop, drifting odometry corrected by map -> odom, "
        "doors about 5 s and 15 s apart, two people, a crate removed at half time",
    ),
    ("walking-120s", "walking", 120.0, 10.0, "standing robot, one person walking a path back and forth"),
    ("box-removed-60s", "box-removed", 60.0, 5.0, "standing robot, a box taken away at 30 s"),
    ("box-placed-60s", "box-placed", 60.0, 5.0, "standing robot, a box put down at 30 s"),
]
#: a moved object changes once: the Markov estimator maps it with --min-events 1
RUNS: dict[str, dict[str, Any]] = {
    "markov": {"estimator": "markov"},
    "markov (min-events 1)": {"estimator": "markov", "min_events": 1},
    "thesis": {"estimator": "thesis"},
}


def _seg_distance(
    px: NDArray[np.float64], py: NDArray[np.float64], a: list[float], b: list[float]
) -> NDArray[np.float64]:
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / max(length2, 1e-12), 0.0, 1.0)
    return np.asarray(np.hypot(px - (ax + t * dx), py - (ay + t * dy)))


def _centres(geo: GridGeometry) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    xs = geo.x0 + (np.arange(geo.width) + 0.5) * geo.resolution
    ys = geo.y0 + (np.arange(geo.height) + 0.5) * geo.resolution
    gx, gy = np.meshgrid(xs, ys)
    return gx, gy


def _near(geo: GridGeometry, segments: list[tuple[list[float], list[float]]], dist: float) -> NDArray[np.bool_]:
    gx, gy = _centres(geo)
    out = np.zeros(geo.shape, bool)
    for a, b in segments:
        out |= _seg_distance(gx, gy, a, b) <= dist
    return out


def _shrink(a: list[float], b: list[float], by: float) -> tuple[list[float], list[float]]:
    length = math.dist(a, b)
    f = min(by / length, 0.49) if length > 0 else 0.0
    return ([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])], [b[0] - f * (b[0] - a[0]), b[1] - f * (b[1] - a[1])])


def _box_segments(rect: list[float]) -> list[tuple[list[float], list[float]]]:
    x0, y0, x1, y1 = rect
    c = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
    return [(c[i], c[(i + 1) % 4]) for i in range(4)]


def _swept(geo: GridGeometry, p: dict[str, Any], duration: float, rate: float) -> NDArray[np.bool_]:
    """The cells a person's legs covered at some scan time (centre within the leg radius)."""
    person = Person(p["name"], tuple(tuple(q) for q in p["path"]), p["speed"], p["pause"], p["start"], p["leg_radius"])
    out = np.zeros(geo.shape, bool)
    reach = math.ceil(p["leg_radius"] / geo.resolution) + 1
    for i in range(int(duration * rate)):
        for lx, ly in person.legs(i / rate):
            cx, cy = int((lx - geo.x0) / geo.resolution), int((ly - geo.y0) / geo.resolution)
            for iy in range(max(cy - reach, 0), min(cy + reach + 1, geo.height)):
                for ix in range(max(cx - reach, 0), min(cx + reach + 1, geo.width)):
                    x, y = geo.x0 + (ix + 0.5) * geo.resolution, geo.y0 + (iy + 0.5) * geo.resolution
                    if math.hypot(x - lx, y - ly) <= p["leg_radius"]:
                        out[iy, ix] = True
    return out


def _seen_legs(geo: GridGeometry, scenario: str, truth: dict[str, Any]) -> dict[str, NDArray[np.bool_]]:
    """Per person, the cells in which a beam of the (noise-free) simulated laser ended on one of its legs."""
    sc = make_scenario(scenario, duration=truth["duration"], scan_rate=truth["scan_rate"])
    angles = (-sc.fov / 2 + np.arange(sc.beams) * (sc.fov / (sc.beams - 1))).astype(np.float64)
    out = {p.name: np.zeros(geo.shape, bool) for p in sc.world.people}
    for i in range(math.floor(sc.duration * sc.scan_rate)):
        t = i / sc.scan_rate
        laser = compose(sc.robot_pose(t), sc.laser_offset)
        a = angles + laser[2]
        full = cast(sc.world, t, (laser[0], laser[1]), a, sc.max_range)
        for p in sc.world.people:
            only = cast(World(walls=[], people=[p]), t, (laser[0], laser[1]), a, sc.max_range)
            on = np.isfinite(only) & (only <= full + 1e-9)
            ix = np.floor((laser[0] + only[on] * np.cos(a[on]) - geo.x0) / geo.resolution).astype(int)
            iy = np.floor((laser[1] + only[on] * np.sin(a[on]) - geo.y0) / geo.resolution).astype(int)
            ok = (ix >= 0) & (iy >= 0) & (ix < geo.width) & (iy < geo.height)
            out[p.name][iy[ok], ix[ok]] = True
    return out


def _scan_times(sc: Any) -> NDArray[np.float64]:
    """The scan times of a scenario (only during its visits, when it has them)."""
    t = np.arange(math.floor(sc.duration * sc.scan_rate)) / sc.scan_rate
    if sc.visits:
        starts = np.asarray([v[0] for v in sc.visits])
        ends = np.asarray([v[1] for v in sc.visits])
        k = np.searchsorted(starts, t, side="right") - 1
        t = t[(k >= 0) & (t < ends[np.maximum(k, 0)])]
    return np.asarray(t)


def _seen_faces(scenario: str, truth: dict[str, Any]) -> dict[str, list[tuple[list[float], list[float]]]]:
    """Per box, the faces (sides) on which a beam of the (noise-free) laser ended while the box was there.

    A box hides its far side: a standing robot sees one or two of its faces.  Each distinct laser pose and
    state of the doors and boxes is cast once.
    """
    sc = make_scenario(scenario, duration=truth["duration"], scan_rate=truth["scan_rate"])
    angles = (-sc.fov / 2 + np.arange(sc.beams) * (sc.fov / (sc.beams - 1))).astype(np.float64)
    hit = {b.name: [False] * 4 for b in sc.world.boxes}
    done: set[tuple[Any, ...]] = set()
    for ts in _scan_times(sc):
        t = float(ts)
        laser = compose(sc.robot_pose(t), sc.laser_offset)
        key: tuple[Any, ...] = (round(laser[0], 4), round(laser[1], 4), round(laser[2], 4))
        key += tuple(d.closed(t) for d in sc.world.doors) + tuple(b.present(t) for b in sc.world.boxes)
        if key in done:
            continue
        done.add(key)
        a = angles + laser[2]
        full = cast(sc.world, t, (laser[0], laser[1]), a, sc.max_range)
        for b in sc.world.boxes:
            if not b.present(t):
                continue
            for i, (p, q) in enumerate(b.segments()):
                face = cast(World(walls=[(p, q)]), t, (laser[0], laser[1]), a, sc.max_range)
                hit[b.name][i] |= bool((np.isfinite(face) & (face <= full + 1e-9)).any())
    return {b.name: [([*p], [*q]) for i, (p, q) in enumerate(b.segments()) if hit[b.name][i]] for b in sc.world.boxes}


def _sensor_points(truth: dict[str, Any]) -> NDArray[np.float64]:
    """Where the laser was: the standing pose with its mounting offset, or points along the driven loop."""
    robot = truth["robot"]
    if "pose" in robot:
        x, y, yaw = robot["pose"]
        ox, oy = truth["laser_offset"][:2]
        return np.array([[x + ox * math.cos(yaw) - oy * math.sin(yaw), y + ox * math.sin(yaw) + oy * math.cos(yaw)]])
    path = np.array(robot["path"], dtype=np.float64)
    loop = np.vstack([path, path[:1]])
    pts = [a + f * (b - a) for a, b in itertools.pairwise(loop) for f in np.linspace(0, 1, 200)]
    return np.array(pts)


def _side(px: NDArray[np.float64], py: NDArray[np.float64], a: list[float], b: list[float]) -> NDArray[np.float64]:
    return np.sign((b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0]))


def measure(out: Path, truth: dict[str, Any], estimator: str, scenario: str) -> dict[str, Any]:
    """The numbers of one processed scenario."""
    m = load_map(out / "map.yaml")
    assert m.state is not None
    assert m.output is not None
    geo, lay, o = m.geometry, m.state.layers, m.output
    half = geo.resolution / 2 + 1e-9
    dyn = (o["dynamic"] > 0) & ((o["dynamic"] <= REMOVE) if estimator == "thesis" else True)
    observed = lay["visits"] > 0
    moving = np.zeros(geo.shape, bool)
    doors = []
    sensor = _sensor_points(truth)
    gx, gy = _centres(geo)
    for d in truth["doors"]:
        a, b = _shrink(d["a"], d["b"], geo.resolution)
        leaf = _near(geo, [(a, b)], half) & observed
        # a cell behind the closed leaf as seen from every sensor position is never observed occupied
        sides = sorted(set(_side(sensor[:, 0], sensor[:, 1], d["a"], d["b"]).tolist()))
        side = _side(gx, gy, d["a"], d["b"])
        cells = leaf & ((side == 0) | np.isin(side, sides))
        moving |= _near(geo, [(d["a"], d["b"])], 0.3)
        if estimator == "markov":
            n_all = lay["n_entry"].astype(np.float64) + lay["n_exit"]
            t_all = lay["t_occ"] + lay["t_free"]
            with np.errstate(divide="ignore", invalid="ignore"):
                mtc = np.where(n_all > 0, t_all / np.maximum(n_all, 1), np.nan)
            # cells that saw changes across gaps: the estimate from both kinds of evidence (docs/markov.md)
            idx, est_cells = combined_estimates(lay)
            mtc.reshape(-1)[idx] = mean_time_until_change(est_cells[:, 0], est_cells[:, 1])
            n = (n_all + changed_pairs(lay))[cells]
            per_cell = mtc[cells]
            changes = float(np.median(n)) if n.size else 0.0
        else:
            per_cell = np.where(dyn[cells], o["dynamic"][cells] / 1000.0, np.nan)
            changes = float(np.median(lay["events"][cells])) if cells.any() else 0.0
        finite = per_cell[np.isfinite(per_cell)]
        est = float(np.median(finite)) if finite.size else math.nan
        true = d["true_mean_interval_s"]
        doors.append(
            {
                "name": d["name"],
                "true_interval_s": true,
                "true_changes": d["changes"],
                "observed_changes": changes,
                "estimate_s": est,
                "rel_error": abs(est - true) / true if true and math.isfinite(est) else math.nan,
                "cells": int(cells.sum()),
                "recall": float(dyn[cells].mean()) if cells.any() else math.nan,
                "leaf_cells": int(leaf.sum()),
                "recall_leaf": float(dyn[leaf].mean()) if leaf.any() else math.nan,
            }
        )
    boxes = []
    # moved objects (Markov): the cells of a moved-object area, of the direction the box moved
    code = moved_layer(lay, geo.resolution) if estimator == "markov" else np.zeros(geo.shape, np.int8)
    seen_faces = _seen_faces(scenario, truth) if truth["boxes"] else {}
    for bx in truth["boxes"]:
        seg = _box_segments(bx["rect"])
        cells = _near(geo, seg, half) & observed
        seen = _near(geo, seen_faces[bx["name"]], half) & observed  # none seen: no cell
        moving |= _near(geo, seg, 0.3)
        right = code == (REMOVED if bx["vanish"] is not None else APPEARED)
        boxes.append(
            {
                "name": bx["name"],
                "cells": int(cells.sum()),
                "detected": float(dyn[cells].mean()) if cells.any() else math.nan,
                "seen_cells": int(seen.sum()),
                "detected_seen": float(dyn[seen].mean()) if seen.any() else math.nan,
                "moved": float(right[cells].mean()) if cells.any() else math.nan,
                "moved_seen": float(right[seen].mean()) if seen.any() else math.nan,
            }
        )
    paths = []
    seen_legs = _seen_legs(geo, scenario, truth) if truth["people"] else {}
    for p in truth["people"]:
        seg = [(p["path"][i], p["path"][i + 1]) for i in range(len(p["path"]) - 1)]
        cells = _swept(geo, p, truth["duration"], truth["scan_rate"]) & observed
        legs = seen_legs[p["name"]] & observed
        moving |= _near(geo, seg, 0.5)
        paths.append(
            {
                "name": p["name"],
                "cells": int(cells.sum()),
                "detected": float(dyn[cells].mean()) if cells.any() else math.nan,
                "seen_cells": int(legs.sum()),
                "detected_seen": float(dyn[legs].mean()) if legs.any() else math.nan,
            }
        )
    # a wall's cells: within one cell of its faces (a solid wall's face cells lie up to a cell from the face line;
    # half a cell would miss them), observed: the cells a wall seen a cell off makes dynamic are among them
    walls = _near(geo, [(a, b) for a, b in truth["walls"]], geo.resolution + 1e-9) & observed & ~moving
    free = (o["data"] >= 0) & (o["data"] <= 19) & observed & ~moving & ~_near(geo, truth["walls"], 0.5)
    mv = code != 0
    return {
        "doors": doors,
        "boxes": boxes,
        "paths": paths,
        "wall_cells": int(walls.sum()),
        "wall_fp": float(dyn[walls].mean()) if walls.any() else math.nan,
        "free_cells": int(free.sum()),
        "free_fp": float(dyn[free].mean()) if free.any() else math.nan,
        "wall_moved_fp": float(mv[walls].mean()) if walls.any() else math.nan,
        "free_moved_fp": float(mv[free].mean()) if free.any() else math.nan,
        "dynamic_cells": int(dyn.sum()),
        "moved_cells": int(mv.sum()),
    }


def _f(v: float, pct: bool = False) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    return f"{100 * v:.1f}%" if pct else f"{v:.2f}"


def leg_tracker(images: Path) -> list[str]:
    """Both estimators on the leg_tracker stationary demo, side by side."""
    bag = DATA / "real" / "bags" / "leg_tracker" / "demos__demo_stationary_simple_environment.bag"
    if not bag.exists():
        return [f"The leg_tracker demo is absent ({bag}); not run.", ""]
    rows = [
        "| estimator | dynamic cells | static background cells (hit in >= 80% of the scans that saw them) | "
        "of them dynamic |",
        "|---|---|---|---|",
    ]
    pictures = []
    for est in ("markov", "thesis"):
        out = CACHE / f"leg_tracker-{est}"
        process([bag], out, build_config(estimator=est, fixed_frame="laser"), overwrite=True)
        m = load_map(out / "map.yaml")
        assert m.state is not None
        assert m.output is not None
        lay = m.state.layers
        dyn = (m.output["dynamic"] > 0) & ((m.output["dynamic"] <= REMOVE) if est == "thesis" else True)
        v = lay["visits"].astype(np.float64)
        background = (v >= 50) & (lay["hits"] >= 0.8 * v)
        both = int((dyn & background).sum())
        share = _f(both / max(int(background.sum()), 1), True)
        rows.append(f"| {est} | {int(dyn.sum())} | {int(background.sum())} | {both} ({share}) |")
        if est == "markov":
            walking = _walking_areas(m)
        with Image.open(out / "map.png") as img:
            pictures.append(img.convert("RGB").copy())
    gap = 10
    canvas = Image.new("RGB", (sum(p.width for p in pictures) + gap, max(p.height for p in pictures)), "white")
    x = 0
    for p in pictures:
        canvas.paste(p, (x, 0))
        x += p.width + gap
    canvas.save(images / "leg_tracker_estimators.png")  # map.png is already drawn at several pixels a cell
    return [
        *rows,
        "",
        *walking,
        "![leg_tracker stationary demo: Markov (left) and thesis (right)](images/leg_tracker_estimators.png)",
        "",
        "The sensor sits at the left edge, looking right (sensor frame, `--fixed-frame laser`); people walk "
        "between it and the room's back wall (black, right).",
        "",
    ]


def _walking_areas(m: Any) -> list[str]:
    """The walking-path areas of the Markov map of the leg_tracker demo: how many, and how much the largest holds."""
    areas, _labels = find_areas(m.layers(), m.geometry, "markov", REMOVE)
    walk = [a for a in areas if a.kind == "walking path"]
    cells = sum(a.cells for a in walk)
    big = [a for a in walk if a.area_m2 >= 0.25]
    largest = max((a.cells for a in walk), default=0)
    return [
        "Walking-path areas of the Markov map (from its traffic layer, docs/markov.md):",
        "",
        "| walking-path areas | of them at least 0.25 m² | cells in all | largest area (cells) | "
        "share of the walking-path cells in the largest |",
        "|---|---|---|---|---|",
        f"| {len(walk)} | {len(big)} | {cells} | {largest} | {_f(largest / max(cells, 1), True)} |",
        "",
    ]


def path_targets(results: dict[str, dict[str, Any]]) -> list[str]:
    """People's paths against their targets (Markov, default parameters), one row per person."""
    rows = [
        "| scenario | person | swept cells | dynamic | seen cells | dynamic | target met |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in PATH_SCENARIOS:
        if name not in results:
            continue
        for p in results[name]["markov"]["paths"]:
            ok = p["detected"] >= PATH_TARGETS["swept"] and p["detected_seen"] >= PATH_TARGETS["seen"]
            rows.append(
                f"| `{name}` | {p['name']} | {p['cells']} | {_f(p['detected'], True)} | {p['seen_cells']} | "
                f"{_f(p['detected_seen'], True)} | {'yes' if ok else '**no**'} |"
            )
    return rows


def summary(results: dict[str, dict[str, Any]]) -> list[str]:
    """The targets, met or not, in words, from the numbers."""
    out = []
    doors = [(name, d) for name, runs in results.items() for d in runs["markov"]["doors"] if d["observed_changes"] >= 4]
    if doors:
        worst = max(doors, key=lambda nd: nd[1]["rel_error"])
        low = min(doors, key=lambda nd: nd[1]["recall"])
        ok = all(d["rel_error"] <= TARGETS["rel_error"] and d["recall"] >= TARGETS["recall"] for _n, d in doors)
        out.append(
            f"- Doors (Markov): {len(doors)} doors seen changing at least 4 times; the largest interval error is "
            f"{100 * worst[1]['rel_error']:.1f}% ({worst[1]['name']} of `{worst[0]}`), the lowest recall "
            f"{low[1]['recall']:.2f} ({low[1]['name']} of `{low[0]}`): targets {'met' if ok else 'NOT met'}."
        )
        thesis = [d["rel_error"] for runs in results.values() for d in runs["thesis"]["doors"]]
        finite = [e for e in thesis if math.isfinite(e)]
        if finite:
            out.append(
                f"- The thesis estimator's errors on the same doors: {100 * min(finite):.0f}% to "
                f"{100 * max(finite):.0f}% (its 5 s clock and moving average; no target)."
            )
    fps = [(name, runs["markov"]["wall_fp"]) for name, runs in results.items()]
    worst_fp = max(fps, key=lambda nf: nf[1])
    out.append(
        f"- Wall false positives (Markov): at most {100 * worst_fp[1]:.2f}% of the observed wall cells "
        f"(`{worst_fp[0]}`): target {'met' if worst_fp[1] <= TARGETS['wall_fp'] else 'NOT met'}; free space "
        f"away from moving things: {100 * max(r['markov']['free_fp'] for r in results.values()):.2f}%."
    )
    paths = [(n, p) for n in PATH_SCENARIOS if n in results for p in results[n]["markov"]["paths"]]
    if paths:
        swept = min(paths, key=lambda np_: np_[1]["detected"])
        seen = min(paths, key=lambda np_: np_[1]["detected_seen"])
        ok = swept[1]["detected"] >= PATH_TARGETS["swept"] and seen[1]["detected_seen"] >= PATH_TARGETS["seen"]
        out.append(
            f"- People's paths (Markov with its traffic layer): the lowest swept-path recall is "
            f"{swept[1]['detected']:.2f} ({swept[1]['name']} of `{swept[0]}`), the lowest seen-path recall "
            f"{seen[1]['detected_seen']:.2f} ({seen[1]['name']} of `{seen[0]}`): targets "
            f"{'met' if ok else 'NOT met'}."
        )
    return out


def moved_targets(results: dict[str, dict[str, Any]]) -> list[str]:
    """The moved-object target line: the seen box outline in a moved-object area of the right direction."""
    rows = [(n, b) for n in MOVED_SCENARIOS if n in results for b in results[n]["markov"]["boxes"]]
    if not rows:
        return []
    worst = min(rows, key=lambda r: r[1]["moved_seen"])
    fp = max(max(results[n]["markov"]["wall_moved_fp"], results[n]["markov"]["free_moved_fp"]) for n, _b in rows)
    ok = worst[1]["moved_seen"] >= MOVED_TARGET
    return [
        f"Target for moved objects (Markov, default parameters, on {', '.join(f'`{n}`' for n in MOVED_SCENARIOS)}): "
        f"seen-outline recall >= {MOVED_TARGET} as a moved-object area of the right direction. The lowest is "
        f"{worst[1]['moved_seen']:.2f} ({worst[1]['name']} of `{worst[0]}`; of the whole outline "
        f"{worst[1]['moved']:.2f}); wall and free cells in a moved-object area: at most {100 * fp:.2f}%: target "
        f"{'met' if ok else 'NOT met'}.",
    ]


MOVED_BEGIN = "<!-- moved: written by python -m benchmarks.accuracy --section moved -->"
MOVED_END = "<!-- /moved -->"


def moved_section() -> list[str]:
    """The box scenarios with the default (Markov) estimator: the moved-object rows and target, and false positives."""
    results: dict[str, dict[str, Any]] = {}
    for name, scenario, duration, rate, _what in SCENARIOS:
        if name not in MOVED_SCENARIOS:
            continue
        log = _simulated(name, scenario, duration, rate)
        truth = json.loads((CACHE / f"{name}.bag.truth.json").read_text())
        out = CACHE / f"{name}-markov"
        process([log], out, build_config(estimator="markov"), overwrite=True)
        results[name] = {"markov": measure(out, truth, "markov", scenario)}
    results.update(noisy_moved())
    (CACHE / "moved.json").write_text(json.dumps(results, indent=1))
    return moved_lines(results)


def noisy_moved() -> dict[str, dict[str, Any]]:
    """The driving robot under a localiser's pose errors (the "Imperfect poses" section): walls one cell off."""
    name, scenario, duration, rate, noise = MOVED_NOISY
    log, truth_file = CACHE / f"{name}.bag", CACHE / f"{name}.bag.truth.json"
    if not (log.exists() and truth_file.exists()):
        simulate_to(scenario, log, fmt="ros1", duration=duration, scan_rate=rate, pose_noise=noise, overwrite=True)
    out = CACHE / f"{name}-moved"
    process([log], out, build_config(estimator="markov"), overwrite=True)
    return {name: {"markov": measure(out, json.loads(truth_file.read_text()), "markov", scenario)}}


def moved_lines(results: dict[str, dict[str, Any]]) -> list[str]:
    """The moved-object section from the measured box scenarios (their ``markov`` run)."""
    lines = [
        MOVED_BEGIN,
        "## Moved objects",
        "",
        "The box scenarios with the default (Markov) estimator, and the driving robot with a localiser's pose "
        f'errors (`{MOVED_NOISY[0]}`, as in "Imperfect poses": walls seen a cell off, a crate taken away at half '
        "time; no target for the crate, whose cells pose error also changes more than once). Box cells as in "
        '"Boxes and paths"; moved: in a moved-object area of the direction the box moved (docs/markov.md, '
        '"Moved objects"); dynamic: in a rate area; wall and free cells as in "False positives", here the share '
        "of them in a moved-object area.",
        "",
        "| scenario | object | cells | dynamic | moved object | wall cells | in a moved-object area | free cells "
        "| in a moved-object area |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name in [*MOVED_SCENARIOS, *(n for n in results if n not in MOVED_SCENARIOS)]:
        r = results[name]["markov"]
        for b in r["boxes"]:
            for key, label, count in (("", "outline", "cells"), ("_seen", "seen", "seen_cells")):
                lines.append(
                    f"| `{name}` | {b['name']} | {label} {b[count]} | {_f(b['detected' + key], True)} | "
                    f"{_f(b['moved' + key], True)} | {r['wall_cells']} | {_f(r['wall_moved_fp'], True)} | "
                    f"{r['free_cells']} | {_f(r['free_moved_fp'], True)} |"
                )
    return [*lines, "", *moved_targets(results), MOVED_END]


def splice_moved(doc: Path, lines: list[str]) -> None:
    """Put the moved-object section into ``doc`` (between its markers, or before "What the numbers say")."""
    text = doc.read_text(encoding="utf-8") if doc.exists() else "# Accuracy against ground truth\n"
    block = "\n".join(lines)
    start, end = text.find(MOVED_BEGIN), text.find(MOVED_END)
    if start >= 0 and end > start:
        text = text[:start] + block + text[end + len(MOVED_END) :]
    else:
        at = text.find("## What the numbers say")
        at = at if at >= 0 else len(text)
        text = text[:at] + block + "\n\n" + text[at:]
    doc.write_text(text, encoding="utf-8")


def _simulated(name: str, scenario: str, duration: float, rate: float) -> Path:
    """The cached log of a scenario, simulated again when the scenario's definition changed since it was written."""
    log = CACHE / f"{name}.bag"
    truth_file = CACHE / f"{name}.bag.truth.json"
    expected = json.loads(json.dumps(ground_truth(make_scenario(scenario, duration=duration, scan_rate=rate))))
    cached = json.loads(truth_file.read_text()) if truth_file.exists() and log.exists() else {}
    if {k: v for k, v in cached.items() if k in expected} != expected:
        simulate_to(scenario, log, fmt="ros1", duration=duration, scan_rate=rate, overwrite=True)
    return log


#: the patrol scenario: name, duration (s); targets of docs/markov.md "Revisits"
PATROL = ("patrol-6h", 6 * 3600.0)
PATROL_TARGETS = {"rel_error": 0.15, "recall": 0.9, "visits": 30, "merge_diff": 0.02, "box": 0.8}
PATROL_HEADING = "## Revisits: a patrolling robot"


def _visits_seen(lay: dict[str, NDArray[Any]], cells: NDArray[np.bool_]) -> float:
    """Median over ``cells`` of the states confirmed after a gap (the cell's observation pairs + 1)."""
    total = sum(lay[f"pair_{b}_{d}"].astype(np.float64) for b in range(NB) for d in ("00", "01", "10", "11"))
    seen = (total + (lay["m_tail_state"] >= 0))[cells]
    return float(np.median(seen)) if seen.size else 0.0


def patrol_results() -> dict[str, Any]:
    """The patrol scenario as one log and as one log per visit (``batch --merge``), measured."""
    name, duration = PATROL
    log, visits = CACHE / f"{name}.bag", CACHE / f"{name}-visits"
    truth_file = CACHE / f"{name}.bag.truth.json"
    expected = json.loads(json.dumps(ground_truth(make_scenario("patrol", duration=duration))))
    cached = json.loads(truth_file.read_text()) if truth_file.exists() and log.exists() else {}
    if {k: v for k, v in cached.items() if k in expected} != expected or not visits.exists():
        simulate_to("patrol", log, fmt="ros1", duration=duration, overwrite=True)
        simulate_to("patrol", visits, fmt="ros1", duration=duration, overwrite=True, split_visits=True)
    truth = json.loads(truth_file.read_text())
    out: dict[str, Any] = {"truth": truth}
    single = CACHE / f"{name}-markov"
    r = process([log], single, build_config(estimator="markov"), overwrite=True).report
    out["one log"] = measure(single, truth, "markov", "patrol")
    out["one log"]["rtf"] = r["timing"]["realtime_factor"]
    m = load_map(single / "map.yaml")
    assert m.state is not None
    for d, door in zip(out["one log"]["doors"], truth["doors"], strict=True):
        a, b = _shrink(door["a"], door["b"], m.geometry.resolution)
        leaf = _near(m.geometry, [(a, b)], m.geometry.resolution / 2 + 1e-9) & (m.state.layers["visits"] > 0)
        d["visits_seen"] = _visits_seen(m.state.layers, leaf)
    batch_out = CACHE / f"{name}-batch"
    run_batch([str(visits)], batch_out, build_config(estimator="markov"), jobs=2, merge="fleet", overwrite=True)
    out["batch --merge"] = measure(batch_out / "fleet", truth, "markov", "patrol")
    out["visit_logs"] = len(truth.get("files", [])) or len(truth["visits"])
    print(name, json.dumps({k: v for k, v in out.items() if k != "truth"})[:300], flush=True)
    return out


def patrol_lines(res: dict[str, Any]) -> list[str]:
    """The patrol section of docs/accuracy.md, from :func:`patrol_results`."""
    t = PATROL_TARGETS
    truth = res["truth"]
    lines = [
        PATROL_HEADING,
        "",
        f"`dynmap simulate patrol --duration {PATROL[1]:.0f}`: {truth['notes']}. "
        f"{len(truth['visits'])} visits, processed as one log and, written with `--split-visits` as "
        f"{res['visit_logs']} logs (one per visit), with `batch --merge`. The estimate is the median over the "
        'door cells of the mean time until change from both kinds of evidence (docs/markov.md, "Revisits"); '
        "visits seen: the median over the door cells of the states confirmed after a gap longer than `--max-gap` "
        "(the cell's observation pairs + 1: one per visit that saw it, more when it was hidden for a moment "
        "within a visit). "
        f"Targets: for every door seen at >= {t['visits']} visits, relative error <= {100 * t['rel_error']:.0f}% "
        f"and recall >= {t['recall']}; `batch --merge` within {100 * t['merge_diff']:.0f}% of the one log; the "
        f"seen box outline >= {t['box']} in a moved-object area (removed).",
        "",
        "| door | true interval (s) | true changes | run | visits seen | estimate (s) | rel. error | recall | "
        "target met |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    one = {d["name"]: d for d in res["one log"]["doors"]}
    for run in ("one log", "batch --merge"):
        for d in res[run]["doors"]:
            seen = one[d["name"]]["visits_seen"]
            met = "-"
            if seen >= t["visits"]:
                ok = d["rel_error"] <= t["rel_error"] and d["recall"] >= t["recall"]
                if run == "batch --merge":
                    base = one[d["name"]]["estimate_s"]
                    ok = ok and abs(d["estimate_s"] - base) <= t["merge_diff"] * base
                met = "yes" if ok else "**no**"
            lines.append(
                f"| {d['name']} | {d['true_interval_s']:.2f} | {d['true_changes']} | {run} | {seen:.0f} | "
                f"{_f(d['estimate_s'])} | {_f(d['rel_error'], True)} | {_f(d['recall'])} | {met} |"
            )
    lines += [
        "",
        "The box: its outline, and that of the faces the laser saw while the box was there (*seen*; a box "
        "hides its far side); *moved object*: the share in a moved-object area of the right direction (removed; "
        'docs/markov.md, "Moved objects"), the target applies to the seen outline. False positives: dynamic, '
        "and in a moved-object area.",
        "",
        "| run | object | cells | dynamic | moved object | target met | wall false positives | free space "
        "| moved object: wall | free space |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run in ("one log", "batch --merge"):
        r = res[run]
        for b in r["boxes"]:
            for key, label, count in (("", "outline", "cells"), ("_seen", "seen outline", "seen_cells")):
                met = ("yes" if b["moved_seen"] >= t["box"] else "**no**") if key else "-"
                lines.append(
                    f"| {run} | {b['name']} {label} | {b[count]} | {_f(b['detected' + key], True)} | "
                    f"{_f(b['moved' + key], True)} | {met} | {_f(r['wall_fp'], True)} | {_f(r['free_fp'], True)} | "
                    f"{_f(r['wall_moved_fp'], True)} | {_f(r['free_moved_fp'], True)} |"
                )
    return [*lines, ""]


def write_patrol_only(docs: Path) -> None:
    """Measure the patrol scenario and replace (or add) its section of docs/accuracy.md, nothing else."""
    path = docs / "accuracy.md"
    section = "\n".join(patrol_lines(patrol_results()))
    # read after the (long) measurement: other sections may have been written meanwhile
    text = path.read_text(encoding="utf-8") if path.exists() else "# Accuracy against ground truth\n"
    start = text.find(PATROL_HEADING)
    if start < 0:
        marker = text.find("## What the numbers say")
        start = end = marker if marker >= 0 else len(text)
    else:
        # the section ends at the next heading, or at the marker of a section written by its own flag
        ends = [i + 1 for i in (text.find("\n## ", start + len(PATROL_HEADING)), text.find("\n<!-- ", start)) if i >= 0]
        end = min(ends) if ends else len(text)
    path.write_text(text[:start] + section + "\n" + text[end:], encoding="utf-8")
    print(f"wrote the patrol section of {path}")


def _between(text: str, begin: str, end: str) -> list[str]:
    """The lines from ``begin`` through ``end`` in ``text`` (empty when the markers are not there)."""
    lines = text.splitlines()
    if begin not in lines or end not in lines:
        return []
    return lines[lines.index(begin) : lines.index(end) + 1]


def main() -> None:
    """Simulate, process, measure, write docs/accuracy.md."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--docs", type=Path, default=ROOT / "docs")
    parser.add_argument("--patrol-only", action="store_true", help="only the patrol section of accuracy.md")
    parser.add_argument(
        "--section",
        choices=["poses", "time-of-day", "moved", "scenarios"],
        help="measure and rewrite only this section (scenarios: the tables of the simulated scenarios, "
        "from the top of the file through the false positives, and what the numbers say)",
    )
    parser.add_argument(
        "--skip",
        choices=["poses"],
        action="append",
        default=[],
        help="leave this section as it is in the full run (to measure it in another process)",
    )
    parser.add_argument(
        "--reuse",
        action="store_true",
        help="time-of-day, scenarios: keep the maps already processed in the cache (only the measurement again)",
    )
    args = parser.parse_args()
    from benchmarks import accuracy_poses, accuracy_tod

    if args.section == "poses":
        accuracy_poses.splice(args.docs / "accuracy.md", accuracy_poses.section(accuracy_poses.run()))
        return
    if args.section == "time-of-day":
        accuracy_tod.splice(args.docs / "accuracy.md", accuracy_tod.section(accuracy_tod.run(reuse=args.reuse)))
        return
    CACHE.mkdir(parents=True, exist_ok=True)
    if args.section == "moved":
        splice_moved(args.docs / "accuracy.md", moved_section())
        print(f"wrote the moved-object section of {args.docs / 'accuracy.md'}")
        return
    if args.patrol_only:
        write_patrol_only(args.docs)
        return
    doc_text = (args.docs / "accuracy.md").read_text(encoding="utf-8") if (args.docs / "accuracy.md").exists() else ""
    kept_poses = _between(doc_text, accuracy_poses.BEGIN, accuracy_poses.END)
    images = args.docs / "images"
    images.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    for name, scenario, duration, rate, _what in SCENARIOS:
        log = _simulated(name, scenario, duration, rate)
        truth = json.loads((CACHE / f"{name}.bag.truth.json").read_text())
        results[name] = {}
        for run, opts in RUNS.items():
            out = CACHE / f"{name}-{run.split()[0]}{'-1' if 'min' in run else ''}"
            if args.reuse and (out / "report.json").is_file():
                r = json.loads((out / "report.json").read_text())
            else:
                r = process([log], out, build_config(**opts), overwrite=True).report
            res = measure(out, truth, opts["estimator"], scenario)
            res["rtf"] = r["timing"]["realtime_factor"]
            results[name][run] = res
            print(name, run, json.dumps({k: v for k, v in res.items() if k != "doors"})[:200], flush=True)
    (CACHE / "results.json").write_text(json.dumps(results, indent=1))
    lines = [
        "# Accuracy against ground truth",
        "",
        f"Written by `make accuracy` (`benchmarks/accuracy.py`) on {datetime.date.today().isoformat()}. "
        "Each scenario is simulated by `dynmap simulate` with its ground truth and processed with default "
        "parameters by each estimator.",
        "",
        "| scenario | what |",
        "|---|---|",
        *[f"| `{n}` | {w} |" for n, _s, _d, _r, w in SCENARIOS],
        "",
        "Definitions: a door's cells are those whose centre lies within half a cell of the door leaf (its two "
        "ends less one cell), observed at least once; the estimate is the median over them of the cell's "
        "time until change (Markov: the mean time until change from its watched changes and its observation "
        'pairs across gaps, docs/markov.md "Revisits"; thesis: `dynamic`); recall is the share of them '
        "that are dynamic. Wall cells: within one cell of a wall's face, observed, farther than 0.3 m from any "
        "door, box or path. Free space: observed, occupancy <= 19, farther than 0.5 m from walls and 0.5 m "
        "from paths. Targets (Markov, default parameters): relative error <= 10% for every door seen changing "
        "at least 4 times, door-cell recall >= 0.9, wall false positives <= 0.5% of observed wall cells.",
        "",
        "## Doors",
        "",
        "| scenario | door | true interval (s) | true / observed changes | estimator | estimate (s) | rel. error "
        "| recall | recall, all leaf cells | target met |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, runs in results.items():
        for run, res in runs.items():
            if run == "markov (min-events 1)":
                continue
            for d in res["doors"]:
                met = "-"
                if run == "markov" and d["observed_changes"] >= 4:
                    ok = d["rel_error"] <= TARGETS["rel_error"] and d["recall"] >= TARGETS["recall"]
                    met = "yes" if ok else "**no**"
                seen = f"{d['observed_changes']:.0f}" if run == "markov" else "-"
                lines.append(
                    f"| `{name}` | {d['name']} | {d['true_interval_s']:.2f} | {d['true_changes']} / {seen} | "
                    f"{run} | {_f(d['estimate_s'])} | {_f(d['rel_error'], True)} | {_f(d['recall'])} | "
                    f"{_f(d['recall_leaf'])} | {met} |"
                )
    lines += [
        "",
        "## Boxes and paths (share of their cells that are dynamic)",
        "",
        "Box cells: within half a cell of its outline; *seen*: of the faces on which a beam of the noise-free "
        "laser ended while the box was in place (a box hides its far side). Path cells, *swept*: covered by a leg at "
        "some scan time; *seen*: a beam of the noise-free laser ended on a leg there (a leg hides its own far "
        "side). The last column: the share in a moved-object area of the direction the box moved (docs/markov.md, "
        '"Moved objects"); a moved object is not dynamic.',
        "",
        "| scenario | object | cells | markov | markov (min-events 1) | thesis | markov: moved object |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, runs in results.items():
        for kind in ("boxes", "paths"):
            for i, obj in enumerate(runs["markov"][kind]):
                keys = [("detected", "outline" if kind == "boxes" else "swept", "cells")]
                keys.append(("detected_seen", "seen", "seen_cells"))
                for key, label, count in keys:
                    vals = [_f(runs[r][kind][i][key], True) for r in RUNS]
                    moved = "moved" + key.removeprefix("detected")
                    vals.append(_f(obj[moved], True) if kind == "boxes" else "-")
                    lines.append(f"| `{name}` | {obj['name']} | {label} {obj[count]} | {' | '.join(vals)} |")
    lines += [
        "",
        f"Targets for people's paths (Markov, default parameters, on {', '.join(f'`{n}`' for n in PATH_SCENARIOS)}): "
        f"swept-path recall >= {PATH_TARGETS['swept']}, seen-path recall >= {PATH_TARGETS['seen']}. Brief passes "
        "of a leg are counted by the traffic layer (docs/markov.md); its walking-path cells are dynamic.",
        "",
        *path_targets(results),
        "",
        *moved_targets(results),
    ]
    lines += [
        "",
        "## False positives",
        "",
        "| scenario | estimator | observed wall cells | dynamic | target met | free cells | dynamic "
        "| moved object: wall cells | free cells |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, runs in results.items():
        for run, res in runs.items():
            met = ("yes" if res["wall_fp"] <= TARGETS["wall_fp"] else "**no**") if run == "markov" else "-"
            mw, mf = ("-", "-") if run == "thesis" else (_f(res["wall_moved_fp"], True), _f(res["free_moved_fp"], True))
            lines.append(
                f"| `{name}` | {run} | {res['wall_cells']} | {_f(res['wall_fp'], True)} | {met} | "
                f"{res['free_cells']} | {_f(res['free_fp'], True)} | {mw} | {mf} |"
            )
    if args.section == "scenarios":
        splice_scenarios(args.docs / "accuracy.md", lines, summary_lines(results))
        print(f"wrote the scenario tables and the summary of {args.docs / 'accuracy.md'}")
        return
    lines += ["", *calibration.section(calibration.run(), real=calibration.real_lines(calibration.real_areas()))]
    lines += ["## Real people: the leg_tracker stationary demo", "", *leg_tracker(images)]
    lines += patrol_lines(patrol_results())
    lines += [*moved_lines({**{n: results[n] for n in MOVED_SCENARIOS}, **noisy_moved()}), ""]
    lines += summary_lines(results)
    (args.docs / "accuracy.md").write_text("\n".join(lines), encoding="utf-8")
    if "poses" in args.skip:
        if kept_poses:  # the section as it was measured
            accuracy_poses.splice(args.docs / "accuracy.md", kept_poses)
    else:
        accuracy_poses.splice(args.docs / "accuracy.md", accuracy_poses.section(accuracy_poses.run()))
    accuracy_tod.splice(args.docs / "accuracy.md", accuracy_tod.section(accuracy_tod.run()))
    print(f"wrote {args.docs / 'accuracy.md'}")
    shutil.rmtree(CACHE / "tmp", ignore_errors=True)


CALIBRATION_HEADING = "## Calibration of the 90% intervals"
SUMMARY_HEADING = "## What the numbers say"


def splice_scenarios(path: Path, head: list[str], summary: list[str]) -> None:
    """Replace the scenario tables (the top of the file up to the calibration section) and the summary section
    of ``path`` with ``head`` and ``summary``; every other section is kept as it is."""
    text = path.read_text(encoding="utf-8")
    mid, end = text.find(CALIBRATION_HEADING), text.find(SUMMARY_HEADING)
    if mid < 0 or end < mid:
        raise SystemExit(f"{path}: no {CALIBRATION_HEADING!r} before {SUMMARY_HEADING!r}; run the whole benchmark")
    nxt = text.find("\n<!-- ", end)
    nxt2 = text.find("\n## ", end + len(SUMMARY_HEADING))
    tail_at = min(i for i in (nxt, nxt2, len(text)) if i >= 0)
    body = "\n".join([*head, ""]) + "\n" + text[mid:end] + "\n".join(summary) + text[tail_at:]
    path.write_text(body, encoding="utf-8")


def summary_lines(results: dict[str, dict[str, Any]]) -> list[str]:
    """The section "What the numbers say"."""
    return [
        "## What the numbers say",
        "",
        *summary(results),
        "",
        "- A door on a cell boundary seen from one side is two cell rows of which the far one is never "
        "observed while the door is closed; no estimator can see it change. Recall counts the cells on the "
        "sensor's side of the leaf (both sides for the driving robot, which sees both); the column beside it "
        "counts every leaf cell.",
        "- The driving robot sees each door only part of the time; its estimates rest on the changes it saw "
        "(the table's observed changes) and on the time it watched.",
        "- A moved object changes once: it is no rate, so it is not dynamic (with any `--min-events`); the cells "
        "that changed once and held their new state are its moved-object area (docs/markov.md). A standing "
        "robot sees one face of a box: the rest of its outline never changes state in what the robot observes.",
        "",
    ]


if __name__ == "__main__":
    main()
