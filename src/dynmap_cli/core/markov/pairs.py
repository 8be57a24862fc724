"""Observation pairs across gaps: what a cell did while nobody watched (docs/markov.md, "Revisits").

For a two-state chain with entry rate λe and exit rate λx, seen in state δ
(1 occupied, 0 free) and again Δ seconds later,

    P(occupied at t + Δ | δ at t) = π + (δ − π) e^(−κΔ),   π = λe / κ,  κ = λe + λx.

Each cell keeps, per gap bin b (lower edges :data:`~dynmap_cli.core.state.GAP_EDGES_S`),
the counts of pairs from state d to state s (``pair_{b}_{d}{s}``, uint16,
saturating) and the sum of their gaps (``pair_{b}_gap_ds``, uint32, 0.1 s):
additive statistics, so sessions merge by adding them, plus the one pair that
joins two sessions (the earlier one's tail, the later one's head).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.special import chdtri  # the chi-square table without importing scipy.stats (startup)

from dynmap_cli.core.state import GAP_EDGES_S, PAIR_COUNTS, PAIR_GAPS

NB = len(GAP_EDGES_S)
_U16 = np.iinfo(np.uint16).max
_U32 = np.iinfo(np.uint32).max
_EDGES_NS = np.asarray([round(e * 1e9) for e in GAP_EDGES_S], np.int64)


def gap_bin(gap_ns: NDArray[np.int64]) -> NDArray[np.int64]:
    """The gap bin of each gap (ns): the last lower edge at or below it."""
    return np.asarray(np.searchsorted(_EDGES_NS, gap_ns, side="right") - 1, dtype=np.int64).clip(0, NB - 1)


def add_pairs(
    layers: dict[str, NDArray[Any]],
    cell: NDArray[np.int64],
    before: NDArray[np.int64],
    after: NDArray[np.int64],
    gap_ns: NDArray[np.int64],
) -> None:
    """Count observation pairs (flat cell index, state before, state after, gap ns) into ``layers`` in place."""
    if cell.size == 0:
        return
    b = gap_bin(gap_ns)
    ds = (gap_ns + 50_000_000) // 100_000_000
    key = (b * 2 + before) * 2 + after

    for k in np.unique(key):
        sel = key == k
        name = PAIR_COUNTS[int(k)]
        flat = layers[name].reshape(-1)
        u, n = np.unique(cell[sel], return_counts=True)
        flat[u] = np.minimum(flat[u].astype(np.int64) + n, _U16).astype(np.uint16)
    for k in np.unique(b):
        sel = b == k
        flat = layers[PAIR_GAPS[int(k)]].reshape(-1)
        u, inv = np.unique(cell[sel], return_inverse=True)
        tot = np.bincount(inv, weights=ds[sel].astype(np.float64)).astype(np.int64)
        flat[u] = np.minimum(flat[u].astype(np.int64) + tot, _U32).astype(np.uint32)


def merge_pairs(
    placed: Sequence[dict[str, NDArray[Any]]], out: dict[str, NDArray[Any]]
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """The pair statistics of merged sessions, into ``out`` (layers of the union grid).

    Counts add (saturating); per cell, the sessions that saw it are ordered by
    their head (first confirmed state), and each one's tail joins the next one's
    head as one more pair when the head comes after the tail (sessions that
    overlap in time at a cell add no pair between them).  The merged head is the
    earliest head, the merged tail the latest tail.  Sums and this chaining do
    not depend on the order or grouping of the merges for sessions that follow
    each other in time.  The time of each cell's latest change (``m_moved_from_ns``,
    ``m_moved_to_ns``) is that of the session or joining pair that saw it latest.

    Returns the pairs that join sessions: flat cell, state before, state after, gap (ns), when the pair ends (ns).
    """
    joins: list[tuple[NDArray[np.int64], ...]] = []
    for name in PAIR_COUNTS:
        tot = sum(p[name].astype(np.int64) for p in placed)
        out[name] = np.minimum(tot, _U16).astype(np.uint16)
    for name in PAIR_GAPS:
        tot = sum(p[name].astype(np.int64) for p in placed)
        out[name] = np.minimum(tot, _U32).astype(np.uint32)
    shape = out[PAIR_COUNTS[0]].shape
    hs = np.stack([p["m_head_state"] for p in placed]).reshape(len(placed), -1)
    ht = np.stack([p["m_head_ns"] for p in placed]).reshape(len(placed), -1)
    ts = np.stack([p["m_tail_state"] for p in placed]).reshape(len(placed), -1)
    tt = np.stack([p["m_tail_ns"] for p in placed]).reshape(len(placed), -1)
    seen = hs >= 0
    order = np.lexsort((np.where(seen, tt, np.iinfo(np.int64).max), np.where(seen, ht, np.iinfo(np.int64).max)), axis=0)
    cols = np.arange(hs.shape[1])
    # the latest change of each cell: of the sessions, then of the pairs that join them (latest "to" wins)
    mv_to = np.stack([p["m_moved_to_ns"] for p in placed]).reshape(len(placed), -1)
    mv_from = np.stack([p["m_moved_from_ns"] for p in placed]).reshape(len(placed), -1)
    pick = np.lexsort((mv_from, mv_to), axis=0)[-1]
    best_to, best_from = mv_to[pick, cols].copy(), mv_from[pick, cols].copy()
    for k in range(len(placed) - 1):
        a, b = order[k], order[k + 1]
        ok = seen[a, cols] & seen[b, cols] & (ht[b, cols] > tt[a, cols])
        c = np.flatnonzero(ok)
        a, b = a[c], b[c]
        add_pairs(out, c, ts[a, c].astype(np.int64), hs[b, c].astype(np.int64), ht[b, c] - tt[a, c])
        joins.append((c, ts[a, c].astype(np.int64), hs[b, c].astype(np.int64), ht[b, c] - tt[a, c], ht[b, c]))
        moved = ts[a, c] != hs[b, c]
        c, a, b = c[moved], a[moved], b[moved]
        later = (ht[b, c] > best_to[c]) | ((ht[b, c] == best_to[c]) & (tt[a, c] > best_from[c]))
        best_to[c[later]], best_from[c[later]] = ht[b[later], c[later]], tt[a[later], c[later]]
    out["m_moved_to_ns"] = best_to.reshape(shape)
    out["m_moved_from_ns"] = best_from.reshape(shape)
    first = order[0]
    out["m_head_state"] = hs[first, cols].reshape(shape)
    out["m_head_ns"] = ht[first, cols].reshape(shape)
    last = np.argmax(np.where(ts >= 0, tt, -2), axis=0)
    out["m_tail_state"] = ts[last, cols].reshape(shape)
    out["m_tail_ns"] = tt[last, cols].reshape(shape)
    if not joins:
        empty = np.zeros(0, np.int64)
        return empty, empty, empty, empty, empty
    c_, d_, s_, g_, e_ = (np.concatenate([j[i] for j in joins]).astype(np.int64) for i in range(5))
    return c_, d_, s_, g_, e_


def pair_stats(layers: dict[str, NDArray[Any]]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pair counts, shape (..., NB, 4) as (00, 01, 10, 11), and the mean gap of each bin (s), shape (..., NB)."""
    counts = np.stack([layers[name].astype(np.float64) for name in PAIR_COUNTS], axis=-1)
    counts = counts.reshape((*counts.shape[:-1], NB, 4))
    gaps = np.stack([layers[name].astype(np.float64) * 0.1 for name in PAIR_GAPS], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean_gap = np.where(counts.sum(-1) > 0, gaps / counts.sum(-1), 0.0)
    return counts, mean_gap


def total_pairs(layers: dict[str, NDArray[Any]]) -> NDArray[np.float64]:
    """Each cell's observation pairs across gaps, of every gap bin and state pair."""
    total = np.zeros(layers[PAIR_COUNTS[0]].shape, np.float64)
    for name in PAIR_COUNTS:
        total += layers[name]
    return total


#: cells summed at a time by :func:`changed_pairs` (its float64 work arrays stay this small)
CHUNK_CELLS = 1 << 20


def changed_pairs(layers: dict[str, NDArray[Any]]) -> NDArray[np.float64]:
    """Per cell, the pairs whose states differ (a change seen across a gap)."""
    total: NDArray[np.float64] = np.zeros(layers[PAIR_COUNTS[0]].shape, np.float64)
    flat = total.reshape(-1)
    parts = [(layers[f"pair_{b}_01"].reshape(-1), layers[f"pair_{b}_10"].reshape(-1)) for b in range(NB)]
    for a in range(0, flat.size, CHUNK_CELLS):
        part = flat[a : a + CHUNK_CELLS]
        for p01, p10 in parts:
            part += p01[a : a + CHUNK_CELLS] + p10[a : a + CHUNK_CELLS].astype(np.float64)
    return total


#: the rate grid of the posterior (1/s), log-spaced
GRID = np.geomspace(1e-6, 10.0, 72)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _loglik(
    le: float, lx: float, ne: float, nx: float, tf: float, to: float, cnt: NDArray[np.float64], gap: NDArray[np.float64]
) -> float:
    """Log-likelihood of the small-gap statistics and the pairs of one cell (constant terms dropped)."""
    ll = ne * math.log(le) - le * tf + nx * math.log(lx) - lx * to
    k = le + lx
    pi = le / k
    for b in range(cnt.shape[0]):
        if cnt[b, 0] + cnt[b, 1] + cnt[b, 2] + cnt[b, 3] == 0.0:
            continue
        e = -math.expm1(-k * gap[b])  # 1 - e^(-κΔ)
        p01 = pi * e
        p10 = (1.0 - pi) * e
        ll += cnt[b, 0] * math.log(max(1.0 - p01, 1e-300)) + cnt[b, 1] * math.log(max(p01, 1e-300))
        ll += cnt[b, 2] * math.log(max(p10, 1e-300)) + cnt[b, 3] * math.log(max(1.0 - p10, 1e-300))
    return ll


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cdf_quantile(w: NDArray[np.float64], logg: NDArray[np.float64], q: float) -> float:
    """The q-quantile of a density given by weights ``w`` on the log grid, linear within a grid step."""
    total = w.sum()
    acc = 0.0
    for i in range(w.shape[0]):
        nxt = acc + w[i]
        if nxt >= q * total:
            f = (q * total - acc) / w[i] if w[i] > 0 else 0.0
            lo = logg[i] - 0.5 * (logg[1] - logg[0])
            return math.exp(lo + f * (logg[1] - logg[0]))
        acc = nxt
    return math.exp(logg[-1])


#: points per rate of the fine posterior grid (at least, at most), and the log-posterior span (below its
#: top) it covers
FINE = (31, 61)
POST_SPAN = 20.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _fine_axis(lo: float, hi: float, coarse: float) -> NDArray[np.float64]:
    """The fine grid of one rate over [lo, hi] (log): a third of a coarse step, FINE points at least and most."""
    n = min(max(math.ceil((hi - lo) / (coarse / 3.0)) + 1, FINE[0]), FINE[1])
    return np.linspace(lo, hi, n)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _weighted_quantile(v: NDArray[np.float64], w: NDArray[np.float64], q: float) -> float:
    """The q-quantile of values ``v`` (sorted) with weights ``w``: each weight centred on its value, linear between."""
    total = w.sum()
    acc = 0.0
    prev_c, prev_v = 0.0, v[0]
    for k in range(v.shape[0]):
        mid = (acc + 0.5 * w[k]) / total
        if mid >= q:
            if k == 0 or mid <= prev_c:
                return float(v[k])
            return float(prev_v + (q - prev_c) / (mid - prev_c) * (v[k] - prev_v))
        prev_c, prev_v = mid, v[k]
        acc += w[k]
    return float(v[-1])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cell_rates(
    ne: float,
    nx: float,
    tf: float,
    to: float,
    cnt: NDArray[np.float64],
    gap: NDArray[np.float64],
    grid: NDArray[np.float64],
    qlo: float,
    qhi: float,
    prior_shape: float,
    ll: NDArray[np.float64],
    row: NDArray[np.float64],
) -> float:
    """The estimates of one cell (or area) into ``row`` (as :func:`pair_rates`); returns the maximum log-likelihood."""
    g = grid.shape[0]
    logg = np.log(grid)
    best = -np.inf
    bi = 0
    bj = 0
    for i in range(g):
        for j in range(g):
            v = _loglik(grid[i], grid[j], ne, nx, tf, to, cnt, gap)
            ll[i, j] = v
            if v > best:
                best, bi, bj = v, i, j
    # the mode, refined around the best grid point (steps of a fifth of the last each round)
    x = logg[bi]
    y = logg[bj]
    step = logg[1] - logg[0]
    for _r in range(4):
        step /= 5.0
        bx, by, bv = x, y, best
        for di in range(-5, 6):
            for dj in range(-5, 6):
                v = _loglik(math.exp(x + di * step), math.exp(y + dj * step), ne, nx, tf, to, cnt, gap)
                if v > bv:
                    bx, by, bv = x + di * step, y + dj * step, v
        x, y, best = bx, by, bv
    row[0] = math.exp(x)
    row[1] = math.exp(y)
    # the posterior: prior λ^(shape - 1) per rate, λ the Jacobian of the log grid.  The coarse
    # grid (a factor 1.25 a step) only locates it: a rate seen to change 50 times has a posterior
    # about one step wide, whose quantiles a step apart would be off by up to half a step.  The
    # posterior is therefore evaluated again on a fine grid (a third of a coarse step, FINE points
    # per rate at least and most) over the coarse points within
    # POST_SPAN log units of its top, one coarse step beyond on each side.
    top = -np.inf
    for i in range(g):
        for j in range(g):
            ll[i, j] += prior_shape * (logg[i] + logg[j])
            top = max(top, ll[i, j])
    i0, i1, j0, j1 = g - 1, 0, g - 1, 0
    for i in range(g):
        for j in range(g):
            if ll[i, j] >= top - POST_SPAN:
                i0, i1, j0, j1 = min(i0, i), max(i1, i), min(j0, j), max(j1, j)
    coarse = logg[1] - logg[0]
    ue = _fine_axis(max(logg[i0] - coarse, logg[0]), min(logg[i1] + coarse, logg[-1]), coarse)
    ux = _fine_axis(max(logg[j0] - coarse, logg[0]), min(logg[j1] + coarse, logg[-1]), coarse)
    fe, fx = ue.shape[0], ux.shape[0]
    lf = np.empty((fe, fx), np.float64)
    topf = -np.inf
    for i in range(fe):
        for j in range(fx):
            v = _loglik(math.exp(ue[i]), math.exp(ux[j]), ne, nx, tf, to, cnt, gap)
            lf[i, j] = v + prior_shape * (ue[i] + ux[j])
            topf = max(topf, lf[i, j])
    we = np.zeros(fe)
    wx = np.zeros(fx)
    wf = np.empty(fe * fx, np.float64)
    tf_ = np.empty(fe * fx, np.float64)
    for i in range(fe):
        for j in range(fx):
            w = math.exp(lf[i, j] - topf)
            we[i] += w
            wx[j] += w
            le_, lx_ = math.exp(ue[i]), math.exp(ux[j])
            wf[i * fx + j] = w
            tf_[i * fx + j] = (le_ + lx_) / (2.0 * le_ * lx_)  # the mean time until change
    row[2] = _cdf_quantile(we, ue, qlo)
    row[3] = _cdf_quantile(we, ue, qhi)
    row[4] = _cdf_quantile(wx, ux, qlo)
    row[5] = _cdf_quantile(wx, ux, qhi)
    row[6] = _cdf_quantile(we, ue, 0.5)
    row[7] = _cdf_quantile(wx, ux, 0.5)
    # E[1/λx] on the posterior (the expected wait for a blocked cell to clear)
    gx = np.exp(ux)
    row[8] = (wx / gx).sum() / wx.sum()
    row[9] = 1.0 / ((wx * gx).sum() / wx.sum())  # 1 / E[λx], for comparison
    # the posterior of the mean time until change itself: its median and central interval
    order = np.argsort(tf_)
    row[10] = _weighted_quantile(tf_[order], wf[order], 0.5)
    row[11] = _weighted_quantile(tf_[order], wf[order], qlo)
    row[12] = _weighted_quantile(tf_[order], wf[order], qhi)
    return best


#: the significance at which the pairs of a cell contradict the chain (see :func:`pair_misfit`)
MISFIT_P = 1e-3
#: the likelihood-ratio statistic beyond which they do, per number of (gap bin, state before) groups
#: with pairs (the chi-square quantile of ``1 - MISFIT_P``; index 0 unused)
MISFIT_LR = np.asarray([np.inf] + [float(chdtri(k, MISFIT_P)) for k in range(1, 2 * NB + 1)], np.float64)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _xlogx_n(k: float, n: float) -> float:
    """k·log(k / n), 0 when k is 0."""
    return k * math.log(k / n) if k > 0.0 else 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _saturated(ne: float, nx: float, tf: float, to: float, cnt: NDArray[np.float64]) -> tuple[float, int]:
    """The log-likelihood (terms of :func:`_loglik`) of the model that fits every group on its own.

    The watched changes at their own rates n / T, and each (gap bin, state before) group of pairs
    at its own share of changed pairs.  Returns it with the number of groups that have pairs.
    """
    s = 0.0
    if tf > 0.0:
        s += (_xlogx_n(ne, tf) - ne) if ne > 0.0 else 0.0
    if to > 0.0:
        s += (_xlogx_n(nx, to) - nx) if nx > 0.0 else 0.0
    groups = 0
    for b in range(cnt.shape[0]):
        for d in range(2):
            k0 = cnt[b, 2 * d]
            k1 = cnt[b, 2 * d + 1]
            if k0 + k1 > 0.0:
                groups += 1
                s += _xlogx_n(k0, k0 + k1) + _xlogx_n(k1, k0 + k1)
    return s, groups


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _pair_rates(
    ne: NDArray[np.float64],
    nx: NDArray[np.float64],
    tf: NDArray[np.float64],
    to: NDArray[np.float64],
    cnt: NDArray[np.float64],
    gap: NDArray[np.float64],
    grid: NDArray[np.float64],
    qlo: float,
    qhi: float,
    prior_shape: float,
    misfit_lr: NDArray[np.float64],
) -> NDArray[np.float64]:
    n = ne.shape[0]
    g = grid.shape[0]
    out = np.empty((n, 14), np.float64)
    ll = np.empty((g, g), np.float64)
    none = np.zeros((cnt.shape[1], 4), np.float64)
    for c in range(n):
        best = _cell_rates(ne[c], nx[c], tf[c], to[c], cnt[c], gap[c], grid, qlo, qhi, prior_shape, ll, out[c])
        sat, groups = _saturated(ne[c], nx[c], tf[c], to[c], cnt[c])
        out[c, 13] = 1.0
        # the pairs contradict the chain that the watched changes and they imply together (a door that
        # changes on a schedule changes in more gaps than any memoryless chain can): with changes watched
        # both ways, the rates are the watched ones, which need no model of the time nobody watched
        if ne[c] >= 1.0 and nx[c] >= 1.0 and 2.0 * (sat - best) > misfit_lr[groups]:
            _cell_rates(ne[c], nx[c], tf[c], to[c], none, gap[c], grid, qlo, qhi, prior_shape, ll, out[c])
            out[c, 13] = 0.0
    return out


def pair_misfit(
    ne: float, nx: float, t_free: float, t_occ: float, counts: NDArray[np.float64], mean_gap: NDArray[np.float64]
) -> tuple[float, int]:
    """The likelihood-ratio statistic of one cell's chain against the saturated model, and its degrees of freedom.

    ``counts`` (NB, 4) and ``mean_gap`` (NB,) as one row of :func:`pair_stats`.  The chain's
    log-likelihood is at its maximum (:func:`pair_rates`, the pairs included); the saturated model
    fits the watched rates and every (gap bin, state before) group of pairs on its own.
    """
    c = np.ascontiguousarray(counts, np.float64).reshape(1, NB, 4)
    gp = np.ascontiguousarray(mean_gap, np.float64).reshape(1, NB)
    ll = np.empty((GRID.shape[0], GRID.shape[0]), np.float64)
    row = np.empty(14, np.float64)
    best = _cell_rates(ne, nx, t_free, t_occ, c[0], gp[0], GRID, 0.05, 0.95, 0.5, ll, row)
    sat, groups = _saturated(ne, nx, t_free, t_occ, c[0])
    return 2.0 * (sat - best), groups


def pair_rates(
    ne: NDArray[np.float64],
    nx: NDArray[np.float64],
    t_free: NDArray[np.float64],
    t_occ: NDArray[np.float64],
    counts: NDArray[np.float64],
    mean_gap: NDArray[np.float64],
    *,
    level: float = 0.9,
    prior_shape: float = 0.5,
) -> NDArray[np.float64]:
    """λe, λx (1/s, maximum likelihood) and their posterior intervals from the small-gap statistics and the pairs.

    Inputs of N cells (or of N areas, each the sum of its cells' statistics):
    ``ne``, ``nx``, ``t_free``, ``t_occ`` shape (N,), ``counts`` (N, NB, 4),
    ``mean_gap`` (N, NB) from :func:`pair_stats`.  Returns shape (N, 14): λe, λx,
    λe_lo, λe_hi, λx_lo, λx_hi, then the posterior medians of λe and λx, the
    posterior mean of 1/λx (s), 1 / (posterior mean of λx) (s), the posterior median,
    low and high quantile of the mean time until change (λe + λx) / (2 λe λx) (s), and
    1 where the pairs are in the estimate, 0 where they contradict the chain and the
    rates are the watched changes' alone (:func:`pair_misfit`, docs/markov.md).  The
    maximum is found on :data:`GRID` and refined; the posterior, with the Gamma(``prior_shape``, 0)
    prior of each rate, is located on :data:`GRID` and evaluated on a finer grid over its
    support (:data:`FINE` points per rate).
    """
    lo, hi = (1 - level) / 2, 1 - (1 - level) / 2
    f = np.ascontiguousarray
    return np.asarray(
        _pair_rates(
            f(ne, np.float64),
            f(nx, np.float64),
            f(t_free, np.float64),
            f(t_occ, np.float64),
            f(counts, np.float64),
            f(mean_gap, np.float64),
            GRID,
            lo,
            hi,
            prior_shape,
            MISFIT_LR,
        )
    )
