"""What ``process --timeline 10s`` costs on the thesis configuration of ``benchmarks/run.py``.

``python -m benchmarks.timeline`` runs ``dynmap process`` on the 10-minute thesis log
with and without ``--timeline 10s`` (alternating, two runs each, best counts) and
writes the section "``dynmap process --timeline``" of docs/benchmarks.md, leaving
the rest of the file as it is.  ``make bench`` runs the same function.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from benchmarks.run import CACHE, process_log

TITLE = "## `dynmap process --timeline`: the thesis configuration"
EVERY = "10s"


def _timed(cmd: list[str]) -> tuple[float, float, float]:
    """Wall seconds, CPU seconds (user + system) and peak RSS (MB) of one child process (GNU time)."""
    done = subprocess.run(["/usr/bin/time", "-f", "%e %U %S %M", *cmd], check=True, capture_output=True, text=True)
    wall, user, system, rss = done.stderr.strip().splitlines()[-1].split()
    return float(wall), float(user) + float(system), int(rss) / 1024


def bench_timeline(estimators: tuple[str, ...] = ("thesis", "markov"), runs: int = 3) -> list[str]:
    """Wall time and peak RSS of ``process`` with and without ``--timeline 10s``, and the timeline's size."""
    path = process_log()
    out = CACHE / "timeline-out"
    base = [sys.executable, "-m", "dynmap_cli.cli", "-q", "process", str(path), "-o", str(out), "--overwrite"]
    base += ["--resolution", "0.02", "--max-urange", "5"]
    rows = [
        TITLE,
        "",
        f"The log and options of the `process` benchmark above, once plain and once with `--timeline {EVERY}`",
        f"(runs alternate, {runs} each, the best counts; reports and figures included in both). The CPU time",
        "(user + system of the process) is the fairer measure on a machine shared with other work; the",
        "overhead is given for both.",
        "Every frame is the whole grid: `/map` (int8 a cell) and `/dynmap/grid` (six float32 fields a",
        "cell, 24 bytes), zstd-compressed in 4 MB chunks; `/dynmap/pose` holds one 76-byte pose a scan.",
        "",
        "| estimator | wall s plain | wall s --timeline | wall: slower by | CPU s plain | CPU s --timeline "
        "| CPU: slower by | peak RSS MB plain | peak RSS MB --timeline | frames | timeline MB "
        "| MB a frame (uncompressed) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for est in estimators:
        cmd = [*base, "--estimator", est]
        subprocess.run([*cmd[:4], "--help"], check=True, capture_output=True)  # warm the imports
        plain, timed = [], []
        for _ in range(runs):
            plain.append(_timed(cmd))
            timed.append(_timed([*cmd, "--timeline", EVERY]))
        report = json.loads((out / "report.json").read_text())
        m = report["map"]
        cells = m["width"] * m["height"]
        size = (out / "timeline.mcap").stat().st_size / 1e6
        frames = _frames(out / "timeline.mcap")
        best_p, best_t = min(r[0] for r in plain), min(r[0] for r in timed)
        cpu_p, cpu_t = min(r[1] for r in plain), min(r[1] for r in timed)
        rows.append(
            f"| {est} | {best_p:.1f} | {best_t:.1f} | {100 * (best_t / best_p - 1):+.0f}% | "
            f"{cpu_p:.1f} | {cpu_t:.1f} | {100 * (cpu_t / cpu_p - 1):+.0f}% | "
            f"{max(r[2] for r in plain):.0f} | {max(r[2] for r in timed):.0f} | {frames} | {size:.1f} | "
            f"{cells * 25 / 1e6:.1f} |"
        )
        print(rows[-1], flush=True)
    rows += [
        "",
        "Target: at most 20% slower with `--timeline 10s`; memory flat (it does not grow with the log).",
        "",
        "Why whole frames: `foxglove.Grid` and `nav_msgs/OccupancyGrid` each replace the previous message",
        "of their topic, so a message holding only the cells that changed would show as the whole map;",
        "`foxglove.Grid` has no message for a part of a grid (rviz's `map_msgs/OccupancyGridUpdate` is",
        "for occupancy only). The cost of a whole frame is the",
        "uncompressed size above (serialising, the chunk CRC and zstd pass over it once); zstd brings",
        "the unchanged and unknown cells down to the timeline size above. The replay only copies the six",
        "layers a frame shows (about 29 bytes a cell); a writer thread turns them into messages and",
        "writes the file while the replay goes on, with at most one frame waiting, so the extra memory",
        "is a constant few frames' worth (the peak RSS difference above), whatever the length of the log.",
        "The CPU time is the whole cost; the wall time depends on a free second core for the writer.",
        "",
    ]
    return rows


def _frames(path: Path) -> int:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {c.id: c.topic for c in summary.channels.values()}
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    return int(sum(n for cid, n in counts.items() if topics.get(cid) == "/dynmap/grid"))


def splice(doc: Path, rows: list[str]) -> None:
    """Put ``rows`` into ``doc`` in place of its timeline section (before the closing line if it has none)."""
    lines = doc.read_text(encoding="utf-8").splitlines() if doc.exists() else ["# Benchmarks", ""]
    if TITLE in lines:
        start = lines.index(TITLE)
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), None)
        if end is None:
            end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("Whole benchmark run")), None)
        lines[start : end if end is not None else len(lines)] = rows
    else:
        at = next((i for i, line in enumerate(lines) if line.startswith("Whole benchmark run")), len(lines))
        lines[at:at] = rows
    doc.write_text("\n".join(lines) + "\n", encoding="utf-8")


def main() -> None:
    """Run the timeline benchmark and write its section of docs/benchmarks.md."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--output", type=Path, default=Path("docs/benchmarks.md"))
    parser.add_argument("--estimator", choices=["thesis", "markov"], action="append", default=None)
    parser.add_argument("--runs", type=int, default=3, help="Runs of each variant (the best counts).")
    args = parser.parse_args()
    rows = bench_timeline(tuple(args.estimator or ("thesis", "markov")), runs=args.runs)
    splice(args.output, rows)
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
