"""``make bench``: speed of dynmap's reader against plain rosbags, written to docs/benchmarks.md.

The log is generated once into ``benchmarks/.cache`` by the project's simulator:
20 000 scans of 541 beams (50 Hz, 400 s) plus 50 Hz odometry and TF, as a ROS 1
bag and as a ROS 2 bag with mcap storage.  Each reader runs three times; the best
time counts.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import platform
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

import dynmap_cli
from dynmap_cli.bags import open_bag
from dynmap_cli.sim import EPOCH_NS, emit, make_scenario
from dynmap_cli.sim.scenarios import Scenario, ground_truth
from dynmap_cli.sim.writers import write_log

CACHE = Path(__file__).resolve().parent / ".cache"
SCANS = 20_000
RATE = 50.0
BEAMS = 541


def fingerprint(sc: Scenario) -> str:
    """Eight hex digits naming a scenario's definition: a cached log is made again when it changes."""
    return hashlib.sha256(json.dumps(ground_truth(sc), sort_keys=True).encode()).hexdigest()[:8]


def reader_log(fmt: str) -> Path:
    """The benchmark log in ``fmt`` (ros1 or ros2-mcap), generated when missing."""
    CACHE.mkdir(exist_ok=True)
    sc = make_scenario("drive", duration=SCANS / RATE, scan_rate=RATE, beams=BEAMS)
    path = CACHE / f"reader-{SCANS}x{BEAMS}-{fingerprint(sc)}.{'bag' if fmt == 'ros1' else 'ros2'}"
    if not path.exists():
        tmp = path.with_name(path.name + ".tmp")
        write_log(emit(sc), tmp, fmt, epoch_ns=EPOCH_NS)
        tmp.rename(path)
    return path


def best_of(n: int, func: Callable[[], int]) -> tuple[float, int]:
    """Best wall time of ``n`` runs and the count the function returned."""
    times = []
    count = 0
    for _ in range(n):
        t0 = time.perf_counter()
        count = func()
        times.append(time.perf_counter() - t0)
    return min(times), count


def ours(path: Path) -> int:
    """Typed records of the scan, odometry and TF topics through ``open_bag``."""
    n = 0
    with open_bag(path) as bag:
        for _ in bag:
            n += 1
    return n


def plain_rosbags(path: Path) -> int:
    """rosbags AnyReader: read and deserialise the same topics, nothing else."""
    n = 0
    store = get_typestore(Stores.LATEST)
    with AnyReader([path], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic in {"/scan", "/odom", "/tf", "/tf_static"}]
        for conn, _t, raw in reader.messages(connections=conns):
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return n


def machine() -> str:
    """One line about the machine."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (
        f"{cpu}, {os.cpu_count()} cores, {mem:.0f} GiB; Python {platform.python_version()}, "
        f"numpy {np.__version__}, rosbags {metadata.version('rosbags')}, numba {metadata.version('numba')}, "
        f"dynmap {dynmap_cli.__version__}"
    )


def bench_reader() -> list[str]:
    """Reader throughput table rows."""
    rows = [
        "## Reader: `open_bag` against rosbags `AnyReader`",
        "",
        f"Log: {SCANS} LaserScans of {BEAMS} beams at {RATE:.0f} Hz, odometry and TF at 50 Hz "
        "(simulated `drive` scenario), read whole: scans, odometry, `/tf`, `/tf_static`.",
        "dynmap decodes every message into typed records (a TF message with two transforms gives two);",
        "rosbags reads and deserialises the same messages and does nothing else.",
        "",
        "| format | file MB | messages | dynmap s | dynmap records/s | rosbags s | rosbags msgs/s | ratio |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for fmt, label in (("ros1", "ROS 1 bag"), ("ros2-mcap", "ROS 2 mcap")):
        path = reader_log(fmt)
        size = sum(p.stat().st_size for p in ([*path.rglob("*")] if path.is_dir() else [path]) if p.is_file())
        t_ours, n_rec = best_of(3, lambda p=path: ours(p))  # type: ignore[misc]
        t_ref, n_msg = best_of(3, lambda p=path: plain_rosbags(p))  # type: ignore[misc]
        rows.append(
            f"| {label} | {size / 1e6:.1f} | {n_msg} | {t_ours:.2f} | {n_rec / t_ours:,.0f} | "
            f"{t_ref:.2f} | {n_msg / t_ref:,.0f} | {t_ours / t_ref:.2f} |"
        )
        print(rows[-1], flush=True)
    rows += ["", "Target: ratio (dynmap time / rosbags time) at most 1.5.", ""]
    return rows


PROCESS_SECONDS = 600.0


def process_log() -> Path:
    """The thesis configuration: 10 min, 541 beams over 270 deg at 50 Hz, odometry and TF at 50 Hz."""
    CACHE.mkdir(exist_ok=True)
    sc = make_scenario("drive", duration=PROCESS_SECONDS, scan_rate=RATE, beams=BEAMS)
    path = CACHE / f"thesis-10min-541x50Hz-{fingerprint(sc)}.bag"
    if not path.exists():
        tmp = path.with_name(path.name + ".tmp")
        write_log(emit(sc), tmp, "ros1", epoch_ns=EPOCH_NS)
        tmp.rename(path)
    return path


def _timed(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of one child process (GNU time when present)."""
    t0 = time.perf_counter()
    if Path("/usr/bin/time").exists():
        done = subprocess.run(["/usr/bin/time", "-f", "%M", *cmd], check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        return wall, int(done.stderr.strip().splitlines()[-1]) / 1024
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024


def bench_process() -> list[str]:
    """``dynmap process`` in its own process, each estimator: wall time, real-time factor, peak RSS."""
    path = process_log()
    out = CACHE / "process-out"
    base = [sys.executable, "-m", "dynmap_cli.cli", "-q", "process", str(path), "-o", str(out), "--overwrite"]
    base += ["--resolution", "0.02", "--max-urange", "5"]
    t_read, n_msg = best_of(1, lambda: plain_rosbags(path))
    rows = [
        "## `dynmap process`: the thesis configuration",
        "",
        f"Log: {PROCESS_SECONDS / 60:.0f} minutes of a LMS100-like laser ({BEAMS} beams over 270 degrees, "
        f"{RATE:.0f} Hz), odometry and TF at 50 Hz, a robot driving a loop through a 20 x 20 m world with "
        "two doors, two walking people and a crate (simulated `drive` scenario, ROS 1 bag, "
        f"{path.stat().st_size / 1e6:.0f} MB). Processed with `--resolution 0.02 --max-urange 5`, in its own "
        f"process, reports and figures included. Plain rosbags needs {t_read:.1f} s to read and deserialise "
        f"the same file ({n_msg} messages).",
        "",
        "| estimator | scans | map cells | wall s | real-time factor | peak RSS MB | wall / rosbags |",
        "|---|---|---|---|---|---|---|",
    ]
    for est in ("thesis", "markov"):
        cmd = [*base, "--estimator", est]
        subprocess.run([*cmd[:4], "--help"], check=True, capture_output=True)  # warm the imports
        runs = [_timed(cmd) for _ in range(2)]
        best = min(r[0] for r in runs)
        rss = max(r[1] for r in runs)
        report = json.loads((out / "report.json").read_text())
        m = report["map"]
        rows.append(
            f"| {est} | {report['scans']['used']} | {m['width']} x {m['height']} | {best:.1f} | "
            f"{report['time']['duration_s'] / best:.0f}x | {rss:.0f} | {best / t_read:.1f} |"
        )
        print(rows[-1], flush=True)
    rows += [
        "",
        "Targets: at least 20x real time (aim 100x), peak RSS under 1 GB, one process on this machine.",
        "",
    ]
    return rows


def bench_yaml() -> list[str]:
    """Writing and reading a 1000 x 1000 map's YAML with all three dynamic arrays."""
    from dynmap_cli.io.mapfile import read_map_yaml, write_map_yaml

    rng = np.random.default_rng(0)
    n = 1000 * 1000
    arrays: dict[str, Any] = {
        "dynamic": np.where(rng.random(n) < 0.05, rng.integers(1, 600_000, n), 0).astype(np.uint32),
        "dynamic_trend": rng.integers(-1, 2, n).astype(np.int8),
        "dynamic_time": rng.integers(0, 10**7, n).astype(np.uint32),
    }
    path = CACHE / "yaml-1000x1000.yaml"
    CACHE.mkdir(exist_ok=True)

    def write() -> int:
        write_map_yaml(path, {"image": "map.ppm"}, arrays)
        return 0

    t_write, _ = best_of(3, write)
    t_read, _ = best_of(3, lambda: len(read_map_yaml(path)[1]))
    rows = [
        "## Map YAML: 1000 x 1000 cells, three arrays of a million entries",
        "",
        "| file MB | write s | read s |",
        "|---|---|---|",
        f"| {path.stat().st_size / 1e6:.1f} | {t_write:.2f} | {t_read:.2f} |",
        "",
    ]
    print(rows[-2], flush=True)
    return rows


BATCH_LOGS = 8


def bench_batch() -> list[str]:
    """``dynmap batch`` of 8 sample-size logs with --jobs 1 and --jobs 2."""
    from dynmap_cli.sim import simulate_to

    folder = CACHE / "batch-logs"
    sc = make_scenario("walking", duration=60.0)
    stamp = folder / f".made-{fingerprint(sc)}"
    if not stamp.exists():
        if folder.exists():
            import shutil

            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        for i in range(BATCH_LOGS):
            simulate_to("walking", folder / f"walk-{i}.bag", duration=60.0, seed=i, time_offset=70.0 * i)
        stamp.touch()
    size = sum(p.stat().st_size for p in folder.glob("*.bag")) / 1e6
    out = CACHE / "batch-out"
    results = {}
    for jobs in (1, 2):
        cmd = [sys.executable, "-m", "dynmap_cli.cli", "-q", "batch", str(folder), "-o", str(out)]
        cmd += ["--jobs", str(jobs), "--overwrite"]
        runs = [_timed(cmd) for _ in range(2)]
        results[jobs] = (min(r[0] for r in runs), max(r[1] for r in runs))
        print(jobs, results[jobs], flush=True)
    t1, t2 = results[1][0], results[2][0]
    return [
        "## `dynmap batch`: 8 sample-size logs",
        "",
        f"{BATCH_LOGS} ROS 1 bags of the `walking` scenario, 60 s each (600 scans of 181 beams), "
        f"{size:.1f} MB in all; every log processed with default options, reports included, "
        "`--overwrite` so that nothing is skipped. Wall time of the whole command.",
        "",
        "| --jobs | wall s | speed-up | peak RSS MB (parent) |",
        "|---|---|---|---|",
        f"| 1 | {t1:.1f} | 1.00 | {results[1][1]:.0f} |",
        f"| 2 | {t2:.1f} | {t1 / t2:.2f} | {results[2][1]:.0f} |",
        "",
        "`--jobs 1` runs the logs one after the other in the batch process; `--jobs 2` starts two worker",
        "processes from a fork server that imports dynmap once. A log of this size takes about 1.2 s, and",
        "starting the command and the fork server (about 2 s each, imports) is a large share of the total.",
        "",
    ]


def bench_merge() -> list[str]:
    """Merging two 1000 x 1000 maps: the statistics in memory, and ``dynmap merge`` end to end."""
    from dynmap_cli.config import ProcessConfig
    from dynmap_cli.core.grid import GridGeometry
    from dynmap_cli.core.markov import MarkovEstimator, MarkovParams
    from dynmap_cli.core.merge import merge_states
    from dynmap_cli.core.state import MapState
    from dynmap_cli.mapping.sessions import Partial, write_partial

    rng = np.random.default_rng(1)
    n = 1000
    states = []
    for k in range(2):
        st = MapState.empty(GridGeometry(0.05, 0.0, 0.0, n, n))
        lay = st.layers
        lay["visits"][:] = rng.integers(0, 500, (n, n))
        lay["hits"][:] = (lay["visits"] * rng.random((n, n)) * 0.3).astype(np.uint32)
        lay["t_occ"][:] = rng.random((n, n)) * 50
        lay["t_free"][:] = rng.random((n, n)) * 500
        for _ in range(40):  # doors and paths: 40 patches of 20 x 20 cells that change
            y, x = rng.integers(0, n - 20, 2)
            lay["n_entry"][y : y + 20, x : x + 20] = rng.poisson(5.0, (20, 20))
        lay["n_exit"][:] = lay["n_entry"]
        lay["m_state"][:] = rng.integers(-1, 2, (n, n))
        lay["m_last_obs_ns"][:] = rng.integers(0, 10**12, (n, n)) + k
        st.last_scan_ns = 10**12
        states.append(st)
    cfg = ProcessConfig()

    def core() -> int:
        merged = merge_states(states)
        MarkovEstimator(MarkovParams()).finalize(merged.copy(), 10**12)
        return 0

    t_core, _ = best_of(3, core)
    folders = []
    for k, st in enumerate(states):
        src = {"path": f"synthetic-{k}", "parameters": cfg.as_dict(), "report": {}}
        events = (np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32))
        write_partial(Partial(st, events, [src]), CACHE / f"merge-in-{k}", overwrite=True)
        folders.append(str(CACHE / f"merge-in-{k}" / "map.yaml"))
    cmd = [sys.executable, "-m", "dynmap_cli.cli", "-q", "merge", *folders, "-o", str(CACHE / "merge-out")]
    runs = [_timed([*cmd, "--overwrite"]) for _ in range(2)]
    t_cli, rss = min(r[0] for r in runs), max(r[1] for r in runs)
    rows = [
        "## Merging two 1000 x 1000 maps",
        "",
        "Two maps of 1000 x 1000 cells (50 x 50 m at 0.05 m) with random statistics, 40 patches of",
        "20 x 20 changing cells each.",
        "",
        "| what | wall s | peak RSS MB |",
        "|---|---|---|",
        f"| statistics in memory: `merge_states` + finalize (rates, dynamic) | {t_core:.2f} | - |",
        f"| `dynmap merge a/map.yaml b/map.yaml -o out`: read both, merge, write map, stats, reports | "
        f"{t_cli:.1f} | {rss:.0f} |",
        "",
    ]
    print(rows[-3], rows[-2], flush=True)
    return rows


def main() -> None:
    """Run every benchmark and write the Markdown report."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--output", type=Path, default=Path("docs/benchmarks.md"))
    parser.add_argument(
        "--only",
        choices=["reader", "process", "yaml", "batch", "merge", "timeline"],
        default=None,
        help="Run one benchmark.",
    )
    args = parser.parse_args()
    started = time.perf_counter()
    lines = [
        "# Benchmarks",
        "",
        "Written by `make bench` (`benchmarks/run.py`); numbers are wall times on the machine below,",
        "best of three runs (two for `process`).",
        "",
        f"- date: {datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')}",
        f"- machine: {machine()}",
        "",
    ]
    if args.only in (None, "reader"):
        lines += bench_reader()
    if args.only in (None, "yaml"):
        lines += bench_yaml()
    if args.only in (None, "process"):
        lines += bench_process()
    if args.only in (None, "batch"):
        lines += bench_batch()
    if args.only in (None, "merge"):
        lines += bench_merge()
    if args.only in (None, "timeline"):
        from benchmarks.timeline import bench_timeline

        lines += bench_timeline()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    lines += [f"Whole benchmark run: {time.perf_counter() - started:.0f} s, peak RSS {peak:.0f} MB.", ""]
    args.output.write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
