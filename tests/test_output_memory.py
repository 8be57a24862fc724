"""The output stage works a few rows (or values) at a time: the same results as the whole-grid expressions.

Each test runs the blocked code with blocks far smaller than the grid (so block edges fall
inside it) and compares with the whole-grid formula it replaced, written out here.
"""

from __future__ import annotations

import io
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray
from PIL import Image
from scipy import ndimage

from dynmap_cli.core import grid
from dynmap_cli.core.grid import GridGeometry, row_blocks
from dynmap_cli.core.markov import MarkovEstimator, MarkovParams, rate_layers, surface
from dynmap_cli.core.markov import pairs as pairs_module
from dynmap_cli.core.markov.pairs import changed_pairs, total_pairs
from dynmap_cli.core.markov.posterior import combined_estimates, mean_time_until_change
from dynmap_cli.core.occupancy import NAVIGATION_LAYERS, nav_occupancy
from dynmap_cli.core.state import LAYERS, PAIR_COUNTS, PAIR_GAPS, MapState
from dynmap_cli.core.thesis import area_ok
from dynmap_cli.core.traffic import passes_per_hour, traffic_yaml, walking_dynamic_ms, walking_path
from dynmap_cli.errors import MapFileError
from dynmap_cli.io import mapfile
from dynmap_cli.io.mapfile import CHECKED_LAYERS, load_state, save_state, write_map_yaml
from dynmap_cli.io.picture import encode_png

H, W = 37, 23


@pytest.fixture
def small_blocks(monkeypatch: pytest.MonkeyPatch) -> None:
    """Blocks of 5 rows and 50 values: every blocked loop crosses many block edges."""
    monkeypatch.setattr(grid, "BLOCK_ROWS", 5)
    monkeypatch.setattr(pairs_module, "CHUNK_CELLS", 50)
    monkeypatch.setattr(mapfile, "YAML_CHUNK", 50)


def _state(seed: int) -> MapState:
    """A state with random statistics of every kind (some cells never observed, some with pairs)."""
    rng = np.random.default_rng(seed)
    state = MapState.empty(GridGeometry(0.05, 0.0, 0.0, W, H))
    lay = state.layers
    seen = rng.random((H, W)) < 0.8
    lay["visits"][seen] = rng.integers(1, 40, int(seen.sum()))
    lay["hits"][:] = np.minimum(lay["visits"], rng.integers(0, 40, (H, W)))
    lay["data"][seen] = rng.integers(0, 101, int(seen.sum()))
    for name in ("n_entry", "n_exit"):
        lay[name][seen] = rng.integers(0, 6, int(seen.sum()))
    for name in ("t_occ", "t_free"):
        lay[name][seen] = rng.random(int(seen.sum())) * 500.0
    lay["n_pass"][seen] = rng.integers(0, 8, int(seen.sum()))
    lay["m_state"][seen] = rng.integers(-1, 2, int(seen.sum()))
    flips = seen & (rng.random((H, W)) < 0.5)
    lay["m_last_flip_ns"][flips] = rng.integers(0, 10**12, int(flips.sum()))
    for name in PAIR_COUNTS:
        some = rng.random((H, W)) < 0.1
        lay[name][some] = rng.integers(1, 4, int(some.sum()))
    for name in PAIR_GAPS:
        lay[name][:] = rng.integers(0, 5000, (H, W))
    lay["ray_visits"][seen] = rng.integers(0, 3, int(seen.sum()))
    lay["ray_clear"][seen] = rng.integers(0, 3, int(seen.sum()))
    lay["ray_logodds"][seen] = (rng.random(int(seen.sum())) * 7.0 - 3.5).astype(np.float32)
    return state


def _finalize_whole_grid(est: MarkovEstimator, state: MapState, end_ns: int) -> None:
    """``MarkovEstimator.finalize`` as one whole-grid expression (the formula of spec §4)."""
    lay = state.layers
    n = lay["n_entry"].astype(np.float64) + lay["n_exit"]
    total = lay["t_occ"] + lay["t_free"]
    known = (lay["visits"] > 0) | (lay["data"] >= 0)
    idx, est_rates = combined_estimates(lay)
    n_all = n.copy()
    n_all.reshape(-1)[idx] += changed_pairs(lay).reshape(-1)[idx]
    evidence = total > 0
    evidence.reshape(-1)[idx] = True
    dyn = (n_all >= est.p.min_events) & area_ok(known, est.p.area_size) & evidence
    # cells beside a static surface (core/markov/surface.py), as one whole-grid expression
    pairs = total_pairs(lay)
    changed = changed_pairs(lay)
    visits = lay["visits"].astype(np.float64)
    few = (n < est.p.min_events) & (changed <= surface.PAIR_SHARE * pairs)
    few &= (n + changed < est.p.min_events) | (changed <= surface.NOISE_PAIR_SHARE * pairs)
    seen = visits >= surface.MIN_SCANS
    static = seen & (lay["hits"] >= surface.SHARE * visits) & few
    edge = seen & (lay["hits"] >= surface.EDGE_SHARE * visits) & few
    r = surface.reach_cells(state.geometry.resolution)
    d = np.arange(-r, r + 1)
    disc = d[:, None] ** 2 + d[None, :] ** 2 <= r * r + r
    rare = lay["hits"] <= surface.RARE_SHARE * visits
    beside = ndimage.binary_dilation(static, structure=disc)
    beside |= ndimage.binary_dilation(edge, structure=disc) & rare & ~edge
    dyn &= ~(beside | static)  # a static surface and the cells beside one are no rate cells
    with np.errstate(divide="ignore", invalid="ignore"):
        mean_ms = np.where(dyn, np.floor(1000.0 * total / np.maximum(n, 1) + 0.5), 0)
        both = np.floor(1000.0 * mean_time_until_change(est_rates[:, 0], est_rates[:, 1]) + 0.5)
    flat = mean_ms.reshape(-1)
    flat[idx] = np.where(dyn.reshape(-1)[idx], np.nan_to_num(both, nan=0.0, posinf=np.inf), 0)
    lay["dynamic"] = np.clip(mean_ms, 0, np.iinfo(np.uint32).max).astype(np.uint32)
    walk = walking_path(lay, state.geometry.resolution)
    lay["dynamic"] = np.where(walk & (lay["dynamic"] == 0), walking_dynamic_ms(lay, walk), lay["dynamic"])
    flip = lay["m_last_flip_ns"]
    since = np.where(flip >= 0, np.floor((end_ns - flip) / 1e6 + 0.5), 0)
    lay["dynamic_time"] = np.clip(since, 0, np.iinfo(np.uint32).max).astype(np.uint32)
    lay["dynamic_trend"] = lay["m_state"].copy()


def _same(a: dict[str, NDArray[Any]], b: dict[str, NDArray[Any]]) -> None:
    assert a.keys() == b.keys()
    for k, value in a.items():
        assert value.dtype == b[k].dtype, k
        np.testing.assert_array_equal(value, b[k], err_msg=k)


def test_row_blocks_cover_the_rows_in_order() -> None:
    assert list(row_blocks((7, 3), 3)) == [slice(0, 3), slice(3, 6), slice(6, 9)]
    assert list(row_blocks((0, 3), 3)) == []
    covered = np.concatenate([np.arange(12)[s] for s in row_blocks((12,), 5)])
    np.testing.assert_array_equal(covered, np.arange(12))


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.usefixtures("small_blocks")
def test_markov_finalize_in_blocks_equals_the_whole_grid_formula(seed: int) -> None:
    est = MarkovEstimator(MarkovParams(area_size=1, min_events=2))
    blocked, whole = _state(seed), _state(seed)
    assert changed_pairs(blocked.layers).any()  # some cells take the estimate across gaps
    end = 2 * 10**12
    est.finalize(blocked, end)
    _finalize_whole_grid(est, whole, end)
    _same(blocked.layers, whole.layers)
    assert (blocked.layers["dynamic"] > 0).any()
    assert (blocked.layers["dynamic_time"] > 0).any()


@pytest.mark.usefixtures("small_blocks")
def test_changed_pairs_in_chunks() -> None:
    lay = _state(3).layers
    whole = np.zeros((H, W), np.float64)
    for b in range(len(PAIR_GAPS)):
        whole += lay[f"pair_{b}_01"] + lay[f"pair_{b}_10"].astype(np.float64)
    np.testing.assert_array_equal(changed_pairs(lay), whole)


@pytest.mark.usefixtures("small_blocks")
def test_traffic_rates_in_blocks() -> None:
    lay = _state(4).layers
    total = lay["t_occ"] + lay["t_free"]
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where(total > 0, 3600.0 * lay["n_pass"] / np.where(total > 0, total, 1.0), np.nan)
    np.testing.assert_array_equal(passes_per_hour(lay), rate.astype(np.float32))
    r64 = rate.astype(np.float32).astype(np.float64)
    rounded = np.where(np.isfinite(r64), np.floor(r64 + 0.5), 0).clip(0, np.iinfo(np.uint32).max).astype(np.uint32)
    out = traffic_yaml(lay)
    assert out.dtype == np.uint32
    np.testing.assert_array_equal(out, rounded)


@pytest.mark.usefixtures("small_blocks")
def test_nav_occupancy_in_blocks() -> None:
    lay = _state(5).layers
    some = np.random.default_rng(15).integers(0, 2, lay["ray_visits"].shape)
    lay["ray_hits"][:] = np.minimum(lay["ray_visits"], some)
    p = 1.0 - 1.0 / (1.0 + np.exp(lay["ray_logodds"].astype(np.float64)))
    whole = np.where(lay["ray_visits"] > 0, np.floor(100.0 * p + 0.5), np.where(lay["ray_clear"] > 0, 0, -1)).astype(
        np.int8
    )
    per_cell = whole.copy()
    # on a grid, a cell only beams without a return cleared, next to an occupied one, is unknown
    near_wall = ndimage.binary_dilation(whole >= 65, structure=np.ones((3, 3), bool))
    # and so is a free cell next to one that a hit beam ended in (the surface seen a cell off)
    doubt = (lay["ray_visits"] == 0) | ((lay["ray_hits"] > 0) & (lay["ray_hits"] >= 0.02 * lay["ray_visits"]))
    whole[near_wall & (whole >= 0) & (whole <= 19) & doubt] = -1
    got = nav_occupancy(lay["ray_visits"], lay["ray_clear"], lay["ray_logodds"], lay["ray_hits"])
    assert got.dtype == np.int8
    np.testing.assert_array_equal(got, whole)
    assert (near_wall & (per_cell >= 0) & (per_cell <= 19) & (lay["ray_hits"] > 0)).any()  # the rule is exercised
    flat = nav_occupancy(lay["ray_visits"][3], lay["ray_clear"][3], lay["ray_logodds"][3])  # any shape: per cell
    np.testing.assert_array_equal(flat, per_cell[3])


@pytest.mark.usefixtures("small_blocks")
def test_map_yaml_written_in_chunks_is_the_one_line_text(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    arrays: dict[str, NDArray[np.integer[Any]]] = {
        "dynamic": rng.integers(0, 10**6, 173).astype(np.uint32),
        "dynamic_traffic": np.zeros(50, np.uint32),
    }
    path = tmp_path / "map.yaml"
    write_map_yaml(path, {"image": "map.ppm", "resolution": 0.05, "origin": [1.0, 2.0, 0.0]}, arrays)
    lines = ["image: map.ppm", "resolution: 0.050000", "origin: [1.000000, 2.000000, 0.000000]"]
    lines += [f"{k}: [{','.join(map(str, v.tolist()))}]" for k, v in arrays.items()]
    assert path.read_text(encoding="utf-8") == "\n".join(lines) + "\n"
    write_map_yaml(path, {}, {"dynamic": arrays["dynamic"]})  # no metadata: no empty first line
    assert path.read_text(encoding="utf-8") == lines[3] + "\n"
    write_map_yaml(path, {"image": "map.pgm"}, {})
    assert path.read_text(encoding="utf-8") == "image: map.pgm\n"


def _png_by_sorting(page: NDArray[np.uint8]) -> bytes:
    """The palette PNG of a picture of at most 256 colours, colours found by ``np.unique``."""
    h, w = page.shape[:2]
    packed = (page[..., 0].astype(np.uint32) << 16) | (page[..., 1].astype(np.uint32) << 8) | page[..., 2]
    colours, index = np.unique(packed.reshape(-1), return_inverse=True)
    img = Image.fromarray(index.reshape(h, w).astype(np.uint8), mode="P")
    rgb = np.stack([(colours >> 16) & 255, (colours >> 8) & 255, colours & 255], axis=1).astype(np.uint8)
    img.putpalette(rgb.reshape(-1).tolist())
    out = io.BytesIO()
    img.save(out, format="PNG", compress_level=9)
    return out.getvalue()


def test_png_palette_from_the_colour_table_equals_the_sorted_one() -> None:
    rng = np.random.default_rng(7)
    palette = rng.integers(0, 256, (200, 3)).astype(np.uint8)
    palette[0] = (255, 255, 255)
    palette[1] = (0, 0, 0)
    page = palette[rng.integers(0, 200, (61, 83))]
    assert encode_png(page) == _png_by_sorting(page)
    back = np.asarray(Image.open(io.BytesIO(encode_png(page))).convert("RGB"))
    np.testing.assert_array_equal(back, page)


def test_growth_frees_the_work_arrays_first() -> None:
    """A grown grid rebuilds its per-scan work arrays at the new size: nothing of the old size is kept."""
    from dynmap_cli.core.mapper import Mapper, MapperParams

    mapper = Mapper(MapperParams(resolution=0.1), MarkovEstimator(MarkovParams()))
    angles = np.linspace(-1.5, 1.5, 61)
    ranges = np.full(61, 2.0, np.float32)
    mapper.add_scan(1_000_000_000, (0.0, 0.0), angles, ranges, 0.1, 30.0)
    first = mapper.state
    assert first is not None
    small = first.geometry.cells
    mapper.add_scan(1_200_000_000, (8.0, 0.0), angles, ranges, 0.1, 30.0)
    assert mapper.state is not None
    grown = mapper.state.geometry.cells
    assert grown > small
    assert mapper._ray_mark.size == grown
    assert mapper._maps is not None
    assert all(m.size == grown for m in mapper._maps)
    assert all(v.shape == mapper.state.geometry.shape for v in mapper.state.layers.values())
    assert set(mapper.state.layers) == set(LAYERS)


def _saved(tmp_path: Path, **replace: NDArray[Any]) -> Path:
    """A statistics file of :func:`_state` with its rate layers, members replaced by ``replace``."""
    state = _state(8)
    MarkovEstimator(MarkovParams(area_size=1)).finalize(state, 2 * 10**12)
    path = tmp_path / "map.stats.npz"
    rates = rate_layers(state.layers)
    rates.update({k[5:]: v for k, v in replace.items()})
    save_state(path, state, state, {"estimator": "markov"}, rates=rates)
    return path


def test_rate_checks_one_layer_at_a_time_keep_the_first_error(tmp_path: Path) -> None:
    state, _out = load_state(_saved(tmp_path))
    lay = state.layers
    nan = np.full((H, W), np.nan, np.float32)
    defined_x = int(np.count_nonzero(lay["t_occ"] > 0))
    # two bad layers: the first in the file's order is named
    path = _saved(tmp_path, rate_lambda_x=nan, rate_wait_to_clear=nan)
    with pytest.raises(MapFileError, match=f"'rate_lambda_x' holds NaN in {defined_x:,} cells"):
        load_state(path)
    # NaN is refused only where the rate is defined: the long-run occupancy where both rates are known
    lx = rate_layers(lay)["lambda_x"]
    occ = rate_layers(lay)["occupancy_long_run"].copy()
    occ[lx > 0] = np.nan
    path = _saved(tmp_path, rate_occupancy_long_run=occ)
    with pytest.raises(MapFileError, match="'rate_occupancy_long_run' holds NaN"):
        load_state(path)
    # an infinity is named before any NaN, wherever it is
    inf = rate_layers(lay)["wait_to_clear"].copy()
    inf[1, 1] = np.inf
    path = _saved(tmp_path, rate_lambda_e=nan, rate_wait_to_clear=inf)
    with pytest.raises(MapFileError, match="'rate_wait_to_clear' holds infinite values"):
        load_state(path)


def test_a_reader_of_a_few_layers_gets_those_and_the_checked_ones(tmp_path: Path) -> None:
    path = _saved(tmp_path)
    full, out_full = load_state(path)
    part, out_part = load_state(path, only=NAVIGATION_LAYERS)
    assert set(part.layers) == {*NAVIGATION_LAYERS, *CHECKED_LAYERS}
    for k, v in part.layers.items():
        np.testing.assert_array_equal(v, full.layers[k], err_msg=k)
    assert out_part.keys() == out_full.keys()
    for k, v in out_part.items():
        np.testing.assert_array_equal(v, out_full[k], err_msg=k)
    assert part.geometry == full.geometry


FREED = """
import sys
import numpy as np
from dynmap_cli.bounds import return_freed_arrays

def rss_kb():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))

fixed = return_freed_arrays() if sys.argv[1] == "1" else False
big = np.ones(16 << 20, np.uint8)
del big  # glibc raises its mmap threshold to 16 MB here
before = rss_kb()
layer = np.ones(8 << 20, np.uint8)  # a layer of 8 MB (2 M cells of uint32)
pin = [bytearray(64) for _ in range(1000)]  # small objects allocated after it keep the heap from shrinking
del layer
print(fixed, rss_kb() - before)
"""


@pytest.mark.skipif(not Path("/proc/self/status").exists() or platform.libc_ver()[0] != "glibc", reason="glibc")
def test_freed_arrays_leave_the_process() -> None:
    # the child's allocator as glibc sets it up by itself: no tuning inherited from the environment
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MALLOC_", "GLIBC_TUNABLES", "PYTHONMALLOC"))}
    env["PYTHONPATH"] = str(Path(__file__).parents[1] / "src")
    out = {}
    for flag in ("0", "1"):
        done = subprocess.run([sys.executable, "-c", FREED, flag], capture_output=True, text=True, env=env, check=True)
        fixed, grown = done.stdout.split()
        out[flag] = (fixed == "True", int(grown))
    assert out["1"][0]
    assert out["1"][1] < 1024  # KB: the 8 MB went back to the system
    # without it they usually stay resident (glibc's dynamic threshold, what the fixed one is set for); that is
    # the C library's heuristic, not dynmap's, so it is not asserted
