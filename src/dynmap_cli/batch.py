"""``dynmap batch``: many logs with the same options, locally (a process pool) or on a Dask cluster.

Each log goes into ``OUT/<name>/`` (a safe, unique name from the log's file
name); ``OUT/batch.json`` lists every log with its status.  One failing log does
not stop the others.  A log whose output is complete (``map.yaml`` and
``report.json``: the output folder appears whole or not at all) is skipped unless
``overwrite``, so an interrupted batch resumes.  ``merge`` reduces the results
into one fleet map (a tree of pairwise merges on Dask).  docs/batch.md.
"""

from __future__ import annotations

import concurrent.futures as cf
import glob
import json
import multiprocessing
import os
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from dynmap_cli import __version__
from dynmap_cli.bags import detect_format
from dynmap_cli.config import ProcessConfig, config_from_dict
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.outdir import atomic_file
from dynmap_cli.io.report import read_report
from dynmap_cli.merge import Partial, combine, partial_from_map, write_partial
from dynmap_cli.process import process

LOG_SUFFIXES = (".bag", ".mcap", ".db3")
CARMEN_SUFFIXES = (".log", ".clf", ".txt", ".gz", ".carmen")
STATUS_OK, STATUS_SKIPPED, STATUS_FAILED = "ok", "skipped", "failed"


@dataclass
class Job:
    """One log of a batch."""

    name: str
    path: str
    out: str


@dataclass
class Entry:
    """The outcome of one log (a row of batch.json)."""

    name: str
    input: str
    output: str
    status: str
    duration_s: float
    scans: int | None = None
    dynamic_cells: int | None = None
    dynamic_areas: int | None = None
    error: str | None = None


def _has_glob(text: str) -> bool:
    return any(ch in text for ch in "*?[")


def _is_log_file(path: Path) -> bool:
    name = path.name.lower()
    if name.endswith(".truth.json") or name.startswith("."):
        return False
    if name.endswith(LOG_SUFFIXES):
        return True
    if name.endswith(CARMEN_SUFFIXES):
        try:
            return detect_format(path) == "carmen"
        except DynmapError:
            return False
    return False


def _walk(folder: Path, exclude: Path | None) -> list[Path]:
    """Logs in ``folder`` and below: ROS 2 bag folders (not looked into), .bag, .mcap, CARMEN logs."""
    found: list[Path] = []
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        if exclude is not None and (here == exclude or exclude in here.parents):
            dirs[:] = []
            continue
        if (here / "metadata.yaml").is_file():
            found.append(here)
            dirs[:] = []
            continue
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        found += [here / f for f in sorted(files) if _is_log_file(here / f)]
    return found


def discover(inputs: Sequence[str], *, exclude: Path | None = None) -> list[Path]:
    """The logs named by ``inputs`` (files, folders searched recursively, glob patterns), each once, in order.

    Raises:
        DynmapError: an input that does not exist, a pattern that matches nothing, or no log at all.
    """
    out: list[Path] = []
    seen: set[Path] = set()
    ex = exclude.resolve() if exclude is not None else None

    def add(p: Path) -> None:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)

    for text in inputs:
        path = Path(text)
        if not path.exists() and _has_glob(text):
            matches = sorted(glob.glob(text, recursive=True))  # noqa: PTH207 (absolute and relative patterns alike)
            if not matches:
                raise DynmapError(f"{text}: no file matches this pattern")
            candidates = [Path(m) for m in matches]
        elif not path.exists():
            raise DynmapError(f"{text}: no such file or folder")
        else:
            candidates = [path]
        for c in candidates:
            if c.is_dir():
                for p in _walk(c, ex):
                    add(p)
            else:
                add(c)
    if not out:
        raise DynmapError(f"no log found in {', '.join(inputs)} (.bag, .mcap, ROS 2 bag folders, CARMEN logs)")
    return out


def safe_name(path: Path) -> str:
    """A folder name from a log's name: letters, digits, '.', '_' and '-' only, never '.' or '..'."""
    name = path.name
    for suffix in (".gz", ".bag", ".mcap", ".db3", ".log", ".clf", ".carmen", ".txt"):
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            name = name[: -len(suffix)]
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._-")
    return name or "log"


def plan(logs: Sequence[Path], out: Path, *, reserved: Iterable[str] = ()) -> list[Job]:
    """One job per log; names unique (case-insensitively), never one of ``reserved``."""
    taken = {r.lower() for r in reserved} | {"batch.json"}
    jobs = []
    for log in logs:
        base = safe_name(log)
        name, k = base, 1
        while name.lower() in taken:
            k += 1
            name = f"{base}-{k}"
        taken.add(name.lower())
        target = out / name
        assert target.resolve().parent == out.resolve()  # a name cannot leave OUT
        jobs.append(Job(name, str(log), str(target)))
    return jobs


def complete(folder: Path) -> dict[str, Any] | None:
    """The report of a complete earlier output in ``folder``, or None."""
    return read_report(folder) if (folder / "map.yaml").is_file() else None


def _entry(job: Job, status: str, duration: float, report: dict[str, Any]) -> Entry:
    return Entry(
        job.name,
        job.path,
        job.out,
        status,
        duration,
        scans=(report.get("scans") or {}).get("used"),
        dynamic_cells=(report.get("map") or {}).get("dynamic_cells"),
        dynamic_areas=len(report.get("areas") or []),
    )


def run_job(job: Job, cfg: dict[str, Any], overwrite: bool, salvage: bool = False) -> Entry:
    """Process one log (in whichever process or worker runs it); never raises for a bad log."""
    started = time.perf_counter()
    out = Path(job.out)
    if not overwrite:
        done = complete(out)
        if done is not None:
            return _entry(job, STATUS_SKIPPED, 0.0, done)
    try:
        result = process([job.path], out, config_from_dict(cfg, source="batch"), overwrite=True, salvage=salvage)
    except DynmapError as err:
        message = " ".join(str(err).split())
        return Entry(job.name, job.path, job.out, STATUS_FAILED, round(time.perf_counter() - started, 3), error=message)
    except Exception as err:  # noqa: BLE001 (a bug must not stop the other logs; it is reported with the log)
        message = " ".join(f"internal error: {type(err).__name__}: {err}".split())
        return Entry(job.name, job.path, job.out, STATUS_FAILED, round(time.perf_counter() - started, 3), error=message)
    return _entry(job, STATUS_OK, round(time.perf_counter() - started, 3), result.report)


def _run_local(
    jobs: Sequence[Job],
    cfg: dict[str, Any],
    overwrite: bool,
    salvage: bool,
    workers: int,
    done: Callable[[Entry], None],
) -> list[Entry]:
    if workers <= 1 or len(jobs) <= 1:
        out = []
        for job in jobs:
            entry = run_job(job, cfg, overwrite, salvage)
            done(entry)
            out.append(entry)
        return out
    # workers fork from a server that has imported dynmap once (fast start, no state of this process:
    # no signal handlers, no threads); spawn where fork is not available
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(["dynmap_cli.process", "dynmap_cli.core.markov", "dynmap_cli.io.report"])
    results: dict[str, Entry] = {}
    with cf.ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
        futures = {pool.submit(run_job, job, cfg, overwrite, salvage): job for job in jobs}
        try:
            for fut in cf.as_completed(futures):
                job = futures[fut]
                try:
                    entry = fut.result()
                except Exception as err:  # noqa: BLE001 (the worker process died)
                    entry = Entry(job.name, job.path, job.out, STATUS_FAILED, 0.0, error=f"worker failed: {err}")
                done(entry)
                results[job.name] = entry
        except BaseException:
            for f in futures:
                f.cancel()
            raise
    return [results[j.name] for j in jobs]


#: seconds to wait for the Dask scheduler to answer
SCHEDULER_TIMEOUT = 10.0


def _client(address: str, timeout: float = SCHEDULER_TIMEOUT) -> Any:
    try:
        from distributed import Client  # noqa: PLC0415 (an optional extra)
    except ImportError as err:
        raise DynmapError("--scheduler needs Dask's distributed scheduler: pip install 'dynmap-cli[dask]'") from err
    try:
        return Client(address, timeout=timeout)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as err:
        raise DynmapError(f"{address}: cannot reach the Dask scheduler within {timeout:g} s ({err})") from err


def _run_dask(
    client: Any,
    jobs: Sequence[Job],
    cfg: dict[str, Any],
    overwrite: bool,
    salvage: bool,
    done: Callable[[Entry], None],
) -> list[Entry]:
    from distributed import as_completed  # noqa: PLC0415 (an optional extra)

    futures = client.map(run_job, list(jobs), cfg=cfg, overwrite=overwrite, salvage=salvage, pure=False)
    owner = {f.key: job for f, job in zip(futures, jobs, strict=True)}
    results: dict[str, Entry] = {}
    for fut in as_completed(futures):  # type: ignore[no-untyped-call]
        job = owner[fut.key]
        try:
            entry = fut.result()
        except Exception as err:  # noqa: BLE001 (a worker died or was lost)
            entry = Entry(job.name, job.path, job.out, STATUS_FAILED, 0.0, error=f"worker failed: {err}")
        done(entry)
        results[job.name] = entry
    return [results[j.name] for j in jobs]


def _reduce_dask(client: Any, maps: Sequence[str]) -> Partial:
    """A tree of pairwise merges on the cluster; the merged partial comes back to the client."""
    level = [client.submit(partial_from_map, m, pure=False) for m in maps]
    while len(level) > 1:
        nxt = [client.submit(combine, level[i], level[i + 1], pure=False) for i in range(0, len(level) - 1, 2)]
        if len(level) % 2:
            nxt.append(level[-1])
        level = nxt
    result: Partial = level[0].result()
    return result


@dataclass
class BatchResult:
    """What ``batch.json`` holds."""

    out: Path
    entries: list[Entry]
    merged: str | None
    merge_error: str | None
    wall_s: float

    @property
    def failed(self) -> int:
        """Logs that failed."""
        return sum(e.status == STATUS_FAILED for e in self.entries)

    def as_dict(self) -> dict[str, Any]:
        """batch.json."""
        counts = {s: sum(e.status == s for e in self.entries) for s in (STATUS_OK, STATUS_SKIPPED, STATUS_FAILED)}
        return {
            "dynmap_version": __version__,
            "command": "batch",
            "output": str(self.out),
            "logs": [asdict(e) for e in self.entries],
            "counts": counts,
            "merged": self.merged,
            "merge_error": self.merge_error,
            "wall_s": round(self.wall_s, 3),
        }


def _write_json(path: Path, data: dict[str, Any]) -> None:
    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")


def run_batch(
    inputs: Sequence[str],
    out: str | Path,
    cfg: ProcessConfig,
    *,
    jobs: int | None = None,
    scheduler: str | None = None,
    merge: str | None = None,
    overwrite: bool = False,
    on_entry: Callable[[Entry], None] | None = None,
    scheduler_timeout: float = SCHEDULER_TIMEOUT,
    salvage: bool = False,
) -> BatchResult:
    """Process every log of ``inputs`` into ``out`` (module docstring).

    Raises:
        DynmapError: no log found, an unusable ``out`` or merge name, an unreachable scheduler.
    """
    started = time.perf_counter()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DynmapError(f"{out}: exists and is not a folder")
    if merge is not None and (safe_name(Path(merge)) != merge or merge in {".", ".."}):
        raise DynmapError(f"--merge {merge!r}: use a plain folder name (letters, digits, '.', '_', '-')")
    logs = discover(inputs, exclude=out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DynmapError(f"{out}: cannot create the output folder ({err.strerror})") from err
    planned = plan(logs, out, reserved=[merge] if merge else [])
    cfg_dict = cfg.as_dict()
    done = on_entry or (lambda _e: None)
    client = _client(scheduler, scheduler_timeout) if scheduler else None
    try:
        if client is not None:
            entries = _run_dask(client, planned, cfg_dict, overwrite, salvage, done)
        else:
            entries = _run_local(planned, cfg_dict, overwrite, salvage, jobs or os.cpu_count() or 1, done)
        merged = merge_error = None
        if merge is not None:
            maps = [str(Path(e.output) / "map.yaml") for e in entries if e.status != STATUS_FAILED]
            target = out / merge
            try:
                if not maps:
                    raise DynmapError("no log was processed, nothing to merge")
                if client is not None:
                    part = _reduce_dask(client, maps)
                else:
                    part = partial_from_map(maps[0])
                    for m in maps[1:]:
                        part = combine(part, partial_from_map(m))
                write_partial(part, target, overwrite=True)
                merged = str(target)
            except DynmapError as err:
                merge_error = " ".join(str(err).split())
    finally:
        if client is not None:
            client.close()
    result = BatchResult(out, entries, merged, merge_error, time.perf_counter() - started)
    _write_json(out / "batch.json", result.as_dict())
    return result


def format_table(result: BatchResult) -> str:
    """The table ``dynmap batch`` prints."""
    rows = [("log", "status", "s", "scans", "areas", "error")]
    for e in result.entries:
        rows.append(
            (
                e.name,
                e.status,
                f"{e.duration_s:.1f}",
                "-" if e.scans is None else str(e.scans),
                "-" if e.dynamic_areas is None else str(e.dynamic_areas),
                e.error or "",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    lines = ["  ".join(r[i].ljust(widths[i]) for i in range(5)) + ("  " + r[5] if r[5] else "") for r in rows]
    d = result.as_dict()["counts"]
    lines.append(f"{d['ok']} processed, {d['skipped']} already complete, {d['failed']} failed")
    if result.merged:
        lines.append(f"merged into {result.merged}")
    if result.merge_error:
        lines.append(f"merge failed: {result.merge_error}")
    return "\n".join(lines)


__all__ = ["BatchResult", "Entry", "Job", "discover", "format_table", "plan", "run_batch", "safe_name"]
