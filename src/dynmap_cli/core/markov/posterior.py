"""Per-cell and pooled posterior statistics of the Markov rates (docs/markov.md, "Estimates").

A rate λ observed for time T with n changes has the Gamma posterior of shape
n + ``PRIOR_SHAPE`` and rate T; :func:`gamma_interval` is the one place its
central interval is computed.  The functions here take the additive statistics
of one cell or of many cells already summed (an area), so they pool.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import special

from dynmap_cli.core.grid import labelled_median
from dynmap_cli.core.markov.pairs import changed_pairs, pair_rates, pair_stats
from dynmap_cli.core.state import PAIR_COUNTS

#: Gamma prior shape for the rates (Jeffreys-like), prior rate 0
PRIOR_SHAPE = 0.5


def _gamma_ppf(q: float, shape: NDArray[np.float64]) -> NDArray[np.float64]:
    """Gamma quantiles of unit scale, computed once per distinct shape (counts are integers: few of them)."""
    values, inverse = np.unique(shape, return_inverse=True)
    # scipy.stats.gamma.ppf(q, a) is gammaincinv(a, q) for a > 0 and NaN otherwise; scipy.special alone
    # spares the import of scipy.stats (about a second of CPU at start-up)
    ppf = np.where(values > 0, special.gammaincinv(np.where(values > 0, values, 1.0), q), np.nan)
    return np.asarray(ppf[inverse].reshape(shape.shape), dtype=np.float64)


def gamma_interval(
    n: NDArray[np.float64], t: NDArray[np.float64], *, level: float = 0.9
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The central ``level`` interval (1/s) of the Gamma posterior of rates with ``n`` changes in ``t`` s.

    Shape n + ``PRIOR_SHAPE``, rate t; NaN where t <= 0.  ``n`` and ``t`` are
    arrays of one shape (0-d for a single rate).
    """
    lo, hi = (1 - level) / 2, 1 - (1 - level) / 2
    ok = t > 0
    scale = 1.0 / np.where(ok, t, 1.0)
    a = np.asarray(n + PRIOR_SHAPE, dtype=np.float64)
    return np.where(ok, _gamma_ppf(lo, a) * scale, np.nan), np.where(ok, _gamma_ppf(hi, a) * scale, np.nan)


def mean_time_until_change(le: NDArray[np.float64] | float, lx: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Long-run mean time between changes (s) of chains with rates ``le``, ``lx``: (λe + λx) / (2 λe λx)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.asarray((le + lx) / (2.0 * le * lx), dtype=np.float64)


def combined_estimates(
    layers: dict[str, NDArray[Any]], *, level: float = 0.9
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The cells that saw a change across a gap (flat indices) and their estimates from both kinds of evidence.

    Returns (idx, est): est of shape (len(idx), 14) as from
    :func:`~dynmap_cli.core.markov.pairs.pair_rates` (λe, λx, then the intervals).
    Every other cell keeps the small-gap estimate n / T.
    """
    if PAIR_COUNTS[0] not in layers:  # statistics without the pair layers (a subset of the layers)
        return np.zeros(0, np.int64), np.zeros((0, 14), np.float64)
    idx = np.flatnonzero(changed_pairs(layers).reshape(-1) > 0)
    counts, gaps = pair_stats({k: v.reshape(-1)[idx] for k, v in layers.items() if k.startswith("pair_")})
    est = pair_rates(
        layers["n_entry"].reshape(-1)[idx].astype(np.float64),
        layers["n_exit"].reshape(-1)[idx].astype(np.float64),
        layers["t_free"].reshape(-1)[idx],
        layers["t_occ"].reshape(-1)[idx],
        counts,
        gaps,
        level=level,
        prior_shape=PRIOR_SHAPE,
    )
    return idx, est


def pooled_pair_rates(
    layers: dict[str, NDArray[Any]],
    labels: NDArray[Any],
    idx: NDArray[Any],
    *,
    level: float = 0.9,
    phi: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Per labelled area: whether it saw a change across a gap, and its pooled estimates (as :func:`pair_rates`).

    The area is its median cell (as :mod:`dynmap_cli.core.area_posterior`): each statistic
    (small-gap times and counts, pair counts and gap sums) is the median over the area's
    cells, estimated like one cell, so that one change seen in many cells counts once.
    ``phi`` (one per area): the dispersion of the watched dwells
    (:func:`~dynmap_cli.core.area_posterior.dwell_dispersion`); the small-gap counts and times
    enter as n/φ and T/φ, the pairs across gaps, which carry no dwell times, as they are.
    """

    def total(a: NDArray[Any]) -> NDArray[np.float64]:
        return np.asarray(labelled_median(a.astype(np.float64), labels, idx), dtype=np.float64).reshape(len(idx))

    n = len(idx)
    if PAIR_COUNTS[0] not in layers:  # statistics without the pair layers (a subset of the layers)
        return np.zeros(n, np.bool_), np.full((n, 14), np.nan)
    summed = {k: total(v) for k, v in layers.items() if k.startswith("pair_")}
    has = total(changed_pairs(layers)) > 0
    counts, gaps = pair_stats(summed)
    f = np.ones(n) if phi is None else np.asarray(phi, np.float64)
    est = pair_rates(
        total(layers["n_entry"]) / f,
        total(layers["n_exit"]) / f,
        total(layers["t_free"]) / f,
        total(layers["t_occ"]) / f,
        counts,
        gaps,
        level=level,
        prior_shape=PRIOR_SHAPE,
    )
    return has, est


#: rows of the grid whose rate layers are computed at once (their float64 work arrays stay small)
RATE_ROWS = 256


def rate_layers(layers: dict[str, NDArray[Any]], *, level: float = 0.9) -> dict[str, NDArray[np.float32]]:
    """The per-cell Markov layers, NaN where a cell has no observed time in a state.

    λe and λx (1/s) with their Gamma-posterior interval (``_lo``, ``_hi``), mean
    time until change (s), long-run occupancy, expected wait for a blocked cell to
    clear (s).  Computed ``RATE_ROWS`` rows at a time: the values are per cell, so
    they equal one call on the whole grid, and only the float32 results are
    whole-grid arrays.
    """
    shape = layers["t_occ"].shape
    if len(shape) != 2 or shape[0] <= RATE_ROWS:
        return _rate_layers(layers, level=level)
    out: dict[str, NDArray[np.float32]] = {}
    for r0 in range(0, shape[0], RATE_ROWS):
        rows = {k: (v[r0 : r0 + RATE_ROWS] if v.shape == shape else v) for k, v in layers.items()}
        for name, arr in _rate_layers(rows, level=level).items():
            if name not in out:
                out[name] = np.empty(shape, np.float32)
            out[name][r0 : r0 + RATE_ROWS] = arr
    return out


def _rate_layers(layers: dict[str, NDArray[Any]], *, level: float = 0.9) -> dict[str, NDArray[np.float32]]:
    """:func:`rate_layers` of one block of rows."""
    t_occ, t_free = layers["t_occ"], layers["t_free"]
    ne, nx = layers["n_entry"].astype(np.float64), layers["n_exit"].astype(np.float64)
    out: dict[str, NDArray[np.float32]] = {}
    with np.errstate(divide="ignore", invalid="ignore"):
        for key, n, t in (("lambda_e", ne, t_free), ("lambda_x", nx, t_occ)):
            ok = t > 0
            out[key] = np.where(ok, n / np.where(ok, t, 1), np.nan).astype(np.float32)
            low, high = gamma_interval(n, t, level=level)
            out[f"{key}_lo"] = low.astype(np.float32)
            out[f"{key}_hi"] = high.astype(np.float32)
        total = t_occ + t_free
        n = ne + nx
        out["mean_time_until_change"] = np.where(n > 0, total / np.where(n > 0, n, 1), np.nan).astype(np.float32)
        idx, est = combined_estimates(layers, level=level)
        for col, key in enumerate(("lambda_e", "lambda_x", "lambda_e_lo", "lambda_e_hi", "lambda_x_lo", "lambda_x_hi")):
            out[key].reshape(-1)[idx] = est[:, col]
        out["mean_time_until_change"].reshape(-1)[idx] = mean_time_until_change(est[:, 0], est[:, 1])
        le, lx = out["lambda_e"].astype(np.float64), out["lambda_x"].astype(np.float64)
        out["occupancy_long_run"] = np.where((le + lx) > 0, le / (le + lx), np.nan).astype(np.float32)
        out["wait_to_clear"] = np.where(lx > 0, 1.0 / lx, np.nan).astype(np.float32)
    return out


def pooled_rates(
    n: NDArray[np.float64], t: NDArray[np.float64], *, level: float = 0.9
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Rates n / t (1/s) and their Gamma-posterior intervals, for many (n, t) at once; NaN where t <= 0."""
    ok = t > 0
    rate = np.where(ok, n * (1.0 / np.where(ok, t, 1.0)), np.nan)
    low, high = gamma_interval(n, t, level=level)
    return rate, low, high


def pooled_rate(n: float, t: float, *, level: float = 0.9) -> tuple[float, float, float]:
    """Rate n / t (1/s) and its Gamma-posterior interval."""
    if t <= 0:
        return (math.nan, math.nan, math.nan)
    low, high = gamma_interval(np.asarray(float(n)), np.asarray(float(t)), level=level)
    return (n / t, float(low), float(high))
