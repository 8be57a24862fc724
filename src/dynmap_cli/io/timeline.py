"""``process --timeline DURATION``: ``OUT/timeline.mcap``, the map every DURATION of bag time.

Frames are written while the log is replayed and never kept: at most one frame
waits for the writer thread, and the MCAP writer holds at most one chunk in
memory, so memory stays flat however long the log.
Each frame is the live state of the run at the scan that crossed the frame time
(occupancy as of the latest map merge, the dynamic layers as of that scan); the
last frame, at the end of the run, is the map as written to ``map.yaml``.
"""

from __future__ import annotations

import math
import os
import queue
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.areas import Area
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.state import PAIR_LAYERS, MapState
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mcap_out import (
    FRAME_ID,
    GRID_FIELDS,
    NS,
    RATE_FIELDS,
    TOPIC_AREAS,
    TOPIC_GRID,
    TOPIC_MAP,
    TOPIC_POSE,
    GridPacker,
    McapSink,
    grid_fields,
    markov_fields,
    occupancy_grid_cdr,
    pose_cdr,
    scene_update_cdr,
)

TIMELINE_NAME = "timeline.mcap"
#: the shortest ``--timeline`` interval (s): each frame holds the whole grid (25 bytes a cell before compression)
MIN_EVERY_S = 0.1
#: bytes a cell in one frame before compression: 1 in ``/map`` (int8), 4 per float32 field of ``/dynmap/grid``
CELL_BYTES = 1 + 4 * len(GRID_FIELDS)
#: frames holding more than this many bytes before compression in all get a warning (report.json and stderr)
LARGE_BYTES = 1 << 30


#: the layers a frame reads, copied from the live state when the frame is taken
SNAPSHOT = ("data", "dynamic", "t_occ", "t_free", "n_entry", "n_exit", *PAIR_LAYERS)
#: poses are handed to the writer with each frame, or in batches of this many
POSE_BATCH = 1000


@dataclass
class _Job:
    poses: list[tuple[int, float, float, float]]
    frame: tuple[int, GridGeometry, dict[str, NDArray[Any]]] | None = None
    areas: tuple[list[Area], NDArray[np.int32]] | None = None
    frame_id: str = FRAME_ID


class Timeline:
    """The timeline file being written (in a temporary file beside the output folder).

    The replay hands over poses and frames; a writer thread serialises them and
    writes the MCAP file (zstd, CRCs), so that this work runs beside the mapping
    instead of in its loop. At most one frame waits for the writer, so memory stays
    flat; a frame is a copy of the few layers it shows, taken at its scan.
    """

    def __init__(self, path: Path, stream: IO[bytes], every_s: float) -> None:
        self.path = path
        self._stream = stream
        self._sink = McapSink(stream)
        self.every_ns = max(1, round(every_s * NS))
        self._next: int | None = None
        self.every_s = every_s
        self.frames = 0
        self.poses = 0
        self.frame_cells = 0
        self.frames_bytes = 0
        self.frame_bytes = 0  # the latest frame, uncompressed
        #: the frame every message is in: the run's fixed frame once the replay has chosen it
        self.frame_id = FRAME_ID
        self._packer = GridPacker()
        self._nan: NDArray[np.float32] | None = None
        self._pending: list[tuple[int, float, float, float]] = []
        self._queue: queue.Queue[_Job | None] = queue.Queue(maxsize=1)
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, name="dynmap-timeline", daemon=True)
        self._thread.start()

    # -- the replay's side -------------------------------------------------------------------------
    def scan(
        self, stamp_ns: int, pose: tuple[float, float, float], state: MapState | None, frame_id: str | None = None
    ) -> None:
        """A scan was mapped at ``pose`` in ``frame_id``: its pose, and a frame when the frame time has come.

        ``frame_id`` is the run's fixed frame (``map`` when None).

        Raises:
            DynmapError: the file cannot be written (no space...).
        """
        if frame_id:
            self.frame_id = frame_id
        self._pending.append((stamp_ns, pose[0], pose[1], pose[2]))
        self.poses += 1
        if self._next is None:
            self._next = stamp_ns + self.every_ns
        elif stamp_ns >= self._next and state is not None:
            self.frame(stamp_ns, state)
            skipped = (stamp_ns - self._next) // self.every_ns + 1
            self._next += skipped * self.every_ns
        elif len(self._pending) >= POSE_BATCH:
            self._submit(_Job(self._pending, frame_id=self.frame_id))
            self._pending = []

    def frame(
        self,
        stamp_ns: int,
        state: MapState,
        *,
        areas: tuple[list[Area], NDArray[np.int32]] | None = None,
        grid_layers: dict[str, NDArray[Any]] | None = None,
        copy: bool = True,
    ) -> None:
        """``/map`` and ``/dynmap/grid`` of ``state`` at ``stamp_ns`` (and ``/dynmap/areas`` when given).

        ``areas``: the areas of ``state`` and their label image (found by the caller).

        ``grid_layers``: more ``/dynmap/grid`` layers (``layer_<name>``), computed by the caller.

        ``copy``: take a copy of the layers (the live state goes on changing); not needed for a final state.

        Raises:
            DynmapError: the file cannot be written (no space...).
        """
        lay = {k: state.layers[k].copy() if copy else state.layers[k] for k in SNAPSHOT}
        if grid_layers:
            lay.update({f"layer_{k}": v for k, v in grid_layers.items()})
        self._submit(_Job(self._pending, (stamp_ns, state.geometry, lay), areas, self.frame_id))
        self._pending = []
        self.frames += 1
        self.frame_cells = state.geometry.cells
        self.frame_bytes = state.geometry.cells * (CELL_BYTES + 4 * (len(lay) - len(SNAPSHOT)))
        self.frames_bytes += self.frame_bytes

    def finish(
        self,
        result: MapState,
        end_ns: int,
        areas: tuple[list[Area], NDArray[np.int32]],
        grid_layers: dict[str, NDArray[Any]] | None = None,
    ) -> None:
        """The last frame (the map as written, with its ``areas``), then the summary; the file is complete.

        ``areas``: the areas of ``result`` and their label image (found by the caller);
        ``grid_layers``: the map's extra grid layers as ``map.stats.npz`` stores them (the traffic layers).

        Raises:
            DynmapError: the file cannot be written (no space...).
        """
        stamp = max(end_ns, result.last_scan_ns or end_ns)
        self.frame(stamp, result, areas=areas, grid_layers=grid_layers, copy=False)
        self._submit(None)
        self._thread.join()
        self._raise()
        try:
            self._sink.finish()
            self._stream.close()
        except OSError as err:
            raise DynmapError(f"{self.path}: cannot write the timeline ({err.strerror or err})") from err

    def summary(self) -> dict[str, Any]:
        """What the finished file holds, for the report: frames, poses, frame and file size."""
        try:
            size = self.path.stat().st_size
        except OSError:
            size = None
        out: dict[str, Any] = {
            "every_s": self.every_s,
            "frame_id": self.frame_id,
            "frames": self.frames,
            "poses": self.poses,
            "last_frame_cells": self.frame_cells,
            "last_frame_bytes_uncompressed": self.frame_bytes,
            "frames_bytes_uncompressed": self.frames_bytes,
            "file_bytes": size,
        }
        if self.frames_bytes > LARGE_BYTES:
            out["warning"] = (
                f"the {self.frames} frames held {self.frames_bytes} bytes before compression "
                f"(each frame is the whole grid); a longer --timeline than {self.every_s:g} s writes fewer"
            )
        return out

    def stop(self) -> None:
        """End the writer without finishing the file (the run failed or was interrupted)."""
        self._stop.set()
        self._thread.join(timeout=60)

    def _submit(self, job: _Job | None) -> None:
        while True:
            self._raise()
            try:
                self._queue.put(job, timeout=0.2)
                return
            except queue.Full:
                continue

    def _raise(self) -> None:
        err = self._error
        if err is not None:
            if isinstance(err, OSError):
                raise DynmapError(f"{self.path}: cannot write the timeline ({err.strerror or err})") from err
            raise DynmapError(f"{self.path}: the timeline writer failed ({type(err).__name__}: {err})") from err
        if not self._thread.is_alive() and not self._stop.is_set() and self._queue.full():
            raise DynmapError(f"{self.path}: the timeline writer stopped")

    # -- the writer's side -------------------------------------------------------------------------
    def _work(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    job = self._queue.get(timeout=0.2)
                except queue.Empty:
                    continue
                if job is None:
                    return
                self._write(job)
        except BaseException as err:  # noqa: BLE001  (handed to the replay's thread, which raises it)
            self._error = err

    def _write(self, job: _Job) -> None:
        frame = job.frame_id
        for stamp, x, y, yaw in job.poses:
            self._sink.write(TOPIC_POSE, stamp, pose_cdr(stamp, x, y, yaw, frame))
        if job.frame is None:
            return
        stamp_ns, geo, lay = job.frame
        self._sink.write(TOPIC_MAP, stamp_ns, occupancy_grid_cdr(geo, 0.0, lay["data"], stamp_ns, frame))
        if lay["t_occ"].any() or lay["t_free"].any():
            rates = markov_fields(lay)
        else:  # no time in any state (the thesis estimator): every rate is NaN, one read-only layer
            if self._nan is None or self._nan.shape != geo.shape:
                self._nan = np.full(geo.shape, np.nan, np.float32)
                self._nan.flags.writeable = False
            rates = dict.fromkeys(RATE_FIELDS, self._nan)
        extra = {k[len("layer_") :]: v for k, v in sorted(lay.items()) if k.startswith("layer_")}
        fields = grid_fields(lay["data"], lay["dynamic"], rates, extra)
        self._sink.write(TOPIC_GRID, stamp_ns, self._packer.pack(geo, 0.0, fields, stamp_ns, frame))
        if job.areas is not None:
            found, labels = job.areas
            self._sink.write(TOPIC_AREAS, stamp_ns, scene_update_cdr(found, labels, geo, 0.0, stamp_ns, frame))


@contextmanager
def timeline_file(out: Path, every_s: float | None) -> Iterator[Timeline | None]:
    """A :class:`Timeline` for the run into ``out`` (None without ``every_s``).

    The temporary file is removed when the block ends, unless it was moved into
    the output folder (see :func:`dynmap_cli.mapping.folder.write_map_folder`).

    Raises:
        DynmapError: the file cannot be created; ``every_s`` below :data:`MIN_EVERY_S` or not finite.
    """
    if every_s is None:
        yield None
        return
    if not (math.isfinite(every_s) and every_s >= MIN_EVERY_S):
        raise DynmapError(f"{out}: the timeline interval must be at least {MIN_EVERY_S:g} s, got {every_s!r}")
    parent = out.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{out.name}.timeline-", suffix=".mcap", dir=parent)
    except OSError as err:
        raise DynmapError(f"{out}: cannot create the timeline ({err.strerror or err})") from err
    path = Path(name)
    os.fchmod(fd, 0o644)  # like the other outputs (mkstemp makes it private)
    stream = os.fdopen(fd, "wb")
    timeline = None
    try:
        timeline = Timeline(path, stream, every_s)
        yield timeline
    finally:
        if timeline is not None:
            timeline.stop()
        stream.close()
        path.unlink(missing_ok=True)


__all__ = ["CELL_BYTES", "LARGE_BYTES", "MIN_EVERY_S", "TIMELINE_NAME", "Timeline", "timeline_file"]
