"""``dynmap batch``: many logs with the same options, locally (a process pool) or on a Dask cluster.

Each log goes into ``OUT/<name>/`` (a safe, unique name from the log's file
name); ``OUT/batch.json`` lists every log with its status.  One failing log does
not stop the others.  A log whose output is complete (``map.yaml`` and
``report.json``: the output folder appears whole or not at all) is skipped unless
``overwrite``, so an interrupted batch resumes.  ``merge`` reduces the results
into one fleet map (a tree of pairwise merges on Dask).  docs/batch.md.
"""

from __future__ import annotations

import contextlib
import glob
import gzip
import hashlib
import json
import math
import os
import re
import signal
import sys
import time
import urllib.parse
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from multiprocessing import connection as mp_connection
from pathlib import Path
from typing import Any

from dynmap_cli import __version__
from dynmap_cli.bags import detect_format
from dynmap_cli.bags.carmen import CARMEN_SUFFIXES
from dynmap_cli.bounds import return_freed_arrays
from dynmap_cli.config import ProcessConfig, config_from_dict
from dynmap_cli.core import sidework
from dynmap_cli.errors import DynmapError, Terminated
from dynmap_cli.io.fingerprint import changed, input_fingerprints, input_paths
from dynmap_cli.io.outdir import atomic_file, check_not_input, check_output_name, output_lock, resolved
from dynmap_cli.io.report import read_report
from dynmap_cli.mapping.run import process_to_folder
from dynmap_cli.mapping.sessions import Partial, combine, partial_from_map, write_partial
from dynmap_cli.mapping.workers import context

LOG_SUFFIXES = (".bag", ".mcap", ".db3")
#: names whose content is looked at: CARMEN's names and text or gzip files that may be CARMEN logs
CANDIDATE_SUFFIXES = (*CARMEN_SUFFIXES, ".txt", ".gz")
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
    #: the process that ran the log (a worker of the pool serves many logs); not in batch.json
    pid: int = field(default_factory=os.getpid, compare=False, repr=False)

    def as_dict(self) -> dict[str, Any]:
        """The log's entry of batch.json."""
        return {k: v for k, v in asdict(self).items() if k != "pid"}


def _has_glob(text: str) -> bool:
    return any(ch in text for ch in "*?[")


def _is_log_file(path: Path, notes: list[str] | None = None) -> bool:
    name = path.name.lower()
    if name.endswith(".truth.json") or name.startswith("."):
        return False
    if name.endswith(LOG_SUFFIXES):
        return True
    if name.endswith(CANDIDATE_SUFFIXES):
        try:
            if detect_format(path) == "carmen" and _carmen_content(path):
                return True
        except DynmapError:
            pass
        if notes is not None and name.endswith(CARMEN_SUFFIXES):
            notes.append(f"{path}: skipped, not a CARMEN log (no CARMEN message in its first lines)")
    return False


#: line types that make a text file a CARMEN log (its name alone does not)
CARMEN_WORDS = frozenset({"PARAM", "FLASER", "RLASER", "LASER1", "LASER2", "ROBOTLASER1", "ROBOTLASER2", "ODOM"})
CARMEN_WORDS |= {"RAWLASER1", "RAWLASER2", "RAWLASER3", "RAWLASER4", "TRUEPOS", "SYNC", "NMEAGGA"}


def _carmen_content(path: Path, lines: int = 200, limit: int = 1 << 16) -> bool:
    """True when one of the first ``lines`` lines (each read up to ``limit`` bytes) is a CARMEN line."""
    try:
        with path.open("rb") as raw:
            gz = raw.read(2) == b"\x1f\x8b"
        opener = gzip.open if gz else open
        with opener(path, "rb") as f:
            for _ in range(lines):
                line = f.readline(limit)
                if not line:
                    return False
                words = line.split(maxsplit=1)
                if words and words[0].decode("ascii", "replace") in CARMEN_WORDS:
                    return True
    except (OSError, EOFError, ValueError):
        return False
    return False


def _walk(folder: Path, exclude: Path | None, notes: list[str] | None = None) -> list[Path]:
    """Logs in ``folder`` and below: ROS 2 bag folders (not looked into), .bag, .mcap, CARMEN logs.

    Links to folders are followed (a linked ROS 2 bag folder is a log), each real folder once, so a
    link back up the tree ends there.
    """
    found: list[Path] = []
    visited: set[Path] = set()
    for root, dirs, files in os.walk(folder, followlinks=True):
        here = Path(root)
        real = resolved(here)
        if real in visited:
            dirs[:] = []
            continue
        visited.add(real)
        if (here / "metadata.yaml").is_file():  # a log even when it is OUT (refused then, never written into)
            found.append(here)
            dirs[:] = []
            continue
        if exclude is not None and (real == exclude or exclude in real.parents):
            dirs[:] = []
            continue
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        found += [here / f for f in sorted(files) if _is_log_file(here / f, notes)]
    return found


def discover(inputs: Sequence[str], *, exclude: Path | None = None, notes: list[str] | None = None) -> list[Path]:
    """The logs named by ``inputs`` (files, folders searched recursively, glob patterns), each once, in order.

    Raises:
        DynmapError: an input that does not exist, a pattern that matches nothing, or no log at all.
    """
    out: list[Path] = []
    seen: set[Path] = set()
    ex = resolved(exclude) if exclude is not None else None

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
                for p in _walk(c, ex, notes):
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


def _owner(folder: Path) -> list[str] | None:
    """The resolved paths of the files whose output ``folder`` holds (None: no dynmap output there)."""
    report = read_report(folder)
    files = (report or {}).get("input_files")
    return [str(f.get("path")) for f in files if isinstance(f, dict)] if isinstance(files, list) else None


def plan(logs: Sequence[Path], out: Path, *, reserved: Iterable[str] = ()) -> list[Job]:
    """One job per log; names unique (case-insensitively), never one of ``reserved``, and stable.

    A log keeps the folder that already holds its output; otherwise it gets its own name, or,
    when that is taken (by another log of the batch or another log's output in ``out``), the
    name followed by a hash of its resolved path. So adding logs never moves an earlier one.
    """
    taken = {r.lower() for r in reserved} | {"batch.json"}
    owners: dict[str, list[str] | None] = {}
    if out.is_dir():
        for entry in out.iterdir():
            if entry.is_dir() and not entry.name.startswith("."):
                owners[entry.name.lower()] = _owner(entry)
                taken.add(entry.name.lower())
    names: dict[int, str] = {}
    files = [input_paths([log]) for log in logs]
    for i, log in enumerate(logs):  # first, every log whose output is already there keeps its folder
        base = safe_name(log)
        for cand in (base, f"{base}-{_path_hash(log)}"):
            if owners.get(cand.lower()) == files[i] and cand.lower() not in {n.lower() for n in names.values()}:
                names[i] = cand
                break
    used = {n.lower() for n in names.values()}
    for i, log in enumerate(logs):
        if i in names:
            continue
        base = safe_name(log)
        name, k = base, 1
        while name.lower() in taken or name.lower() in used:
            k += 1
            name = f"{base}-{_path_hash(log)}" if k == 2 else f"{base}-{_path_hash(log)}-{k}"
        names[i] = name
        used.add(name.lower())
    jobs = []
    for i, log in enumerate(logs):
        target = out / names[i]
        assert target.resolve().parent == out.resolve()  # a name cannot leave OUT
        jobs.append(Job(names[i], str(log), str(target)))
    return jobs


def _path_hash(log: Path) -> str:
    return hashlib.sha256(str(resolved(log)).encode()).hexdigest()[:8]


def complete(folder: Path, log: str | Path | None = None, cfg: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """The report of a complete earlier output in ``folder`` of the same ``log`` and options, or None.

    With ``log``, the report must name the same files (resolved path, size, mtime, fingerprint of
    head and tail); with ``cfg``, the same parameters.
    """
    report = read_report(folder) if (folder / "map.yaml").is_file() else None
    if report is None:
        return None
    if log is not None:
        try:
            if changed(report.get("input_files"), input_fingerprints([log])) is not None:
                return None
        except DynmapError:
            return None
    if cfg is not None and report.get("parameters") != cfg:
        return None
    return report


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


def run_job(
    job: Job,
    cfg: dict[str, Any],
    overwrite: bool,
    salvage: bool = False,
    figures: bool = True,
    side: bool | None = None,
) -> Entry:
    """Process one log (in whichever process or worker runs it); never raises for a bad log.

    ``figures``: False leaves out the report's figures (``dynmap report`` draws them later).
    ``side``: whether the ray traversal may use a second thread in this process (core/sidework.py;
    None leaves the process's setting as it is).
    """
    if side is not None:
        sidework.set_enabled(side)
    started = time.perf_counter()
    out = Path(job.out)
    if not overwrite:
        done = complete(out, job.path, cfg)
        if done is not None:
            return _entry(job, STATUS_SKIPPED, 0.0, done)
    try:
        result = process_to_folder(
            [job.path],
            out,
            config_from_dict(cfg, source="batch"),
            overwrite=True,
            salvage=salvage,
            figures=figures,
        )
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
    figures: bool = True,
) -> list[Entry]:
    if workers <= 1 or len(jobs) <= 1:
        out = []
        for job in jobs:
            entry = run_job(job, cfg, overwrite, salvage, figures)
            done(entry)
            out.append(entry)
        return out
    ctx = context()
    results: dict[str, Entry] = {}
    queue = list(jobs)
    pool: list[_Worker] = []
    # each worker's ray traversal on a second thread (core/sidework.py) only where the cores outnumber the workers
    side = workers * 2 <= sidework.usable_cpus()
    try:
        while queue or any(w.job is not None for w in pool):
            for w in [w for w in pool if w.job is None]:
                if queue:
                    w.give(queue.pop(0))
            while queue and len(pool) < workers:
                pool.append(_Worker.start(ctx, cfg, overwrite, salvage, figures, side=side))
                pool[-1].give(queue.pop(0))
            busy = [w for w in pool if w.job is not None]
            sentinels = [w.proc.sentinel for w in busy if not w.orphan]
            ready = set(mp_connection.wait([w.conn for w in busy] + sentinels))
            for w in busy:
                if w.conn in ready or (not w.orphan and w.proc.sentinel in ready):
                    got = w.collect()
                    if got is None and w.lost_server():
                        continue  # its fork server died, not the worker: it goes on, watched through its pipe
                    if got is None:  # the worker died: its log fails, a new worker takes the next one
                        got = w.dead_entry()
                        pool.remove(w)
                    done(got)
                    results[got.name] = got
        for w in pool:
            w.close()
    except BaseException:
        # SIGTERM or Ctrl-C: queued logs are not started; running ones are stopped (they clean up)
        for w in pool:
            w.stop()
        raise
    return [results[j.name] for j in jobs]


def _child(
    conn: Any, cfg: dict[str, Any], overwrite: bool, salvage: bool, figures: bool = True, side: bool = False
) -> None:
    """A worker process: logs from ``conn`` one after the other, each entry sent back, until None.

    ``side``: whether its ray traversal may use a second thread (core/sidework.py).

    SIGTERM unwinds the log being processed (removing its temporary output) and ends the worker.
    """

    def terminate(_signum: int, _frame: object) -> None:
        raise Terminated

    signal.signal(signal.SIGTERM, terminate)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the main process, which stops the workers
    return_freed_arrays()  # as the command line does (bounds.py)
    sidework.set_enabled(side)
    try:
        while (job := conn.recv()) is not None:
            conn.send(run_job(job, cfg, overwrite, salvage, figures))
    except Terminated:
        sys.exit(128 + signal.SIGTERM)  # stopped by the batch: its partial folder is already removed
    except (EOFError, OSError):  # BrokenPipeError and the like
        pass  # the batch process is gone
    conn.close()


#: tries to start a worker while its fork server is being replaced
_START_ATTEMPTS = 25


@dataclass
class _Worker:
    """A worker process and the job it runs (None: idle); its death fails only that job."""

    proc: Any
    conn: Any
    job: Job | None = None
    #: its fork server died: its exit status can no longer be read, its death shows as the end of its pipe
    orphan: bool = False

    @classmethod
    def start(
        cls, ctx: Any, cfg: dict[str, Any], overwrite: bool, salvage: bool, figures: bool = True, *, side: bool = False
    ) -> _Worker:
        """A new worker; a fork server that died is started again (multiprocessing does) once it is gone."""
        for attempt in range(_START_ATTEMPTS):
            ours, theirs = ctx.Pipe(duplex=True)
            proc = ctx.Process(target=_child, args=(theirs, cfg, overwrite, salvage, figures, side), daemon=True)
            try:
                proc.start()
            except (EOFError, ConnectionError) as err:  # the fork server was killed: it is not reaped yet
                ours.close()
                theirs.close()
                if attempt == _START_ATTEMPTS - 1:
                    raise DynmapError(f"cannot start a worker process (its fork server died: {err})") from err
                time.sleep(0.2)
                continue
            theirs.close()
            return cls(proc, ours)
        raise AssertionError("unreachable")

    def give(self, job: Job) -> None:
        self.job = job
        self.conn.send(job)

    def collect(self) -> Entry | None:
        """The entry of the finished job (the worker is idle again), or None when the worker died."""
        try:
            entry = self.conn.recv() if self.conn.poll() else None
        except (EOFError, OSError):
            entry = None
        if isinstance(entry, Entry):
            self.job = None
            return entry
        return None

    def lost_server(self) -> bool:
        """True (and the worker becomes an orphan) when its sentinel ended but the worker still runs.

        A worker's pipe ends when it dies, before its fork server reports the exit status; a sentinel
        that ends while the pipe is open means the fork server died (multiprocessing then reports
        exit code 255). The orphan goes on with its log and is watched through its pipe.
        """
        if self.orphan:
            return False  # an orphan whose pipe ended: dead
        try:
            if self.conn.poll():
                return False
        except (EOFError, OSError):
            return False
        self.orphan = True
        return True

    def dead_entry(self) -> Entry:
        self.conn.close()
        code = None
        if not self.orphan:
            self.proc.join()
            code = self.proc.exitcode
        if self.orphan:
            why = "died after its fork server was killed"
        elif code is not None and code < 0:
            try:
                why = f"killed by {signal.Signals(-code).name}"
            except ValueError:
                why = f"killed by signal {-code}"
            if -code == signal.SIGKILL:
                why += " (out of memory?)"
        else:
            why = f"exited with code {code}"
        job = self.job
        assert job is not None
        return Entry(job.name, job.path, job.out, STATUS_FAILED, 0.0, error=f"worker {why}")

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.send(None)
        if not self.orphan:
            with contextlib.suppress(EOFError, OSError):
                self.proc.join()
        self.conn.close()

    def stop(self) -> None:
        if self.orphan:  # not a child of ours any more: signal it by pid, see it end by its pipe
            with contextlib.suppress(OSError):
                os.kill(self.proc.pid, signal.SIGTERM)
            ended = False
            with contextlib.suppress(EOFError, OSError):
                ended = bool(mp_connection.wait([self.conn], 10))
            if not ended:
                with contextlib.suppress(OSError):
                    os.kill(self.proc.pid, signal.SIGKILL)
            self.conn.close()
            return
        try:
            self.proc.terminate()
            self.proc.join(10)
            if self.proc.is_alive():
                self.proc.kill()
                self.proc.join()
        except (EOFError, OSError):
            with contextlib.suppress(OSError):
                os.kill(self.proc.pid, signal.SIGKILL)
        self.conn.close()


#: seconds to wait for the Dask scheduler to answer
SCHEDULER_TIMEOUT = 10.0


#: address schemes of Dask's comms
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "inproc", "ucx")


def check_scheduler(address: str) -> None:
    """Refuse an address Dask cannot use: an unknown scheme, no host.

    Raises:
        DynmapError: naming the address and what is expected.
    """
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme not in SCHEDULER_SCHEMES or not rest.strip("/"):
        raise DynmapError(
            f"--scheduler {address!r}: not a Dask scheduler address "
            f"({', '.join(s + '://' for s in SCHEDULER_SCHEMES)} followed by host:port, e.g. tcp://10.0.0.5:8786)"
        )
    if scheme in ("tcp", "tls", "ws", "wss"):
        try:
            port = urllib.parse.urlsplit(f"{scheme}://{rest}").port  # reading the port checks host and port
        except ValueError as err:
            raise DynmapError(f"--scheduler {address!r}: not a valid address ({err})") from None
        if port == 0:
            raise DynmapError(f"--scheduler {address!r}: not a valid address (port 0)")


async def _probe(address: str, timeout: float) -> None:
    """Connect and ask the scheduler who it is, all within ``timeout`` seconds."""
    import asyncio  # noqa: PLC0415

    from distributed.comm.core import connect  # noqa: PLC0415 (an optional extra)

    async def ask() -> Any:
        comm = await connect(address, timeout=timeout)  # type: ignore[no-untyped-call]
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    reply = await asyncio.wait_for(ask(), timeout)
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        raise OSError(f"it answered, but not as a Dask scheduler ({str(reply)[:80]})")


def _client(address: str, timeout: float = SCHEDULER_TIMEOUT) -> Any:
    check_scheduler(address)
    try:
        from distributed import Client  # noqa: PLC0415 (an optional extra)
    except ImportError as err:
        raise DynmapError("--scheduler needs Dask's distributed scheduler: pip install 'dynmap-cli[dask]'") from err
    import asyncio  # noqa: PLC0415

    try:
        asyncio.run(_probe(address, timeout))
        return Client(address, timeout=timeout)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError, ValueError) as err:
        why = str(err) or type(err).__name__
        raise DynmapError(f"{address}: cannot reach the Dask scheduler within {timeout:g} s ({why})") from err


def _run_dask(
    client: Any,
    jobs: Sequence[Job],
    cfg: dict[str, Any],
    overwrite: bool,
    salvage: bool,
    done: Callable[[Entry], None],
    figures: bool = True,
) -> list[Entry]:
    from distributed import as_completed  # noqa: PLC0415 (an optional extra)

    futures = client.map(
        # one thread a job: a Dask cluster runs a worker process per core (docs/batch.md)
        run_job,
        list(jobs),
        cfg=cfg,
        overwrite=overwrite,
        salvage=salvage,
        figures=figures,
        side=False,
        pure=False,
    )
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
    notes: list[str] = field(default_factory=list)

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
            "logs": [e.as_dict() for e in self.entries],
            "counts": counts,
            "merged": self.merged,
            "merge_error": self.merge_error,
            "wall_s": round(self.wall_s, 3),
            "notes": self.notes,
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
    figures: bool = True,
) -> BatchResult:
    """Process every log of ``inputs`` into ``out`` (module docstring).

    ``figures``: False writes each log's reports without their figures (``dynmap report`` draws them).

    Raises:
        DynmapError: no log found, an unusable ``out`` or merge name, an unreachable scheduler.
    """
    started = time.perf_counter()
    out = Path(out)
    check_output_name(out)
    if out.exists() and not out.is_dir():
        raise DynmapError(f"{out}: exists and is not a folder")
    if merge is not None and (safe_name(Path(merge)) != merge or merge in {".", ".."}):
        raise DynmapError(f"--merge {merge!r}: use a plain folder name (letters, digits, '.', '_', '-')")
    if merge is not None and merge.lower() == "batch.json":
        raise DynmapError(f"--merge {merge!r}: that is the name of the batch's own summary; choose another name")
    if scheduler is not None:
        check_scheduler(scheduler)
    _check_batch_json(out)
    r_out = resolved(out)
    for text in inputs:  # OUT may lie in a folder searched (it is left out), but may not be or hold an input
        if Path(text).exists() and (resolved(text) == r_out or r_out in resolved(text).parents):
            raise DynmapError(f"{out}: the output folder is or holds the input {text}; choose another output folder")
    notes: list[str] = []
    logs = discover(inputs, exclude=out, notes=notes)
    check_not_input(out, logs)
    with output_lock(out):
        return _run_batch(
            logs,
            out,
            cfg,
            jobs,
            scheduler,
            merge,
            overwrite,
            on_entry,
            scheduler_timeout,
            salvage,
            notes,
            started,
            figures=figures,
        )


def _check_batch_json(out: Path) -> None:
    """Refuse an ``OUT/batch.json`` that dynmap did not write (it would be replaced).

    Raises:
        DynmapError: naming the file.
    """
    path = out / "batch.json"
    if not (path.exists() or path.is_symlink()):
        return
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        data = None
    if not (isinstance(data, dict) and data.get("command") == "batch") or path.is_symlink():
        raise DynmapError(f"{path}: exists and dynmap did not write it; move it away or choose another output folder")


def _run_batch(
    logs: list[Path],
    out: Path,
    cfg: ProcessConfig,
    jobs: int | None,
    scheduler: str | None,
    merge: str | None,
    overwrite: bool,
    on_entry: Callable[[Entry], None] | None,
    scheduler_timeout: float,
    salvage: bool,
    notes: list[str],
    started: float,
    *,
    figures: bool = True,
) -> BatchResult:
    planned = plan(logs, out)
    if merge is not None:
        clash = next((j for j in planned if j.name.lower() == merge.lower()), None)
        if clash is not None:
            raise DynmapError(
                f"--merge {merge!r}: that is the output folder of the log {clash.path}; choose another name"
            )
    cfg_dict = cfg.as_dict()
    done = on_entry or (lambda _e: None)
    client = _client(scheduler, scheduler_timeout) if scheduler else None
    try:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise DynmapError(f"{out}: cannot create the output folder ({err.strerror})") from err
        workers = jobs or os.cpu_count() or 1
        ahead = _ReadAhead(PRELOAD_BYTES if merge is not None and client is None and workers > 1 else 0)
        if client is not None:
            entries = _run_dask(client, planned, cfg_dict, overwrite, salvage, done, figures)
        else:

            def finished(entry: Entry) -> None:
                done(entry)
                ahead.read(entry)

            entries = _run_local(planned, cfg_dict, overwrite, salvage, workers, finished, figures)
        merged = merge_error = None
        if merge is not None:
            maps = _time_order([str(Path(e.output) / "map.yaml") for e in entries if e.status != STATUS_FAILED])
            target = out / merge
            try:
                if not maps:
                    raise DynmapError("no log was processed, nothing to merge")
                if client is not None:
                    part = _reduce_dask(client, maps)
                else:
                    part = ahead.take(maps[0])
                    for m in maps[1:]:
                        part = combine(part, ahead.take(m))
                write_partial(part, target, overwrite=True, figures=figures)
                merged = str(target)
            except DynmapError as err:
                merge_error = " ".join(str(err).split())
    finally:
        if client is not None:
            client.close()
    result = BatchResult(out, entries, merged, merge_error, time.perf_counter() - started, notes)
    _write_json(out / "batch.json", result.as_dict())
    return result


#: bytes of merge sessions (their state layers) read ahead while the workers still process logs
PRELOAD_BYTES = 256 * 2**20


class _ReadAhead:
    """The maps of finished logs read as sessions of ``--merge`` while the workers go on.

    The batch process only waits for the workers then; reading a map is most of a merge's
    time. At most ``budget`` bytes of sessions are held; the others are read at the merge.
    The merge itself stays in time order (the order of the last scans), so it is the same,
    bit for bit, as ``dynmap merge`` of the same maps.
    """

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self.used = 0
        self.parts: dict[str, tuple[Partial, int]] = {}  # map -> (session, bytes of its layers)

    def read(self, entry: Entry) -> None:
        """Read the map of a finished log if the budget holds it; a map that fails is left to the merge."""
        if entry.status == STATUS_FAILED or self.used >= self.budget:
            return
        m = str(Path(entry.output) / "map.yaml")
        try:
            part = partial_from_map(m)
        except Exception:  # noqa: BLE001 (read again at the merge, which reports what is wrong)
            return
        size = sum(int(a.nbytes) for a in part.live.layers.values())
        if self.used + size <= self.budget:
            self.parts[m] = (part, size)
            self.used += size

    def take(self, m: str) -> Partial:
        """The session of map ``m``: read ahead, or read now."""
        held = self.parts.pop(m, None)
        if held is None:
            return partial_from_map(m)
        self.used -= held[1]
        return held[0]


def _time_order(maps: list[str]) -> list[str]:
    """The maps in the order of their last scan (``report.json``), as ``dynmap merge`` takes them.

    The observation pairs that join sessions are then between neighbours in time (docs/markov.md, "Revisits").
    """

    def last(m: str) -> float:
        t = (read_report(Path(m).parent) or {}).get("time") or {}
        value = t.get("processed_to")
        return float(value) if isinstance(value, int | float) else -math.inf

    return sorted(maps, key=last)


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
