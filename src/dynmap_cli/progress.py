"""The one progress bar: on stderr, only when it is a terminal and not ``--quiet``."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """``[#####.....]  45%  1234/2740 scans  12.3 s`` on one line, redrawn at most 5 times a second."""

    def __init__(self, label: str, stream: TextIO | None = None, *, enabled: bool | None = None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.label = label
        self.started = time.monotonic()
        self.last = 0.0
        self.last_done = -1
        self.drawn = False

    def __call__(self, done: int, total: int | None) -> None:
        """Report ``done`` of ``total`` (``None`` when unknown)."""
        if not self.enabled:
            return
        now = time.monotonic()
        final = total is not None and done >= total
        if (now - self.last < 0.2 and not final) or (final and self.last_done == done):
            return
        self.last = now
        self.last_done = done
        elapsed = now - self.started
        if total:
            frac = min(done / total, 1.0)
            bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
            text = f"\r[{bar}] {100 * frac:3.0f}%  {done}/{total} {self.label}  {elapsed:.1f} s"
        else:
            text = f"\r{done} {self.label}  {elapsed:.1f} s"
        self.stream.write(text)
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        """End the line."""
        if self.enabled and self.drawn:
            self.stream.write("\n")
            self.stream.flush()
