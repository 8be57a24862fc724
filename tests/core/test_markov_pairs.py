"""Observation pairs across gaps (docs/markov.md, "Revisits"): the estimate, and merge, resume and split visits."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy import stats

from dynmap_cli.cli import main
from dynmap_cli.commands.merge import merge_maps
from dynmap_cli.core.markov.moved import REMOVED, moved_layer
from dynmap_cli.core.markov.pairs import MISFIT_LR, NB, add_pairs, gap_bin, pair_misfit, pair_rates, pair_stats
from dynmap_cli.core.markov.posterior import mean_time_until_change
from dynmap_cli.core.merge import ADDITIVE
from dynmap_cli.core.state import GAP_EDGES_S, HEAD_TAIL, LAYERS, MOVED_TIMES, PAIR_LAYERS
from dynmap_cli.io.mapfile import load_map


def _chain_pairs(le: float, lx: float, gap: float, n: int, seed: int) -> tuple[np.ndarray, int, int]:
    """Pairs of states of a two-state chain sampled every ``gap`` s (exact transition law)."""
    rng = np.random.default_rng(seed)
    k = le + lx
    pi = le / k
    e = np.exp(-k * gap)
    states = np.empty(n + 1, np.int64)
    states[0] = 1
    for i in range(n):
        p_occ = pi + (states[i] - pi) * e
        states[i + 1] = int(rng.random() < p_occ)
    return states, int(np.sum(states[:-1] != states[1:])), n


def test_gap_bins_have_their_lower_edges() -> None:
    edges = np.asarray([round(e * 1e9) for e in GAP_EDGES_S], np.int64)
    assert list(gap_bin(edges)) == list(range(NB))
    assert list(gap_bin(edges[1:] - 1)) == list(range(NB - 1))
    assert gap_bin(np.asarray([10**15], np.int64))[0] == NB - 1


@pytest.mark.parametrize(("le", "lx", "gap"), [(1 / 120, 1 / 240, 90.0), (1 / 600, 1 / 600, 90.0), (0.01, 0.05, 30.0)])
def test_rates_are_recovered_from_pairs_alone(le: float, lx: float, gap: float) -> None:
    """Only revisits, no small-gap statistics: the rates come back within 15 %, inside their 90 % intervals."""
    states, _changes, n = _chain_pairs(le, lx, gap, 4000, seed=3)
    layers = {name: np.zeros(1, dtype) for name, (dtype, _fill) in PAIR_LAYERS.items()}
    gaps = np.full(n, round(gap * 1e9), np.int64)
    add_pairs(layers, np.zeros(n, np.int64), states[:-1], states[1:], gaps)
    counts, mean_gap = pair_stats(layers)
    assert counts.sum() == n
    z = np.zeros(1)
    est = pair_rates(z, z, z, z, counts, mean_gap)[0]
    assert est[0] == pytest.approx(le, rel=0.15)
    assert est[1] == pytest.approx(lx, rel=0.15)
    assert est[2] < le < est[3]
    assert est[4] < lx < est[5]


def test_pairs_and_small_gap_statistics_combine() -> None:
    """Watching continuously (n / T) and the pairs of the same chain agree: the joint estimate sits between."""
    le, lx = 1 / 50, 1 / 100
    states, _c, n = _chain_pairs(le, lx, 60.0, 3000, seed=5)
    layers = {name: np.zeros(1, dtype) for name, (dtype, _fill) in PAIR_LAYERS.items()}
    add_pairs(layers, np.zeros(n, np.int64), states[:-1], states[1:], np.full(n, 60 * 10**9, np.int64))
    counts, mean_gap = pair_stats(layers)
    one = np.ones(1)
    # 40 entries in 2000 s free and 20 exits in 2000 s occupied: exactly the true rates
    est = pair_rates(40 * one, 20 * one, 2000 * one, 2000 * one, counts, mean_gap)[0]
    assert est[0] == pytest.approx(le, rel=0.15)
    assert est[1] == pytest.approx(lx, rel=0.15)


def _watched_with_gaps(
    changes: np.ndarray, end: float, windows: tuple[tuple[float, float], ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The statistics of one cell watched in a repeating schedule of (watched s, gap s), as the kernel keeps them.

    ``changes``: the times the cell changed (it starts occupied).  Watched time goes to T_free or T_occ
    and a change inside a watched stretch is counted; each gap gives one pair of the states at its two
    ends.  Returns n_entry, n_exit, T_free, T_occ (shape (1,)) and the pair counts and mean gaps.
    """

    def state(t: float) -> int:
        return 1 - int(np.searchsorted(changes, t, side="right")) % 2

    ne = nx = 0
    tf = to = 0.0
    before: list[int] = []
    after: list[int] = []
    gaps: list[int] = []
    t, k = 0.0, 0
    while True:
        watch, gap = windows[k % len(windows)]
        stop = min(t + watch, end)
        inside = changes[(changes > t) & (changes <= stop)]
        edges = np.concatenate([[t], inside, [stop]])
        for a, b in itertools.pairwise(edges):
            if state(a + 1e-9) == 1:
                to += b - a
            else:
                tf += b - a
        for c in inside:
            if state(c) == 1:  # occupied from c on: an entry
                ne += 1
            else:
                nx += 1
        if stop + gap >= end:
            break
        before.append(state(stop))
        after.append(state(stop + gap))
        gaps.append(round(gap * 1e9))
        t, k = stop + gap, k + 1
    layers = {name: np.zeros(1, dtype) for name, (dtype, _fill) in PAIR_LAYERS.items()}
    n = len(gaps)
    add_pairs(layers, np.zeros(n, np.int64), np.asarray(before), np.asarray(after), np.asarray(gaps, np.int64))
    counts, mean_gap = pair_stats(layers)
    one = np.ones(1)
    return ne * one, nx * one, tf * one, to * one, counts, mean_gap


#: a driving robot's view of a door: watched for a while, lost for 4 s, watched, lost for 13 s (drive-3600s)
DRIVE_WINDOWS = ((12.0, 4.0), (9.0, 13.0))


def test_a_door_on_a_schedule_keeps_its_watched_rate_across_short_gaps() -> None:
    """A door that changes every 15 s ± 20 %, watched with gaps of 4 s and 13 s: its mean time within 5 %.

    Such a door changes in about 85 % of the 13 s gaps, which no memoryless chain can do (at most half
    of them for a door open half the time): the pairs contradict the chain, and with them the estimate
    was 20 % short (12 s).  The watched changes alone need no model of the time nobody watched.
    """
    rng = np.random.default_rng(7)
    end = 4 * 3600.0
    changes = np.cumsum(15.0 * rng.uniform(0.8, 1.2, int(end / 12)))
    changes = changes[changes < end]
    true = end / changes.size
    ne, nx, tf, to, counts, mean_gap = _watched_with_gaps(changes, end, DRIVE_WINDOWS)
    assert counts[0, 1, 1] + counts[0, 1, 2] > 0.8 * counts[0, 1].sum()  # the door changed in most 13 s gaps
    lr, groups = pair_misfit(ne[0], nx[0], tf[0], to[0], counts[0], mean_gap[0])
    assert lr > MISFIT_LR[groups]
    est = pair_rates(ne, nx, tf, to, counts, mean_gap)[0]
    assert est[13] == 0.0  # the pairs are left out of the rate
    assert mean_time_until_change(est[0], est[1]) == pytest.approx(true, rel=0.05)
    assert est[11] < true < est[12]
    # the watched changes alone: the small-gap estimate n / T of every other cell
    assert est[0] == pytest.approx(ne[0] / tf[0], rel=1e-3)
    assert est[1] == pytest.approx(nx[0] / to[0], rel=1e-3)


def test_a_memoryless_door_watched_with_the_same_gaps_keeps_its_pairs() -> None:
    """The same schedule on a two-state chain of the same mean time: the pairs fit it and stay in the estimate."""
    rng = np.random.default_rng(11)
    end = 4 * 3600.0
    changes = np.cumsum(rng.exponential(15.0, int(end / 7)))
    changes = changes[changes < end]
    ne, nx, tf, to, counts, mean_gap = _watched_with_gaps(changes, end, DRIVE_WINDOWS)
    lr, groups = pair_misfit(ne[0], nx[0], tf[0], to[0], counts[0], mean_gap[0])
    assert lr < MISFIT_LR[groups]
    est = pair_rates(ne, nx, tf, to, counts, mean_gap)[0]
    assert est[13] == 1.0
    assert mean_time_until_change(est[0], est[1]) == pytest.approx(end / changes.size, rel=0.15)


@pytest.mark.parametrize(("n", "t"), [(4, 100.0), (21, 450.0), (60, 1200.0), (200, 4000.0)])
def test_the_grid_posterior_without_pairs_is_the_gamma_posterior(n: int, t: float) -> None:
    """No pair: the grid's medians and 90 % intervals are those of Gamma(n + 1/2, T), within 1 %.

    The coarse grid alone (a factor 1.25 a step) put the median of 200 changes 5.6 % high and its
    interval at 0.82-1.19 of the exact median instead of 0.89-1.12.
    """
    one = np.ones(1)
    counts, mean_gap = np.zeros((1, NB, 4)), np.zeros((1, NB))
    est = pair_rates(n * one, 2 * n * one, t * one, t * one, counts, mean_gap)[0]
    for k, (med, lo, hi) in enumerate(((est[6], est[2], est[3]), (est[7], est[4], est[5]))):
        g = stats.gamma((k + 1) * n + 0.5, scale=1.0 / t)
        assert med == pytest.approx(g.ppf(0.5), rel=0.01)
        assert lo == pytest.approx(g.ppf(0.05), rel=0.01)
        assert hi == pytest.approx(g.ppf(0.95), rel=0.01)
    # the mean time until change (λe + λx) / (2 λe λx): its own posterior median and interval
    rng = np.random.default_rng(0)
    le = rng.gamma(n + 0.5, 1.0 / t, 200_000)
    lx = rng.gamma(2 * n + 0.5, 1.0 / t, 200_000)
    f = (le + lx) / (2 * le * lx)
    assert est[11] < est[10] < est[12]
    for col, q in ((10, 0.5), (11, 0.05), (12, 0.95)):
        assert est[col] == pytest.approx(np.quantile(f, q), rel=0.015)


def test_pair_counts_saturate_instead_of_wrapping() -> None:
    layers = {name: np.zeros(1, dtype) for name, (dtype, _fill) in PAIR_LAYERS.items()}
    n = 70_000
    add_pairs(layers, np.zeros(n, np.int64), np.zeros(n, np.int64), np.ones(n, np.int64), np.full(n, 20 * 10**9))
    assert int(layers["pair_1_01"][0]) == np.iinfo(np.uint16).max
    assert int(layers["pair_1_gap_ds"][0]) == 70_000 * 200


@pytest.fixture(scope="module")
def patrol(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """40 min of the patrol scenario as one ROS 1 bag and as one bag per visit, processed whole and in parts."""
    root = tmp_path_factory.mktemp("patrol")
    run = CliRunner()
    for args in (
        ["simulate", "patrol", "-o", str(root / "one.bag"), "--duration", "2400"],
        ["simulate", "patrol", "-o", str(root / "visits"), "--duration", "2400", "--split-visits", "--format", "ros1"],
    ):
        res = run.invoke(main, args)
        assert res.exit_code == 0, res.output
    bags = sorted((root / "visits").glob("visit_*.bag"))
    assert len(bags) > 20
    out = {"bags": root / "visits"}
    groups = {"A": bags[:8], "B": bags[8:17], "C": bags[17:]}
    jobs: list[tuple[str, list[Path], list[str]]] = [("one", [root / "one.bag"], [])]
    jobs += [(k, v, []) for k, v in groups.items()]
    cut = "1200"
    jobs += [("first", [root / "one.bag"], ["--end", cut])]
    for name, logs, extra in jobs:
        res = run.invoke(main, ["-q", "process", *map(str, logs), "-o", str(root / name), *extra])
        assert res.exit_code == 0, res.output
        out[name] = root / name / "map.yaml"
    res = run.invoke(
        main,
        [
            "-q",
            "process",
            str(root / "one.bag"),
            "-o",
            str(root / "resumed"),
            "--import",
            str(out["first"]),
            "--start",
            cut,
        ],
    )
    assert res.exit_code == 0, res.output
    out["resumed"] = root / "resumed" / "map.yaml"
    return out


PAIRS = (*PAIR_LAYERS, *HEAD_TAIL, *MOVED_TIMES)


def _layers(path: Path) -> dict[str, np.ndarray]:
    m = load_map(path)
    assert m.state is not None
    return m.state.layers


def test_the_patrol_log_learns_from_pairs(patrol: dict[str, Path]) -> None:
    lay = _layers(patrol["one"])
    changed = sum(lay[f"pair_{b}_01"].sum() + lay[f"pair_{b}_10"].sum() for b in range(NB))
    assert changed > 100  # the doors changed while the robot was away
    assert all(lay[name].dtype == LAYERS[name][0] for name in PAIRS)


def test_merged_visits_equal_one_log_of_the_same_visits(patrol: dict[str, Path], tmp_path: Path) -> None:
    merge_maps([patrol["A"], patrol["B"], patrol["C"]], tmp_path / "M")
    merged, one = _layers(tmp_path / "M" / "map.yaml"), _layers(patrol["one"])
    for name in (*PAIRS, *ADDITIVE):
        if np.issubdtype(one[name].dtype, np.floating):
            np.testing.assert_allclose(merged[name], one[name], rtol=1e-9, atol=1e-6, err_msg=name)
        else:
            assert np.array_equal(merged[name], one[name]), name


def test_merged_visits_have_the_dynamic_cells_of_one_log(patrol: dict[str, Path], tmp_path: Path) -> None:
    """The finalized map too: the static-surface rule reads merged statistics as one log's."""
    merge_maps([patrol["A"], patrol["B"], patrol["C"]], tmp_path / "M")
    merged, one = load_map(tmp_path / "M" / "map.yaml"), load_map(patrol["one"])
    assert np.count_nonzero(one.dynamic) > 0
    assert np.array_equal(merged.dynamic > 0, one.dynamic > 0)


def test_a_session_between_two_sessions_of_a_merged_map_is_refused(patrol: dict[str, Path], tmp_path: Path) -> None:
    """The merged map of A and C already joins them; B between them cannot be merged into it exactly."""
    merge_maps([patrol["A"], patrol["C"]], tmp_path / "AC")
    res = CliRunner().invoke(
        main, ["merge", str(tmp_path / "AC" / "map.yaml"), str(patrol["B"]), "-o", str(tmp_path / "X")]
    )
    assert res.exit_code != 0
    msg = res.output.strip().splitlines()[-1]
    assert str(patrol["B"]) in msg
    assert "lies between two sessions of" in msg
    assert "merge the maps of the sessions in one command" in msg
    assert not (tmp_path / "X").exists()
    merge_maps([patrol["A"], patrol["C"], patrol["B"]], tmp_path / "ACB")  # in one command it merges
    # a session of the merged map itself, also one between two others, is a duplicate, and named as one
    res = CliRunner().invoke(
        main, ["merge", str(tmp_path / "ACB" / "map.yaml"), str(patrol["B"]), "-o", str(tmp_path / "Y")]
    )
    assert res.exit_code != 0
    assert "holds a session that" in res.output


def test_merging_pairs_is_associative_and_commutative(patrol: dict[str, Path], tmp_path: Path) -> None:
    a, b, c = patrol["A"], patrol["B"], patrol["C"]
    merge_maps([a, b], tmp_path / "AB")
    merge_maps([tmp_path / "AB" / "map.yaml", c], tmp_path / "AB_C")
    merge_maps([b, c], tmp_path / "BC")
    merge_maps([a, tmp_path / "BC" / "map.yaml"], tmp_path / "A_BC")
    merge_maps([c, a, b], tmp_path / "CAB")
    left, right, back = (_layers(tmp_path / n / "map.yaml") for n in ("AB_C", "A_BC", "CAB"))
    for name in PAIRS:
        assert np.array_equal(left[name], right[name]), name
        assert np.array_equal(left[name], back[name]), name


def test_import_resumes_the_pairs_exactly(patrol: dict[str, Path]) -> None:
    resumed, one = _layers(patrol["resumed"]), _layers(patrol["one"])
    for name in PAIRS:
        assert np.array_equal(resumed[name], one[name]), name


def test_the_box_gone_between_visits_is_a_moved_object_in_every_run(patrol: dict[str, Path], tmp_path: Path) -> None:
    """One log, the visits merged in any order and grouping of neighbours in time, and a resumed run: the same
    removed box (core/markov/moved.py)."""
    merge_maps([patrol["C"], patrol["A"], patrol["B"]], tmp_path / "M")
    merge_maps([patrol["B"], patrol["C"]], tmp_path / "BC")
    merge_maps([tmp_path / "BC" / "map.yaml", patrol["A"]], tmp_path / "BC_A")
    m = load_map(patrol["one"])
    code = moved_layer(_layers(patrol["one"]), m.geometry.resolution)
    ys, xs = np.nonzero(code == REMOVED)
    x = m.geometry.x0 + (xs + 0.5) * m.geometry.resolution
    y = m.geometry.y0 + (ys + 0.5) * m.geometry.resolution
    assert xs.size >= 10
    # all of it on the box of the scenario (2.4..3.0 x -1.0..-0.4), nothing else moved
    assert ((x > 2.3) & (x < 3.1) & (y > -1.1) & (y < -0.3)).all()
    assert not (code > 0).any()
    for other in (tmp_path / "M", tmp_path / "BC_A", patrol["resumed"].parent):
        assert np.array_equal(moved_layer(_layers(other / "map.yaml"), m.geometry.resolution), code), other


def test_split_visits_refuses_a_scenario_without_visits(tmp_path: Path) -> None:
    res = CliRunner().invoke(main, ["simulate", "doors", "-o", str(tmp_path / "v"), "--split-visits"])
    assert res.exit_code == 2
    assert "has no visits" in res.output


def test_a_statistics_file_from_before_the_pairs_reads_without_them(patrol: dict[str, Path], tmp_path: Path) -> None:
    import shutil

    src = patrol["one"].parent
    dst = tmp_path / "old"
    shutil.copytree(src, dst)
    with np.load(src / "map.stats.npz") as z:
        kept = {k: z[k] for k in z.files if not any(k == f"state_{n}" for n in PAIRS)}
    np.savez_compressed(dst / "map.stats.npz", **kept)
    lay = _layers(dst / "map.yaml")
    for name in PAIRS:
        assert (lay[name] == LAYERS[name][1]).all(), name


def test_batch_merge_joins_visits_in_time_order_whatever_their_names(patrol: dict[str, Path], tmp_path: Path) -> None:
    """Visits named out of time order (a, c, b = the first, second, third: in name order the second lies between
    the others, which joined in that order would count a pair across it) merge as ``merge`` does."""
    from dynmap_cli.commands.batch import run_batch
    from dynmap_cli.config import build_config

    bags = sorted(patrol["bags"].glob("visit_*.bag"))[:3]
    logs = tmp_path / "logs"
    logs.mkdir()
    for name, bag in zip("acb", bags, strict=True):
        (logs / f"{name}.bag").write_bytes(bag.read_bytes())
    res = run_batch([str(logs)], tmp_path / "out", build_config(estimator="markov"), jobs=1, merge="all")
    assert res.merged is not None
    maps = [tmp_path / "out" / name / "map.yaml" for name in "abc"]
    merge_maps(maps, tmp_path / "M")
    got, want = _layers(tmp_path / "out" / "all" / "map.yaml"), _layers(tmp_path / "M" / "map.yaml")
    changed = sum(want[f"pair_{b}_01"].sum() + want[f"pair_{b}_10"].sum() for b in range(NB))
    assert sum(want[f"pair_{b}_00"].sum() + want[f"pair_{b}_11"].sum() for b in range(NB)) + changed > 0
    for name in PAIRS:
        assert np.array_equal(got[name], want[name]), name
