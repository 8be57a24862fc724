"""EventLog: the groups a checkpoint stores come back as they were recorded."""

from __future__ import annotations

import numpy as np

from dynmap_cli.core.estimator import EventLog


def test_grouped_gives_one_stamp_and_size_per_group_and_prepend_restores_them() -> None:
    log = EventLog([(5, np.array([0.25, 0.75], np.float32), np.array([0.25, 0.25], np.float32))])
    log.parts.append((9, np.array([1.25], np.float32), np.array([0.75], np.float32)))
    t, sizes, x, y = log.grouped()
    assert t.tolist() == [5, 9]
    assert t.dtype == np.int64
    assert sizes.tolist() == [2, 1]
    assert sizes.dtype == np.int64
    assert x.tolist() == [0.25, 0.75, 1.25]
    assert x.dtype == np.float32
    assert y.tolist() == [0.25, 0.25, 0.75]
    assert y.dtype == np.float32
    later = EventLog([(12, np.array([0.5], np.float32), np.array([0.5], np.float32))])
    later.prepend(log.parts)
    assert later.grouped()[0].tolist() == [5, 9, 12]
    assert later.arrays()[0].tolist() == [5, 5, 9, 12]


def test_an_empty_log_groups_to_empty_arrays_of_the_stored_types() -> None:
    t, sizes, x, y = EventLog().grouped()
    assert (t.size, sizes.size, x.size, y.size) == (0, 0, 0, 0)
    assert [a.dtype.name for a in (t, sizes, x, y)] == ["int64", "int64", "float32", "float32"]
