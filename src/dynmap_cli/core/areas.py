"""Dynamic areas (spec §5): connected components of dynamic cells, with their numbers and a class guess.

Class guess (thesis §4.1.3), on the numbers of an area (for the Markov estimator its
posterior, :mod:`dynmap_cli.core.area_posterior`):

- *moved object*: its cells changed once (median changes per cell below 2, counting the
  changes seen within small gaps and those seen across gaps, docs/markov.md "Revisits"): a box
  taken away or put down;
- *door-like*: it changes often (median at least 2) and is often occupied
  (long-run occupancy π at least 0.2);
- *walking path*: it changes often but is rarely occupied (π below 0.2) and a
  blocked cell clears quickly (expected wait 1/λx at most 5 s): people passing;
- *unclassified*: anything else.

For the Markov estimator an area at least half of whose cells are walking-path
cells of the traffic layer (core/traffic.py: brief passes of moving clusters
over free cells) is a *walking path*, whatever the rules above say
(:func:`walking_path_areas`).

For the thesis estimator, which has no rates, π is the area's mean occupancy
(0..1) and the wait is not known, so "walking path" needs only π below 0.2.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.core.area_posterior import area_counts, dwell_dispersion, rate_posterior, time_until_change
from dynmap_cli.core.grid import GridGeometry, labelled_median
from dynmap_cli.core.markov.pairs import changed_pairs, total_pairs
from dynmap_cli.core.markov.posterior import pooled_pair_rates
from dynmap_cli.core.state import PAIR_COUNTS
from dynmap_cli.core.timeofday import area_profile
from dynmap_cli.core.traffic import PASS_MAX_S, walking_path

#: the largest areas that get a time-of-day profile (per-slot estimates and a periodic model each)
TIME_OF_DAY_AREAS = 50
DOOR_OCCUPANCY = 0.2
PATH_WAIT_S = 5.0
#: an area at least this share of whose cells are walking-path cells (traffic) is a walking path
WALKING_SHARE = 0.5


@dataclass
class Area:
    """One dynamic area."""

    id: int
    cells: int
    area_m2: float
    centroid: tuple[float, float]
    bbox: tuple[float, float, float, float]
    time_until_change_s: float
    time_until_change_interval_s: tuple[float, float] | None
    mean_occupancy: float | None
    lambda_e: tuple[float, float, float] | None
    lambda_x: tuple[float, float, float] | None
    events: int
    changes_per_cell: float
    kind: str
    #: what the area's posterior counts (Markov): the median cell's changes, seconds observed, and the same
    #: split into entries / seconds free and exits / seconds occupied (docs/markov.md, "An area's posterior")
    posterior: dict[str, Any] | None = None
    #: median over the area's cells of each cell's own time until change (s), a per-cell figure
    cell_time_until_change_median_s: float | None = None
    #: with a time profile (core/timeofday.py): occupancy and rates per slot, and the periodic model
    time_of_day: dict[str, Any] | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready, NaN as None (``time_of_day`` only when the map has a time profile)."""
        d = asdict(self)
        if d["time_of_day"] is None:
            del d["time_of_day"]

        def clean(v: Any) -> Any:
            if isinstance(v, float) and not math.isfinite(v):
                return None
            if isinstance(v, tuple | list):
                return [clean(x) for x in v]
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            return v

        return {k: clean(v) for k, v in d.items()}


def dynamic_mask(data: NDArray[np.int8] | None, dynamic: NDArray[np.uint32], remove_time: int) -> NDArray[np.bool_]:
    """The dynamic cells, as every output counts and draws them (the cells ``map.ppm`` draws red).

    A cell is dynamic when its time until change is positive and no longer than
    ``remove_time`` (``dynamic_remove_time``) and, with ``data`` given, it is known.
    The thesis estimator removes longer times itself; the Markov estimator keeps them
    in its layer, and such a cell is not counted, drawn or part of an area.
    """
    mask = (dynamic > 0) & (dynamic <= remove_time)
    if data is not None:
        mask &= data >= 0
    return np.asarray(mask)


def dynamic_cells(layers: dict[str, NDArray[Any]], estimator: str, remove_time: int) -> NDArray[np.bool_]:
    """The dynamic cells of a map's output layers (:func:`dynamic_mask`, the same for both estimators)."""
    del estimator  # one definition for every estimator
    return dynamic_mask(layers.get("data"), layers["dynamic"], remove_time)


def classify(changes_per_cell: float, occupancy: float | None, wait_s: float | None) -> str:
    """The class guess of the module docstring."""
    if changes_per_cell < 2:
        return "moved object"
    if occupancy is None or not math.isfinite(occupancy):
        return "unclassified"
    if occupancy >= DOOR_OCCUPANCY:
        return "door-like"
    if wait_s is None or (math.isfinite(wait_s) and wait_s <= PATH_WAIT_S):
        return "walking path"
    return "unclassified"


def find_areas(
    layers: dict[str, NDArray[Any]],
    geometry: GridGeometry,
    estimator: str,
    remove_time: int,
    *,
    time_profile: str = "none",
    event_log: tuple[NDArray[np.int64], NDArray[np.float32], NDArray[np.float32]] | None = None,
) -> tuple[list[Area], NDArray[np.int32]]:
    """Dynamic areas, largest first, and the label image (0 = none, else the area id).

    Args:
        layers: output layers (``dynamic``, ``events``, ``data``) and, for the Markov
            estimator, the statistics (``t_occ``, ``t_free``, ``n_entry``, ``n_exit``).
        geometry: the grid.
        estimator: ``markov`` or ``thesis``.
        remove_time: ``dynamic_remove_time`` (thesis).
        time_profile: the profile of the map's per-slot layers; the :data:`TIME_OF_DAY_AREAS`
            largest areas then get their ``time_of_day``.
        event_log: the map's event log (stamps ns, x and y in m), from which the Markov areas'
            dwell-time dispersion is estimated (:func:`~dynmap_cli.core.area_posterior.dwell_dispersion`);
            None: φ = 1, the Poisson count's interval.
    """
    mask = dynamic_cells(layers, estimator, remove_time)
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), bool))
    if n == 0:
        return [], labels.astype(np.int32)
    idx = np.arange(1, n + 1)
    sizes = ndimage.sum_labels(mask, labels, idx)
    order = np.argsort(-sizes, kind="stable")
    relabel = np.zeros(n + 1, np.int32)
    relabel[idx[order]] = np.arange(1, n + 1, dtype=np.int32)
    labels = relabel[labels]
    idx = np.arange(1, n + 1)
    res = geometry.resolution
    ys, xs = np.indices(geometry.shape)
    cx = ndimage.mean(xs, labels, idx)
    cy = ndimage.mean(ys, labels, idx)
    slices = ndimage.find_objects(labels)
    events = layers["events"].astype(np.float64)
    dyn_s = layers["dynamic"].astype(np.float64) / 1000.0
    sums = {k: ndimage.sum_labels(events, labels, idx) for k in ("events",)}
    # a cell's changes: those seen within small gaps and those seen across gaps (docs/markov.md, "Revisits")
    across_changes = changed_pairs(layers) if PAIR_COUNTS[0] in layers else np.zeros_like(events)
    med_changes = labelled_median(events + across_changes, labels, idx)
    med_time = labelled_median(dyn_s, labels, idx)
    markov = estimator == "markov" and "t_occ" in layers
    if markov:
        counts = area_counts(layers["n_entry"], layers["t_free"], layers["n_exit"], layers["t_occ"], labels, n)
        r_e = rate_posterior(counts.n_entry, counts.t_free)
        r_x = rate_posterior(counts.n_exit, counts.t_occ)
        # a cell with an observation pair across a gap was not watched between some of its changes
        broken = total_pairs(layers) > 0 if PAIR_COUNTS[0] in layers else None
        dispersion = dwell_dispersion(event_log, geometry, labels, n, unwatched=broken)
        r_all = rate_posterior(counts.changes, counts.observed_s, phi=dispersion.phi)
        # the areas that saw changes across gaps: their watched part enters with the same dispersion
        across, pooled = pooled_pair_rates(layers, labels, idx, phi=dispersion.phi)
        pair_n, pair_changed = area_pair_counts(layers, labels, idx)
    occ_mean = ndimage.mean(np.clip(layers["data"].astype(np.float64), 0, 100) / 100.0, labels, idx)
    areas = []
    for k in range(n):
        sl = slices[k]
        assert sl is not None
        size = int(sizes[order[k]])
        bbox = (
            geometry.x0 + sl[1].start * res,
            geometry.y0 + sl[0].start * res,
            geometry.x0 + sl[1].stop * res,
            geometry.y0 + sl[0].stop * res,
        )
        centroid = (geometry.x0 + (cx[k] + 0.5) * res, geometry.y0 + (cy[k] + 0.5) * res)
        interval = None
        le = lx = None
        occupancy: float | None = float(occ_mean[k])
        wait = None
        time_s = float(med_time[k])
        posterior = None
        cell_time = None
        if markov:
            le = (float(r_e[0][k]), float(r_e[1][k]), float(r_e[2][k]))
            lx = (float(r_x[0][k]), float(r_x[1][k]), float(r_x[2][k]))
            rate = (float(r_all[0][k]), float(r_all[1][k]), float(r_all[2][k]))
            cell_time = time_s
            time_s, interval = time_until_change(rate)
            if across[k]:  # both kinds of evidence of the median cell: the posterior on the rate grid
                _, _, e_lo, e_hi, x_lo, x_hi, e, x, wait_post, wait_plugin, t_med, t_lo, t_hi = (
                    float(v) for v in pooled[k][:13]
                )
                le, lx = (e, e_lo, e_hi), (x, x_lo, x_hi)  # the posterior medians inside their intervals
                # the mean time until change's own posterior median and central interval
                time_s, interval = t_med, (t_lo, t_hi)
            if (le[0] + lx[0]) > 0:
                occupancy = le[0] / (le[0] + lx[0])  # else (never seen occupied or free) the mean occupancy
            wait = 1.0 / lx[0] if lx[0] > 0 else math.inf
            posterior = {
                "counts": "median cell",
                "changes": float(counts.changes[k]),
                "observed_s": float(counts.observed_s[k]),
                "n_entry": float(counts.n_entry[k]),
                "t_free_s": float(counts.t_free[k]),
                "n_exit": float(counts.n_exit[k]),
                "t_occ_s": float(counts.t_occ[k]),
                "dispersion": float(dispersion.phi[k]),
                "dwell_cycles": float(dispersion.cycles[k]),
            }
            if across[k]:
                posterior = {
                    **posterior,
                    "counts": "median cell, small gaps and pairs across gaps",
                    "pairs": float(pair_n[k]),
                    "changed_pairs": float(pair_changed[k]),
                    "expected_wait_s": wait_post,
                    "wait_1_over_mean_rate_s": wait_plugin,
                }
        changes = float(med_changes[k])
        areas.append(
            Area(
                id=k + 1,
                cells=size,
                area_m2=size * res * res,
                centroid=(round(centroid[0], 3), round(centroid[1], 3)),
                bbox=(round(bbox[0], 3), round(bbox[1], 3), round(bbox[2], 3), round(bbox[3], 3)),
                time_until_change_s=time_s,
                time_until_change_interval_s=interval,
                mean_occupancy=occupancy,
                lambda_e=le,
                lambda_x=lx,
                events=int(sums["events"][k]),
                changes_per_cell=changes,
                kind=classify(changes, occupancy, wait),
                posterior=posterior,
                cell_time_until_change_median_s=cell_time,
            )
        )
    if markov and "n_pass" in layers:
        walking_path_areas(areas, labels, walking_path(layers, geometry.resolution), layers)
    if markov and time_profile != "none":
        flat = labels.reshape(-1)
        cells_of = np.argsort(flat, kind="stable")
        bounds = np.searchsorted(flat[cells_of], np.arange(n + 2))
        for a in areas[:TIME_OF_DAY_AREAS]:
            if a.lambda_e is None or a.lambda_x is None:
                continue
            cells = cells_of[bounds[a.id] : bounds[a.id + 1]]
            a.time_of_day = area_profile(layers, cells, time_profile, a.lambda_e[0], a.lambda_x[0]).as_dict()
    return areas, labels.astype(np.int32)


def area_pair_counts(
    layers: dict[str, NDArray[Any]], labels: NDArray[Any], idx: NDArray[Any]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per area, its median cell's observation pairs across gaps and those of them that changed (0 without pairs)."""
    n = len(idx)
    if PAIR_COUNTS[0] not in layers:
        return np.zeros(n), np.zeros(n)
    med_all = np.asarray(labelled_median(total_pairs(layers), labels, idx), np.float64).reshape(n)
    med_changed = np.asarray(labelled_median(changed_pairs(layers), labels, idx), np.float64).reshape(n)
    return med_all, med_changed


def walking_path_areas(
    areas: list[Area], labels: NDArray[np.int32], walking: NDArray[np.bool_], layers: dict[str, NDArray[Any]]
) -> None:
    """Class "walking path" for the areas at least half of whose cells are walking-path cells (traffic).

    The traffic layer (core/traffic.py) sees the brief passes of people that the
    Markov chain's hysteresis ignores; an area made of them is a walking path
    whatever its few Markov changes say. The other areas keep their class.  Such an
    area's posterior counts its median cell's changes with each pass as two (on and
    off), in the median cell's observed time (docs/markov.md, "An area's posterior").  Its rates
    are those of its passes: λe the passes per observed second of the median cell among those
    that saw a pass (Gamma posterior median and interval), λx the bound 1 / ``PASS_MAX_S`` (a
    pass lasts at most that long), and its occupancy λe / (λe + λx); the planner and the nav2
    masks use them.
    """
    if not areas:
        return
    n = len(areas)
    idx = np.arange(1, n + 1)
    share = ndimage.mean(walking.astype(np.float64), labels, idx)
    passes = layers["n_entry"].astype(np.float64) + layers["n_exit"] + 2.0 * layers["n_pass"]
    changes = np.asarray(labelled_median(passes, labels, idx), np.float64).reshape(n)
    observed = np.asarray(
        labelled_median(layers["t_occ"].astype(np.float64) + layers["t_free"], labels, idx), np.float64
    ).reshape(n)
    # the passes of the cells that saw one: the closing and growth of the path (traffic) add cells
    # where the laser never sees the legs, which would make the median cell one without passes
    seen = np.where(layers["n_pass"] > 0, labels, 0)
    n_pass = np.asarray(labelled_median(layers["n_pass"].astype(np.float64), seen, idx), np.float64).reshape(n)
    t_seen = np.asarray(
        labelled_median(layers["t_occ"].astype(np.float64) + layers["t_free"], seen, idx), np.float64
    ).reshape(n)
    for a in areas:
        if share[a.id - 1] >= WALKING_SHARE:
            a.kind = "walking path"
            k = a.id - 1
            if math.isfinite(n_pass[k]):  # the cells that saw a pass: two changes (on and off) a pass
                changes[k], observed[k] = 2.0 * n_pass[k], t_seen[k]
            med, lo, hi = rate_posterior(changes[k : k + 1], observed[k : k + 1])
            a.time_until_change_s, a.time_until_change_interval_s = time_until_change(
                (float(med[0]), float(lo[0]), float(hi[0]))
            )
            # the gate rates (plan, nav2 masks) come from the passes: a pass is an arrival, λe the median
            # cell's passes per observed second (posterior median and interval); a pass lasts at most
            # PASS_MAX_S (traffic), so λx is the bound 1 / PASS_MAX_S and E[1/λx] at most PASS_MAX_S
            if math.isfinite(n_pass[k]):
                e_med, e_lo, e_hi = rate_posterior(n_pass[k : k + 1], t_seen[k : k + 1])
            else:  # no cell saw a pass
                e_med, e_lo, e_hi = rate_posterior(np.zeros(1), observed[k : k + 1])
            le = (float(e_med[0]), float(e_lo[0]), float(e_hi[0]))
            if math.isfinite(le[0]):
                a.lambda_e, a.lambda_x = le, (1.0 / PASS_MAX_S,) * 3
                a.mean_occupancy = le[0] / (le[0] + 1.0 / PASS_MAX_S)
            if a.posterior is not None:
                a.posterior = {
                    **a.posterior,
                    "counts": "median cell, a pass as two changes",
                    "dispersion": 1.0,  # passes are arrivals (a Poisson count), not the dwells of a chain
                    "changes": float(changes[k]),
                    "passes": float(n_pass[k]) if math.isfinite(n_pass[k]) else 0.0,
                    "passes_observed_s": float(t_seen[k]) if math.isfinite(t_seen[k]) else float(observed[k]),
                    "expected_wait_s": PASS_MAX_S,
                }
