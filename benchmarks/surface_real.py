"""A surface seen beside itself on real logs: what the rule of ``core/markov/surface.py`` takes away.

Processes the logs of :mod:`benchmarks.moved_real` (CARMEN logs of ``../shared/data/real/carmen`` with
GMapping-corrected poses, the leg_tracker stationary demo) with the default (Markov) estimator, into the
same cache, and finalizes each map's statistics twice, with the rule and without it, then counts the
dynamic cells and areas of both, the static-surface cells and the dynamic cells the rule takes away.
Writes the table into docs/markov.md between its markers. ``--reuse`` keeps maps already in the cache.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from benchmarks.moved_real import log_table
from benchmarks.scenarios import ROOT
from dynmap_cli.core.areas import find_areas
from dynmap_cli.core.markov.estimator import MarkovEstimator, MarkovParams
from dynmap_cli.core.markov.surface import beside_static_surface, static_surface
from dynmap_cli.io.mapfile import load_map

BEGIN = "<!-- surface-real: written by python -m benchmarks.surface_real -->"
END = "<!-- /surface-real -->"
#: a day: the thesis estimator's remove time does not apply to Markov maps (any value above the log's length)
REMOVE_MS = 86_400_000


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
    res["static"] = int(static_surface(state.layers).sum())
    res["beside"] = int(beside_static_surface(state.layers, m.geometry.resolution).sum())
    masks = {}
    for key, on in (("with", True), ("without", False)):
        s = state.copy(only=("dynamic", "dynamic_time", "dynamic_trend", "data", "events"))
        MarkovEstimator(MarkovParams(p.max_gap_ns, p.min_events, p.area_size, beside_surface=on)).finalize(s, end)
        dyn = s.layers["dynamic"] > 0
        areas, _labels = find_areas(s.layers, m.geometry, "markov", REMOVE_MS)
        res[f"dynamic_{key}"] = int(dyn.sum())
        res[f"areas_{key}"] = len(areas)
        masks[key] = dyn
    res["removed"] = int(np.count_nonzero(masks["without"] & ~masks["with"]))
    return res


def section(reuse: bool) -> list[str]:
    """The table of docs/markov.md."""

    def row(name: str, out: Path) -> str:
        r = measure(out)
        print(name, r, flush=True)
        return (
            f"| {name} | {r['scans']} | {r['observed']:,} | {r['static']:,} | {r['beside']:,} | "
            f"{r['dynamic_without']:,} | {r['dynamic_with']:,} | {r['areas_without']} | {r['areas_with']} |"
        )

    header = (
        "| log | scans | observed cells | static-surface cells | cells beside one | dynamic cells without the rule "
        "| with it | dynamic areas without the rule | with it |"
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
