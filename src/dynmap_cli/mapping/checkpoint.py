"""``OUT.checkpoint/``: the live state of a run at a scan, to resume from (docs/robustness.md)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli import __version__
from dynmap_cli.config import ProcessConfig
from dynmap_cli.core.beams import BeamStats
from dynmap_cli.core.estimator import EventLog
from dynmap_cli.core.mapper import Mapper
from dynmap_cli.core.markov import rate_layers
from dynmap_cli.core.state import MapState
from dynmap_cli.errors import DynmapError, reason
from dynmap_cli.io.fingerprint import changed, input_fingerprints
from dynmap_cli.io.mapfile import load_state, save_state
from dynmap_cli.io.outdir import atomic_folder, foreign_file, read_manifest


@dataclass(frozen=True)
class Resumed:
    """What a checkpoint holds: the live state at the scan ``stamp_ns`` and the counts so far."""

    state: MapState
    stamp_ns: int
    events: list[tuple[int, NDArray[np.float32], NDArray[np.float32]]]
    beams: BeamStats
    external_maps: int
    #: the counts of the report's notes (``Mapper.counts``; empty from a checkpoint written before them)
    counts: dict[str, Any] = field(default_factory=dict)


class Checkpoint:
    """``OUT.checkpoint/``: the live state of a run at a scan, to resume from (docs/robustness.md)."""

    def __init__(self, out: Path) -> None:
        self.folder = out.with_name(out.name + ".checkpoint")

    def save(
        self, inputs: Sequence[str | Path], cfg: ProcessConfig, mapper: Mapper, events: EventLog, stamp_ns: int
    ) -> None:
        """Write the checkpoint atomically (a new folder renamed over the old one).

        Raises:
            DynmapError: it cannot be written.
        """
        assert mapper.state is not None
        mapper.sync()
        t, sizes, x, y = events.grouped()
        meta = {
            "dynmap_version": __version__,
            "inputs": [str(Path(p).resolve()) for p in inputs],
            "input_files": input_fingerprints(inputs),
            "parameters": cfg.as_dict(),
            "stamp_ns": int(stamp_ns),
            "beams": mapper.beam_stats.as_dict(),
            "external_maps": mapper.external_maps,
            "counts": mapper.counts(),  # the report's notes go on counting from here
        }
        # interrupted or failing while writing: the previous checkpoint stays as it was
        with atomic_folder(self.folder, overwrite=True) as tmp:
            save_state(
                tmp / "state.npz",
                mapper.state,
                mapper.state,
                {"checkpoint": True},
                events=(t, x, y),
                rates=rate_layers(mapper.state.layers),
            )
            np.save(tmp / "event_sizes.npy", sizes)
            (tmp / "checkpoint.json").write_text(json.dumps(meta, indent=1), encoding="utf-8")

    def load(self, inputs: Sequence[str | Path], cfg: ProcessConfig) -> Resumed:
        """The checkpoint, checked against this run's inputs and parameters.

        Raises:
            DynmapError: no checkpoint, an unreadable one, or one of another run.
        """
        meta_path = self.folder / "checkpoint.json"
        if not meta_path.exists():
            raise DynmapError(f"{self.folder}: no checkpoint to resume from (run with --checkpoint-every first)")
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
            state, output = load_state(self.folder / "state.npz", checkpoint=True)
            sizes = np.load(self.folder / "event_sizes.npy")
        except (OSError, ValueError) as err:
            raise DynmapError(f"{self.folder}: cannot read the checkpoint ({reason(err)})") from err
        here = [str(Path(p).resolve()) for p in inputs]
        if meta.get("inputs") != here:
            raise DynmapError(
                f"{self.folder}: the checkpoint is of {', '.join(meta.get('inputs', []))}, not of {', '.join(here)}"
            )
        what = changed(meta.get("input_files"), input_fingerprints(inputs))
        if what is not None:
            raise DynmapError(
                f"{self.folder}: the log is not the one the checkpoint was made of ({what}); run again without --resume"
            )
        if meta.get("parameters") != cfg.as_dict():
            theirs, ours = meta.get("parameters", {}), cfg.as_dict()
            diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
            raise DynmapError(f"{self.folder}: the checkpoint was made with other parameters ({', '.join(diff)})")
        t, x, y = output["events_t"], output["events_x"], output["events_y"]
        parts, k = [], 0
        for stamp, n in zip(t.tolist(), sizes.tolist(), strict=True):
            parts.append((int(stamp), x[k : k + n].astype(np.float32), y[k : k + n].astype(np.float32)))
            k += n
        return Resumed(
            state=state,
            stamp_ns=int(meta["stamp_ns"]),
            events=parts,
            beams=BeamStats.from_dict(meta["beams"]),
            external_maps=int(meta["external_maps"]),
            counts=meta["counts"] if isinstance(meta.get("counts"), dict) else {},
        )

    def remove(self) -> None:
        """Delete the checkpoint (the run it belongs to is complete); never a folder dynmap did not write."""
        if self.folder.is_dir() and read_manifest(self.folder) is not None and foreign_file(self.folder) is None:
            shutil.rmtree(self.folder, ignore_errors=True)


__all__ = ["Checkpoint", "Resumed"]
