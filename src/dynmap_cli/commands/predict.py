"""``dynmap predict``: the map for a given time (the library: :mod:`dynmap_cli.mapping.predict`)."""

from __future__ import annotations

from dynmap_cli.mapping.predict import Prediction, predict_map

__all__ = ["Prediction", "predict_map"]
