"""The ray traversal on a second thread (core/sidework.py): the same map, errors raised, a thread per process."""

from __future__ import annotations

import math
import multiprocessing
import os
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from dynmap_cli.core import mapper as mapper_module
from dynmap_cli.core import sidework
from dynmap_cli.core.estimator import ThesisParams
from dynmap_cli.core.mapper import RAYS_QUEUED, Mapper, MapperParams
from dynmap_cli.core.markov import MarkovEstimator, MarkovParams
from dynmap_cli.core.occupancy import trace_rays
from dynmap_cli.core.thesis import ThesisEstimator


@pytest.fixture(autouse=True)
def _default_switch() -> Iterator[None]:
    yield
    sidework.set_enabled(None)


def _room_ranges(pos: tuple[float, float], angles: np.ndarray, t: int) -> np.ndarray:
    """A 6 x 4 m room whose east wall has a door that opens and closes; ranges from ``pos``."""
    out = np.empty(angles.size, np.float32)
    door_open = (t // 7) % 2 == 1
    for i, a in enumerate(angles):
        dx, dy = math.cos(a), math.sin(a)
        best = math.inf
        for wall, bound in ((-3.0, "x"), (3.0, "x"), (-2.0, "y"), (2.0, "y")):
            d = dx if bound == "x" else dy
            p = pos[0] if bound == "x" else pos[1]
            if abs(d) < 1e-9:
                continue
            s = (wall - p) / d
            if s <= 0:
                continue
            other = pos[1] + s * dy if bound == "x" else pos[0] + s * dx
            if wall == 3.0 and bound == "x" and door_open and -0.5 < other < 0.5:
                continue  # through the open door: no return
            best = min(best, s)
        out[i] = best
    return out


def _run(estimator: Any, *, side: bool) -> Mapper:
    sidework.set_enabled(side)
    m = Mapper(MapperParams(resolution=0.05, no_return_range=4.0), estimator)
    beams = np.linspace(-math.pi, math.pi, 361, endpoint=False)
    for t in range(80):
        pos = (1.5 * math.cos(t / 13), 1.0 * math.sin(t / 11))
        angles = beams + 0.01 * t
        m.add_scan(t * 200_000_000, pos, angles, _room_ranges(pos, angles, t), 0.05, 8.0)
    return m


@pytest.mark.parametrize("make", [lambda: MarkovEstimator(MarkovParams()), lambda: ThesisEstimator(ThesisParams())])
def test_the_second_thread_gives_the_same_map_bit_for_bit(make: Any) -> None:
    one = _run(make(), side=False)
    two = _run(make(), side=True)
    assert one.state is not None
    assert two.state is not None
    assert (one.side_scans, two.side_scans) == (0, 80)  # on one thread, then every traversal on the second
    assert one.state.layers.keys() == two.state.layers.keys()
    for name, layer in one.state.layers.items():
        assert np.array_equal(layer, two.state.layers[name]), name
    assert int(one.state.layers["ray_visits"].sum()) > 0
    a, b = one.result(), two.result()
    for name in ("data", "dynamic", "ray_logodds", "ray_passes"):
        assert np.array_equal(a.layers[name], b.layers[name]), name


def _gated_mapper(monkeypatch: pytest.MonkeyPatch) -> tuple[threading.Event, Mapper, np.ndarray]:
    """A mapper on the second thread whose traversals wait until the event is set (at most 5 s)."""
    gate = threading.Event()

    def slow(*args: Any) -> None:
        gate.wait(5)
        trace_rays(*args)

    monkeypatch.setattr(mapper_module, "trace_rays", slow)
    sidework.set_enabled(True)
    m = Mapper(MapperParams(resolution=0.05, no_return_range=4.0), MarkovEstimator(MarkovParams()))
    return gate, m, np.linspace(-math.pi, math.pi, 361, endpoint=False)


def test_a_traversal_still_running_is_waited_for_before_the_layers_are_read(monkeypatch: pytest.MonkeyPatch) -> None:
    gate, m, angles = _gated_mapper(monkeypatch)
    m.add_scan(0, (0.0, 0.0), angles, _room_ranges((0.0, 0.0), angles, 0), 0.05, 8.0)
    jobs = list(m._rays)
    assert len(jobs) == 1
    assert not jobs[0].done()  # the traversal has not run yet
    threading.Timer(0.2, gate.set).start()
    state = m.state  # waits for it
    assert state is not None
    assert jobs[0].done()
    assert not m._rays
    assert int(state.layers["ray_hits"].sum()) > 0


def test_the_queue_of_traversals_stays_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    gate, m, angles = _gated_mapper(monkeypatch)
    threading.Timer(0.5, gate.set).start()
    most = 0
    for t in range(3 * RAYS_QUEUED):  # the traversals wait at the gate: the scans past the bound wait for them
        m.add_scan(t * 100_000_000, (0.0, 0.0), angles, _room_ranges((0.0, 0.0), angles, t), 0.05, 8.0)
        most = max(most, len(m._rays))
    assert most == RAYS_QUEUED
    assert m.state is not None
    assert not m._rays


def test_an_error_of_the_traversal_is_raised_where_the_layers_are_read(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*_args: Any) -> None:
        raise RuntimeError("traversal failed")

    monkeypatch.setattr(mapper_module, "trace_rays", broken)
    sidework.set_enabled(True)
    m = Mapper(MapperParams(resolution=0.05, no_return_range=4.0), MarkovEstimator(MarkovParams()))
    angles = np.linspace(-math.pi, math.pi, 361, endpoint=False)
    m.add_scan(0, (0.0, 0.0), angles, _room_ranges((0.0, 0.0), angles, 0), 0.05, 8.0)
    with pytest.raises(RuntimeError, match="traversal failed"):
        _ = m.state
    assert m.state is not None  # raised once; the state itself is there


def test_without_the_second_thread_the_traversal_runs_in_place() -> None:
    sidework.set_enabled(False)
    m = Mapper(MapperParams(resolution=0.05, no_return_range=4.0), MarkovEstimator(MarkovParams()))
    angles = np.linspace(-math.pi, math.pi, 361, endpoint=False)
    m.add_scan(0, (0.0, 0.0), angles, _room_ranges((0.0, 0.0), angles, 0), 0.05, 8.0)
    assert not m._rays
    assert m.side_scans == 0
    live = m._state  # read without waiting: the rays are in already
    assert live is not None
    assert int(live.layers["ray_hits"].sum()) > 0
    assert sidework.submit(len, "x") is None


def test_the_default_follows_the_cpus_the_process_may_use(monkeypatch: pytest.MonkeyPatch) -> None:
    sidework.set_enabled(None)
    monkeypatch.setattr(sidework, "usable_cpus", lambda: 1)
    assert not sidework.enabled()
    monkeypatch.setattr(sidework, "usable_cpus", lambda: 2)
    assert sidework.enabled()
    if hasattr(os, "sched_getaffinity"):
        monkeypatch.undo()
        assert sidework.usable_cpus() == len(os.sched_getaffinity(0))


def _child_submits(conn: Any) -> None:
    sidework.set_enabled(True)
    job = sidework.submit(os.getpid)
    conn.send(None if job is None else job.result(timeout=10))
    conn.close()


@pytest.mark.skipif("fork" not in multiprocessing.get_all_start_methods(), reason="needs the fork start method")
def test_a_forked_child_gets_its_own_thread() -> None:
    sidework.set_enabled(True)
    job = sidework.submit(os.getpid)
    assert job is not None
    assert job.result(timeout=10) == os.getpid()  # the parent's thread exists now
    ctx = multiprocessing.get_context("fork")
    ours, theirs = ctx.Pipe()
    proc = ctx.Process(target=_child_submits, args=(theirs,))
    proc.start()
    assert ours.poll(20), "the child's work never ran (it waited on the parent's thread)"
    assert ours.recv() == proc.pid
    proc.join(10)
    assert proc.exitcode == 0


def test_a_batch_job_can_keep_its_process_on_one_thread(tmp_path: Any) -> None:
    from dynmap_cli.commands.batch import STATUS_FAILED, Job, run_job

    sidework.set_enabled(True)
    job = Job("missing", str(tmp_path / "missing.bag"), str(tmp_path / "out"))
    entry = run_job(job, {}, overwrite=True, side=False)  # as a Dask worker runs it
    assert entry.status == STATUS_FAILED
    assert not sidework.enabled()
