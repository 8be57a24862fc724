"""The one progress bar (click's): on stderr, only when it is a terminal and not ``--quiet``."""

from __future__ import annotations

import itertools
import sys
from typing import Any, TextIO

import click


class Progress:
    """A ``done/total`` callback drawing click's progress bar; silent when ``stream`` is no terminal."""

    def __init__(self, label: str, stream: TextIO | None = None, *, enabled: bool | None = None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.label = label
        self._bar: Any = None
        self._done = 0

    def __call__(self, done: int, total: int | None) -> None:
        """Report ``done`` of ``total`` (``None`` when unknown)."""
        if not self.enabled:
            return
        if self._bar is None:
            source = {"length": total} if total else {"iterable": itertools.repeat(None)}
            self._bar = click.progressbar(
                **source, label=self.label, file=self.stream, show_pos=True, show_eta=bool(total)
            )
            self._bar.__enter__()
        if done > self._done:
            self._bar.update(done - self._done)
            self._done = done

    def close(self) -> None:
        """End the line."""
        if self._bar is not None:
            self._bar.__exit__(None, None, None)
            self._bar = None
