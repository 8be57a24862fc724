"""``dynmap merge``: fuse maps of one fixed frame (the library: :mod:`dynmap_cli.mapping.sessions`)."""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from pathlib import Path

from dynmap_cli.errors import DynmapError
from dynmap_cli.io.outdir import check_output, output_lock
from dynmap_cli.mapping.folder import ProcessResult
from dynmap_cli.mapping.sessions import (
    check_interleaved,
    check_profile,
    combine,
    partial_from_map,
    write_partial,
)


def merge_maps(
    paths: Sequence[str | Path],
    out: str | Path,
    *,
    min_events: int | None = None,
    area_size: int | None = None,
    overwrite: bool = False,
    allow_duplicates: bool = False,
    time_profile: str | None = None,
    timezone: str | None = None,
) -> ProcessResult:
    """Merge the maps at ``paths`` (map.yaml of dynmap outputs) into the folder ``out``.

    Raises:
        DynmapError: a map cannot be read or merged, a session given twice (unless ``allow_duplicates``),
            a map whose session lies between two sessions of a merged map given
            with it, an output over an input, maps of different time profiles or time zones (or not those of
            ``time_profile`` / ``timezone`` when given), or the output cannot be written.
    """
    started = time.perf_counter()
    if not paths:
        raise DynmapError("merge needs at least one map")
    check_output(Path(out), overwrite=overwrite, inputs=paths)
    with output_lock(Path(out)):
        # in time order: the observation pairs that join sessions are then between neighbours (docs/markov.md)
        parts = sorted((partial_from_map(p) for p in paths), key=lambda q: q.live.last_scan_ns or -1)
        for q in parts:
            check_profile(q, time_profile, timezone)
        check_interleaved(parts)
        part = functools.reduce(functools.partial(combine, allow_duplicates=allow_duplicates), parts)
        return write_partial(
            part, out, min_events=min_events, area_size=area_size, overwrite=overwrite, started=started
        )


__all__ = ["merge_maps"]
