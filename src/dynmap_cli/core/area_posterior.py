"""The change-rate posterior of a dynamic area (docs/markov.md, "An area's posterior").

A door seen to open and close 4 times holds 4 changes in each of its 33 cells: the
same 4 events seen 33 times, not 132 independent ones.  Pooling the cells' counts
(summing them) makes the interval about six times too narrow.  The area is therefore
represented by its *median cell*: each of its sufficient statistics (changes, entries,
exits, seconds observed, seconds observed free and occupied) is the median over the
area's cells.  For cells watched together (a door leaf) that is the count of the
area's distinct changes and the time the area was observed; it is never a sum over
cells.  The medians are taken from the additive per-cell statistics only, so a merged
or resumed map gives the same area posterior as one run over the same observations.

Posterior for a rate with n changes in T observed seconds: Gamma(shape n +
``PRIOR_SHAPE``, rate T), the per-cell prior of :mod:`dynmap_cli.core.markov`.  The
point estimate is the posterior *median* and the interval runs between the 5 % and
95 % quantiles, so the point always lies inside its interval; the time until change
is 1/λ, whose median and quantiles are those of λ inverted (1/λ is monotone).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.core.markov import PRIOR_SHAPE

#: probability inside the reported intervals
LEVEL = 0.9


@dataclass(frozen=True)
class AreaCounts:
    """The median cell's statistics of each area (arrays of one value per area)."""

    changes: NDArray[np.float64]
    observed_s: NDArray[np.float64]
    n_entry: NDArray[np.float64]
    t_free: NDArray[np.float64]
    n_exit: NDArray[np.float64]
    t_occ: NDArray[np.float64]


def area_counts(
    n_entry: NDArray[np.float64],
    t_free: NDArray[np.float64],
    n_exit: NDArray[np.float64],
    t_occ: NDArray[np.float64],
    labels: NDArray[np.int32],
    n: int,
) -> AreaCounts:
    """The median over each area's cells (labels 1..n) of each per-cell statistic (shape (H, W) each)."""
    idx = np.arange(1, n + 1)
    ne, tf = n_entry.astype(np.float64), t_free.astype(np.float64)
    nx, to = n_exit.astype(np.float64), t_occ.astype(np.float64)

    def med(v: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(ndimage.median(v, labels, idx), np.float64).reshape(n)

    return AreaCounts(med(ne + nx), med(tf + to), med(ne), med(tf), med(nx), med(to))


def rate_posterior(
    n: NDArray[np.float64], t: NDArray[np.float64], *, level: float = LEVEL
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Posterior median of the rate (1/s) and its central ``level`` interval; NaN where ``t`` <= 0."""
    n = np.asarray(n, np.float64)
    t = np.asarray(t, np.float64)
    ok = t > 0
    shape = np.maximum(n, 0.0) + PRIOR_SHAPE
    scale = 1.0 / np.where(ok, t, 1.0)
    from scipy import stats as sps  # noqa: PLC0415 (scipy.stats only where intervals are computed)

    lo_q, hi_q = (1 - level) / 2, 1 - (1 - level) / 2
    out = []
    for q in (0.5, lo_q, hi_q):
        out.append(np.where(ok, sps.gamma.ppf(q, shape) * scale, np.nan))
    return out[0], out[1], out[2]


def time_until_change(rate: tuple[float, float, float]) -> tuple[float, tuple[float, float] | None]:
    """Median time until change (s) and its interval from the rate's (median, low, high)."""
    med, lo, hi = rate
    if not (math.isfinite(med) and med > 0):
        return math.nan, None
    upper = 1.0 / lo if lo > 0 else math.inf
    return 1.0 / med, (1.0 / hi, upper)
