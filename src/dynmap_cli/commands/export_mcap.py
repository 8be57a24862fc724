"""``dynmap export --mcap`` and ``--ros2-bag`` (the files are written by :mod:`dynmap_cli.mapping.export_mcap`)."""

from __future__ import annotations

from dynmap_cli.mapping.export_mcap import export_mcap, export_ros2_bag

__all__ = ["export_mcap", "export_ros2_bag"]
