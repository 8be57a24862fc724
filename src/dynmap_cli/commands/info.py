"""``dynmap info``: what is in a log and what ``process`` would use (read by :mod:`dynmap_cli.mapping.info`)."""

from __future__ import annotations

from dynmap_cli.mapping.info import LogInfo, format_info, log_info, salvage_lines

__all__ = ["LogInfo", "format_info", "log_info", "salvage_lines"]
