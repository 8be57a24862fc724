"""A second thread for the ray traversal of each scan (docs/benchmarks.md, "Throughput with cores").

The numba kernels release the GIL. The ray traversal of a scan (:func:`~dynmap_cli.core.occupancy.trace_rays`)
writes only the ``ray_*`` layers and the mapper's own marks, which no estimator reads or writes, so it
runs on a second core while the estimator takes the same scan and the replay reads the next ones. The
traversals run one after the other, in scan order, on one thread, at most
:data:`~dynmap_cli.core.mapper.RAYS_QUEUED` of them queued; the mapper waits for all of them before
anything reads or regrows its layers (:meth:`~dynmap_cli.core.mapper.Mapper.settle`). The map is the
same, bit for bit, as with everything on one thread.

It is used when the process may run on at least two CPUs (``os.sched_getaffinity``); ``dynmap batch``
uses it in its workers only where the CPUs number at least twice the workers.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

_enabled: bool | None = None  # None: decided by the CPUs this process may use
_pool: ThreadPoolExecutor | None = None
_pool_pid: int | None = None


_cpus: tuple[int, int] | None = None  # (pid, CPUs): asked once per process, not once per scan


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the system has one), read once per process."""
    global _cpus  # noqa: PLW0603 - one answer for the process
    pid = os.getpid()
    if _cpus is None or _cpus[0] != pid:
        try:
            n = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):  # pragma: no cover - macOS and Windows have no affinity call
            n = os.cpu_count() or 1
        _cpus = (pid, n)
    return _cpus[1]


def set_enabled(flag: bool | None) -> None:
    """Use the second thread (True), never (False), or when two CPUs are usable (None, the default)."""
    global _enabled  # noqa: PLW0603 - one switch for the process
    _enabled = flag


def enabled() -> bool:
    """Whether :func:`submit` runs work on the second thread."""
    return usable_cpus() >= 2 if _enabled is None else _enabled


def _executor() -> ThreadPoolExecutor:
    """The process's one worker thread (a new one in a forked child: the parent's thread is not there)."""
    global _pool, _pool_pid  # noqa: PLW0603 - one thread for the process
    pid = os.getpid()
    if _pool is None or _pool_pid != pid:
        _pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="dynmap-rays")
        _pool_pid = pid
    return _pool


def submit(func: Callable[..., Any], *args: Any) -> Future[Any] | None:
    """``func(*args)`` started on the second thread, or None when it is not used (the caller runs it)."""
    if not enabled():
        return None
    return _executor().submit(func, *args)


__all__ = ["enabled", "set_enabled", "submit", "usable_cpus"]
