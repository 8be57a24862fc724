"""``dynmap process``: a log into a map folder (the pipeline: :mod:`dynmap_cli.mapping.run`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from dynmap_cli.config import ProcessConfig
from dynmap_cli.mapping.folder import ProcessResult
from dynmap_cli.mapping.run import process_to_folder


def process(
    inputs: Sequence[str | Path],
    out: str | Path,
    cfg: ProcessConfig,
    *,
    import_map: str | Path | None = None,
    overwrite: bool = False,
    progress: Callable[[int, int | None], None] | None = None,
    salvage: bool = False,
    checkpoint_every: float | None = None,
    resume: bool = False,
    timeline: float | None = None,
    poses: str | None = None,
    refine_poses: bool = False,
) -> ProcessResult:
    """Process one log (or several ROS 1 bags read as one) into ``out`` (see ``process_to_folder``).

    Raises:
        DynmapError: see :func:`~dynmap_cli.mapping.run.process_to_folder`.
    """
    return process_to_folder(
        inputs,
        out,
        cfg,
        import_map=import_map,
        overwrite=overwrite,
        progress=progress,
        salvage=salvage,
        checkpoint_every=checkpoint_every,
        resume=resume,
        timeline=timeline,
        poses=poses,
        refine_poses=refine_poses,
    )


__all__ = ["ProcessResult", "process"]
