"""``dynmap diff``: what changed between two maps (the comparison is :mod:`dynmap_cli.mapping.diff`)."""

from __future__ import annotations

from dynmap_cli.mapping.diff import DiffResult, Tolerances, diff_maps, format_diff, write_diff_image

__all__ = ["DiffResult", "Tolerances", "diff_maps", "format_diff", "write_diff_image"]
