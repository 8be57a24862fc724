"""``dynmap export``: a map for navigation tools (written by :mod:`dynmap_cli.mapping.export`)."""

from __future__ import annotations

from dynmap_cli.mapping.export import export_map, navigation_layer

__all__ = ["export_map", "navigation_layer"]
