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
    """One line about the machine: CPU model (``lscpu``), cores (``nproc``), memory, Python and libraries."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        lscpu = subprocess.run(["lscpu"], check=True, capture_output=True, text=True).stdout
        fields = dict(line.split(":", 1) for line in lscpu.splitlines() if ":" in line)
        cpu = fields.get("Model name", cpu).strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (
        f"{cpu}, {len(os.sched_getaffinity(0))} cores (nproc), {mem:.0f} GiB; Python {platform.python_version()}, "
        f"numpy {np.__version__}, scipy {metadata.version('scipy')}, matplotlib {metadata.version('matplotlib')}, "
        f"rosbags {metadata.version('rosbags')}, numba {metadata.version('numba')}, dynmap {dynmap_cli.__version__}"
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


def _subreaper() -> None:
    """Make this process the reaper of its orphaned descendants (Linux), so that the CPU time of a
    command's fork server and workers, which its main process does not wait for, is counted too."""
    import contextlib
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER


def _reap() -> None:
    """Wait for every descendant that was left to this process."""
    while True:
        try:
            pid, _status = os.waitpid(-1, 0)
        except ChildProcessError:
            return
        if pid == 0:
            return


def measured(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float, float]:
    """Wall s, CPU s (user + system of the command and every process it started) and peak RSS MB
    (the largest single process, GNU time when present) of one run of ``cmd``."""
    _subreaper()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    rss = 0.0
    if Path("/usr/bin/time").exists():
        done = subprocess.run(["/usr/bin/time", "-f", "%M", *cmd], check=True, capture_output=True, text=True, env=env)
        rss = int(done.stderr.strip().splitlines()[-1]) / 1024
    else:
        subprocess.run(cmd, check=True, capture_output=True, env=env)
    _reap()
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, rss


def best_measured(n: int, cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float, float]:
    """The run of least wall time of ``n`` (its CPU time), and the largest peak RSS."""
    runs = [measured(cmd, env) for _ in range(n)]
    best = min(runs, key=lambda r: r[0])
    return best[0], best[1], max(r[2] for r in runs)


def load_note() -> str:
    """The machine's load averages (1, 5, 15 min), as ``uptime`` prints them."""
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f}, {five:.2f}, {fifteen:.2f} on {os.cpu_count()} cores"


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
        f"the same file ({n_msg} messages). Measured {_now()}, {load_note()}; best of two runs.",
        "",
        "| estimator | scans | map cells | wall s | real-time factor | peak RSS MB | wall / rosbags |",
        "|---|---|---|---|---|---|---|",
    ]
    got: dict[str, tuple[float, float, float]] = {}
    for est in ("thesis", "markov"):
        cmd = [*base, "--estimator", est]
        subprocess.run([*cmd[:4], "--help"], check=True, capture_output=True)  # warm the imports
        runs = [_timed(cmd) for _ in range(2)]
        best = min(r[0] for r in runs)
        rss = max(r[1] for r in runs)
        report = json.loads((out / "report.json").read_text())
        m = report["map"]
        got[est] = (report["time"]["duration_s"] / best, best / t_read, rss)
        rows.append(
            f"| {est} | {report['scans']['used']} | {m['width']} x {m['height']} | {best:.1f} | "
            f"{got[est][0]:.0f}x | {rss:.0f} | {got[est][1]:.1f} |"
        )
        print(rows[-1], flush=True)
    rows += ["", "Targets, on this machine (two cores):", ""]
    for est, rtf, floor in (("thesis", 100, 5), ("markov", 50, 10)):
        speed, ratio, _rss = got[est]
        verdict = "met" if speed >= rtf and ratio <= floor else "not met"
        rows.append(
            f"- {est}: at least {rtf}x real time and at most {floor}x the read floor (plain rosbags): "
            f"{speed:.0f}x and {ratio:.1f}x, {verdict};"
        )
    most = max(r[2] for r in got.values())
    rows += [
        f"- peak RSS under 700 MB, either estimator: {most:.0f} MB at most, {'met' if most < 700 else 'not met'}.",
        "",
        "What stops the real-time targets is the per-scan work over the cells each scan sees (its update",
        "area and its beams' cells), not reading: the read floor is a small part of the time (the last",
        'column). With two CPUs the ray traversal of each scan runs beside the estimator ("Throughput with',
        'cores" below). Reaching the targets would take per-scan kernels several times faster than these.',
        "",
    ]
    return rows


def bench_scaling() -> list[str]:
    """``dynmap process`` (thesis configuration) on one core and on two, each estimator (``taskset``)."""
    import shutil

    path = process_log()
    out = CACHE / "scaling-out"
    base = [sys.executable, "-m", "dynmap_cli.cli", "-q", "process", str(path), "-o", str(out), "--overwrite"]
    base += ["--resolution", "0.02", "--max-urange", "5"]
    if shutil.which("taskset") is None or (os.cpu_count() or 1) < 2:
        return ["## Throughput with cores", "", "Not measured: needs `taskset` and two cores.", ""]
    rows = [
        "## Throughput with cores: `dynmap process`, the thesis configuration",
        "",
        f"Measured {_now()}, {load_note()}. The log and options of the `process` section, one run each, "
        "pinned with `taskset -c 0` (one core) and `taskset -c 0,1` (two). The batch section gives the "
        "same for workers.",
        "",
        "| estimator | cores | wall s | CPU s | CPU / wall | speed-up (wall) |",
        "|---|---|---|---|---|---|",
    ]
    for est in ("thesis", "markov"):
        got = {}
        for cores in ("0", "0,1"):
            got[cores] = measured(["taskset", "-c", cores, *base, "--estimator", est])
        for cores, label in (("0", "1"), ("0,1", "2")):
            w, c, _r = got[cores]
            rows.append(f"| {est} | {label} | {w:.1f} | {c:.1f} | {c / w:.2f} | {got['0'][0] / w:.2f} |")
            print(rows[-1], flush=True)
    rows += [
        "",
        "One log is one process. With two CPUs the ray traversal of each scan (the navigation layer's counts,",
        "`core/occupancy.trace_rays`) runs on a second thread while the estimator takes the same scan and the",
        "replay reads the next (`core/sidework.py`; the map is the same, bit for bit). With one CPU everything",
        "runs on one thread. The Markov estimator's own per-scan work is longer than the traversal, so the",
        "traversal is hidden behind it; the thesis estimator's is shorter, and the traversal and the replay's",
        "reading share the time. Many logs use the cores through `dynmap batch --jobs` (its section).",
        "",
    ]
    return rows


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")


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


SAMPLE = Path(__file__).resolve().parent.parent / "sample_bags" / "doors.mcap"


def bench_startup() -> list[str]:
    """``dynmap process`` on the 3-minute sample end to end: warm, with a fresh numba cache, imports alone."""
    import tempfile

    out = CACHE / "startup-out"
    CACHE.mkdir(exist_ok=True)
    cmd = [sys.executable, "-m", "dynmap_cli.cli", "-q", "process", str(SAMPLE), "-o", str(out), "--overwrite"]
    measured(cmd)  # the numba cache of this tree written, the files in the page cache
    warm = best_measured(3, cmd)
    report = json.loads((out / "report.json").read_text())
    imports = best_measured(3, [sys.executable, "-c", "import dynmap_cli.cli, dynmap_cli.commands.process"])
    run_s = float(report["timing"]["wall_s"])
    rest = max(warm[0] - run_s - imports[0], 0.0)
    with tempfile.TemporaryDirectory() as fresh:  # a fresh clone: numba compiles every kernel once
        cold = measured(cmd, env={**os.environ, "NUMBA_CACHE_DIR": fresh})
    rows = [
        "## Startup: `dynmap process` on the 3-minute sample",
        "",
        f"Measured {_now()}, {load_note()}. `dynmap process {SAMPLE.parent.name}/{SAMPLE.name}` "
        f"({report['time']['duration_s']:.0f} s of log, {report['scans']['used']} scans, default options: "
        "the Markov estimator, every output and figure), end to end in its own process. CPU is user + "
        "system time; the machine is shared, so the wall time is the less reliable figure.",
        "",
        "| what | wall s | CPU s | peak RSS MB |",
        "|---|---|---|---|",
        f"| imports of the command (`import dynmap_cli.cli, dynmap_cli.commands.process`) | {imports[0]:.2f} | "
        f"{imports[1]:.2f} | {imports[2]:.0f} |",
        f"| `dynmap process`, numba cache present (best of 3) | {warm[0]:.2f} | {warm[1]:.2f} | {warm[2]:.0f} |",
        f"| `dynmap process`, first run of a fresh clone (empty numba cache: every kernel compiled) | "
        f"{cold[0]:.2f} | {cold[1]:.2f} | {cold[2]:.0f} |",
        "",
        f"Target: at most 2 s end to end. Of the last warm run's {warm[0]:.2f} s, the run itself (`report.json` "
        f"timing: reading, replay and the finished map) took {run_s:.2f} s, the imports about {imports[0]:.2f} s, "
        f"and the rest, about {rest:.2f} s, is writing the outputs: the report's five or six figures drawn with "
        "matplotlib, `map.png` (drawn with Pillow), `map.stats.npz`, `map.yaml`.",
        "",
        "What stands between this and 2 s: the imports of numpy, scipy.ndimage, numba and matplotlib that a",
        "run with pictures needs (scipy.stats is not imported: every Gamma quantile comes from",
        "scipy.special), the figures (text layout and PNG encoding in matplotlib, most of the output time), and",
        "the per-scan replay. Reaching 2 s would take figures drawn without matplotlib's text engine or on",
        "request only (`dynmap report`), and the replay at the per-scan cost the kernels' work is aiming for.",
        "",
    ]
    print(*rows[-6:-3], sep="\n", flush=True)
    return rows


BATCH_LOGS = 120
BATCH_SCANS = 40


def batch_logs() -> Path:
    """120 one-visit ROS 1 bags of the ``walking`` scenario, 40 scans each (4 s at 10 Hz), made once."""
    from dynmap_cli.sim import simulate_to

    folder = CACHE / "batch-fleet"
    duration = BATCH_SCANS / 10.0
    sc = make_scenario("walking", duration=duration)
    stamp = folder / f".made-{fingerprint(sc)}-{BATCH_LOGS}"
    if not stamp.exists():
        if folder.exists():
            import shutil

            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        for i in range(BATCH_LOGS):
            simulate_to("walking", folder / f"walk-{i:03d}.bag", duration=duration, seed=i, time_offset=5.0 * i)
        stamp.touch()
    return folder


def bench_batch() -> list[str]:
    """``dynmap batch`` of 120 one-visit logs, merge included: 1 and 2 workers, with and without figures."""
    folder = batch_logs()
    size = sum(p.stat().st_size for p in folder.glob("*.bag")) / 1e6
    out = CACHE / "batch-out"
    base = [sys.executable, "-m", "dynmap_cli.cli", "-q", "batch", str(folder), "-o", str(out), "--overwrite"]
    base += ["--merge", "fleet"]
    results = {}
    for jobs, figures in ((1, False), (2, False), (2, True)):
        cmd = [*base, "--jobs", str(jobs), "--figures" if figures else "--no-figures"]
        runs = 2 if (jobs, figures) == (2, False) else 1  # the target's row: best of two
        results[(jobs, figures)] = best_measured(runs, cmd)
        print(jobs, figures, results[(jobs, figures)], flush=True)
    done = json.loads((out / "batch.json").read_text())
    scans = {e["scans"] for e in done["logs"]}
    # the merge of the 120 maps alone, in the batch's order (the order of their last scans)
    from dynmap_cli.commands.batch import _time_order

    maps = _time_order([str(Path(e["output"]) / "map.yaml") for e in done["logs"]])
    merge_cmd = [sys.executable, "-m", "dynmap_cli.cli", "-q", "merge", *maps, "-o", str(CACHE / "batch-merge-out")]
    merge_cmd += ["--overwrite"]
    t_merge = best_measured(2, merge_cmd)[0]
    target_met = results[(2, False)][0] <= 20.0
    t1, t2 = results[(1, False)][0], results[(2, False)][0]
    c1, c2 = results[(1, False)][1], results[(2, False)][1]

    def row(jobs: int, figures: bool, speedup: str) -> str:
        w, c, r = results[(jobs, figures)]
        shown = "yes" if figures else "no"
        return f"| {jobs} | {shown} | {w:.1f} | {c:.1f} | {w / BATCH_LOGS:.2f} | {speedup} | {r:.0f} |"

    return [
        "## `dynmap batch`: 120 one-visit logs",
        "",
        f"Measured {_now()}, {load_note()}. {BATCH_LOGS} ROS 1 bags of the `walking` scenario, "
        f"{BATCH_SCANS} scans each (scans used per log: {', '.join(map(str, sorted(scans)))}), {size:.1f} MB in all; "
        "default options, `--overwrite` so that nothing is skipped, `--merge fleet` (the merge of all 120 "
        "maps is part of the time). Wall time of the whole command; CPU time of the command and every process "
        "it started (fork server and workers); peak RSS of the batch process.",
        "",
        "| --jobs | figures | wall s | CPU s | wall s a log | speed-up | peak RSS MB |",
        "|---|---|---|---|---|---|---|",
        row(1, False, "1.00"),
        row(2, False, f"{t1 / t2:.2f} (CPU {c2 / c1:.2f}x of 1 worker)"),
        row(2, True, "-"),
        "",
        f"Target: at most 20 s with `--jobs 2`, merge included (best of two runs): "
        f"{'met' if target_met else 'not met'} without the report figures (`--no-figures`), "
        f"{'met' if results[(2, True)][0] <= 20.0 else 'not met'} with them (the default).",
        "",
        f"Where the time goes: a log costs {c2 / BATCH_LOGS:.2f} CPU s with two workers (without figures), so the "
        f"120 logs need {c2 / 2:.0f} s of two whole cores ({c2:.0f} CPU s, merge included) however they are "
        f"scheduled. The merge of the 120 maps into `fleet`, run alone as `dynmap merge` of the same maps in the "
        f"same order, takes {t_merge:.1f} s (one process: it reads the maps one after the other and adds each in "
        "turn, then writes the merged map with its report figures, which `batch --no-figures` leaves out; with "
        "more than one worker the batch reads the maps of the logs that are done while the others run). With "
        "the figures, each log and the merged map draw five or six matplotlib figures: most of that row's time.",
        "",
        "The workers are forked from a fork server that imported dynmap once, and each worker takes the",
        "next log when it is done with one (one worker serves many logs; the numba kernels, matplotlib and",
        "the message types parsed from a log are loaded once per worker). `--no-figures` leaves out the",
        "report figures of each log and of the merged map (`figures/`; `report.json` then lists none);",
        "`dynmap report OUT/<log>/map.yaml` draws them later. The default draws them, as `dynmap process` does.",
        "",
    ]


def merge_inputs() -> tuple[list[Any], list[str]]:
    """Two 1000 x 1000 maps with random statistics as states and as map folders (map.yaml paths)."""
    from dynmap_cli.config import ProcessConfig
    from dynmap_cli.core.grid import GridGeometry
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
    folders = []
    for k, st in enumerate(states):
        src = {"path": f"synthetic-{k}", "parameters": cfg.as_dict(), "report": {}}
        events = (np.zeros(0, np.int64), np.zeros(0, np.float32), np.zeros(0, np.float32))
        write_partial(Partial(st, events, [src]), CACHE / f"merge-in-{k}", overwrite=True)
        folders.append(str(CACHE / f"merge-in-{k}" / "map.yaml"))
    return states, folders


def npz_levels(path: Path, times: dict[str, tuple[float, float]] | None = None) -> list[str]:
    """Table rows: the arrays of ``path`` written at zlib level 6 (numpy's savez_compressed), 1 (dynmap's)
    and stored (savez): file MB, CPU s to write and to read back every array (also into ``times``)."""
    import io
    import zipfile

    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    rows = []
    for label, comp, level in (
        ("zlib level 6 (numpy's `savez_compressed`)", zipfile.ZIP_DEFLATED, 6),
        ("zlib level 1 (dynmap)", zipfile.ZIP_DEFLATED, 1),
        ("stored (numpy's `savez`)", zipfile.ZIP_STORED, None),
    ):
        buf = io.BytesIO()
        t0 = time.process_time()
        with zipfile.ZipFile(buf, "w", compression=comp, compresslevel=level, allowZip64=True) as zf:
            for k, a in arrays.items():
                with zf.open(f"{k}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, np.asanyarray(a), allow_pickle=False)
        t_write = time.process_time() - t0
        buf.seek(0)
        t0 = time.process_time()
        with np.load(buf) as z:
            for k in z.files:
                z[k]
        t_read = time.process_time() - t0
        rows.append(f"| {label} | {buf.getbuffer().nbytes / 1e6:.1f} | {t_write:.2f} | {t_read:.2f} |")
        if times is not None:
            times[str(level)] = (t_write, t_read)
    return rows


def bench_merge() -> list[str]:
    """Merging two 1000 x 1000 maps: the statistics in memory, and ``dynmap merge`` end to end."""
    from dynmap_cli.core.markov import MarkovEstimator, MarkovParams
    from dynmap_cli.core.merge import merge_states

    states, folders = merge_inputs()

    def core() -> int:
        merged = merge_states(states)
        MarkovEstimator(MarkovParams()).finalize(merged.copy(), 10**12)
        return 0

    t_core, _ = best_of(3, core)
    times: dict[str, tuple[float, float]] = {}
    cmd = [sys.executable, "-m", "dynmap_cli.cli", "-q", "merge", *folders, "-o", str(CACHE / "merge-out")]
    t_cli, c_cli, rss = best_measured(2, [*cmd, "--overwrite"])
    merged = CACHE / "merge-out" / "map.stats.npz"
    stats_mb = merged.stat().st_size / 1e6
    with np.load(merged) as z:
        raw_mb = sum(z[k].nbytes for k in z.files) / 1e6
    rows = [
        "## Merging two 1000 x 1000 maps",
        "",
        f"Measured {_now()}, {load_note()}. Two maps of 1000 x 1000 cells (50 x 50 m at 0.05 m) with",
        "random statistics, 40 patches of 20 x 20 changing cells each.",
        "",
        "| what | wall s | CPU s | peak RSS MB |",
        "|---|---|---|---|",
        f"| statistics in memory: `merge_states` + finalize (rates, dynamic) | {t_core:.2f} | - | - |",
        f"| `dynmap merge a/map.yaml b/map.yaml -o out`: read both, merge, write map, stats, reports | "
        f"{t_cli:.1f} | {c_cli:.1f} | {rss:.0f} |",
        "",
        f"The merged `map.stats.npz` is {stats_mb:.1f} MB (zlib level 1, docs/formats.md). Target: at most 2 s.",
        "",
        f"Its arrays ({raw_mb:.0f} MB) written and read back three ways (CPU s, in this process):",
        "",
        "| `map.stats.npz` | MB | write CPU s | read CPU s |",
        "|---|---|---|---|",
        *npz_levels(merged, times),
        "",
        f"The floor that stops the target: at zlib level 1, writing the merged statistics ({times['1'][0]:.2f} s) "
        f"and reading the two maps' (about {2 * times['1'][1]:.2f} s, each as large) take "
        f"{times['1'][0] + 2 * times['1'][1]:.2f} s of CPU before anything is merged; with the interpreter's "
        'imports (about 1 s, "Startup" above) and the merged map\'s five or six report figures (matplotlib), '
        "2 s is out of reach. It would take statistics stored "
        f"uncompressed ({raw_mb:.0f} MB a map on disk instead of {stats_mb:.0f} MB; "
        f"{times['None'][0] + 2 * times['None'][1]:.2f} s to write and read) and the figures on request "
        "(`dynmap report`).",
        "",
    ]
    print(*rows, sep="\n", flush=True)
    return rows


#: the benchmarks in the order of the page, and the start of each one's heading
SECTIONS = {
    "reader": "## Reader:",
    "yaml": "## Map YAML:",
    "startup": "## Startup:",
    "process": "## `dynmap process`: the thesis configuration",
    "scaling": "## Throughput with cores",
    "batch": "## `dynmap batch`:",
    "merge": "## Merging two",
    "timeline": "## `dynmap process --timeline`:",
}
FOOTER = "Whole benchmark run:"


def run_section(name: str) -> list[str]:
    """The Markdown lines of one benchmark, measured now."""
    if name == "timeline":
        from benchmarks.timeline import bench_timeline

        return bench_timeline()
    funcs: dict[str, Callable[[], list[str]]] = {
        "reader": bench_reader,
        "yaml": bench_yaml,
        "startup": bench_startup,
        "process": bench_process,
        "scaling": bench_scaling,
        "batch": bench_batch,
        "merge": bench_merge,
    }
    return funcs[name]()


def splice_sections(text: str, new: dict[str, list[str]]) -> str:
    """``text`` (a page this module wrote) with the sections of ``new`` in place of their old versions
    (from their heading to the next heading or the footer); a section it does not hold goes in the order of
    :data:`SECTIONS`."""
    lines = text.split("\n")
    order = list(SECTIONS)
    for name, block in new.items():
        start = next((i for i, line in enumerate(lines) if line.startswith(SECTIONS[name])), None)
        if start is None:  # before the first later section the page holds, else before the footer
            stops = (FOOTER, *(SECTIONS[n] for n in order[order.index(name) + 1 :]))
            at = next((i for i, line in enumerate(lines) if line.startswith(stops)), len(lines))
            lines[at:at] = block
            continue
        end = next(
            (i for i in range(start + 1, len(lines)) if lines[i].startswith("## ") or lines[i].startswith(FOOTER)),
            len(lines),
        )
        lines[start:end] = block
    return "\n".join(lines)


def main() -> None:
    """Run every benchmark (or those of ``--only``) and write the Markdown report."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--output", type=Path, default=Path("docs/benchmarks.md"))
    parser.add_argument(
        "--only",
        choices=list(SECTIONS),
        action="append",
        default=None,
        help="Run this benchmark (repeatable) and put its section into the existing page in place of the old one.",
    )
    args = parser.parse_args()
    started = time.perf_counter()
    if args.only:
        new = {name: run_section(name) for name in SECTIONS if name in args.only}
        args.output.write_text(splice_sections(args.output.read_text(encoding="utf-8"), new), encoding="utf-8")
        print(f"wrote {args.output}")
        return
    lines = [
        "# Benchmarks",
        "",
        "Written by `make bench` (`benchmarks/run.py`); numbers are wall times on the machine below,",
        "best of three runs (two for `process`) unless a section says otherwise. Each section names its",
        "date and the machine's load; `python -m benchmarks.run --only NAME` measures one section again",
        f"({', '.join(SECTIONS)}).",
        "",
        f"- date: {_now()}",
        f"- machine: {machine()}",
        f"- load at the start: {load_note()}",
        "",
    ]
    for name in SECTIONS:
        lines += run_section(name)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    lines += [f"{FOOTER} {time.perf_counter() - started:.0f} s, peak RSS {peak:.0f} MB; {load_note()} at the end.", ""]
    args.output.write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
