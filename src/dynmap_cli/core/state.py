"""The per-cell layers of a dynamic map and their growth."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.grid import GridGeometry, embed

#: lower edges (s) of the gap bins of the observation pairs across gaps (docs/markov.md, "Revisits")
GAP_EDGES_S = (0.0, 10.0, 40.0, 160.0, 640.0, 2560.0)
#: the pair counts of gap bin b from state d to state s: ``pair_{b}_{d}{s}``; the sum of their gaps (0.1 s)
PAIR_COUNTS = tuple(f"pair_{b}_{d}{s}" for b in range(len(GAP_EDGES_S)) for d in (0, 1) for s in (0, 1))
PAIR_GAPS = tuple(f"pair_{b}_gap_ds" for b in range(len(GAP_EDGES_S)))
PAIR_LAYERS: dict[str, tuple[type[np.generic], float]] = {
    **dict.fromkeys(PAIR_COUNTS, (np.uint16, 0)),
    **dict.fromkeys(PAIR_GAPS, (np.uint32, 0)),
}

#: every persistent layer: dtype and the value of a cell never observed
LAYERS: dict[str, tuple[type[np.generic], float]] = {
    "data": (np.int8, -1),  # D: the dynamic map's occupancy 0..100, -1 unknown
    "dynamic": (np.uint32, 0),  # thesis: EMA time until change (ms), 0 = not dynamic
    "dynamic_trend": (np.int8, -1),  # thesis: -1 unset, 1 rising, 0 falling
    "dynamic_time": (np.uint32, 0),  # thesis: ms since the cell's last change
    "visits": (np.uint32, 0),  # scans that observed the cell (free or hit)
    "hits": (np.uint32, 0),  # scans that hit the cell
    "ray_visits": (np.uint32, 0),  # beams that passed through or ended in the cell (core/occupancy.py)
    "ray_hits": (np.uint32, 0),  # beams that ended in the cell with a hit
    "ray_clear": (np.uint32, 0),  # beams without a return that passed through the cell
    "ray_logodds": (np.float32, 0),  # clamped log-odds of the navigation layer (core/occupancy.py)
    "ray_passes": (np.uint32, 0),  # hit beams that passed the cell where no beam of their scan hit (per beam)
    "ray_near_passes": (np.uint32, 0),  # those ending at most NEAR_M beyond it (core/nearhit.py)
    "laser_prev": (np.int8, -1),  # tri-state map of the latest scan: -1 unobserved, 0 free, 1 hit
    "events": (np.uint32, 0),  # change events counted (after the area rule)
    # Markov estimator (spec §4): filtered state and additive sufficient statistics
    "m_logodds": (np.float32, 0),  # clamped log-odds of the filtered state
    "m_state": (np.int8, -1),  # filtered state: 1 occupied, 0 free, -1 not yet confirmed
    "m_last_obs_ns": (np.int64, -1),  # when a scan last observed the cell
    "m_last_flip_ns": (np.int64, -1),  # when the filtered state last changed
    "m_agree_ns": (np.int64, -1),  # latest evidence that agreed with the filtered state
    "m_contra_ns": (np.int64, -1),  # first evidence of the current run against the filtered state, -1 none
    "t_occ": (np.float64, 0),  # s observed while occupied
    "t_free": (np.float64, 0),  # s observed while free
    "n_entry": (np.uint32, 0),  # free -> occupied changes
    "n_exit": (np.uint32, 0),  # occupied -> free changes
    # observation pairs across gaps (docs/markov.md, "Revisits"): the ends of what was seen of the cell
    "m_tail_state": (np.int8, -1),  # confirmed state at the latest observation that had one
    "m_tail_ns": (np.int64, -1),  # when
    "m_head_state": (np.int8, -1),  # first confirmed state of the session (-1: none, or a tail from before)
    "m_head_ns": (np.int64, -1),  # when
    # the cell's latest change (counted, or seen across a gap) happened after the first and by the second
    "m_moved_from_ns": (np.int64, -1),  # the old state was last seen then
    "m_moved_to_ns": (np.int64, -1),  # the new state was seen then
    **PAIR_LAYERS,
    # traffic layer of the Markov estimator (core/traffic.py): brief passes over free cells
    "n_pass": (np.uint32, 0),  # passes counted (additive)
    "tr_start_ns": (np.int64, -1),  # when the open occupancy episode began, -1 none, -2 too long for a pass
}


#: the name prefix of the per-slot statistics of a time-of-day profile (core/timeofday.py), all filled with 0
SLOT_PREFIX = "tod_"

#: the ends of what a session saw of each cell (written before them: all -1)
HEAD_TAIL = ("m_tail_state", "m_tail_ns", "m_head_state", "m_head_ns")
#: when each cell's latest change happened (docs/markov.md, "Moved objects"; written before them: all -1)
MOVED_TIMES = ("m_moved_from_ns", "m_moved_to_ns")

#: the layers an estimator's final merge and ``finalize`` change in place (the rest it only reads or replaces)
OUTPUT_WRITTEN = ("data", "dynamic", "dynamic_trend", "dynamic_time", "events")


@dataclass
class MapState:
    """Geometry plus every layer, all of shape ``geometry.shape`` (row 0 = lowest y).

    Attributes:
        next_tick_ns: when the thesis clock next adds ``time_period`` (None before the first scan).
        next_map_ns: when the next own slam map is merged (None before the first scan).
        polygon: update area of the latest scan, world coordinates, shape (2, n); empty before any.
    """

    geometry: GridGeometry
    layers: dict[str, NDArray[Any]]
    next_tick_ns: int | None = None
    next_map_ns: int | None = None
    last_scan_ns: int | None = None
    scans: int = 0
    merges: int = 0
    polygon: NDArray[np.float64] = field(default_factory=lambda: np.zeros((2, 0)))
    #: the time-of-day profile of the per-slot layers (``tod_*``, core/timeofday.py) and its time zone
    time_profile: str = "none"
    timezone: str = "UTC"

    @classmethod
    def empty(cls, geometry: GridGeometry) -> MapState:
        """All cells unobserved."""
        layers: dict[str, NDArray[Any]] = {
            name: np.full(geometry.shape, fill, dtype=dtype) for name, (dtype, fill) in LAYERS.items()
        }
        return cls(geometry, layers)

    def layer(self, name: str) -> NDArray[Any]:
        """One layer by name."""
        return self.layers[name]

    def grow(self, geometry: GridGeometry, dx: int, dy: int) -> None:
        """Re-embed every layer into a larger ``geometry`` (this grid's cell (0, 0) lands at (dx, dy))."""
        for name, (_dtype, fill) in LAYERS.items():
            self.layers[name] = embed(self.layers[name], geometry, dx, dy, fill)
        for name in [k for k in self.layers if k.startswith(SLOT_PREFIX)]:  # per-slot statistics: 0 when new
            self.layers[name] = embed(self.layers[name], geometry, dx, dy, 0)
        self.geometry = geometry

    def copy(self, only: tuple[str, ...] | None = None) -> MapState:
        """A deep copy; with ``only``, just those layers are copied and the others shared (read-only use)."""
        return MapState(
            self.geometry,
            {k: v.copy() if only is None or k in only else v for k, v in self.layers.items()},
            self.next_tick_ns,
            self.next_map_ns,
            self.last_scan_ns,
            self.scans,
            self.merges,
            self.polygon.copy(),
            self.time_profile,
            self.timezone,
        )

    def known(self) -> NDArray[np.bool_]:
        """Cells known in the dynamic map D."""
        return np.asarray(self.layers["data"] >= 0)
