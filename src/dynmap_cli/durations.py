"""Durations on the command line: a number and a unit, ``500ms``, ``10s``, ``1.5min``, ``2h``.

The grammar: a decimal number (``10``, ``1.5``, ``.5``, ``2e3``; no sign) followed
by one unit, ``ms``, ``s``, ``m`` or ``min`` (minutes), or ``h``; spaces around
and between them are allowed, case does not matter, and a bare number is seconds.
``inf``, ``nan`` and negative numbers are not durations.
"""

from __future__ import annotations

import math
import re

#: seconds per unit
UNITS = {"ms": 0.001, "s": 1.0, "m": 60.0, "min": 60.0, "h": 3600.0}

_DURATION = re.compile(r"^\s*((?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?)\s*(ms|s|min|m|h)?\s*$", re.IGNORECASE)


def parse_duration(text: str, *, minimum: float = 0.0) -> float:
    """``text`` in seconds; finite, positive and at least ``minimum`` seconds.

    Raises:
        ValueError: not a duration of the grammar above, or below ``minimum`` (the message says which).
    """
    match = _DURATION.match(text)
    if match is None:
        raise ValueError(f"expected a duration like 500ms, 10s, 1.5min or 1h, got {text!r}")
    seconds = float(match.group(1)) * UNITS[(match.group(2) or "s").lower()]
    if not math.isfinite(seconds):
        raise ValueError(f"the duration must be finite, got {text!r}")
    if seconds <= 0:
        raise ValueError(f"the duration must be positive, got {text!r}")
    if seconds < minimum:
        raise ValueError(f"the duration must be at least {minimum:g} s, got {text!r}")
    return seconds


__all__ = ["UNITS", "parse_duration"]
