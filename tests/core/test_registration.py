"""The correlative matcher of ``--refine-poses``."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dynmap_cli.core.registration import (
    HitMap,
    PoseRefiner,
    RefineParams,
    _lookup_logquad,
    search,
    search_reference,
)


def _room_scan(pose: tuple[float, float, float], n: int = 360) -> tuple[np.ndarray, np.ndarray]:
    """Ranges of a sensor at ``pose`` in an L-shaped room (walls x = 0, x = 6, y = 0, y = 4, a pillar)."""
    x, y, th = pose
    local = -math.pi + np.arange(n) * (2 * math.pi / n)
    r = np.full(n, np.inf)
    for k, a in enumerate(local + th):
        c, s = math.cos(a), math.sin(a)
        best = math.inf
        for wall, along in ((0.0, "x"), (6.0, "x"), (0.0, "y"), (4.0, "y")):
            d = (wall - (x if along == "x" else y)) / (c if along == "x" else s) if (c if along == "x" else s) else -1
            if d > 0:
                best = min(best, d)
        # a square pillar 1.0..1.6 x 2.5..3.0 that breaks the symmetry
        for t in np.arange(0.0, best, 0.01):
            px, py = x + c * t, y + s * t
            if 1.0 <= px <= 1.6 and 2.5 <= py <= 3.0:
                best = t
                break
        r[k] = best
    return local, r


@settings(max_examples=20, deadline=None)
@given(
    dx=st.floats(-0.1, 0.1),
    dy=st.floats(-0.1, 0.1),
    yaw=st.floats(-math.pi, math.pi),
    seed=st.integers(0, 1000),
)
def test_kernel_matches_numpy_reference(dx: float, dy: float, yaw: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    fld = rng.random((40, 50)).astype(np.float32)
    px, py = rng.uniform(-1.0, 1.0, 30), rng.uniform(-1.0, 1.0, 30)
    pose = (1.2 + dx, 1.0 + dy, yaw)
    xs = np.array([-0.05, 0.0, 0.05])
    ths = np.array([-0.01, 0.0, 0.02])
    prior = np.array([1.2, 1.0, yaw, 0.3, 0.05, 0.01])
    a = search(fld, 0.1, -0.2, 0.05, px, py, *pose, xs, xs, ths, prior)
    b = search_reference(fld, 0.1, -0.2, 0.05, px, py, pose, xs, xs, ths, prior)
    assert a == pytest.approx(b, rel=1e-4, abs=1e-4)
    log = np.log(fld * 0.9 + 0.05).astype(np.float32)  # a log field: the log-quadratic lookups
    a = search(log, 0.1, -0.2, 0.05, px, py, *pose, xs, xs, ths, prior, True)
    b = search_reference(log, 0.1, -0.2, 0.05, px, py, pose, xs, xs, ths, prior, True)
    assert a == pytest.approx(b, rel=1e-4, abs=1e-4)


def test_each_hit_adds_a_unit_gaussian_where_it_is() -> None:
    m = HitMap(0.1, (2.0, 0.5))
    m.add(np.array([1.05, 1.1237]), np.array([2.05, 2.0311]))  # a cell centre, and a point off the centres
    (coarse, fine), _ox, _oy = m.window(1.0, 2.0, 2.0)
    assert coarse.sum() == pytest.approx(2.0, rel=0.01)  # unit integral (cells), cut at 3 sigma
    assert fine.sum() == pytest.approx(2.0, rel=0.05)  # 0.5 cells: the samples of a narrow Gaussian sum to 1.03


@pytest.mark.parametrize(("x", "y"), [(3.0137, 1.0), (3.025, 1.0), (3.05, 1.0), (3.0, 1.0), (2.99, 1.0)])
def test_the_fine_field_peaks_where_the_wall_is_not_at_a_cell_centre(x: float, y: float) -> None:
    # a straight wall along y at x: many hits; the log-quadratic lookup of the fine field peaks at x,
    # wherever x lies between the cell centres (a bilinear lookup peaks at the nearest centre)
    ref = PoseRefiner(RefineParams(resolution=0.05))
    ys = np.linspace(y - 1.0, y + 1.0, 401)
    ref.hits.add(np.full(ys.size, x), ys)
    fld = ref._make_field(x, y, 2.0)
    assert fld is not None
    xs = np.linspace(x - 0.03, x + 0.03, 601)
    vals = [_lookup_logquad(fld.fine_log, (v - fld.ox) / 0.05, (y - fld.oy) / 0.05) for v in xs]
    assert abs(xs[int(np.argmax(vals))] - x) < 0.0005


def test_a_shifted_scan_is_brought_back() -> None:
    ref = PoseRefiner(RefineParams(min_scans=3, prior_weight=0.0))
    true = (3.0, 1.5, 0.3)
    local, r = _room_scan(true)
    for _ in range(3):
        assert ref.refine(true, local, r, 0.05, 30.0) == true
    wrong = (true[0] + 0.06, true[1] - 0.04, true[2] + math.radians(1.5))
    got = ref.refine(wrong, local, r, 0.05, 30.0)
    assert math.hypot(got[0] - true[0], got[1] - true[1]) < 0.025  # from 7.2 cm to within half a cell
    assert abs(got[2] - true[2]) < math.radians(0.2)
    s = ref.corrections.summary()
    assert s["scans_refined"] == 1
    assert s["scans_kept"] == {"first scans of the map": 3}
    tr = s["translation_m"]
    assert isinstance(tr, dict)
    assert 0.05 < tr["max"] < 0.09


def test_the_prior_pulls_towards_the_input_pose() -> None:
    true = (3.0, 1.5, 0.3)
    local, r = _room_scan(true)
    wrong = (true[0] + 0.06, true[1] - 0.04, true[2] + math.radians(1.5))
    errors = []
    for weight in (0.0, 0.05, 1.0):
        ref = PoseRefiner(RefineParams(prior_weight=weight))
        for _ in range(3):
            ref.refine(true, local, r, 0.05, 30.0)
        got = ref.refine(wrong, local, r, 0.05, 30.0)
        errors.append(math.hypot(got[0] - true[0], got[1] - true[1]))
    assert errors[0] < errors[1] < errors[2]
    assert errors[1] < 0.5 * math.hypot(0.06, 0.04)


def _jittered_room(seed: int, scans: int = 24) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """(true pose, input pose) pairs along a path through the room, the input off as a localiser's (3 cm, 0.5 deg)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(scans):
        true = (2.0 + 2.0 * i / scans, 1.2 + 0.8 * math.sin(i / 5), 0.1 * i)
        err = rng.normal(0.0, [0.03, 0.03, math.radians(0.5)])
        out.append((true, (true[0] + err[0], true[1] + err[1], true[2] + err[2])))
    return out


def test_matching_against_the_map_of_the_whole_log_undoes_a_localisers_jitter() -> None:
    poses = _jittered_room(3)
    scans = [_room_scan(true, 180) for true, _ in poses]
    fixed = PoseRefiner()
    for (_true, inp), (local, r) in zip(poses, scans, strict=True):
        fixed.add_reference(inp, local, r, 0.05, 30.0)
    fixed.freeze()
    assert fixed.reference_scans == len(poses)
    so_far = PoseRefiner()
    err: dict[str, list[float]] = {"input": [], "fixed": [], "so far": []}
    for (true, inp), (local, r) in zip(poses, scans, strict=True):
        for name, ref in (("fixed", fixed), ("so far", so_far)):
            got = ref.refine(inp, local, r, 0.05, 30.0)
            err[name].append(math.hypot(got[0] - true[0], got[1] - true[1]))
        err["input"].append(math.hypot(inp[0] - true[0], inp[1] - true[1]))
    med = {k: float(np.median(v)) for k, v in err.items()}
    assert med["fixed"] < 0.4 * med["input"]
    assert med["fixed"] < med["so far"]
    assert fixed.corrections.kept == {}  # no scan waits for a map: the map is there from the first scan
