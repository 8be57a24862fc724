"""``dynmap process``: a log into a map folder (the pipeline: :mod:`dynmap_cli.mapping.run`)."""

from __future__ import annotations

from dynmap_cli.mapping.folder import ProcessResult
from dynmap_cli.mapping.run import process_to_folder as process

__all__ = ["ProcessResult", "process"]
