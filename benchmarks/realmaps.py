"""``make realmaps``: dynmap's nav2 export against the textbook grid on every real CARMEN log.

For each log of ``../shared/data/real/carmen`` with usable poses (laser lines
carrying a pose), ``dynmap process`` then ``dynmap export --grey`` (defaults,
trinary) run as child processes (their peak RSS is measured); the reference
grid (``benchmarks/reference_grid.py``) is built from the same posed scans.
Writes ``docs/realmaps.md`` and the side-by-side pictures
``docs/images/realmap-<log>.png`` (reference left, export right).

Measures, on the common lattice (both grids have 0.05 m cells on the same
origin lattice):

- wall recall: reference-occupied cells with an export-occupied cell within one cell;
- wall precision: export-occupied cells with a reference-occupied cell within one cell;
- leaks: reference-occupied cells that the export calls free;
- free agreement: reference-free cells that the export calls free.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image
from scipy import ndimage

from benchmarks.reference_grid import MAX_RANGE, RESOLUTION, ReferenceGrid, grid_for, no_return_cap
from dynmap_cli.bags import open_bag
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.replay import Pose, PosedScan, Replay

ROOT = Path(__file__).resolve().parents[1]
CARMEN = (ROOT / ".." / "shared" / "data" / "real" / "carmen").resolve()
TARGETS = {"wall_recall": 0.95, "leaks": 0.01, "wall_precision": 0.9, "peak_rss_mb": 1500.0}
#: widest panel of a picture, in pixels (larger maps are reduced, an occupied cell winning its block)
PANEL = 700


@dataclass
class Result:
    """One log's figures."""

    name: str
    scans: int
    wall_recall: float
    wall_precision: float
    leaks: float
    free_agreement: float
    ref_walls: int
    export_walls: int
    peak_rss_mb: float
    seconds: float
    cells: int

    def meets(self) -> bool:
        """Whether every target holds."""
        return (
            self.wall_recall >= TARGETS["wall_recall"]
            and self.leaks <= TARGETS["leaks"]
            and self.wall_precision >= TARGETS["wall_precision"]
            and self.peak_rss_mb < TARGETS["peak_rss_mb"]
        )


# The child prints its own peak (VmHWM) when it exits: ru_maxrss of a child would keep the peak of
# the process it was forked from (Linux carries it across exec), the test runner's when run by pytest.
CHILD = """
import atexit, sys

def _peak():
    with open("/proc/self/status") as f:
        kb = next(int(x.split()[1]) for x in f if x.startswith("VmHWM:"))
    print(f"PEAK_RSS_KB {kb}", file=sys.stderr)

atexit.register(_peak)
from dynmap_cli.cli import main
main()
"""


def run_child(args: list[str]) -> tuple[float, float]:
    """Run ``dynmap ARGS`` in a child; (its own peak RSS in MB, wall seconds).  Raises when it fails."""
    started = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen([sys.executable, "-c", CHILD, *args], stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        text = err.read().decode(errors="replace")
        if proc.returncode != 0:
            raise RuntimeError(f"dynmap {' '.join(args)} failed: {text.strip()}")
    peaks = [int(line.split()[1]) for line in text.splitlines() if line.startswith("PEAK_RSS_KB ")]
    kb = peaks[-1] if peaks else usage.ru_maxrss
    return kb / 1024.0, time.perf_counter() - started


def posed_scans(log: Path) -> list[tuple[float, float, NDArray[np.float64], NDArray[np.float32]]]:
    """(x, y, world beam angles, raw ranges) of every scan with a pose, as dynmap reads the log."""
    out = []
    with open_bag([log]) as bag:
        replay = Replay(
            fixed_frame=None,
            tf_tolerance_ns=100_000_000,
            laser_offset=(0.0, 0.0, 0.0),
            clock="log",
            start_ns=None,
            end_ns=None,
            initial_pose=None,
        )
        for item in replay.feed(bag.records()):
            if isinstance(item, PosedScan):
                out.append((item.pose[0], item.pose[1], item.beam_angles(), item.scan.ranges))
    return out


def posed_stamped_scans(log: Path, *, with_beams: bool = False) -> list[tuple[int, Pose, Any, Any]]:
    """(stamp ns, sensor pose, world beam angles or None, ranges or None) of every posed scan of the log."""
    out: list[tuple[int, Pose, Any, Any]] = []
    with open_bag([log]) as bag:
        replay = Replay(
            fixed_frame=None,
            tf_tolerance_ns=100_000_000,
            laser_offset=(0.0, 0.0, 0.0),
            clock="log",
            start_ns=None,
            end_ns=None,
            initial_pose=None,
        )
        for item in replay.feed(bag.records()):
            if isinstance(item, PosedScan):
                angles, ranges = (item.beam_angles(), item.scan.ranges) if with_beams else (None, None)
                out.append((item.stamp, item.pose, angles, ranges))
    return out


def reference(
    scans: list[tuple[float, float, NDArray[np.float64], NDArray[np.float32]]], x0: float, y0: float
) -> ReferenceGrid:
    """The textbook grid of the scans on the lattice through (x0, y0), without the log's no-return cap."""
    cap = no_return_cap(np.concatenate([np.asarray(r, np.float64) for *_, r in scans])) if scans else None
    xs, ys = [], []
    for ox, oy, ang, r in scans:
        rr = np.asarray(r, np.float64)
        ok = np.isfinite(rr) & (rr > 0) & (rr < MAX_RANGE) & (rr < (cap if cap is not None else np.inf))
        xs += [ox, *(ox + rr[ok] * np.cos(ang[ok])).tolist()[::7]]
        ys += [oy, *(oy + rr[ok] * np.sin(ang[ok])).tolist()[::7]]
        if ok.any():
            xs += [float((ox + rr[ok] * np.cos(ang[ok])).min()), float((ox + rr[ok] * np.cos(ang[ok])).max())]
            ys += [float((oy + rr[ok] * np.sin(ang[ok])).min()), float((oy + rr[ok] * np.sin(ang[ok])).max())]
    grid = grid_for(np.asarray(xs), np.asarray(ys), x0, y0, cap)
    for ox, oy, ang, r in scans:
        grid.add_scan(ox, oy, ang, r)
    return grid


def common(
    a: NDArray[np.int8], ax0: float, ay0: float, b: NDArray[np.int8], bx0: float, by0: float, res: float
) -> tuple[NDArray[np.int8], NDArray[np.int8]]:
    """Both trinary grids (-1/0/100) placed on one array covering both (same lattice); -1 outside."""
    ox = round((bx0 - ax0) / res)
    oy = round((by0 - ay0) / res)
    x_lo, y_lo = min(0, ox), min(0, oy)
    x_hi = max(a.shape[1], ox + b.shape[1])
    y_hi = max(a.shape[0], oy + b.shape[0])
    pa = np.full((y_hi - y_lo, x_hi - x_lo), -1, np.int8)
    pb = pa.copy()
    pa[-y_lo : -y_lo + a.shape[0], -x_lo : -x_lo + a.shape[1]] = a
    pb[oy - y_lo : oy - y_lo + b.shape[0], ox - x_lo : ox - x_lo + b.shape[1]] = b
    return pa, pb


def compare(ref: NDArray[np.int8], exp: NDArray[np.int8]) -> dict[str, float]:
    """The four figures of two trinary grids of one shape (module docstring)."""
    near = np.ones((3, 3), bool)
    r_occ, e_occ = ref == 100, exp == 100
    r_near = ndimage.binary_dilation(r_occ, near)
    e_near = ndimage.binary_dilation(e_occ, near)
    n_ref, n_exp, n_free = int(r_occ.sum()), int(e_occ.sum()), int((ref == 0).sum())
    return {
        "wall_recall": float((r_occ & e_near).sum() / max(n_ref, 1)),
        "wall_precision": float((e_occ & r_near).sum() / max(n_exp, 1)),
        "leaks": float((r_occ & (exp == 0)).sum() / max(n_ref, 1)),
        "free_agreement": float(((ref == 0) & (exp == 0)).sum() / max(n_free, 1)),
        "ref_walls": n_ref,
        "export_walls": n_exp,
    }


def trinary_of_export(yaml_path: Path) -> tuple[NDArray[np.int8], float, float]:
    """The exported map as 100 / 0 / -1 and its origin, read back as map_server does."""
    m = load_map(yaml_path)
    d = m.data
    return np.where(d >= 65, 100, np.where((d >= 0) & (d <= 19), 0, -1)).astype(np.int8), m.geometry.x0, m.geometry.y0


def panel(tri: NDArray[np.int8]) -> NDArray[np.uint8]:
    """Grey pixels (black occupied, white free, grey unknown), reduced to at most PANEL wide; row 0 = top."""
    k = max(1, -(-max(tri.shape) // PANEL))
    h, w = -(-tri.shape[0] // k) * k, -(-tri.shape[1] // k) * k
    pad = np.full((h, w), -1, np.int8)
    pad[: tri.shape[0], : tri.shape[1]] = tri
    blocks = pad.reshape(h // k, k, w // k, k)
    occ = (blocks == 100).any(axis=(1, 3))
    free = (blocks == 0).any(axis=(1, 3))
    px = np.full(occ.shape, 205, np.uint8)
    px[free] = 254
    px[occ] = 0
    return px[::-1]


def picture(ref: NDArray[np.int8], exp: NDArray[np.int8], dst: Path) -> None:
    """Reference and export side by side, cropped to what either knows."""
    known = (ref >= 0) | (exp >= 0)
    ys, xs = np.nonzero(known)
    sl = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
    a, b = panel(ref[sl]), panel(exp[sl])
    gap = np.full((a.shape[0], 8), 255, np.uint8)
    Image.fromarray(np.hstack([a, gap, b])).save(dst, optimize=True)


def usable(log: Path) -> bool:
    """Whether the log's laser lines carry poses (every FLASER/RLASER/ROBOTLASER1 line does)."""
    with open_bag([log]) as bag:
        return any(t.msgtype.endswith("LaserScan") for t in bag.topics)


def measure(log: Path, work: Path, images: Path | None) -> Result:
    """Process, export and compare one log."""
    name = log.name.split(".")[0]
    out, nav = work / name, work / f"{name}-nav"
    rss1, sec1 = run_child(["--quiet", "process", str(log), "-o", str(out), "--overwrite"])
    rss2, sec2 = run_child(["--quiet", "export", str(out / "map.yaml"), "-o", str(nav), "--grey", "--overwrite"])
    exp, ex0, ey0 = trinary_of_export(nav / "map.yaml")
    scans = posed_scans(log)
    ref = reference(scans, ex0, ey0)
    a, b = common(ref.trinary(), ref.x0, ref.y0, exp, ex0, ey0, RESOLUTION)
    fig = compare(a, b)
    if images is not None:
        picture(a, b, images / f"realmap-{name}.png")
    return Result(
        name,
        len(scans),
        fig["wall_recall"],
        fig["wall_precision"],
        fig["leaks"],
        fig["free_agreement"],
        int(fig["ref_walls"]),
        int(fig["export_walls"]),
        max(rss1, rss2),
        sec1 + sec2,
        int(exp.size),
    )


def write_doc(results: list[Result], path: Path, failed: list[str] | None = None) -> None:
    """``docs/realmaps.md``."""
    lines = [
        "# Real logs: the nav2 export against the textbook grid",
        "",
        "Written by `make realmaps` (`benchmarks/realmaps.py`); do not edit by hand.",
        "",
        "Every CARMEN log of `../shared/data/real/carmen` (GMapping-corrected poses) is processed with",
        "default options (`dynmap process LOG -o OUT`, then `dynmap export OUT/map.yaml -o NAV --grey`,",
        "trinary) and compared with the textbook occupancy grid built from the same posed scans",
        "(`benchmarks/reference_grid.py`: inverse sensor model, l_occ = +0.85, l_free = -0.4, clamped at",
        "±3.5, occupied above p = 0.65, free below p = 0.196, beams under 40 m, 0.05 m cells). As in the",
        "textbook (Thrun et al., *Probabilistic Robotics*: a max-range reading is no hit), the reference",
        "leaves out the readings at the log's no-return cap, found from the readings alone (the log's",
        "maximum written again and again: at least 0.2 % of the readings within 0.2 m below the maximum,",
        "20 times the median 0.2 m bin of the 3 m below; repeated below each cap found), independently of",
        "dynmap's own CARMEN cap rule: Örebro's 32.767 m cap would otherwise be drawn as walls.",
        "",
        "- wall recall: reference-occupied cells with an export-occupied cell within one cell (target >= 0.95);",
        "- wall precision: export-occupied cells with a reference-occupied cell within one cell (target >= 0.9);",
        "- leaks: reference-occupied cells that the export calls free (target <= 1%);",
        "- free agreement: reference-free cells that the export calls free (no target: the export clears",
        "  along beams without a return up to `--no-return-range`, which the reference ignores, and shows",
        "  unknown a free cell beside a wall that hit beams ended in, in at least 2% of its beams: docs/algorithm.md);",
        "- peak RSS: the larger of `process` and `export` (target < 1.5 GB); time: both commands.",
        "",
        "| log | scans | wall recall | wall precision | leaks | free agreement | reference walls | "
        "export walls | export cells | peak RSS MB | s | targets |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r.name} | {r.scans} | {r.wall_recall:.3f} | {r.wall_precision:.3f} | {100 * r.leaks:.2f}% | "
            f"{r.free_agreement:.3f} | {r.ref_walls} | {r.export_walls} | {r.cells:,} | {r.peak_rss_mb:.0f} | "
            f"{r.seconds:.1f} | {'met' if r.meets() else 'NOT met'} |"
        )
    lines += [f"- could not be measured: {f}" for f in failed or []]
    lines += ["", "Reference (left) and dynmap's export (right); black occupied, white free, grey unknown.", ""]
    for r in results:
        lines += [f"### {r.name}", "", f"![{r.name}: reference left, export right](images/realmap-{r.name}.png)", ""]
    from benchmarks.realmaps_perturbed import kept_section

    kept = kept_section(path)  # the section of --perturb stays as it was measured
    path.write_text("\n".join([*lines, *kept, ""] if kept else lines), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    """Measure every (or the given) log; exit 1 when a target is missed."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("logs", nargs="*", type=Path, help="logs to measure (default: every CARMEN log)")
    ap.add_argument("--output", type=Path, default=ROOT / "docs" / "realmaps.md")
    ap.add_argument("--images", type=Path, default=ROOT / "docs" / "images")
    ap.add_argument("--perturb", action="store_true", help="refinement on perturbed poses (its own section)")
    args = ap.parse_args(argv)
    if args.perturb:
        from benchmarks.realmaps_perturbed import LOGS, run

        return run(args.logs or [CARMEN / f"{name}.log.gz" for name in LOGS], args.output)
    logs = args.logs or sorted(CARMEN.glob("*.log.gz"), key=lambda p: p.stat().st_size)  # small logs first
    results: list[Result] = []
    failed: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        for log in logs:
            if not usable(log):
                print(f"{log.name}: no laser lines with poses, skipped", file=sys.stderr)
                continue
            try:
                r = measure(log, Path(tmp), args.images)
            except RuntimeError as err:
                print(f"{log.name}: {err}", file=sys.stderr)
                failed.append(f"{log.name}: {err}")
                write_doc(results, args.output, failed)
                continue
            print(
                f"{r.name}: recall {r.wall_recall:.3f} precision {r.wall_precision:.3f} leaks {100 * r.leaks:.2f}% "
                f"free {r.free_agreement:.3f} rss {r.peak_rss_mb:.0f} MB {r.seconds:.1f} s",
                file=sys.stderr,
            )
            results.append(r)
            write_doc(results, args.output, failed)  # after every log: a long run keeps what it measured
    return 0 if all(r.meets() for r in results) and not failed else 1


if __name__ == "__main__":
    raise SystemExit(main())
