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

Dispersion of the dwell times (docs/markov.md, "Dispersion: how regular the changes are").
A Gamma(n + ½, T) interval is that of a Poisson count, whose variance is its mean.  A
door is an alternating renewal process: over T its count of changes has variance about
n·φ, with φ = 2·Var(C)/E(C)² for the cycle C (two consecutive dwells, one in each state).
φ = 1 for exponential dwells of equal means, above 1 for unequal means, far below 1 for a
door that changes nearly periodically.  φ is estimated from the complete dwells between
consecutive changes that the area's cells saw (the event log, :func:`dwell_dispersion`): taken
as observed where the cycles are far more regular than exponential dwells could look by
chance, else shrunk toward 1 with the weight of :data:`DISPERSION_PRIOR` cycles, and clamped
to :data:`DISPERSION_RANGE`; the interval then is that of n/φ changes in T/φ seconds (about
the same point, variance n·φ/T²).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import special

from dynmap_cli.core.grid import GridGeometry, labelled_median
from dynmap_cli.core.markov import PRIOR_SHAPE

#: probability inside the reported intervals
LEVEL = 0.9
#: weight, in independent cycles (pairs of dwells), of the exponential dispersion φ = 1 toward which φ is shrunk
DISPERSION_PRIOR = 5.0
#: the range φ is clamped to: a count variance from 1/100 of a Poisson count's to 4 times it
DISPERSION_RANGE = (0.01, 4.0)
#: the one-sided z (1 %) beyond which cycles are taken as more regular than exponential dwells
REGULAR_Z = 2.33
#: the fewest degrees of freedom (cycles - 1; 7 changes) for that test: with fewer, log(observed) is far from normal
REGULAR_MIN_DOF = 2.0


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
        return np.asarray(labelled_median(v, labels, idx), np.float64).reshape(n)

    return AreaCounts(med(ne + nx), med(tf + to), med(ne), med(tf), med(nx), med(to))


def rate_posterior(
    n: NDArray[np.float64],
    t: NDArray[np.float64],
    *,
    level: float = LEVEL,
    phi: NDArray[np.float64] | float = 1.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Posterior median of the rate (1/s) and its central ``level`` interval; NaN where ``t`` <= 0.

    ``phi``: the dispersion of the count (:func:`dwell_dispersion`); the posterior is that of
    n/φ changes in t/φ seconds, Gamma(n/φ + ½, t/φ) (φ = 1: the Poisson count's).
    """
    n = np.asarray(n, np.float64)
    t = np.asarray(t, np.float64)
    phi = np.asarray(phi, np.float64)
    ok = t > 0
    shape = np.maximum(n, 0.0) / phi + PRIOR_SHAPE
    scale = phi / np.where(ok, t, 1.0)
    lo_q, hi_q = (1 - level) / 2, 1 - (1 - level) / 2
    out = []
    for q in (0.5, lo_q, hi_q):
        # scipy.stats.gamma.ppf(q, a) is gammaincinv(a, q) (a >= PRIOR_SHAPE > 0 here): scipy.special alone
        # spares the import of scipy.stats (about a second of CPU in every run that reports areas)
        out.append(np.where(ok, special.gammaincinv(shape, q) * scale, np.nan))
    return out[0], out[1], out[2]


def time_until_change(rate: tuple[float, float, float]) -> tuple[float, tuple[float, float] | None]:
    """Median time until change (s) and its interval from the rate's (median, low, high)."""
    med, lo, hi = rate
    if not (math.isfinite(med) and med > 0):
        return math.nan, None
    upper = 1.0 / lo if lo > 0 else math.inf
    return 1.0 / med, (1.0 / hi, upper)


@dataclass(frozen=True)
class Dispersion:
    """The dwell-time dispersion of each area (arrays of one value per area)."""

    #: φ, shrunk toward 1 and clamped (what the interval uses)
    phi: NDArray[np.float64]
    #: 2·Var(C)/E(C)² of the observed cycles alone (NaN where no cycle was seen)
    observed: NDArray[np.float64]
    #: the independent cycles behind it: (changes of the cells used - 1) / 2, the median over those cells
    cycles: NDArray[np.float64]


def dwell_dispersion(
    events: tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]] | None,
    geometry: GridGeometry,
    labels: NDArray[np.int32],
    n: int,
    *,
    unwatched: NDArray[np.bool_] | None = None,
    prior: float = DISPERSION_PRIOR,
    bounds: tuple[float, float] = DISPERSION_RANGE,
    regular_z: float = REGULAR_Z,
) -> Dispersion:
    """φ of each area (labels 1..n) from the change events (stamps ns, x and y in m) of its cells.

    Per cell, its changes in time order bound its complete dwells; a cycle is two consecutive
    dwells (one free, one occupied, whichever came first), so no state labels are needed.  Only
    the cells that saw the area's median number of changes are used (a cell at the leaf's edge
    that missed or added a change would merge or split dwells).  The cycles of those cells are
    pooled (they are the same cycles seen in several cells: the ratio is unbiased, its weight is
    that of one cell).  observed = 2·Var(C)/E(C)² · k/(k - 2) for k changes a cell (the ratio of
    a variance to a squared mean from the same few exponential dwells is low by about 2/k).
    With m = (k - 1) / 2 independent cycles and ν = m - 1 degrees of freedom:

    - *regular*: log(observed) < -``regular_z``·√(5/ν) (log of a variance estimate from ν
      Gamma cycles has a sampling variance of about (2 + excess kurtosis 3φ)/ν, 5/ν at φ = 1):
      exponential dwells would look this regular by chance in 1 % of areas; φ = observed
      (only with ν >= :data:`REGULAR_MIN_DOF`);
    - otherwise φ = (prior + ν·observed) / (prior + ν), the conjugate shrinkage toward 1;

    clamped to ``bounds``.  Without events, or with fewer than 3 changes a cell, φ = 1.

    ``unwatched`` (the grid's shape) marks the cells that went unobserved for longer than the
    largest small gap between two of their observations (an observation pair across a gap: a
    revisit, or the seam of two merged sessions).  Their changes do not bound complete dwells (the
    cell may have changed unseen in the gap, and the gap's time lies inside a "dwell"), so their
    cycles are not used; an area with no other cell keeps φ = 1.
    """
    z = regular_z
    phi = np.ones(n)
    observed = np.full(n, np.nan)
    cycles = np.zeros(n)
    if events is None or n == 0 or events[0].size == 0:
        return Dispersion(phi, observed, cycles)
    t_ns, x, y = events
    res = geometry.resolution
    ix = np.floor((x.astype(np.float64) - geometry.x0) / res).astype(np.int64)
    iy = np.floor((y.astype(np.float64) - geometry.y0) / res).astype(np.int64)
    inside = (ix >= 0) & (ix < geometry.width) & (iy >= 0) & (iy < geometry.height)
    cell = (iy * geometry.width + ix)[inside]
    lab = labels.reshape(-1)[cell]
    keep = lab > 0
    if unwatched is not None:
        keep &= ~unwatched.reshape(-1)[cell]
    cell, lab, t = cell[keep], lab[keep], t_ns[inside][keep]
    if cell.size == 0:
        return Dispersion(phi, observed, cycles)
    order = np.lexsort((t, cell))
    cell, lab, t = cell[order], lab[order], t[order].astype(np.float64) / 1e9
    # each cell's number of changes, and the area's median of it over the cells that saw any
    starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
    per_cell = np.diff(np.r_[starts, cell.size])
    cell_lab = lab[starts]
    by_area = np.argsort(cell_lab, kind="stable")
    bounds_of = np.searchsorted(cell_lab[by_area], np.arange(1, n + 2))
    for k in range(n):
        mine = by_area[bounds_of[k] : bounds_of[k + 1]]  # the cells of area k + 1 that saw a change
        if mine.size == 0:
            continue
        med = round(float(np.median(per_cell[mine])))
        chosen = mine[per_cell[mine] == med]
        if chosen.size == 0 or med < 3:
            continue
        dwells = [np.diff(t[starts[c] : starts[c] + med]) for c in chosen]
        allc = np.concatenate([d[:-1] + d[1:] for d in dwells])
        mean = float(np.mean(allc))
        if not mean > 0 or allc.size < 2:
            continue
        # the ratio of the cycles' variance to their squared mean, from the same few cycles, is low by about
        # 2 / changes for exponential dwells (a simulation of the chain): corrected by changes / (changes - 2)
        obs = 2.0 * float(np.var(allc, ddof=1)) / mean**2 * med / (med - 2.0)
        m = (med - 1) / 2.0
        nu = max(m - 1.0, 0.0)
        observed[k], cycles[k] = obs, m
        # log φ_obs has a sampling variance of about (2 + excess kurtosis) / ν; Gamma cycles: excess kurtosis 3·φ
        if nu >= REGULAR_MIN_DOF and obs > 0 and math.log(obs) < -z * math.sqrt(5.0 / nu):
            shrunk = obs  # far more regular than exponential dwells could look by chance: the observed φ
        else:
            shrunk = (prior + nu * obs) / (prior + nu)
        phi[k] = min(max(shrunk, bounds[0]), bounds[1])
    return Dispersion(phi, observed, cycles)
