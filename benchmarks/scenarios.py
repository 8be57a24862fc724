"""``make figures``: process the samples and real logs, measure against ground truth, write docs.

Writes ``docs/scenarios.md`` and the pictures in ``docs/images/``.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from dynmap_cli.commands.export import export_map
from dynmap_cli.commands.process import process
from dynmap_cli.config import build_config
from dynmap_cli.core.estimator import DEFAULT_REMOVE_TIME_MS
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.io.picture import cell_scale
from dynmap_cli.sim import SAMPLES as SAMPLE_LIST

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_bags"
DATA = (ROOT / ".." / "shared" / "data").resolve()
REMOVE = DEFAULT_REMOVE_TIME_MS


def cells_along(geo: GridGeometry, a: list[float], b: list[float], pad: int = 1) -> set[tuple[int, int]]:
    """Cells within ``pad`` of a segment."""
    n = int(math.dist(a, b) / geo.resolution * 4) + 2
    out = set()
    for t in np.linspace(0, 1, n):
        x, y = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
        ix, iy = int((x - geo.x0) // geo.resolution), int((y - geo.y0) // geo.resolution)
        out |= {(iy + dy, ix + dx) for dy in range(-pad, pad + 1) for dx in range(-pad, pad + 1)}
    return out


def dynamic_values(dyn: np.ndarray, cells: set[tuple[int, int]]) -> np.ndarray:
    """Dynamic values (ms) of the dynamic cells among ``cells``."""
    vals = np.array([dyn[c] for c in cells if 0 <= c[0] < dyn.shape[0] and 0 <= c[1] < dyn.shape[1]])
    return vals[(vals > 0) & (vals <= REMOVE)]


#: the largest picture committed to docs/images; a larger one is copied at half size, then a quarter, ...
DOC_IMAGE_BYTES = 300_000


def picture(src: Path, dst: Path) -> None:
    """A picture of a run for the docs (``map.png``, ``figures/map_areas.png``): as dynmap wrote it, when small.

    A picture over :data:`DOC_IMAGE_BYTES` is copied at half its size (Lanczos), then a
    quarter, until it is small enough; dynmap's own output keeps every cell.
    """
    shutil.copyfile(src, dst)
    with Image.open(src) as img:
        full = img.convert("RGB")
    factor = 2
    while dst.stat().st_size > DOC_IMAGE_BYTES and factor <= 16:
        small = full.resize((full.width // factor, full.height // factor), Image.Resampling.LANCZOS)
        small.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(dst, format="PNG", optimize=True)
        factor *= 2


def nav2_picture(out: Path, dst: Path) -> None:
    """The nav2 / map_server export of a run (``dynmap export --grey``, trinary PGM) as a PNG for the docs."""
    export_map(out / "map.yaml", out / "nav2", grey=True)
    s = cell_scale(load_map(out / "nav2" / "map.yaml").geometry)  # as many pixels a cell as map.png
    with Image.open(out / "nav2" / "map.pgm") as img:
        img.resize((img.width * s, img.height * s), Image.Resampling.NEAREST).save(dst, format="PNG", optimize=True)
    if dst.stat().st_size > DOC_IMAGE_BYTES:
        picture(dst, dst)


def sample_recording() -> str:
    """How the samples were recorded, from their ground truth."""
    truths = [json.loads((SAMPLES / f"{name}.truth.json").read_text()) for name, _s, _f in SAMPLE_LIST]
    beams = sorted({t["beams"] for t in truths})
    fov = sorted({round(math.degrees(t["fov_rad"])) for t in truths})
    step = sorted({round(math.degrees(t["fov_rad"]) / (t["beams"] - 1), 2) for t in truths})
    walls = sorted({t.get("wall_thickness", 0.0) for t in truths})
    shift = sorted({t.get("wall_shift", 0.0) for t in truths})
    return (
        f"The samples are recorded by a standing robot's laser of {', '.join(map(str, beams))} beams over "
        f"{', '.join(map(str, fov))} degrees ({', '.join(f'{v:g}' for v in step)} degree apart), in rooms whose "
        f"walls are {', '.join(f'{v:g}' for v in walls)} m thick, moved {', '.join(f'{v:g}' for v in shift)} m "
        "off the round coordinates (`dynmap simulate SCENARIO --beams 541 --solid-walls`; "
        "[pictures.md](pictures.md) says why)."
    )


def sample_rows(work: Path, images: Path) -> list[str]:
    """Ground-truth checks of the four samples."""
    rows = [
        "| sample | scenario | truth | measured |",
        "|---|---|---|---|",
    ]
    for name in ("box_removed.bag", "box_placed", "walking", "doors.mcap"):
        out = work / name.split(".")[0]
        opts: dict[str, Any] = {"min_events": 1} if name.startswith("box") else {}
        r = process([SAMPLES / name], out, build_config(**opts)).report
        truth = json.loads((SAMPLES / f"{name}.truth.json").read_text())
        m = load_map(out / "map.yaml")
        assert m.output is not None
        dyn, geo = m.output["dynamic"], m.geometry
        picture(out / "map.png", images / f"{name.split('.')[0]}.png")
        total = int(((dyn > 0) & (dyn <= REMOVE)).sum())
        if truth["doors"]:
            parts = []
            for d in truth["doors"]:
                cells = cells_along(geo, d["a"], d["b"])
                vals = dynamic_values(dyn, cells)
                parts.append(
                    f"{d['name']}: {vals.size} of {len(cells)} cells along the door dynamic, median dynamic "
                    f"{np.median(vals) / 1000:.1f} s (true mean interval {d['true_mean_interval_s']:.2f} s, "
                    f"{d['changes']} changes)"
                )
            door_cells = set().union(*(cells_along(geo, d["a"], d["b"], pad=3) for d in truth["doors"]))
            wall_cells = set().union(*(cells_along(geo, a, b) for a, b in truth["walls"])) - door_cells
            parts.append(f"dynamic wall cells: {dynamic_values(dyn, wall_cells).size} of {len(wall_cells)}")
            measured = "; ".join(parts)
            what = "two doors toggling"
            tr = ", ".join(f"{d['name']} every {d['true_mean_interval_s']:.1f} s" for d in truth["doors"])
        elif truth["people"]:
            p = truth["people"][0]
            path = cells_along(geo, p["path"][0], p["path"][1], pad=0)
            walls = set().union(*(cells_along(geo, a, b) for a, b in truth["walls"]))
            measured = (
                f"{dynamic_values(dyn, path).size} of {len(path)} cells on the walked line dynamic; "
                f"dynamic wall cells: {dynamic_values(dyn, walls).size} of {len(walls)}; {total} dynamic cells in all"
            )
            what, tr = "a person walking", f"path {p['path']} at {p['speed']} m/s"
        else:
            b = truth["boxes"][0]
            x0, y0, _x1, y1 = b["rect"]
            face = cells_along(geo, [x0, y0], [x0, y1])
            when = b["vanish"] if b["vanish"] is not None else b["appear"]
            measured = (
                f"{dynamic_values(dyn, face).size} dynamic cells on the box face seen by the robot; {total} in all"
            )
            what = "box removed" if b["vanish"] is not None else "box placed"
            tr = f"at t = {when:.0f} s"
        rows.append(f"| `{name}` | {what} | {tr} | {measured}; {r['timing']['realtime_factor']}x real time |")
    return rows


def real_rows(work: Path, images: Path) -> list[str]:
    """The real logs used in the tests, with their pictures."""
    rows = [
        "| log | options | scans used | map | dynamic cells | dynamic areas | map.png | real-time factor |",
        "|---|---|---|---|---|---|---|---|",
    ]
    runs: list[tuple[str, Path, dict[str, Any]]] = [
        ("intel", DATA / "real" / "carmen" / "intel-corrected.log.gz", {"max_urange": 20.0}),
        (
            "leg_tracker",
            DATA / "real" / "bags" / "leg_tracker" / "demos__demo_stationary_simple_environment.bag",
            {"fixed_frame": "laser"},
        ),
    ]
    for name, path, opts in runs:
        if not path.exists():
            rows.append(f"| {name} | - | skipped: {path} is absent | | | | | |")
            continue
        out = work / name
        r = process([path], out, build_config(**opts)).report
        areas = json.loads((out / "report.json").read_text())["areas"]
        picture(out / "map.png", images / f"{name}.png")
        picture(out / "figures" / "map_areas.png", images / f"{name}_areas.png")
        nav2_picture(out, images / f"{name}_nav2.png")
        m = r["map"]
        with Image.open(out / "map.png") as img:
            png = f"{img.width} x {img.height} px, {(out / 'map.png').stat().st_size / 1000:.0f} kB"
        flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in opts.items())
        rows.append(
            f"| `{path.name}` | `{flags}` | {r['scans']['used']} of {r['scans']['in_log']} | "
            f"{m['width']} x {m['height']} at {m['resolution']} m, {m['known_cells']} known, "
            f"{m['occupied_cells']} occupied | {m['dynamic_cells']} | {len(areas)} | {png} | "
            f"{r['timing']['realtime_factor']}x |"
        )
    return rows


def main() -> None:
    """Write docs/scenarios.md and docs/images/."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--docs", type=Path, default=ROOT / "docs")
    args = parser.parse_args()
    images = args.docs / "images"
    images.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="dynmap-figures-"))
    try:
        lines = [
            "# The sample experiments and real logs, measured",
            "",
            "Written by `make figures` (`benchmarks/scenarios.py`) with default parameters (the Markov "
            "estimator, `--min-events 1` for the box samples, whose box changes once); `dynamic` is the mean "
            "time until change. docs/accuracy.md compares both estimators on longer scenarios.",
            "",
            "## Samples against their ground truth",
            "",
            sample_recording(),
            "",
            *sample_rows(work, images),
            "",
            "The bundled doors sample is 3 minutes long: door_b changes 9 times, and its estimate carries the "
            "edge of the recording (the time after its last change counts as observed time).",
            "",
            "| doors | walking | box removed | box placed |",
            "|---|---|---|---|",
            "| ![](images/doors.png) | ![](images/walking.png) | ![](images/box_removed.png) "
            "| ![](images/box_placed.png) |",
            "",
            "## Real logs",
            "",
            *real_rows(work, images),
            "",
            "Each log as dynmap draws it: `map.png` (occupancy, unknown, and the time until change of the "
            "dynamic cells on the colour bar), `figures/map_areas.png` (the 20 largest dynamic areas numbered "
            "as in the report's table, the others drawn without a number) and the nav2 / map_server export "
            "(`dynmap export --grey`: trinary PGM, black occupied, white free, grey unknown). The copies here "
            f"are dynmap's own pictures, at half size or less where one is over {DOC_IMAGE_BYTES // 1000} kB.",
            "",
            "| log | map.png | figures/map_areas.png | nav2 export (map.pgm) |",
            "|---|---|---|---|",
            "| Intel Research Lab (CARMEN) | ![](images/intel.png) | ![](images/intel_areas.png) "
            "| ![](images/intel_nav2.png) |",
            "| leg_tracker stationary demo (ROS 1 bag) | ![](images/leg_tracker.png) "
            "| ![](images/leg_tracker_areas.png) | ![](images/leg_tracker_nav2.png) |",
            "",
        ]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    (args.docs / "scenarios.md").write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {args.docs / 'scenarios.md'}")


if __name__ == "__main__":
    main()
