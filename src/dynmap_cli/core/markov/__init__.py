"""The Markov change-rate estimator (spec §4), dynmap's default.

``kernel``: the per-scan evidence and additive statistics (numba); ``estimator``:
the :class:`MarkovEstimator` that drives it and writes the map layers;
``posterior``: the rates and their intervals from the statistics, per cell and
pooled.
"""

from dynmap_cli.core.markov.estimator import MarkovEstimator, MarkovParams
from dynmap_cli.core.markov.kernel import (
    CROSS_MARGIN_CELLS,
    DISCONTINUITY_CELLS,
    EDGE_CELLS,
    FREE_SPACING_CELLS,
    GRAZING_DEG,
    L_CLAMP,
    L_FLIP,
    L_FREE,
    L_HIT,
    SURFACE_GRADIENT,
    Cells,
    cells_of,
    markov_scan,
    shadow_polygon,
)
from dynmap_cli.core.markov.posterior import PRIOR_SHAPE, gamma_interval, pooled_rate, pooled_rates, rate_layers

__all__ = [
    "CROSS_MARGIN_CELLS",
    "DISCONTINUITY_CELLS",
    "EDGE_CELLS",
    "FREE_SPACING_CELLS",
    "GRAZING_DEG",
    "L_CLAMP",
    "L_FLIP",
    "L_FREE",
    "L_HIT",
    "PRIOR_SHAPE",
    "SURFACE_GRADIENT",
    "Cells",
    "MarkovEstimator",
    "MarkovParams",
    "cells_of",
    "gamma_interval",
    "markov_scan",
    "pooled_rate",
    "pooled_rates",
    "rate_layers",
    "shadow_polygon",
]
