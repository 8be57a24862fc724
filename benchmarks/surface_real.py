"""Walls seen a cell off on real logs: what the rules of ``core/markov/surface.py`` and
``core/nearhit.py`` take away.

Processes the logs of :mod:`benchmarks.moved_real` (CARMEN logs of ``../shared/data/real/carmen`` with
GMapping-corrected poses, the leg_tracker stationary demo) with the default (Markov) estimator, into the
same cache, and finalizes each map's statistics three times: without either rule, with the static-surface
rule alone, and with both (the default). It counts the dynamic cells and areas of each, the dynamic cells
next to a wall (within :data:`WALL_M` of a cell hit in at least half of the at least 10 scans that saw
it), the static-surface cells and the cells explained by their hit. Writes the table into docs/markov.md
between its markers. ``--reuse`` keeps maps already in the cache.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from scipy import ndimage

from benchmarks.moved_real import log_table
from benchmarks.scenarios import ROOT
from dynmap_cli.core.areas import find_areas
from dynmap_cli.core.markov.estimator import MarkovEstimator, MarkovParams
from dynmap_cli.core.markov.surface import beside_static_surface, static_surface
from dynmap_cli.core.nearhit import explained_by_hit
from dynmap_cli.io.mapfile import load_map

BEGIN = "<!-- surface-real: written by python -m benchmarks.surface_real -->"
END = "<!-- /surface-real -->"
#: a day: the thesis estimator's remove time does not apply to Markov maps (any value above the log's length)
REMOVE_MS = 86_400_000
#: a dynamic cell within this distance (m) of a wall cell (hit in at least half of >= 10 scans) is next to a wall
WALL_M = 0.1
#: the three finalizations: (static-surface rule, near-hit rule)
RULES = {"none": (False, False), "surface": (True, False), "both": (True, True)}


def next_to_wall(layers: dict[str, np.ndarray], resolution: float) -> np.ndarray:
    """Cells within :data:`WALL_M` of a cell hit in at least half of the at least 10 scans that saw it."""
    visits = layers["visits"].astype(np.float64)
    wall = (visits >= 10) & (layers["hits"] >= 0.5 * visits)
    r = max(1, round(WALL_M / resolution))
    d = np.arange(-r, r + 1)
    disc = d[:, None] ** 2 + d[None, :] ** 2 <= r * r
    return np.asarray(ndimage.binary_dilation(wall, structure=disc))


def measure(out: Path) -> dict[str, int]:
    """The counts of one processed log, with the rule and without it."""
    m = load_map(out / "map.yaml")
    assert m.state is not None
    state = m.state
    params = m.info.get("parameters", {})
    p = MarkovParams(
        max_gap_ns=round(float(params.get("max_gap", 1.0)) * 1e9),
        min_events=int(params.get("min_events", 2)),
        area_size=int(params.get("markov_area_size", 3)),
    )
    end = int(state.last_scan_ns or 0)
    res: dict[str, int] = {"scans": int(state.scans), "observed": int((state.layers["visits"] > 0).sum())}
    static = static_surface(state.layers)
    res["static"] = int(static.sum())
    res["beside"] = int((beside_static_surface(state.layers, m.geometry.resolution) & ~static).sum())
    res["explained"] = int(explained_by_hit(state.layers).sum())
    wall = next_to_wall(state.layers, m.geometry.resolution)
    for key, (surface, near) in RULES.items():
        s = state.copy(only=("dynamic", "dynamic_time", "dynamic_trend", "data", "events"))
        params = MarkovParams(p.max_gap_ns, p.min_events, p.area_size, beside_surface=surface, near_hit=near)
        MarkovEstimator(params).finalize(s, end)
        dyn = s.layers["dynamic"] > 0
        areas, _labels = find_areas(s.layers, m.geometry, "markov", REMOVE_MS)
        res[f"dynamic_{key}"] = int(dyn.sum())
        res[f"wall_{key}"] = int(np.count_nonzero(dyn & wall))
        res[f"areas_{key}"] = len(areas)
    return res


def section(reuse: bool) -> list[str]:
    """The table of docs/markov.md."""

    def row(name: str, out: Path) -> str:
        r = measure(out)
        print(name, r, flush=True)
        three = " | ".join
        return (
            f"| {name} | {r['scans']} | {r['observed']:,} | {r['static']:,} | {r['beside']:,} | {r['explained']:,} | "
            + three(f"{r['dynamic_' + k]:,}" for k in RULES)
            + " | "
            + three(f"{r['wall_' + k]:,}" for k in RULES)
            + " | "
            + three(str(r["areas_" + k]) for k in RULES)
            + " |"
        )

    header = (
        "| log | scans | observed cells | static-surface cells | cells beside one | cells explained by their hit "
        "| dynamic cells: no rule | surface rule | both | of them next to a wall: no rule | surface rule | both "
        "| dynamic areas: no rule | surface rule | both |"
    )
    return [*log_table(BEGIN, header, reuse, row), END]


def main() -> None:
    """Measure and splice the table into docs/markov.md."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--reuse", action="store_true", help="keep the maps already in the cache")
    parser.add_argument("--doc", type=Path, default=ROOT / "docs" / "markov.md")
    args = parser.parse_args()
    if not args.doc.is_file():  # before the runs: a wrong --doc fails at once
        parser.error(f"{args.doc}: no such file")
    text = args.doc.read_text(encoding="utf-8")
    if BEGIN not in text or END not in text:
        parser.error(f"{args.doc}: no {BEGIN} ... {END} markers to write the table between")
    lines = section(args.reuse)
    text = args.doc.read_text(encoding="utf-8")
    a, b = text.index(BEGIN), text.index(END) + len(END)
    args.doc.write_text(text[:a] + "\n".join(lines) + text[b:], encoding="utf-8")
    print(f"wrote {args.doc}")


if __name__ == "__main__":
    main()
