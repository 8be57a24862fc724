"""The process context of ``dynmap batch``'s local workers, startable before dynmap's heavy imports.

Workers fork from a server that has imported dynmap once (fast start, no state of the batch
process: no signal handlers, no threads); spawn where fork is not available. The batch command
starts the server first (:func:`start_early`), so that the server's imports and those of the
batch process run at the same time on two cores.
"""

from __future__ import annotations

import multiprocessing
from typing import Any

#: what the fork server imports once for every worker it forks
PRELOAD = ("dynmap_cli.commands.batch", "dynmap_cli.mapping.run", "dynmap_cli.core.markov", "dynmap_cli.io.report")


def context() -> Any:
    """The multiprocessing context of the workers (the fork server where there is one, else spawn)."""
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def start_early() -> None:
    """Start the fork server now (it imports :data:`PRELOAD` while this process goes on); nothing without one."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return
    context()
    from multiprocessing import forkserver  # noqa: PLC0415

    forkserver.ensure_running()
