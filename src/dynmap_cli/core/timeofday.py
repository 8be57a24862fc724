"""Time-of-day profiles: the Markov statistics per slot of local time, pooled, and a periodic model.

Thesis §4.3.2 ("Considering the daytime or date"): separate occupancy and
change rates for the times of the day and for weekdays and weekends
(docs/markov.md, "Time of day").

A *profile* cuts the week (local time) into slots:

========================  =====  ==========================================================
profile                   slots  names
========================  =====  ==========================================================
``none``                  0      (the default: no per-slot statistics)
``day-parts``             4      ``night`` 00-06, ``morning`` 06-12, ``afternoon`` 12-18,
                                 ``evening`` 18-24
``hours``                 24     ``00`` ... ``23`` (the hour of the day)
``weekday-hours``         48     ``weekday 00`` ... ``weekday 23`` (Monday to Friday),
                                 ``weekend 00`` ... ``weekend 23``
========================  =====  ==========================================================

Per slot and cell the additive statistics (:data:`SLOT_STATS`, 40 bytes a slot):
ms observed occupied and free, the small-gap entries and exits, the
observation pairs across gaps from state d to state s with the sum of their gaps,
and the occupancy statistics once more for the even local dates only (the fold by
day that chooses the periodic model's harmonics).
They add like the whole-day statistics, so merging and resuming stay exact.

Nothing here reads a clock or a time zone: the slot of an instant comes from a
:class:`SlotClock` the caller builds (``dynmap_cli.localtime``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

#: the profiles: name -> slot of (weekday 0 = Monday, hour 0..23)
_SLOT_OF: dict[str, Callable[[int, int], int]] = {
    "day-parts": lambda wd, h: h // 6,
    "hours": lambda wd, h: h,
    "weekday-hours": lambda wd, h: (0 if wd < 5 else 24) + h,
}
PROFILES = ("none", *_SLOT_OF)
_DAY_PARTS = ("night", "morning", "afternoon", "evening")

#: per slot: statistic -> dtype (the layer ``tod_{slot:03d}_{stat}``)
SLOT_STATS: dict[str, type[np.generic]] = {
    "occ_ms": np.uint32,  # ms observed occupied (small gaps, as t_occ)
    "free_ms": np.uint32,  # ms observed free
    "entry": np.uint16,  # small-gap changes free -> occupied
    "exit": np.uint16,  # small-gap changes occupied -> free
    "p00": np.uint16,  # pairs across gaps (at the gap's midpoint): free then free
    "p01": np.uint16,
    "p10": np.uint16,
    "p11": np.uint16,
    "gap_ds": np.uint32,  # sum of those pairs' gaps, 0.1 s
    # the same occupancy statistics of the even local dates only (day number even): the held-out fold by day
    "e_occ_ms": np.uint32,
    "e_free_ms": np.uint32,
    "e_p00": np.uint16,
    "e_p01": np.uint16,
    "e_p10": np.uint16,
    "e_p11": np.uint16,
}
#: the statistics of the even-date fold and the whole statistic each is part of
FOLD_STATS = {f"e_{k}": k for k in ("occ_ms", "free_ms", "p00", "p01", "p10", "p11")}
BYTES_PER_SLOT = sum(np.dtype(t).itemsize for t in SLOT_STATS.values())
#: prefix of the per-slot layers in a map's state
PREFIX = "tod_"
#: pseudo-count of the pooling prior: a slot counts as this many looks at the whole-day occupancy
PRIOR_LOOKS = 4.0
#: Gamma prior of a slot's total rate κ: this many pseudo-changes at the whole-day κ
PRIOR_CHANGES = 2.0
#: harmonics tried by the periodic model (at most; fewer when the profile has few slots)
MAX_HARMONICS = 6
#: runs of slots tried by the step model (at most)
MAX_STEPS = 6
#: the periodic model's occupancy is kept within these bounds (a probability, never certain)
P_MIN, P_MAX = 0.02, 0.98
#: the grid of κ (1/s) for a slot's rate posterior
KAPPA_GRID = np.geomspace(1e-7, 10.0, 90)
HOUR_S = 3600.0
WEEK_H = 168


def n_slots(profile: str) -> int:
    """Slots of ``profile`` (0 for ``none``).

    Raises:
        ValueError: an unknown profile.
    """
    if profile == "none":
        return 0
    if profile not in _SLOT_OF:
        raise ValueError(f"unknown time profile {profile!r} (one of {', '.join(PROFILES)})")
    return max(_SLOT_OF[profile](wd, h) for wd in range(7) for h in range(24)) + 1


def slot_names(profile: str) -> list[str]:
    """The slots' names, in slot order."""
    if profile == "day-parts":
        return list(_DAY_PARTS)
    if profile == "hours":
        return [f"{h:02d}" for h in range(24)]
    if profile == "weekday-hours":
        return [f"{d} {h:02d}" for d in ("weekday", "weekend") for h in range(24)]
    return []


def week_slots(profile: str) -> NDArray[np.int64]:
    """The slot of each hour of the week (168 entries, Monday 00-01 first)."""
    f = _SLOT_OF[profile]
    return np.asarray([f(wd, h) for wd in range(7) for h in range(24)], np.int64)


def slot_of(profile: str, weekday: int, hour: int) -> int:
    """The slot of a local weekday (0 = Monday) and hour."""
    return _SLOT_OF[profile](weekday, hour)


def layer_name(slot: int, stat: str) -> str:
    """The name of one per-slot layer."""
    return f"{PREFIX}{slot:03d}_{stat}"


def slot_layer_specs(profile: str) -> dict[str, tuple[type[np.generic], float]]:
    """Every per-slot layer of ``profile``: dtype and fill (0)."""
    return {layer_name(s, k): (t, 0) for s in range(n_slots(profile)) for k, t in SLOT_STATS.items()}


def is_slot_layer(name: str) -> bool:
    """Whether ``name`` is a per-slot layer."""
    return name.startswith(PREFIX)


class SlotClock(Protocol):
    """The slot of instants (ns since the epoch) under a profile and a time zone."""

    profile: str
    timezone: str

    @property
    def n_slots(self) -> int:
        """Slots of the profile."""

    def slots(self, ns: NDArray[np.int64]) -> NDArray[np.int64]:
        """The slot of each instant."""

    def even_days(self, ns: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Whether each instant's local date has an even day number (days since 1970-01-01)."""

    def hour_of_week(self, ns: int) -> float:
        """Local hours since Monday 00:00 of the instant's week (0 <= h < 168)."""


def ensure_layers(layers: dict[str, NDArray[Any]], profile: str, shape: tuple[int, int]) -> None:
    """Add the per-slot layers of ``profile`` (zero) where ``layers`` lacks them."""
    for name, (dtype, fill) in slot_layer_specs(profile).items():
        if name not in layers:
            layers[name] = np.full(shape, fill, dtype=dtype)


def _add_saturating(flat: NDArray[Any], cells: NDArray[np.int64], values: NDArray[np.int64]) -> None:
    """``flat[cells] += values`` within the dtype's range (``cells`` may repeat)."""
    if cells.size == 0:
        return
    u, inv = np.unique(cells, return_inverse=True)
    tot = np.bincount(inv, weights=values.astype(np.float64)).astype(np.int64)
    top = np.iinfo(flat.dtype).max
    flat[u] = np.minimum(flat[u].astype(np.int64) + tot, top).astype(flat.dtype)


def add_time(
    layers: dict[str, NDArray[Any]],
    slot: int,
    occ: NDArray[np.int64],
    free: NDArray[np.int64],
    ms: NDArray[np.int64],
    *,
    even: bool,
) -> None:
    """Observed ms of cells (flat indices) in slot ``slot``: ``occ`` cells were occupied, ``free`` free."""
    for prefix in ("", "e_") if even else ("",):
        _add_saturating(layers[layer_name(slot, f"{prefix}occ_ms")].reshape(-1), occ, ms[: occ.size])
        _add_saturating(layers[layer_name(slot, f"{prefix}free_ms")].reshape(-1), free, ms[occ.size :])


def add_changes(layers: dict[str, NDArray[Any]], slot: int, cells: NDArray[np.int64], entry: NDArray[np.bool_]) -> None:
    """Small-gap changes of ``cells`` in ``slot`` (``entry``: free -> occupied, else occupied -> free)."""
    one = np.ones(cells.size, np.int64)
    _add_saturating(layers[layer_name(slot, "entry")].reshape(-1), cells[entry], one[entry])
    _add_saturating(layers[layer_name(slot, "exit")].reshape(-1), cells[~entry], one[~entry])


def add_slot_pairs(
    layers: dict[str, NDArray[Any]],
    clock: SlotClock,
    cell: NDArray[np.int64],
    before: NDArray[np.int64],
    after: NDArray[np.int64],
    gap_ns: NDArray[np.int64],
    end_ns: NDArray[np.int64],
) -> None:
    """Observation pairs across gaps into the slot of each gap's midpoint (the pair ends at ``end_ns``)."""
    if cell.size == 0:
        return
    mid = end_ns - gap_ns // 2
    slots = clock.slots(mid)
    even = clock.even_days(mid)
    ds = (gap_ns + 50_000_000) // 100_000_000
    for s in np.unique(slots):
        sel = slots == s
        for d in (0, 1):
            for a in (0, 1):
                k = sel & (before == d) & (after == a)
                ke = k & even  # the even-date fold
                for name, chosen in ((f"p{d}{a}", k), (f"e_p{d}{a}", ke)):
                    flat = layers[layer_name(int(s), name)].reshape(-1)
                    _add_saturating(flat, cell[chosen], np.ones(int(chosen.sum()), np.int64))
        _add_saturating(layers[layer_name(int(s), "gap_ds")].reshape(-1), cell[sel], ds[sel])


def slot_stats(
    layers: dict[str, NDArray[Any]], profile: str, cells: NDArray[np.int64]
) -> dict[str, NDArray[np.float64]]:
    """The per-slot statistics of ``cells`` (flat indices), each of shape (len(cells), slots), as floats."""
    s = n_slots(profile)
    return {
        k: np.stack([layers[layer_name(i, k)].reshape(-1)[cells].astype(np.float64) for i in range(s)], axis=-1)
        for k in SLOT_STATS
    }


def median_cell(stats: dict[str, NDArray[np.float64]]) -> dict[str, NDArray[np.float64]]:
    """An area's per-slot statistics: per slot, the median over its cells of each one (docs/markov.md)."""
    return {k: np.median(v, axis=0)[None, :] for k, v in stats.items()}


# --------------------------------------------------------------------------- pooling


@dataclass(frozen=True)
class SlotEstimates:
    """Per slot, arrays of shape (n, slots): looks, occupied looks, occupancy with its 90% interval, κ, rates."""

    looks: NDArray[np.float64]
    occupied: NDArray[np.float64]
    occupancy: NDArray[np.float64]
    occupancy_lo: NDArray[np.float64]
    occupancy_hi: NDArray[np.float64]
    kappa: NDArray[np.float64]
    lambda_e: NDArray[np.float64]
    lambda_x: NDArray[np.float64]
    observed_s: NDArray[np.float64]
    changes: NDArray[np.float64]


def looks(
    st: dict[str, NDArray[np.float64]], kappa_day: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Effective independent looks at the state per slot, and how many of them saw it occupied.

    A pair across a gap is one look, but looks on successive visits are correlated:
    two looks Δ apart of a two-state chain of total rate κ = λe + λx are correlated by
    ρ = exp(−κΔ), and n such looks in a row carry the information of
    n·(1 − ρ)/(1 + ρ) independent ones (the effective size of an AR(1) series; Δ is the
    slot's mean gap, κ the slot's rate where given, else the whole day's).  Watching for T seconds gives κT more (its
    correlation time is 1/κ), at least one where the slot was watched at all.  The
    occupied share of the looks is the slot's observed occupied time share (pairs:
    the share of those whose end saw it occupied).
    """
    t = (st["occ_ms"] + st["free_ms"]) / 1000.0
    pairs = st["p00"] + st["p01"] + st["p10"] + st["p11"]
    gap = np.where(pairs > 0, st["gap_ds"] * 0.1 / np.maximum(pairs, 1), 0.0)
    kap = kappa_day[:, None] if kappa_day.ndim == 1 else kappa_day  # whole-day (n,) or per slot (n, slots)
    rho = np.exp(-kap * gap)
    factor = (1.0 - rho) / (1.0 + rho)
    watched = np.where(t > 0, np.maximum(kap * t, 1.0), 0.0)
    n = pairs * factor + watched
    with np.errstate(invalid="ignore", divide="ignore"):
        share_t = np.where(t > 0, st["occ_ms"] / 1000.0 / np.where(t > 0, t, 1.0), 0.0)
    occ_pairs = st["p01"] + st["p11"]  # the state each pair saw at its end
    k = occ_pairs * factor + watched * share_t
    return n, k


def pooled(
    st: dict[str, NDArray[np.float64]], occupancy_day: NDArray[np.float64], kappa_day: NDArray[np.float64]
) -> SlotEstimates:
    """Per-slot occupancy and rates, each slot borrowing strength from the whole day (docs/markov.md).

    Occupancy: Beta(k + A·π̄, n − k + A·(1 − π̄)), A = :data:`PRIOR_LOOKS`, π̄ the
    whole-day occupancy; the point is its mean, the interval its 5% and 95%
    quantiles.  A slot without data is the whole-day value.  Total rate κ of the
    slot: the posterior median on :data:`KAPPA_GRID` of the slot's small-gap
    changes and pairs (λe = π κ, λx = (1 − π) κ at the slot's π), with a
    Gamma prior of :data:`PRIOR_CHANGES` pseudo-changes at the whole-day κ̄.
    """
    from scipy import stats as sps  # noqa: PLC0415 (scipy only where slots are estimated, not at start-up)

    pi_d = np.clip(np.nan_to_num(occupancy_day, nan=0.5), P_MIN, P_MAX)[:, None]
    kd = np.where(np.isfinite(kappa_day) & (kappa_day > 0), kappa_day, 1e-4)
    n, k = looks(st, kd)
    a = k + PRIOR_LOOKS * pi_d
    b = n - k + PRIOR_LOOKS * (1 - pi_d)
    kappa = slot_kappa(st, np.clip(a / (a + b), P_MIN, P_MAX), kd)
    # the looks once more with each slot's own rate: their correlation depends on when
    n, k = looks(st, kappa)
    a = k + PRIOR_LOOKS * pi_d
    b = n - k + PRIOR_LOOKS * (1 - pi_d)
    occ = a / (a + b)
    lo = sps.beta.ppf(0.05, a, b)
    hi = sps.beta.ppf(0.95, a, b)
    t = (st["occ_ms"] + st["free_ms"]) / 1000.0
    changes = st["entry"] + st["exit"] + st["p01"] + st["p10"]
    return SlotEstimates(n, k, occ, lo, hi, kappa, occ * kappa, (1 - occ) * kappa, t, changes)


def slot_kappa(
    st: dict[str, NDArray[np.float64]], pi: NDArray[np.float64], kappa_day: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The posterior median of each slot's κ (see :func:`pooled`), shape (n, slots)."""
    g = KAPPA_GRID[None, None, :]
    p = pi[..., None]
    t_occ = st["occ_ms"][..., None] / 1000.0
    t_free = st["free_ms"][..., None] / 1000.0
    npairs = st["p00"] + st["p01"] + st["p10"] + st["p11"]
    gap = np.where(npairs > 0, st["gap_ds"] * 0.1 / np.maximum(npairs, 1), 0.0)[..., None]
    e = -np.expm1(-g * gap)
    p01 = np.clip(p * e, 1e-300, 1.0)
    p10 = np.clip((1 - p) * e, 1e-300, 1.0)
    ll = (
        st["entry"][..., None] * np.log(p * g)
        - p * g * t_free
        + st["exit"][..., None] * np.log((1 - p) * g)
        - (1 - p) * g * t_occ
        + st["p00"][..., None] * np.log(np.clip(1 - p01, 1e-300, 1))
        + st["p01"][..., None] * np.log(p01)
        + st["p10"][..., None] * np.log(p10)
        + st["p11"][..., None] * np.log(np.clip(1 - p10, 1e-300, 1))
    )
    # Gamma(A, A / κ̄) prior, on the log grid (Jacobian κ)
    rate = PRIOR_CHANGES / kappa_day[:, None, None]
    ll = ll + PRIOR_CHANGES * np.log(g) - rate * g
    w = np.exp(ll - ll.max(axis=-1, keepdims=True))
    cdf = np.cumsum(w, axis=-1)
    idx = np.argmax(cdf >= 0.5 * cdf[..., -1:], axis=-1)
    # a slot without data is the whole-day value (not the prior's median, about 0.84 κ̄)
    empty = (st["occ_ms"] + st["free_ms"] + st["entry"] + st["exit"] + npairs) == 0
    return np.asarray(np.where(empty, kappa_day[:, None], KAPPA_GRID[idx]), np.float64)


# --------------------------------------------------------------------------- periodic model


@dataclass(frozen=True)
class PeriodicModel:
    """An area's occupancy against local time: the candidate the held-out days chose.

    ``kind``: ``flat`` (the mean), ``harmonics`` (the mean plus a few harmonics of the day
    and the week, FreMEn-like), ``steps`` (a few runs of slots, each at one level: office
    hours), or ``slots`` (every slot its own pooled value).
    ``periods_h``: the periods of the chosen harmonics (h), strongest first;
    ``coef``: mean, then (cos, sin) per harmonic, of local hours since Monday 00:00.
    ``slot_values``: for ``steps`` and ``slots``, the occupancy of each slot of ``profile``.
    ``candidates`` and ``heldout``: each candidate's name and its held-out log-likelihood
    (the odd dates fitted on the even ones and back), simplest first.
    """

    periods_h: tuple[float, ...]
    coef: tuple[float, ...]
    heldout: tuple[float, ...]
    kind: str = "harmonics"
    profile: str = ""
    slot_values: tuple[float, ...] = ()
    candidates: tuple[str, ...] = ()
    name: str = ""

    @property
    def harmonics(self) -> int:
        """The number of harmonics chosen (0 for the other kinds)."""
        return len(self.periods_h)

    @property
    def size(self) -> int:
        """The model's own size: harmonics for ``harmonics``, runs for ``steps``, slots for ``slots``, 0 flat."""
        if self.kind == "steps":
            v = self.slot_values
            return max(sum(v[i] != v[i - 1] for i in range(len(v))), 1)
        if self.kind == "slots":
            return len(self.slot_values)
        return self.harmonics

    def at(self, hour_of_week: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """The model's occupancy at local hours since Monday 00:00 (within :data:`P_MIN`..:data:`P_MAX`)."""
        h = np.asarray(hour_of_week, np.float64)
        if self.slot_values:
            ws = week_slots(self.profile)
            v = np.asarray(self.slot_values)[ws[np.floor(h).astype(np.int64) % WEEK_H]]
            return np.asarray(np.clip(v, P_MIN, P_MAX), np.float64)
        v = np.full(h.shape, self.coef[0])
        for i, p in enumerate(self.periods_h):
            w = 2 * math.pi / p
            v = v + self.coef[1 + 2 * i] * np.cos(w * h) + self.coef[2 + 2 * i] * np.sin(w * h)
        return np.asarray(np.clip(v, P_MIN, P_MAX), np.float64)

    def as_dict(self) -> dict[str, Any]:
        """Plain data for the report."""
        amps = [math.hypot(self.coef[1 + 2 * i], self.coef[2 + 2 * i]) for i in range(self.harmonics)]
        out: dict[str, Any] = {
            "kind": self.kind,
            "chosen": self.name or self.kind,
            "harmonics": self.harmonics,
            "mean": round(self.coef[0], 4),
            "periods_h": [round(p, 6) for p in self.periods_h],
            "amplitudes": [round(a, 4) for a in amps],
            "coef": [round(c, 6) for c in self.coef],
            "bounds": [P_MIN, P_MAX],
            "candidates": list(self.candidates),
            "heldout_loglik": [round(v, 3) for v in self.heldout],
        }
        if self.slot_values:
            out["slot_values"] = [round(v, 4) for v in self.slot_values]
        return out


def candidate_periods(profile: str) -> list[float]:
    """The periods (h) a profile's slots can tell apart: the day's harmonics, and the week's with weekdays."""
    daily = [24.0 / k for k in range(1, 7)]
    if profile == "weekday-hours":
        return [168.0, 84.0, 56.0, *daily]
    return daily


def identifiable_periods(profile: str, folds: tuple[Fold, Fold]) -> list[float]:
    """The candidate periods (h) the observed slots can identify (docs/markov.md, "Time of day").

    A period longer than a day (the week's) tells weekdays from the weekend only; it is a
    candidate only when each fold of days has looks on weekdays and at the weekend.
    Without weekend data its fit rests on the weekday hours alone, where the week's
    harmonics are nearly collinear with the day's: coefficients of ±50 on a 0..1 occupancy.
    """
    periods = candidate_periods(profile)
    ws = week_slots(profile)
    weekday = np.unique(ws[: 5 * 24])
    weekend = np.unique(ws[5 * 24 :])
    both = all(f.looks[weekday].sum() > 0 and f.looks[weekend].sum() > 0 for f in folds)
    return [p for p in periods if p <= 24.0 or both]


def _in_range(periods: list[float], coef: NDArray[np.float64]) -> bool:
    """Whether the harmonic model stays within [0, 1] over every hour of the week (before clipping)."""
    v = _week_basis(periods) @ coef
    return bool(v.min() >= -1e-6 and v.max() <= 1.0 + 1e-6)


def _week_basis(periods: list[float]) -> NDArray[np.float64]:
    """1, cos and sin of each period at every tenth of an hour of the week: (1680, 1 + 2·len)."""
    hours = np.arange(WEEK_H * 10) / 10.0
    cols = [np.ones(hours.size)]
    for p in periods:
        cols += [np.cos(2 * math.pi * hours / p), np.sin(2 * math.pi * hours / p)]
    return np.stack(cols, axis=1)


def _basis(profile: str, periods: list[float]) -> NDArray[np.float64]:
    """Per slot, the mean over its hours of the week of 1, cos and sin of each period: (slots, 1 + 2·len)."""
    ws = week_slots(profile)
    hours = np.arange(WEEK_H) + 0.5
    cols = [np.ones(WEEK_H)]
    for p in periods:
        cols += [np.cos(2 * math.pi * hours / p), np.sin(2 * math.pi * hours / p)]
    full = np.stack(cols, axis=1)
    s = n_slots(profile)
    out = np.zeros((s, full.shape[1]))
    for i in range(s):
        out[i] = full[ws == i].mean(axis=0)
    return out


def _fit(x: NDArray[np.float64], y: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    """Weighted least squares (a small ridge keeps it defined)."""
    xw = x * w[:, None]
    a = x.T @ xw + 1e-9 * np.eye(x.shape[1])
    return np.asarray(np.linalg.solve(a, xw.T @ y), np.float64)


def _order(basis: NDArray[np.float64], y: NDArray[np.float64], w: NDArray[np.float64], m: int) -> list[int]:
    """The candidate harmonics by strength: amplitude of each one fitted alone beside the mean."""
    amps = []
    for j in range(m):
        x = basis[:, [0, 1 + 2 * j, 2 + 2 * j]]
        if np.linalg.matrix_rank(x * np.sqrt(w)[:, None]) < 3:
            amps.append(-1.0)
            continue
        c = _fit(x, y, w)
        amps.append(math.hypot(c[1], c[2]))
    order = sorted(range(m), key=lambda j: -amps[j])
    return [j for j in order if amps[j] >= 0]


def _columns(chosen: list[int]) -> list[int]:
    return [0, *[c for j in chosen for c in (1 + 2 * j, 2 + 2 * j)]]


@dataclass(frozen=True)
class Fold:
    """The looks of one fold of days per slot (shape (slots,)): all, and those that saw the cell occupied."""

    looks: NDArray[np.float64]
    occupied: NDArray[np.float64]

    def pooled(self, occupancy_day: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The fold's pooled slot occupancy and its weight (looks plus the prior's), as :func:`pooled`."""
        pi = min(max(occupancy_day, P_MIN), P_MAX)
        w = self.looks + PRIOR_LOOKS
        return (self.occupied + PRIOR_LOOKS * pi) / w, w


def folds_by_day(
    cells_stats: dict[str, NDArray[np.float64]], kappa_day: float, kappa_slots: NDArray[np.float64] | None = None
) -> tuple[Fold, Fold]:
    """The even-date and odd-date folds of an area (per-cell statistics, its median cell per fold).

    ``kappa_slots``: the area's rate per slot (shape (slots,)) for the looks' correlation, else the whole day's.
    """
    even = median_cell({k: cells_stats[e] for e, k in FOLD_STATS.items()})
    odd = median_cell({k: cells_stats[k] - cells_stats[e] for e, k in FOLD_STATS.items()})
    whole = median_cell({k: cells_stats[k] for k in ("p00", "p01", "p10", "p11", "gap_ds")})
    n_whole = whole["p00"] + whole["p01"] + whole["p10"] + whole["p11"]
    mean_gap = np.where(n_whole > 0, whole["gap_ds"] / np.maximum(n_whole, 1), 0.0)  # the folds' gaps: the whole's
    kd = np.asarray([kappa_day if math.isfinite(kappa_day) and kappa_day > 0 else 1e-4])
    out = []
    for st in (even, odd):
        st["gap_ds"] = mean_gap * (st["p00"] + st["p01"] + st["p10"] + st["p11"])
        n, k = looks(st, kd if kappa_slots is None else np.asarray(kappa_slots, np.float64)[None, :])
        out.append(Fold(n[0], k[0]))
    return out[0], out[1]


def one_standard_error(scores: list[float], per_slot: list[NDArray[np.float64]]) -> int:
    """The fewest harmonics whose held-out score is within one standard error of the best (0 without scores).

    The standard error of the difference to the best is that of a sum over the slots:
    √S times the standard deviation of the slots' differences (the one-standard-error rule of
    cross-validation: a simpler model the held-out data cannot tell from the best is preferred).
    """
    if not scores:
        return 0
    top = int(np.argmax(scores))
    for m in range(top + 1):
        diff = per_slot[top] - per_slot[m]
        se = math.sqrt(diff.size) * float(np.std(diff, ddof=1)) if diff.size > 1 else 0.0
        if scores[m] >= scores[top] - se:
            return m
    return top


def _segment_ll(k: NDArray[np.float64], n: NDArray[np.float64]) -> NDArray[np.float64]:
    """Binomial log-likelihood of looks (k of n) at their own share, clipped to P_MIN..P_MAX."""
    p = np.clip(np.where(n > 0, k / np.where(n > 0, n, 1.0), 0.5), P_MIN, P_MAX)
    return np.asarray(k * np.log(p) + (n - k) * np.log(1 - p), np.float64)


def fit_steps(k: NDArray[np.float64], n: NDArray[np.float64], segments: int) -> NDArray[np.int64]:
    """The best split of the slots (a circle) into ``segments`` runs: each slot's run label (0..segments-1).

    Each run's occupancy is its looks' share; the split maximises the binomial
    log-likelihood of the looks (dynamic programming over every cut of the circle).
    """
    s = k.size
    labels = np.zeros(s, np.int64)
    if segments <= 1 or s <= 1:
        return labels
    segments = min(segments, s)
    best, best_ll = labels, -math.inf
    for r in range(s):
        kr, nr = np.roll(k, -r), np.roll(n, -r)
        ck, cn = np.concatenate([[0.0], np.cumsum(kr)]), np.concatenate([[0.0], np.cumsum(nr)])
        i, j = np.triu_indices(s + 1, 1)  # run of slots i .. j-1
        cost = np.full((s + 1, s + 1), -math.inf)
        cost[i, j] = _segment_ll(ck[j] - ck[i], cn[j] - cn[i])
        d = cost[0].copy()  # d[j]: best of slots 0..j-1 in g runs
        back = []
        for _g in range(1, segments):
            tot = d[:, None] + cost
            back.append(np.argmax(tot, axis=0))
            d = tot.max(axis=0)
        if d[s] > best_ll + 1e-9:
            best_ll = float(d[s])
            cuts = [s]
            for bk in reversed(back):
                cuts.append(int(bk[cuts[-1]]))
            cuts = sorted({0, *cuts})
            lab = np.zeros(s, np.int64)
            for g, (lo, hi) in enumerate(itertools.pairwise(cuts)):
                lab[lo:hi] = g
            best = np.roll(lab, r)
    return best


def _step_values(
    labels: NDArray[np.int64], k: NDArray[np.float64], n: NDArray[np.float64], occupancy_day: float
) -> NDArray[np.float64]:
    """Each slot's occupancy under runs ``labels``: its run's looks pooled toward the whole day (as a slot's)."""
    pi = min(max(occupancy_day, P_MIN), P_MAX)
    kk = np.bincount(labels, weights=k)
    nn = np.bincount(labels, weights=n)
    return np.asarray(((kk + PRIOR_LOOKS * pi) / (nn + PRIOR_LOOKS))[labels], np.float64)


def fit_periodic(
    profile: str, est: SlotEstimates, folds: tuple[Fold, Fold] | None, occupancy_day: float, row: int = 0
) -> PeriodicModel:
    """The model of one area's occupancy against local time (row ``row`` of ``est``), chosen by held-out days.

    Candidates, simplest first (by their number of parameters): the flat mean; the mean plus
    the m = 1 .. :data:`MAX_HARMONICS` strongest harmonics (FreMEn-like: fitted by weighted
    least squares to the pooled slot occupancies, weights the slot's looks plus the
    prior's, ranked by their amplitude fitted alone); g = 2 .. :data:`MAX_STEPS` runs of
    slots at one level each (:func:`fit_steps`, 2g parameters: office hours are a step);
    and every slot on its own (the pooled per-slot profile).  Each is fitted on the even
    local dates and scored on the odd ones by the binomial log-likelihood of their
    (effective) looks, and the other way round; the simplest candidate within one standard
    error of the best total wins (:func:`one_standard_error`).  Without looks on both kinds
    of dates (data of one day) there is nothing to hold out: the model stays flat.
    """
    have_folds = folds is not None and folds[0].looks.sum() > 0 and folds[1].looks.sum() > 0
    periods = identifiable_periods(profile, folds) if folds is not None and have_folds else []
    basis = _basis(profile, periods)
    y = est.occupancy[row]
    w = est.looks[row] + PRIOR_LOOKS
    s = y.size
    # (name, kind, parameter count, size): harmonics m, steps g, slots S
    cands: list[tuple[str, str, int, int]] = [("flat", "flat", 1, 0)]
    scores: list[float] = []
    per_slot: list[NDArray[np.float64]] = []
    if folds is not None and have_folds:
        data = min(int((folds[0].looks > 0).sum()), int((folds[1].looks > 0).sum()))
        max_m = min(MAX_HARMONICS, max((data - 2) // 2, 0), len(periods))
        cands += [(f"{m} harmonic{'s' if m > 1 else ''}", "harmonics", 1 + 2 * m, m) for m in range(1, max_m + 1)]
        cands += [(f"{g} steps", "steps", 2 * g, g) for g in range(2, min(MAX_STEPS, data // 2) + 1)]
        if data > 2 * MAX_STEPS:
            cands.append(("slots", "slots", s, s))
        cands.sort(key=lambda c: c[2])
        fitted = []
        for train in folds:
            yt, wt = train.pooled(occupancy_day)
            fitted.append((yt, wt, _order(basis, yt, wt, len(periods)), train))
        kept: list[tuple[str, str, int, int]] = []
        for cand in cands:
            _name, kind, _npar, size = cand
            contrib = np.zeros(s)
            refused = False
            for (yt, wt, order, train), test in zip(fitted, folds[::-1], strict=True):
                if kind in ("flat", "harmonics"):
                    chosen_j = order[: size if kind == "harmonics" else 0]
                    cols = _columns(chosen_j)
                    c = _fit(basis[:, cols], yt, wt)
                    if kind == "harmonics" and not _in_range([periods[j] for j in chosen_j], c):
                        refused = True  # an occupancy outside 0..1 over the week: not a model of this data
                        break
                    p = basis[:, cols] @ c
                elif kind == "steps":
                    p = _step_values(
                        fit_steps(train.occupied, train.looks, size), train.occupied, train.looks, occupancy_day
                    )
                else:
                    p = yt
                p = np.clip(p, P_MIN, P_MAX)
                contrib += test.occupied * np.log(p) + (test.looks - test.occupied) * np.log(1 - p)
            if refused:
                continue
            kept.append(cand)
            per_slot.append(contrib)
            scores.append(float(contrib.sum()))
        cands = kept
    best = one_standard_error(scores, per_slot)
    name, kind, _npar, size = cands[best]
    heldout = tuple(scores)
    names = tuple(c[0] for c in cands) if scores else ()
    if kind == "steps":
        k, n = est.occupied[row], est.looks[row]
        vals = _step_values(fit_steps(k, n, size), k, n, occupancy_day)
        return PeriodicModel(
            (),
            (float(np.average(vals, weights=w)),),
            heldout,
            kind,
            profile,
            tuple(float(v) for v in vals),
            names,
            name,
        )
    if kind == "slots":
        return PeriodicModel(
            (), (float(np.average(y, weights=w)),), heldout, kind, profile, tuple(float(v) for v in y), names, name
        )
    order_all = _order(basis, y, w, len(periods))
    size = size if kind == "harmonics" else 0
    while True:  # the whole data's fit within 0..1 too: fewer harmonics until it is (the mean always is)
        chosen = order_all[:size]
        c = _fit(basis[:, _columns(chosen)], y, w)
        if size == 0 or _in_range([periods[j] for j in chosen], c):
            break
        size -= 1
    if size == 0:
        kind, name = "flat", "flat"
    elif kind == "harmonics":
        name = f"{size} harmonic{'s' if size > 1 else ''}"
    return PeriodicModel(
        tuple(periods[j] for j in chosen), tuple(float(v) for v in c), heldout, kind, profile, (), names, name
    )


def relax(
    periodic: NDArray[np.float64], last: NDArray[np.float64], kappa: NDArray[np.float64], dt_s: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Occupancy ``dt_s`` after a cell was last seen in state ``last`` (1, 0; NaN unknown): p + (δ − p)·e^(−κΔ)."""
    decay = np.exp(-np.maximum(kappa, 0) * np.maximum(dt_s, 0))
    out = periodic + (np.nan_to_num(last, nan=0.0) - periodic) * decay
    return np.asarray(np.where(np.isnan(last) | (dt_s < 0), periodic, out), np.float64)


__all__ = [
    "BYTES_PER_SLOT",
    "MAX_HARMONICS",
    "MAX_STEPS",
    "PRIOR_CHANGES",
    "PRIOR_LOOKS",
    "PROFILES",
    "SLOT_STATS",
    "Fold",
    "PeriodicModel",
    "SlotClock",
    "SlotEstimates",
    "add_changes",
    "add_slot_pairs",
    "add_time",
    "candidate_periods",
    "ensure_layers",
    "fit_periodic",
    "fit_steps",
    "folds_by_day",
    "is_slot_layer",
    "layer_name",
    "median_cell",
    "n_slots",
    "pooled",
    "relax",
    "slot_layer_specs",
    "slot_names",
    "slot_of",
    "slot_stats",
    "week_slots",
]


# --------------------------------------------------------------------------- areas


@dataclass(frozen=True)
class AreaProfile:
    """One area's time of day: its per-slot estimates (one row) and its periodic model."""

    profile: str
    est: SlotEstimates
    model: PeriodicModel
    occupancy_day: float
    kappa_day: float

    def as_dict(self) -> dict[str, Any]:
        """Plain data for ``areas --json`` and the report: per slot occupancy, its interval, rates and looks."""
        e = self.est

        def r(v: float, nd: int = 4) -> float | None:
            return round(float(v), nd) if math.isfinite(v) else None

        slots = [
            {
                "slot": name,
                "occupancy": r(e.occupancy[0, i]),
                "occupancy_interval": [r(e.occupancy_lo[0, i]), r(e.occupancy_hi[0, i])],
                "lambda_e": r(e.lambda_e[0, i], 8),
                "lambda_x": r(e.lambda_x[0, i], 8),
                "looks": r(e.looks[0, i], 2),
                "observed_s": r(e.observed_s[0, i], 2),
                "changes": r(e.changes[0, i], 1),
            }
            for i, name in enumerate(slot_names(self.profile))
        ]
        return {
            "profile": self.profile,
            "whole_day": {"occupancy": r(self.occupancy_day), "kappa": r(self.kappa_day, 8)},
            "pooling": {"prior_looks": PRIOR_LOOKS, "prior_changes": PRIOR_CHANGES},
            "periodic": self.model.as_dict(),
            "slots": slots,
        }


def area_profile(
    layers: dict[str, NDArray[Any]], cells: NDArray[np.int64], profile: str, lambda_e: float, lambda_x: float
) -> AreaProfile:
    """The per-slot estimates of an area (flat ``cells``, its median cell) pooled toward its whole-day rates."""
    per_cell = slot_stats(layers, profile, cells)
    st = median_cell(per_cell)
    kappa = lambda_e + lambda_x if math.isfinite(lambda_e + lambda_x) and lambda_e + lambda_x > 0 else math.nan
    pi = lambda_e / kappa if math.isfinite(kappa) else math.nan
    if not math.isfinite(pi):  # no whole-day rates: the slots' own occupied share of time
        t = st["occ_ms"].sum() + st["free_ms"].sum()
        pi = float(st["occ_ms"].sum() / t) if t > 0 else 0.5
    est = pooled(st, np.asarray([pi]), np.asarray([kappa]))
    folds = folds_by_day(per_cell, kappa, est.kappa[0])
    return AreaProfile(profile, est, fit_periodic(profile, est, folds, float(pi)), float(pi), float(kappa))


__all__ += ["AreaProfile", "area_profile"]
