"""``process --timeline DURATION``: ``OUT/timeline.mcap``, the map every DURATION of bag time.

Frames are written while the log is replayed and never kept: the MCAP writer
holds at most one chunk in memory, so memory stays flat however long the log.
Each frame is the live state of the run at the scan that crossed the frame time
(occupancy as of the latest map merge, the dynamic layers as of that scan); the
last frame, at the end of the run, is the map as written to ``map.yaml``.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from dynmap_cli.core.areas import find_areas
from dynmap_cli.core.state import MapState
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mcap_out import (
    NS,
    TOPIC_AREAS,
    TOPIC_GRID,
    TOPIC_MAP,
    TOPIC_POSE,
    McapSink,
    grid_cdr,
    grid_fields,
    markov_fields,
    occupancy_grid_cdr,
    pose_cdr,
    scene_update_cdr,
)

TIMELINE_NAME = "timeline.mcap"


class Timeline:
    """The timeline file being written (in a temporary file beside the output folder)."""

    def __init__(self, path: Path, stream: IO[bytes], every_s: float, estimator: str, remove_time: int) -> None:
        self.path = path
        self._stream = stream
        self._sink = McapSink(stream)
        self.every_ns = max(1, round(every_s * NS))
        self._next: int | None = None
        self._estimator = estimator
        self._remove_time = remove_time
        self.frames = 0
        self.poses = 0

    def scan(self, stamp_ns: int, pose: tuple[float, float, float], state: MapState | None) -> None:
        """A scan was mapped at ``pose``: its pose, and a frame when the frame time has come.

        Raises:
            DynmapError: the file cannot be written (no space...).
        """
        try:
            self._scan(stamp_ns, pose, state)
        except OSError as err:
            raise DynmapError(f"{self.path}: cannot write the timeline ({err.strerror or err})") from err

    def _scan(self, stamp_ns: int, pose: tuple[float, float, float], state: MapState | None) -> None:
        self._sink.write(TOPIC_POSE, stamp_ns, pose_cdr(stamp_ns, *pose))
        self.poses += 1
        if self._next is None:
            self._next = stamp_ns + self.every_ns
        elif stamp_ns >= self._next and state is not None:
            self.frame(stamp_ns, state)
            skipped = (stamp_ns - self._next) // self.every_ns + 1
            self._next += skipped * self.every_ns

    def frame(self, stamp_ns: int, state: MapState, *, areas: bool = False) -> None:
        """``/map`` and ``/dynmap/grid`` of ``state`` (and ``/dynmap/areas`` if asked) at ``stamp_ns``."""
        lay = state.layers
        geo = state.geometry
        self._sink.write(TOPIC_MAP, stamp_ns, occupancy_grid_cdr(geo, 0.0, lay["data"], stamp_ns))
        fields = grid_fields(lay["data"], lay["dynamic"], markov_fields(lay))
        self._sink.write(TOPIC_GRID, stamp_ns, grid_cdr(geo, 0.0, fields, stamp_ns))
        if areas:
            found, labels = find_areas(lay, geo, self._estimator, self._remove_time)
            self._sink.write(TOPIC_AREAS, stamp_ns, scene_update_cdr(found, labels, geo, 0.0, stamp_ns))
        self.frames += 1

    def finish(self, result: MapState, end_ns: int) -> None:
        """The last frame (the map as written, with its areas), then the summary; the file is complete.

        Raises:
            DynmapError: the file cannot be written (no space...).
        """
        stamp = max(end_ns, result.last_scan_ns or end_ns)
        try:
            self.frame(stamp, result, areas=True)
            self._sink.finish()
            self._stream.close()
        except OSError as err:
            raise DynmapError(f"{self.path}: cannot write the timeline ({err.strerror or err})") from err


@contextmanager
def timeline_file(out: Path, every_s: float | None, estimator: str, remove_time: int) -> Iterator[Timeline | None]:
    """A :class:`Timeline` for the run into ``out`` (None without ``every_s``).

    The temporary file is removed when the block ends, unless it was moved into
    the output folder (see :func:`dynmap_cli.process.write_map_folder`).

    Raises:
        DynmapError: the file cannot be created.
    """
    if every_s is None:
        yield None
        return
    parent = out.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{out.name}.timeline-", suffix=".mcap", dir=parent)
    except OSError as err:
        raise DynmapError(f"{out}: cannot create the timeline ({err.strerror or err})") from err
    path = Path(name)
    os.fchmod(fd, 0o644)  # like the other outputs (mkstemp makes it private)
    stream = os.fdopen(fd, "wb")
    try:
        yield Timeline(path, stream, every_s, estimator, remove_time)
    finally:
        stream.close()
        path.unlink(missing_ok=True)


__all__ = ["TIMELINE_NAME", "Timeline", "timeline_file"]
