"""The planner's core: gate delays, FIFO, and the search against brute force on small random maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynmap_cli.core.plan import (
    Gate,
    Graph,
    Observation,
    Rates,
    build_graph,
    crossing,
    evaluate,
    neighbours,
    p_blocked,
    search,
)


def _gate(gid: int, le: float, lx: float, n: float = 20.0, obs: Observation | None = None) -> Gate:
    return Gate(gid, "door-like", 4, Rates(le, lx, n, n / lx), observation=obs)


def test_posterior_wait_is_above_one_over_the_mean_rate() -> None:
    r = Rates(0.01, 0.02, 3.0, 150.0)
    assert r.expected_wait == pytest.approx(150.0 / 2.5)
    assert r.plugin_wait == pytest.approx(150.0 / 3.5)
    assert r.expected_wait > r.plugin_wait
    assert math.isinf(Rates(0.01, 0.02, 0.0, 150.0).expected_wait)  # no exit seen: no finite mean


def test_transition_probability_after_an_observation() -> None:
    le, lx = 0.02, 0.03
    pi = le / (le + lx)
    closed = _gate(1, le, lx, obs=Observation(True, 0.0))
    opened = _gate(1, le, lx, obs=Observation(False, 0.0))
    assert p_blocked(closed, 0.0) == pytest.approx(1.0)
    assert p_blocked(opened, 0.0) == pytest.approx(0.0)
    for t in (1.0, 10.0, 100.0):
        decay = math.exp(-(le + lx) * t)
        assert p_blocked(closed, t) == pytest.approx(pi + (1 - pi) * decay)
        assert p_blocked(opened, t) == pytest.approx(pi - pi * decay)
    assert p_blocked(_gate(1, le, lx), 5.0) == pytest.approx(pi)


@given(
    le=st.floats(0.001, 1.0),
    lx=st.floats(0.001, 1.0),
    n=st.floats(0.6, 50.0),
    closed=st.booleans(),
    t_obs=st.floats(-50.0, 50.0),
    t=st.floats(-20.0, 100.0),
    dt=st.floats(0.0, 30.0),
)
def test_completion_time_never_decreases_with_arrival(
    le: float, lx: float, n: float, closed: bool, t_obs: float, t: float, dt: float
) -> None:
    """FIFO: arriving later never lets the robot pass earlier (what keeps Dijkstra exact)."""
    g = _gate(1, le, lx, n=n, obs=Observation(closed, t_obs))
    a, b = crossing(g, t), crossing(g, t + dt)
    assert t + a.delay <= t + dt + b.delay + 1e-9
    assert a.delay >= 0.0


def test_gate_slots_pick_the_arrival_slot() -> None:
    night, day = Rates(0.001, 0.1, 10, 100), Rates(0.1, 0.01, 10, 1000)
    g = Gate(1, "door-like", 4, Rates(0.05, 0.05, 10, 200), slots=(night, day), slot_s=12 * 3600.0)
    assert g.rates_at(3600.0) is night
    assert g.rates_at(13 * 3600.0) is day
    assert p_blocked(g, 0.0, clock0=13 * 3600.0) == pytest.approx(day.occupancy)
    assert p_blocked(g, 12 * 3600.0, clock0=13 * 3600.0) == pytest.approx(night.occupancy)


def _all_paths(graph: Graph, s: int, g: int) -> list[list[int]]:
    paths: list[list[int]] = []
    stack = [(s, [s])]
    while stack:
        u, path = stack.pop()
        if u == g:
            paths.append(path)
            continue
        for v, _ in neighbours(graph, u):
            if v not in path:
                stack.append((v, [*path, v]))
    return paths


@st.composite
def small_maps(draw: st.DrawFn) -> tuple[Graph, tuple[int, int], tuple[int, int]]:
    h = draw(st.integers(2, 3))
    w = draw(st.integers(3, 4))
    cells = h * w
    kinds = draw(st.lists(st.sampled_from([0, 0, 100, 1, 2]), min_size=cells, max_size=cells))
    grid = np.array(kinds).reshape(h, w)
    data = np.where(grid == 100, 100, 0).astype(np.int8)
    labels = np.where((grid == 1) | (grid == 2), grid, 0).astype(np.int32)
    gates = []
    for gid in (1, 2):
        le = draw(st.floats(0.005, 0.5))
        lx = draw(st.floats(0.005, 0.5))
        obs = draw(st.none() | st.builds(Observation, st.booleans(), st.floats(-10.0, 20.0)))
        gates.append(_gate(gid, le, lx, n=draw(st.floats(1.0, 30.0)), obs=obs))
    start = (0, 0)
    goal = (h - 1, w - 1)
    data[start] = data[goal] = 0
    labels[start] = 0
    graph = build_graph(
        data, labels, gates, resolution=1.0, speed=draw(st.floats(0.2, 2.0)), slowdown=draw(st.floats(0.0, 2.0))
    )
    return graph, start, goal


@settings(max_examples=150, deadline=None)
@given(small_maps())
def test_planned_cost_is_the_least_of_all_paths(case: tuple[Graph, tuple[int, int], tuple[int, int]]) -> None:
    graph, start, goal = case
    w = graph.passable.shape[1]
    paths = _all_paths(graph, start[0] * w + start[1], goal[0] * w + goal[1])
    plan = search(graph, start, goal)
    costs = [evaluate(graph, [divmod(v, w) for v in p]).expected_time for p in paths]
    finite = [c for c in costs if math.isfinite(c)]
    if not finite:
        assert plan is None
        return
    assert plan is not None
    assert plan.expected_time <= min(finite) + 1e-9
    assert evaluate(graph, plan.cells).expected_time == pytest.approx(plan.expected_time)
    if all(g.observation is None for g in graph.gates.values()):
        # P(blocked) does not depend on the arrival time: the probability criterion is exact too
        prob = search(graph, start, goal, criterion="probability")
        assert prob is not None
        best_p = max(evaluate(graph, [divmod(v, w) for v in p]).p_all_open for p in paths)
        assert prob.p_all_open == pytest.approx(best_p)


def test_walls_and_unknown_block_and_gates_pass() -> None:
    data = np.array([[0, 100, 0], [0, -1, 0], [0, 70, 0]], np.int8)
    labels = np.array([[0, 0, 0], [0, 0, 0], [0, 1, 0]], np.int32)
    g = build_graph(data, labels, [_gate(1, 0.01, 0.1)], resolution=0.1, speed=1.0)
    assert not g.passable[0, 1]
    assert not g.passable[1, 1]
    assert g.passable[2, 1]
    g2 = build_graph(data, labels, [_gate(1, 0.01, 0.1)], resolution=0.1, speed=1.0, allow_unknown=True)
    assert g2.passable[1, 1]
    assert not g2.passable[0, 1]
    plan = search(g, (0, 0), (0, 2))
    assert plan is not None
    assert [c.gate for c in plan.crossings] == [1]  # through the gate in the bottom row
    assert plan.p_all_open == pytest.approx(1 - 0.01 / 0.11)
