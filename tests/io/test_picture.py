"""``map.png`` (io/picture.py): cells upscaled, legend, colour bar, size; ``map.ppm`` untouched."""

from __future__ import annotations

import io
import itertools
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from PIL import Image

from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.occupancy import fill_beam_gaps, shown_occupancy
from dynmap_cli.io.images import UNKNOWN_RGB, encode_colour
from dynmap_cli.io.mapfile import load_map
from dynmap_cli.io.picture import (
    MARGINS,
    MAX_PNG_BYTES,
    cell_scale,
    change_cmap,
    dynamic_mask,
    luminance,
    map_title,
    page_margins,
    picture_rgb,
    render_map_png,
    time_norm,
    time_ticks,
)
from tests.io.pictures import bar_luminance, colour_bar_runs

REMOVE = 86_400_000


def test_change_colours_are_ordered_in_greyscale() -> None:
    colours = change_cmap()(np.linspace(0.0, 1.0, 256))[:, :3]
    lum = luminance(colours)
    assert np.all(np.diff(lum) <= 0)  # often (light) -> seldom (dark)
    assert lum[0] - lum[-1] > 0.35
    grey = np.asarray(Image.fromarray((colours[None] * 255).round().astype(np.uint8)).convert("L"))[0]
    assert np.all(np.diff(grey.astype(int)) <= 0)  # what a greyscale print shows
    assert int(grey[0]) - int(grey[-1]) > 100
    assert luminance(np.array([1.0, 1.0, 1.0])) - lum[0] > 0.2  # the lightest still shows on free (white) cells


def test_change_colours_differ_from_unknown_free_and_occupied_in_greyscale() -> None:
    colours = np.floor(change_cmap()(np.linspace(0.0, 1.0, 256))[:, :3] * 255.0 + 0.5).astype(np.uint8)
    others = np.array([UNKNOWN_RGB, (255, 255, 255), (0, 0, 0)], dtype=np.uint8)

    def grey(c: NDArray[np.uint8]) -> NDArray[np.int64]:  # what a greyscale print shows (ITU-R 601 luma, PIL's "L")
        luma: NDArray[np.int64] = np.asarray(Image.fromarray(c[None]).convert("L"), dtype=np.int64)[0]
        return luma

    unknown, free, occupied = grey(others)
    bar = grey(colours)
    assert unknown - bar.max() >= 20  # the light end is darker than unknown
    assert free - bar.max() >= 60
    assert bar.min() - occupied >= 45  # the dark end is lighter than occupied
    lum, lum_unknown = luminance(colours / 255.0), luminance(others[0] / 255.0)
    assert lum_unknown - lum.max() >= 0.1
    assert lum.min() >= 0.06


@pytest.mark.parametrize(("width", "height"), [(8, 8), (256, 192), (999, 200), (999, 999), (120, 3000)])
def test_a_cell_is_at_least_two_pixels_below_1000_cells(width: int, height: int) -> None:
    assert cell_scale(GridGeometry(0.05, 0.0, 0.0, width, height)) >= 2


def test_time_scale_spans_the_dynamic_cells() -> None:
    norm = time_norm(np.array([6.2, 19.9, 3.1]), 600_000)
    assert norm.vmin is not None
    assert norm.vmax is not None
    assert norm.vmin <= 3.1
    assert norm.vmax >= 19.9
    assert norm.vmax <= 600.0
    ticks = time_ticks(norm)
    assert 2 <= len(ticks) <= 7
    assert ticks == sorted(ticks)
    wide = time_norm(np.array([0.01, 1e6]), 600_000)
    assert wide.vmin == pytest.approx(0.1)
    assert wide.vmax == pytest.approx(600.0)
    for n in (norm, wide, time_norm(np.array([7.0]), 600_000)):
        t = time_ticks(n)
        assert t[0] == n.vmin  # both ends of the bar are labelled
        assert t[-1] == n.vmax
        assert len(t) <= 7


def test_title_and_bar_of_few_dynamic_cells() -> None:
    geo = GridGeometry(0.05, 0.0, 0.0, 60, 40)
    assert map_title(geo, 1).endswith("; 1 dynamic cell")
    assert map_title(geo, 2).endswith("; 2 dynamic cells")
    assert map_title(geo, 0).endswith("; no dynamic cells")
    data = np.zeros((40, 60), np.int8)
    none = np.zeros((40, 60), np.uint32)

    def page(dyn: NDArray[np.uint32]) -> NDArray[np.uint8]:
        png = render_map_png(geo, data, dyn, dynamic_time_max=600_000, remove_time=REMOVE)
        with Image.open(io.BytesIO(png)) as img:
            pixels: NDArray[np.uint8] = np.asarray(img.convert("RGB"))
        return pixels

    assert colour_bar_runs(page(none)) == []  # no 1-600 s bar for a map without dynamic cells
    one = none.copy()
    one[20, 30] = 5_000
    assert colour_bar_runs(page(one))


def test_map_png_shows_every_cell_at_its_scale(processed: dict[str, Path]) -> None:
    out = processed["doors"]
    m = load_map(out / "map.yaml")
    assert m.output is not None
    data, dyn, geo = m.output["data"], m.output["dynamic"], m.geometry
    with Image.open(out / "map.png") as img:
        px = np.asarray(img.convert("RGB"))
    s = cell_scale(geo)
    assert s >= 2
    left, right, _bottom, top = MARGINS
    assert px.shape[1] == geo.width * s + left + right
    cells = px[top : top + geo.height * s, left : left + geo.width * s][::-1]  # row 0 = lowest y
    norm = time_norm(dyn[dynamic_mask(data, dyn, REMOVE)].astype(np.float64) / 1000.0, 600_000)
    assert m.state is not None
    nav = shown_occupancy(m.state.layers, data)
    assert (nav != data).any()  # the grey is the navigation layer's, not the thesis map's
    want = np.repeat(np.repeat(picture_rgb(data, dyn, norm, REMOVE, nav), s, axis=0), s, axis=1)
    np.testing.assert_array_equal(cells, want)  # every pixel of every cell, the frame outside them
    frame = px[top - 1, left - 1 : left + geo.width * s + 1]
    assert (frame.astype(int).sum(axis=1) < 150).all()
    # the two doors in two distinguishable shades (the fast one lighter)
    door = dynamic_mask(data, dyn, REMOVE)
    ys, xs = np.nonzero(door)
    west, east = xs < geo.width // 2, xs >= geo.width // 2
    lum = luminance(picture_rgb(data, dyn, norm, REMOVE)[ys, xs].astype(np.float64) / 255.0)
    assert np.median(lum[west]) - np.median(lum[east]) > 0.1
    # legend and colour bar beside the map
    side = px[:, left + geo.width * s :]
    runs = colour_bar_runs(side)
    assert runs, "no colour bar beside the map"
    assert np.all(np.diff(bar_luminance(side, runs[0])) >= -0.01)  # dark (seldom) on top, light below
    legend = side[top : top + 100]
    assert (legend.sum(axis=2) == 0).sum() > 30  # the black "occupied" swatch


def test_map_ppm_keeps_the_thesis_colours(processed: dict[str, Path]) -> None:
    out = processed["doors"]
    m = load_map(out / "map.yaml")
    assert m.output is not None
    with Image.open(out / "map.ppm") as img:
        ppm = np.asarray(img)[::-1]
    np.testing.assert_array_equal(ppm, encode_colour(m.output["data"], m.output["dynamic"], 600_000, REMOVE))


def test_png_of_a_2000_cell_map_stays_under_2_mb() -> None:
    rng = np.random.default_rng(7)
    n = 2000
    data = np.full((n, n), -1, np.int8)
    data[100:1900, 100:1900] = rng.integers(0, 30, (1800, 1800))  # noisy free space: the worst case for PNG
    for k in range(100, 1900, 90):
        data[k : k + 2, 100:1900] = 100
        data[100:1900, k : k + 2] = 100
    dyn = np.zeros((n, n), np.uint32)
    changing = rng.random((n, n)) < 0.05
    dyn[changing] = rng.integers(100, 900_000, int(changing.sum()))
    png = render_map_png(
        GridGeometry(0.05, -50.0, -50.0, n, n), data, dyn, dynamic_time_max=600_000, remove_time=REMOVE
    )
    assert len(png) < MAX_PNG_BYTES
    with Image.open(io.BytesIO(png)) as img:
        assert img.size[0] >= n
        assert img.size[1] >= n
        page = np.asarray(img.convert("RGB")).astype(int)
    left, _, _, top = page_margins(n, n)  # one pixel per cell
    cells = page[top : top + n, left : left + n][::-1]  # row 0 = lowest y, one pixel per cell
    wall = (data == 100) & ~changing
    np.testing.assert_array_equal(cells[wall], np.zeros((int(wall.sum()), 3), int))  # occupied stays black
    unknown = (data < 0) & ~changing
    np.testing.assert_array_equal(cells[unknown][:1000], np.tile(UNKNOWN_RGB, (1000, 1)))
    mask = dynamic_mask(data, dyn, REMOVE)
    norm = time_norm(dyn[mask] / 1000.0, 600_000)
    want = picture_rgb(data, dyn, norm, REMOVE)[mask].astype(int)
    err = np.abs(cells[mask] - want).max(axis=1)
    assert np.percentile(err, 99) <= 24  # on the colour map, at most one of its 16 coarsest levels away
    lum_want, lum_got = luminance(want / 255.0), luminance(cells[mask] / 255.0)
    assert np.corrcoef(lum_want, lum_got)[0, 1] > 0.98  # the order of the times survives
    assert colour_bar_runs(page.astype(np.uint8))  # the bar still sweeps the colour map


def test_map_png_grey_is_the_navigation_layer_with_its_beam_gaps_filled() -> None:
    data = np.zeros((1, 8), dtype=np.int8)  # the thesis map: free everywhere
    data[0, 3] = 100
    nav = np.full((1, 8), -1, dtype=np.int8)
    nav[0, 0], nav[0, 3] = 100, 0  # the rays: an occupied cell, a free one; no ray reached the others
    dyn = np.zeros(data.shape, dtype=np.uint32)
    dyn[0, 7] = 5000
    norm = time_norm(np.array([5.0]), 600_000)
    filled = fill_beam_gaps(nav, data)
    # gaps up to 2 cells from a ray: the thesis map, but for its free within 2 cells of the occupied ray cell
    # (unknown, as in the export: the update area calls a wall's cells seen at a slant free)
    assert filled.tolist() == [[100, -1, -1, 0, 0, 0, -1, -1]]  # and none within 2 cells of it (no free line
    data[0, 1] = 100  # behind a wall); an occupied value of the thesis map is taken beside it
    assert fill_beam_gaps(nav, data).tolist() == [[100, 100, -1, 0, 0, 0, -1, -1]]
    data[0, 1] = 0
    shown = picture_rgb(data, dyn, norm, REMOVE, nav)
    assert shown[0, :7].tolist() == picture_rgb(filled, dyn, norm, REMOVE)[0, :7].tolist()
    assert shown[0, 6].tolist() == list(UNKNOWN_RGB)  # free in the thesis map, but far from every ray
    assert shown[0, 7].tolist() == picture_rgb(data, dyn, norm, REMOVE)[0, 7].tolist()  # dynamic: the thesis map's


def _title_band(geo: GridGeometry) -> tuple[NDArray[np.bool_], int]:
    png = render_map_png(
        geo, np.zeros(geo.shape, np.int8), np.zeros(geo.shape, np.uint32), dynamic_time_max=600_000, remove_time=REMOVE
    )
    with Image.open(io.BytesIO(png)) as img:
        page = np.asarray(img.convert("RGB")).astype(int)
    s = cell_scale(geo)
    top = page_margins(geo.width * s, geo.height * s)[3]
    return page[: top - 2].max(axis=2) < 128, page.shape[1]  # the dark text above the cells


def test_text_grows_with_a_large_picture() -> None:
    small, _ = _title_band(GridGeometry(0.05, 0.0, 0.0, 300, 100))
    large, width = _title_band(GridGeometry(0.05, 0.0, 0.0, 3000, 100))
    assert width > 3000
    rows_small, rows_large = np.nonzero(small.any(axis=1))[0], np.nonzero(large.any(axis=1))[0]
    height_small = rows_small.max() - rows_small.min() + 1
    height_large = rows_large.max() - rows_large.min() + 1
    assert height_large >= 2 * height_small  # 10 px letters would be 4 px on a 1200 px screen
    assert height_large >= 0.006 * width


def test_title_of_a_narrow_map_is_not_cut_off() -> None:
    band, width = _title_band(GridGeometry(0.05, 0.0, 0.0, 12, 2500))
    cols = np.nonzero(band.any(axis=0))[0]
    assert cols.size > 100  # the title is drawn
    assert cols.min() > 3  # and neither edge of the page cuts it
    assert cols.max() < width - 4


def test_metre_ticks_are_nice_steps_and_their_labels_never_touch() -> None:
    from dynmap_cli.io import picture

    assert picture.nice_ticks(-6.4, 6.4, 9) == [-6.0, -4.0, -2.0, 0.0, 2.0, 4.0, 6.0]
    assert picture.nice_ticks(0.0, 1.0, 4) == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert picture.tick_text([-2.5, -2.0, -1.5]) == ["\u22122.5", "\u22122.0", "\u22121.5"]
    assert picture.tick_text([1.65]) == ["1.65"]  # a lone tick keeps its digits
    font = picture._font(10)
    for w, x0 in ((1, 1.6), (3, 0.0), (10, 0.0), (14, -0.7), (15, -2.7), (256, -6.4), (1600, -40.0)):
        geo = GridGeometry(0.05, x0, 0.0, w, 9)
        w_px = w * cell_scale(geo)
        room = picture._tick_room(w_px, 30)
        ticks = picture._spaced_ticks(geo.x0, geo.x1, w_px, room, lambda t: font.getlength(t) + 14)
        assert 1 <= len(ticks) <= 10
        labels = picture.tick_text(ticks)
        centres = [(t - geo.x0) / (geo.x1 - geo.x0) * w_px for t in ticks]
        for (a, la), (b, lb) in itertools.pairwise(zip(centres, labels, strict=True)):
            assert b - a >= (font.getlength(la) + font.getlength(lb)) / 2, (w, labels)
