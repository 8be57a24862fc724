"""Moved objects on real logs: how many cells and areas the rule finds where nothing was moved on purpose.

Processes CARMEN logs of ``../shared/data/real/carmen`` (GMapping-corrected poses, a driving robot: pose
error of a few centimetres) and the leg_tracker stationary demo with the default (Markov) estimator, counts
the cells that pass each step of the moved-object rule (:func:`dynmap_cli.core.markov.moved.moved_stages`)
and writes the table into docs/markov.md between its markers.  ``--reuse`` keeps maps already in the cache.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from benchmarks.scenarios import DATA, ROOT
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.markov.moved import find_moved_areas, moved_stages
from dynmap_cli.core.markov.pairs import changed_pairs
from dynmap_cli.io.mapfile import load_map

CACHE = Path(__file__).resolve().parent / ".cache" / "moved_real"
#: name, log, options of ``process``
LOGS: tuple[tuple[str, Path, dict[str, Any]], ...] = (
    ("intel-corrected", DATA / "real" / "carmen" / "intel-corrected.log.gz", {}),
    ("aces-corrected", DATA / "real" / "carmen" / "aces-corrected.log.gz", {}),
    ("freiburg-079-corrected", DATA / "real" / "carmen" / "freiburg-079-corrected.log.gz", {}),
    ("orebro-corrected", DATA / "real" / "carmen" / "orebro-corrected.log.gz", {}),
    (
        "leg_tracker stationary demo",
        DATA / "real" / "bags" / "leg_tracker" / "demos__demo_stationary_simple_environment.bag",
        {"fixed_frame": "laser"},
    ),
)
BEGIN = "<!-- moved-real: written by python -m benchmarks.moved_real -->"
END = "<!-- /moved-real -->"


def measure(out: Path) -> dict[str, int]:
    """The counts of one processed log."""
    m = load_map(out / "map.yaml")
    assert m.state is not None
    lay = m.state.layers
    st = moved_stages(lay, m.geometry.resolution)
    changes = lay["n_entry"].astype(np.float64) + lay["n_exit"] + changed_pairs(lay)
    areas, _labels = find_moved_areas(lay, m.geometry)
    bare = moved_stages(lay, m.geometry.resolution, surface_share=math.inf)  # rule 4 without the surface test
    return {
        "observed": int((lay["visits"] > 0).sum()),
        "once": int((changes == 1).sum()),
        "held": int((st["removed_held"] | st["appeared_held"]).sum()),
        "local": int((st["removed_local"] | st["appeared_local"]).sum()),
        "moved": int((st["removed"] | st["appeared"]).sum()),
        "moved_no_surface": int((bare["removed"] | bare["appeared"]).sum()),
        "areas": len(areas),
        "scans": int(m.state.scans),
    }


#: colours of the pictures: moved (removed, appeared), rejected by rule 4, rejected by rule 5
COLOURS = {"removed": (0, 0, 255), "appeared": (0, 170, 0), "local": (255, 150, 0), "speckle": (200, 0, 200)}
TILE_M = 3.0
ZOOM = 4


def picture(out: Path, image: Path, tiles: int = 4) -> bool:
    """Tiles of ``TILE_M`` m around the largest moved-object areas of a map, on its occupancy; False if none."""
    m = load_map(out / "map.yaml")
    assert m.state is not None
    assert m.output is not None
    lay, geo = m.state.layers, m.geometry
    areas, _labels = find_moved_areas(lay, geo)
    if not areas:
        return False
    st = moved_stages(lay, geo.resolution)
    data = m.output["data"].astype(np.float64)
    grey = np.where(data < 0, 200, 255 - 2.55 * data).astype(np.uint8)
    img = np.stack([grey, grey, grey], -1)
    held = st["removed_held"] | st["appeared_held"]
    local = st["removed_local"] | st["appeared_local"]
    img[held & ~local] = COLOURS["local"]
    img[local & ~(st["removed"] | st["appeared"])] = COLOURS["speckle"]
    img[st["removed"]] = COLOURS["removed"]
    img[st["appeared"]] = COLOURS["appeared"]
    r = round(TILE_M / 2 / geo.resolution)
    parts = []
    centres: list[tuple[float, float]] = []
    for a in areas:  # the largest first, one tile per place
        if len(centres) == tiles or any(math.dist(a.centroid, c) < TILE_M / 2 for c in centres):
            continue
        centres.append(a.centroid)
        cx, cy = round((a.centroid[0] - geo.x0) / geo.resolution), round((a.centroid[1] - geo.y0) / geo.resolution)
        t = np.full((2 * r, 2 * r, 3), 255, np.uint8)
        y0, x0 = max(cy - r, 0), max(cx - r, 0)
        crop = img[y0 : cy + r, x0 : cx + r]
        t[: crop.shape[0], : crop.shape[1]] = crop
        parts.append(np.kron(t[::-1], np.ones((ZOOM, ZOOM, 1), np.uint8)))
        parts.append(np.full((2 * r * ZOOM, 6, 3), 0, np.uint8))
    Image.fromarray(np.concatenate(parts[:-1], 1)).save(image)
    return True


def processed(name: str, log: Path, opts: dict[str, Any], reuse: bool) -> Path | None:
    """The cached map folder of one of :data:`LOGS`, processed with default options; None when the log is absent.

    With ``reuse`` a map already in the cache is kept.
    """
    if not log.exists():
        return None
    out = CACHE / re.sub(r"\W+", "-", name)
    if not (reuse and (out / "map.yaml").exists()):
        process([log], out, build_config(estimator="markov", **opts), overwrite=True)
    return out


def log_table(begin: str, header: str, reuse: bool, row: Callable[[str, Path], str]) -> list[str]:
    """A table of :data:`LOGS` under ``begin``: ``header`` (a Markdown row), then ``row(name, map folder)`` of
    each processed log, or a row saying it is absent."""
    columns = header.count("|") - 1
    lines = [begin, header, "|" + "---|" * columns]
    for name, log, opts in LOGS:
        out = processed(name, log, opts, reuse)
        lines.append(
            row(name, out) if out is not None else f"| {name} | absent ({log.name}) |" + " - |" * (columns - 2)
        )
    return lines


def section(reuse: bool, images: Path) -> list[str]:
    """The table of docs/markov.md."""
    shown: list[str] = []

    def row(name: str, out: Path) -> str:
        r = measure(out)
        print(name, r, flush=True)
        image = images / f"moved-real-{out.name}.png"
        if picture(out, image):
            shown.append(f"![{name}: the largest moved-object areas]({image.parent.name}/{image.name})")
        return (
            f"| {name} | {r['scans']} | {r['observed']:,} | {r['once']:,} | {r['held']:,} | {r['local']:,} | "
            f"{r['moved']:,} | {r['areas']} | {r['moved_no_surface']:,} |"
        )

    header = (
        "| log | scans | observed cells | changed once | and held (rules 1-3) | and not explained one cell off "
        "(rule 4) | moved-object cells (rule 5) | moved-object areas | moved-object cells without rule 4's "
        "static-surface test |"
    )
    lines = log_table(BEGIN, header, reuse, row)
    if shown:
        lines += [
            "",
            f"Tiles of {TILE_M:g} m around the largest moved-object areas, on the map's occupancy: blue removed, "
            "green appeared; orange: cells of rules 1-3 that rule 4 rejected (a surface one cell off), purple: "
            "rule 5 (a speckle).",
            "",
            *shown,
        ]
    return [*lines, END]


def splice(doc: Path, lines: list[str]) -> None:
    """Put the table into ``doc`` between its markers (which must be there)."""
    text = doc.read_text(encoding="utf-8")
    start, end = text.find(BEGIN), text.find(END)
    if start < 0 or end < start:
        raise SystemExit(f"{doc}: no {BEGIN} ... {END} markers")
    doc.write_text(text[:start] + "\n".join(lines) + text[end + len(END) :], encoding="utf-8")


def main() -> None:
    """Process, count, write the table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--docs", type=Path, default=ROOT / "docs")
    parser.add_argument("--reuse", action="store_true", help="keep maps already in the cache")
    args = parser.parse_args()
    CACHE.mkdir(parents=True, exist_ok=True)
    images = args.docs / "images"
    images.mkdir(parents=True, exist_ok=True)
    splice(args.docs / "markov.md", section(args.reuse, images))
    print(f"wrote the real-log table of {args.docs / 'markov.md'}")


if __name__ == "__main__":
    main()
