"""Action planning on a dynamic map (thesis §4.3.1): gates, their expected delay, and the search.

numpy only, no I/O; ``docs/plan.md`` has the model and the reasons.

- A *gate* is a dynamic area.  It is blocked with probability π (the two-state
  chain's long-run occupancy λe / (λe + λx)), or, after an observation of state
  δ (1 closed, 0 open) at t0, with the chain's transition probability
  π + (δ - π)·e^(-(λe + λx)|t - t0|).
- A blocked gate clears after an exponential time of rate λx.  λx is not known
  exactly: its Gamma posterior (shape n + ½, rate T, the estimator's prior) gives the
  expected wait E[1/λx] = T / (n - ½), which is larger than 1/E[λx] = T / (n + ½),
  the more so the fewer changes were seen.  n and T are an area's totals divided
  by its number of cells (its cells change together: one door is one process, not
  one per cell).
- Arriving at t, a robot may wait before trying the gate; the completion time
  min over s ≥ t of [s + P(blocked at s)·W] is then non-decreasing in t (FIFO), and
  Dijkstra / A* on arrival times is exact.
- Travel inside a dynamic area is slowed: its time is multiplied by 1 + slowdown·π.
- A path pays a gate each time it enters the area (from a cell outside it).
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from dynmap_cli.core.markov import PRIOR_SHAPE, pooled_rate

#: map_server thresholds of the grey export (occupancy 0..100 compared as fractions, strictly)
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196
SQRT2 = math.sqrt(2.0)
_STEPS = (
    (0, 1, 1.0),
    (1, 0, 1.0),
    (0, -1, 1.0),
    (-1, 0, 1.0),
    (1, 1, SQRT2),
    (1, -1, SQRT2),
    (-1, 1, SQRT2),
    (-1, -1, SQRT2),
)


@dataclass(frozen=True)
class Rates:
    """The change rates of a gate over one stretch of time (the whole day, or one slot of a profile).

    ``lambda_e``, ``lambda_x``: entry and exit rates (1/s, point estimates n / T);
    ``n_exit``, ``t_occ``: the exits and the seconds observed blocked behind λx (per cell);
    ``wait_s``: when set, the expected wait itself (maps without rates: the thesis' time until change).
    """

    lambda_e: float
    lambda_x: float
    n_exit: float = math.nan
    t_occ: float = math.nan
    wait_s: float | None = None
    #: when set, 1 / E[λx] itself (an area estimated with its pairs across gaps)
    plugin_wait_s: float | None = None

    @property
    def occupancy(self) -> float:
        """Long-run probability of being blocked, π = λe / (λe + λx)."""
        total = self.lambda_e + self.lambda_x
        return self.lambda_e / total if total > 0 else 0.0

    @property
    def expected_wait(self) -> float:
        """Posterior mean of 1/λx in s (infinite when fewer than one exit was seen)."""
        if self.wait_s is not None:
            return self.wait_s
        shape = self.n_exit + PRIOR_SHAPE
        if not (self.t_occ > 0) or shape <= 1.0:
            return math.inf
        return self.t_occ / (shape - 1.0)

    @property
    def plugin_wait(self) -> float:
        """1 / E[λx] in s, for comparison with :attr:`expected_wait`."""
        if self.plugin_wait_s is not None:
            return self.plugin_wait_s
        if self.wait_s is not None:
            return self.wait_s
        shape = self.n_exit + PRIOR_SHAPE
        return self.t_occ / shape if self.t_occ > 0 else math.inf


@dataclass(frozen=True)
class Observation:
    """The gate seen ``closed`` (or open) at ``t`` (s on the plan's clock, 0 = departure)."""

    closed: bool
    t: float


@dataclass(frozen=True)
class Gate:
    """A dynamic area as a gate of the planning graph.

    ``slots``: rates per time-of-day slot of ``slot_s`` seconds (slot k covers
    [k·slot_s, (k+1)·slot_s) after midnight), for a map with a time profile; ``None``
    uses ``rates`` at every time.
    """

    id: int
    kind: str
    cells: int
    rates: Rates
    rates_interval: tuple[tuple[float, float], tuple[float, float]] | None = None
    observation: Observation | None = None
    slots: tuple[Rates, ...] | None = None
    slot_s: float = 3600.0

    def rates_at(self, clock_s: float) -> Rates:
        """The rates that hold at ``clock_s`` (s since midnight of the plan's day, or since departure)."""
        if not self.slots:
            return self.rates
        k = math.floor(clock_s / self.slot_s) % len(self.slots)
        return self.slots[k]


@dataclass(frozen=True)
class Crossing:
    """What entering a gate at ``arrival`` costs: try at ``try_at`` (after waiting), blocked with ``p_blocked``."""

    gate: int
    arrival: float
    try_at: float
    p_blocked: float
    expected_wait: float
    delay: float


def p_blocked(gate: Gate, t: float, clock0: float = 0.0) -> float:
    """P(blocked) at plan time ``t`` (s after departure; ``clock0``: departure time of day, s)."""
    r = gate.rates_at(clock0 + t)
    pi = r.occupancy
    obs = gate.observation
    if obs is None:
        return pi
    nu = r.lambda_e + r.lambda_x
    delta = 1.0 if obs.closed else 0.0
    return pi + (delta - pi) * math.exp(-nu * abs(t - obs.t))


def crossing(gate: Gate, t: float, clock0: float = 0.0) -> Crossing:
    """The cheapest way through ``gate`` arriving at ``t``: try at once or wait first (FIFO closure).

    The completion time E(s) = s + P(s)·W is increasing or concave before an
    observation and increasing or convex after it, so its minimum over s ≥ t is at
    t, at the observation time, or at the stationary point s* of the convex part.
    """
    r = gate.rates_at(clock0 + t)
    w = r.expected_wait
    candidates = [t]
    obs = gate.observation
    if obs is not None:
        if obs.t > t:
            candidates.append(obs.t)
        nu = r.lambda_e + r.lambda_x
        k = w * (1.0 - r.occupancy) * nu if obs.closed else 0.0
        if obs.closed and math.isfinite(k) and k > 1.0 and nu > 0:
            s_star = obs.t + math.log(k) / nu
            if s_star > t:
                candidates.append(s_star)
    best = None
    for s in candidates:
        p = p_blocked(gate, s, clock0)
        expect = p * w if p > 0 else 0.0
        total = (s - t) + expect
        if best is None or total < best[0]:
            best = (total, s, p, expect)
    assert best is not None
    return Crossing(gate.id, t, best[1], best[2], best[3], best[0])


@dataclass(frozen=True)
class Graph:
    """The planning grid.

    ``passable``: bool, shape (H, W), row 0 = lowest y; ``labels``: int, 0 or the gate id
    of each cell; ``gates``: by id; ``cell_s``: seconds to cross one cell straight at full speed.
    """

    passable: NDArray[np.bool_]
    labels: NDArray[np.int32]
    gates: dict[int, Gate]
    cell_s: float
    slowdown: float = 1.0
    clock0: float = 0.0
    mult: list[float] = field(default_factory=list, compare=False)

    def __post_init__(self) -> None:
        if not self.mult:
            occ = {g.id: g.rates.occupancy for g in self.gates.values()}
            flat = self.labels.reshape(-1).tolist()
            self.mult.extend(1.0 + self.slowdown * occ.get(k, 0.0) if k else 1.0 for k in flat)


def build_graph(
    data: NDArray[np.int8],
    labels: NDArray[np.int32],
    gates: Sequence[Gate],
    *,
    resolution: float,
    speed: float,
    allow_unknown: bool = False,
    slowdown: float = 1.0,
    clearance_cells: int = 0,
    core: NDArray[np.bool_] | None = None,
    clock0: float = 0.0,
) -> Graph:
    """The grid graph of a map.

    Args:
        data: occupancy 0..100, -1 unknown, shape (H, W), row 0 = lowest y.
        labels: dynamic area id per cell (0 none), same shape.
        gates: one per area id in ``labels`` that may be crossed; cells of an area without a gate
            are treated by their occupancy.
        resolution: m per cell.
        speed: m/s at full speed.
        allow_unknown: unknown cells (and cells between the thresholds) are passable.
        slowdown: travel time in a dynamic area is multiplied by 1 + slowdown·π.
        clearance_cells: static obstacles grow by this many cells (the robot's radius).
        clock0: the departure's time of day (s), for gates with time-of-day slots.
        core: the cells of the dynamic areas themselves (default: every gate cell).  The grown
            obstacles do not cover them and travel through them is slowed down; the cells a
            gate grew over (``dynmap_cli.gates.grow_gates``) keep the clearance and full speed.
    """
    occ = data.astype(np.float64) / 100.0
    known = data >= 0
    ids = np.array(sorted(g.id for g in gates), dtype=np.int32)
    in_gate = np.isin(labels, ids) if ids.size else np.zeros(labels.shape, bool)
    occupied = known & (occ > OCCUPIED_THRESH) & ~in_gate
    if clearance_cells > 0:
        disk = np.hypot(*np.mgrid[-clearance_cells : clearance_cells + 1, -clearance_cells : clearance_cells + 1])
        keep = in_gate if core is None else in_gate & core
        occupied = ndimage.binary_dilation(occupied, structure=disk <= clearance_cells + 1e-9) & ~keep
    free = known & (occ < FREE_THRESH)
    passable = ~occupied & (in_gate | free | (allow_unknown & ~(known & (occ > OCCUPIED_THRESH))))
    lab = np.where(in_gate, labels, 0).astype(np.int32)
    mult: list[float] = []
    if core is not None:
        pi = {g.id: g.rates.occupancy for g in gates}
        slow = np.where(core, lab, 0).reshape(-1).tolist()
        mult = [1.0 + slowdown * pi.get(k, 0.0) if k else 1.0 for k in slow]
    return Graph(
        passable=np.asarray(passable),
        labels=lab,
        gates={g.id: g for g in gates},
        cell_s=resolution / speed,
        slowdown=slowdown,
        clock0=clock0,
        mult=mult,
    )


@dataclass(frozen=True)
class Plan:
    """A path found: cells (row, col) from start to goal, expected time (s), P(all gates open), crossings."""

    cells: list[tuple[int, int]]
    expected_time: float
    travel_time: float
    p_all_open: float
    crossings: list[Crossing]


def _edge(graph: Graph, u: int, v: int, length: float, t: float) -> tuple[float, Crossing | None]:
    """Travel time u -> v (at ``t``) and the crossing paid on entering a gate."""
    travel = length * graph.cell_s * 0.5 * (graph.mult[u] + graph.mult[v])
    width = graph.labels.shape[1]
    lv = int(graph.labels[v // width, v % width])
    if lv and lv != int(graph.labels[u // width, u % width]):
        return travel, crossing(graph.gates[lv], t + travel, graph.clock0)
    return travel, None


def neighbours(graph: Graph, u: int) -> list[tuple[int, float]]:
    """Passable 8-neighbours of flat cell ``u`` and the step length in cells; no corner cutting."""
    h, w = graph.passable.shape
    r, c = divmod(u, w)
    ok = graph.passable
    out = []
    for dr, dc, length in _STEPS:
        rr, cc = r + dr, c + dc
        if not (0 <= rr < h and 0 <= cc < w) or not ok[rr, cc]:
            continue
        if dr and dc and not (ok[r + dr, c] and ok[r, c + dc]):
            continue
        out.append((rr * w + cc, length))
    return out


def evaluate(graph: Graph, cells: Sequence[tuple[int, int]]) -> Plan:
    """Expected time, travel time, P(all open) and crossings of a given path of adjacent cells."""
    w = graph.passable.shape[1]
    t = travel_sum = 0.0
    p_open = 1.0
    crossings = []
    for (r0, c0), (r1, c1) in itertools.pairwise(cells):
        length = SQRT2 if (r0 != r1 and c0 != c1) else 1.0
        travel, cr = _edge(graph, r0 * w + c0, r1 * w + c1, length, t)
        t += travel
        travel_sum += travel
        if cr is not None:
            crossings.append(cr)
            p_open *= 1.0 - cr.p_blocked
            t += cr.delay
    return Plan(list(cells), t, travel_sum, p_open, crossings)


def search(
    graph: Graph,
    start: tuple[int, int],
    goal: tuple[int, int],
    *,
    criterion: str = "time",
    closed_gates: frozenset[int] = frozenset(),
) -> Plan | None:
    """A* from ``start`` to ``goal`` (row, col); ``None`` when no path exists.

    ``time``: least expected time (exact: arrival times are FIFO, the heuristic is the
    straight-line time at full speed).  ``probability``: greatest P(all gates open),
    ties broken by expected time.  ``closed_gates``: gates treated as walls (detours).
    """
    w = graph.passable.shape[1]
    s, g = start[0] * w + start[1], goal[0] * w + goal[1]
    gr, gc = goal
    cell_s = graph.cell_s
    labels = graph.labels.reshape(-1)

    def heur(v: int) -> float:
        r, c = divmod(v, w)
        dr, dc = abs(r - gr), abs(c - gc)
        return float(cell_s * (SQRT2 * min(dr, dc) + abs(dr - dc)))

    best: dict[int, tuple[float, float]] = {s: (0.0, 0.0)}
    parent: dict[int, int] = {}
    heap: list[tuple[float, float, float, int]] = [(0.0, heur(s), 0.0, s)]
    done: set[int] = set()
    prob = criterion == "probability"
    while heap:
        k0, _f, t, u = heapq.heappop(heap)
        if u in done:
            continue
        done.add(u)
        if u == g:
            break
        for v, length in neighbours(graph, u):
            if v in done or (labels[v] and int(labels[v]) in closed_gates):
                continue
            travel, cr = _edge(graph, u, v, length, t)
            tv = t + travel
            kv = k0
            if cr is not None:
                if not math.isfinite(cr.delay):
                    continue
                tv += cr.delay
                if prob:
                    if cr.p_blocked >= 1.0:
                        continue
                    kv += -math.log1p(-cr.p_blocked)
            key = (kv, tv) if prob else (0.0, tv)
            if v not in best or key < best[v]:
                best[v] = key
                parent[v] = u
                heapq.heappush(heap, (key[0], tv + heur(v), tv, v))
    if g not in done:
        return None
    path = [g]
    while path[-1] != s:
        path.append(parent[path[-1]])
    return evaluate(graph, [divmod(v, w) for v in reversed(path)])


def gate_from_area(area: Any, counts: tuple[float, float, float, float] | None = None) -> Gate:
    """A gate from a :class:`dynmap_cli.core.areas.Area` and its per-cell statistics.

    ``counts``: (n_entry, t_free, n_exit, t_occ) of the area's median cell (Markov
    maps): λe, λx with their 90 % Gamma-posterior intervals and the posterior wait; λe is
    ``PRIOR_SHAPE`` / t_free where no entry was seen.  An area that saw changes across gaps
    (its posterior holds ``expected_wait_s``) takes the area's own pooled estimates instead.
    Without (thesis maps): π = the area's mean occupancy, the wait = its time until change.
    """
    post = getattr(area, "posterior", None) or {}
    if area.lambda_e is not None and area.lambda_x is not None and "expected_wait_s" in post:
        # changes seen across gaps: the area's pooled estimate from both kinds of evidence, as ``dynmap areas``
        # reports it (posterior medians, their intervals, E[1/λx] of that posterior)
        (le, e_lo, e_hi), (lx, x_lo, x_hi) = area.lambda_e, area.lambda_x
        plugin = post.get("wait_1_over_mean_rate_s")
        rates = Rates(
            le,
            lx,
            post["n_exit"],
            post["t_occ_s"],
            wait_s=float(post["expected_wait_s"]),
            plugin_wait_s=None if plugin is None else float(plugin),
        )
        return Gate(area.id, area.kind, area.cells, rates, ((e_lo, e_hi), (x_lo, x_hi)))
    if counts is not None and area.lambda_e is not None:
        ne, t_free, nx, t_occ = counts
        e = pooled_rate(ne, t_free)
        x = pooled_rate(nx, t_occ)
        lx = x[0] if math.isfinite(x[0]) else 0.0
        # no entry seen in t_free s: the prior's PRIOR_SHAPE / t_free, not 0 (a gate seen open is not never blocked)
        le = e[0] if math.isfinite(e[0]) and e[0] > 0 else (PRIOR_SHAPE / t_free if t_free > 0 and lx > 0 else 0.0)
        return Gate(area.id, area.kind, area.cells, Rates(le, lx, nx, t_occ), ((e[1], e[2]), (x[1], x[2])))
    pi = float(area.mean_occupancy) if area.mean_occupancy is not None else 0.0
    pi = min(max(pi, 0.0), 1.0)
    wait = float(area.time_until_change_s)
    if pi >= 1.0 or not wait > 0:
        return Gate(area.id, area.kind, area.cells, Rates(1.0 if pi > 0 else 0.0, 0.0, wait_s=math.inf))
    # π = λe / (λe + λx) with λx = 1 / wait gives λe = π / ((1 - π)·wait)
    return Gate(area.id, area.kind, area.cells, Rates(pi / ((1.0 - pi) * wait), 1.0 / wait, wait_s=wait))


def with_observation(gate: Gate, closed: bool, t: float) -> Gate:
    """The gate after it was seen ``closed`` (or open) at plan time ``t``."""
    return replace(gate, observation=Observation(closed, t))


def detours(graph: Graph, plan: Plan, start: tuple[int, int], goal: tuple[int, int]) -> dict[int, Plan | None]:
    """For each gate the plan crosses, the best time plan that avoids it (``None``: no other way)."""
    out: dict[int, Plan | None] = {}
    for cr in plan.crossings:
        if cr.gate not in out:
            out[cr.gate] = search(graph, start, goal, criterion="time", closed_gates=frozenset({cr.gate}))
    return out
