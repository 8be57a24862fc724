"""``map.png``: the map as a person reads it, with metre axes, a legend and a colour bar.

``map.ppm`` keeps the thesis' colour encoding bit for bit (Eq. 5.1-5.3 with the
corrections of shared/spec/formats.md, "Colour map (PPM P6)"); ``map.png``
is drawn from the same layers for people:

- occupancy in grey (black = occupied, white = free) and unknown in light blue,
  the colours of ``map.ppm``;
- dynamic cells coloured by their time until change on a logarithmic scale,
  on ``YlOrRd`` from matplotlib (a ColorBrewer sequential map whose lightness
  falls monotonically, so it stays ordered in greyscale): light orange changes
  often, dark red seldom, as the thesis' light and dark red;
- each cell an integer number of pixels (at least 2 on maps under 1000 cells
  wide), never resampled, so walls stay as the grid has them;
- at most ``MAX_PNG_BYTES``: a picture over it (a large map with noisy
  occupancy) is written with a palette built for the map's meanings
  (:func:`meaning_palette`): black, white, the unknown blue and the frame exactly,
  evenly spaced levels of the colour map for the dynamic cells and the colour
  bar, and the remaining entries greys; fewer levels and greys until it fits.
"""

from __future__ import annotations

import functools
import io
import itertools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.colors import Colormap, ListedColormap, LogNorm
from matplotlib.patches import Patch
from numpy.typing import NDArray
from PIL import Image, ImageDraw, ImageFont

from dynmap_cli.core import areas as _areas
from dynmap_cli.core.grid import GridGeometry
from dynmap_cli.core.occupancy import fill_beam_gaps
from dynmap_cli.io.images import UNKNOWN_RGB, grey_u8

CMAP_NAME = "YlOrRd"
# the palest yellows would vanish on free (white) cells and, in greyscale, on unknown (grey 206);
# the darkest reds on occupied (black): between these ends the bar is grey 181 to 54
CMAP_RANGE = (0.42, 0.92)
TARGET_PX = 900
MAX_SCALE = 8
MIN_TIME_S = 0.1
DPI = 100
MAX_PNG_BYTES = 2_000_000
MARGINS = (70, 200, 50, 34)  # left, right, bottom, top, in pixels around the cells
FRAME_GREY = 40
TEXT_REF_PX = 1200  # the longer side of the cells up to which text stays at its base size
MAX_TEXT_SCALE = 4.0
# (colour-map levels, greys) of the palettes tried when a picture is over MAX_PNG_BYTES
PALETTE_STEPS = ((128, 124), (64, 60), (32, 28), (16, 12))


def pyplot() -> Any:
    """Matplotlib's pyplot on the Agg backend (no display needed), chosen when a figure is made.

    Importing dynmap's modules does not switch the backend of a program that uses them.
    """
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    return plt


def change_cmap() -> Colormap:
    """The colour map of time until change: light orange (often) to dark red (seldom)."""
    base = matplotlib.colormaps[CMAP_NAME]
    return ListedColormap(base(np.linspace(*CMAP_RANGE, 256)), name="dynmap_change")


def luminance(rgb: NDArray[np.float64]) -> NDArray[np.float64]:
    """Relative luminance (Rec. 709 / sRGB) of colours with components in 0..1; shape (..., 3) -> (...)."""
    c = np.asarray(rgb, dtype=np.float64)[..., :3]
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.asarray(lin @ np.array([0.2126, 0.7152, 0.0722]), dtype=np.float64)


#: the dynamic cells, one definition for the picture, the counts and the areas
dynamic_mask = _areas.dynamic_mask


def _nice_below(v: float) -> float:
    e = math.floor(math.log10(v))
    for m in (5.0, 2.0, 1.0):
        if m * 10.0**e <= v * (1 + 1e-9):
            return m * 10.0**e
    return 10.0**e


def _nice_above(v: float) -> float:
    e = math.floor(math.log10(v))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10.0**e >= v * (1 - 1e-9):
            return m * 10.0**e
    return 10.0 ** (e + 1)


def time_norm(seconds: NDArray[np.float64], dynamic_time_max: int) -> LogNorm:
    """A log scale from the shortest to the longest time until change, widened to 1-2-5 steps.

    Times beyond ``dynamic_time_max`` are drawn as the longest (as ``map.ppm`` clips them).
    """
    top = max(dynamic_time_max / 1000.0, MIN_TIME_S * 10)
    vals = np.clip(seconds[np.isfinite(seconds)], MIN_TIME_S, top)
    if vals.size == 0:
        return LogNorm(vmin=1.0, vmax=top)
    lo = _nice_below(float(vals.min()))
    hi = min(_nice_above(float(vals.max())), top)
    if hi <= lo * 2:
        lo, hi = (lo / 2.0, hi * 2.0) if lo / 2.0 >= MIN_TIME_S else (lo, lo * 4.0)
    return LogNorm(vmin=lo, vmax=hi)


def time_ticks(norm: LogNorm) -> list[float]:
    """Both ends of the scale and 1-2-5 ticks between; 1-5 or decades only when that gives more than seven."""
    assert norm.vmin is not None
    assert norm.vmax is not None
    lo, hi = float(norm.vmin), float(norm.vmax)
    decades = range(math.floor(math.log10(lo)) - 1, math.ceil(math.log10(hi)) + 1)
    ends = [lo, hi]  # the ends are always labelled; a tick too close to an end (< 0.15 decade) gives way
    for steps in ((1, 2, 5), (1, 5), (1,)):
        ticks = [m * 10.0**e for e in decades for m in steps]
        between = [t for t in ticks if lo < t < hi and all(abs(math.log10(t / e)) >= 0.15 for e in ends)]
        if len(between) <= 5:
            break
    return [lo, *between, hi]


def cells_phrase(n: int, what: str = "dynamic cell") -> str:
    """``1 dynamic cell``, ``2 dynamic cells``, ``no dynamic cells``."""
    if n == 0:
        return f"no {what}s"
    return f"{n} {what}{'' if n == 1 else 's'}"


def map_title(geo: GridGeometry, dynamic: int) -> str:
    """The title of ``map.png``."""
    return f"{geo.width} x {geo.height} cells of {geo.resolution:g} m; {cells_phrase(dynamic)}"


def tick_label(v: float) -> str:
    """Seconds as a short label: 0.5, 2, 60, 600."""
    return f"{v:g}"


def picture_rgb(
    data: NDArray[np.int8],
    dynamic: NDArray[np.uint32],
    norm: LogNorm,
    remove_time: int,
    occupancy: NDArray[np.int8] | None = None,
) -> NDArray[np.uint8]:
    """Colours of ``map.png`` per cell; (H, W, 3) uint8, row 0 = lowest y.

    The grey and unknown cells show ``occupancy`` when given (the navigation layer: what
    the beams saw, walls closed), with the gaps between its beams filled from ``data``
    (:func:`~dynmap_cli.core.occupancy.fill_beam_gaps`), else ``data``; the dynamic cells
    are those of ``data``.
    """
    occ = data if occupancy is None else fill_beam_gaps(occupancy, data)
    rgb = np.empty((*data.shape, 3), dtype=np.uint8)
    rgb[...] = grey_u8(occ)[..., None]
    rgb[occ < 0] = UNKNOWN_RGB
    dyn = dynamic_mask(data, dynamic, remove_time)
    if dyn.any():
        secs = np.clip(dynamic[dyn].astype(np.float64) / 1000.0, norm.vmin, norm.vmax)
        colours = change_cmap()(np.asarray(norm(secs), dtype=np.float64))[:, :3]
        rgb[dyn] = np.floor(colours * 255.0 + 0.5).astype(np.uint8)
    return rgb


def cell_scale(geo: GridGeometry) -> int:
    """Pixels per cell: at least 2 below 1000 cells wide, about ``TARGET_PX`` for the longer side."""
    if geo.width >= 1000:
        return 1
    return int(max(2, min(MAX_SCALE, TARGET_PX // max(geo.width, geo.height, 1))))


def legend_handles() -> list[Patch]:
    """Legend entries of the map colours."""
    return [
        Patch(facecolor="black", edgecolor="black", label="occupied"),
        Patch(facecolor="white", edgecolor="0.4", label="free"),
        Patch(facecolor="#{:02x}{:02x}{:02x}".format(*UNKNOWN_RGB), edgecolor="0.4", label="unknown"),
        Patch(facecolor=change_cmap()(0.5), edgecolor="0.4", label="changes (colour bar)"),
    ]


def render_map_png(
    geo: GridGeometry,
    data: NDArray[np.int8],
    dynamic: NDArray[np.uint32],
    *,
    dynamic_time_max: int,
    remove_time: int,
    occupancy: NDArray[np.int8] | None = None,
) -> bytes:
    """``map.png`` as bytes (see the module docstring and :func:`picture_rgb`).

    Drawn with Pillow: the cells, their frame, metre ticks, the title, the legend and the
    colour bar, text in matplotlib's DejaVu Sans. A matplotlib figure of the same page took
    about ten times as long (its text layout), most of a small log's whole run.
    """
    dyn = dynamic_mask(data, dynamic, remove_time)
    norm = time_norm(dynamic[dyn].astype(np.float64) / 1000.0, dynamic_time_max)
    rgb = picture_rgb(data, dynamic, norm, remove_time, occupancy)
    s = cell_scale(geo)
    cells = np.repeat(np.repeat(rgb, s, axis=0), s, axis=1)
    h_px, w_px = cells.shape[:2]
    k = text_scale(w_px, h_px)
    left, right, bottom, top = page_margins(w_px, h_px)
    title = map_title(geo, int(dyn.sum()))
    title_font = _font(10 * k)
    title_px = title_font.getlength(title)
    fig_w = max(w_px + left + right, left + math.ceil(title_px) + round(12 * k))  # the title is never cut off
    fig_h = max(h_px + bottom + top, round(400 * k))
    page = Image.new("RGB", (fig_w, fig_h), "white")
    draw = ImageDraw.Draw(page)
    # left-aligned over the cells: a narrow map's title runs on to the right instead of off the page
    draw.text((left, top / 2), title, fill="black", font=title_font, anchor="lm")
    _metre_axes(draw, page, geo, (left, top, w_px, h_px), k)
    side = left + w_px + 14 * k
    _legend(draw, (side, top), k)
    bar_top = top + 120 * k  # from the top of the page
    if dyn.any():
        bar_h = min(360 * k, fig_h - bottom - bar_top)
        _colour_bar(draw, page, norm, (round(side + 4 * k), round(bar_top), round(18 * k), round(bar_h)), k)
    else:  # no scale to show: a colour bar would claim times that no cell has
        draw.text((side, bar_top + 10 * k), "no dynamic cells", fill="black", font=_font(9 * k), anchor="la")
    out = np.asarray(page).copy()
    # the cells go in as they are (no resampling), top row = highest y, in a dark frame
    out[top - 1 : top + h_px + 1, left - 1 : left + w_px + 1] = FRAME_GREY
    out[top : top + h_px, left : left + w_px] = cells[::-1]
    return encode_png(out)


#: the typeface of map.png's text: matplotlib's own DejaVu Sans, so map.png reads as the report's figures
FONT_FILE = "DejaVuSans.ttf"


@functools.lru_cache(maxsize=32)
def _font(points: float) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """DejaVu Sans at ``points`` (at ``DPI``); Pillow's built-in font where that file cannot be read."""
    try:
        return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / FONT_FILE), _px(points))
    except OSError:
        return ImageFont.load_default(_px(points))


def _px(points: float) -> int:
    """Whole pixels of a length in points at ``DPI`` (at least 1)."""
    return max(1, round(points * DPI / 72.0))


def nice_ticks(lo: float, hi: float, most: int) -> list[float]:
    """Ticks on ``lo..hi`` at the smallest step of 1, 2, 2.5 or 5 x 10^n that gives at most ``most`` intervals."""
    span = hi - lo
    if not (math.isfinite(span) and span > 0):
        return [lo]
    most = max(1, most)
    e = math.floor(math.log10(span / most))
    for power in (e, e + 1, e + 2):
        for m in (1.0, 2.0, 2.5, 5.0):
            step = m * 10.0**power
            first = math.ceil(lo / step - 1e-9)
            last = math.floor(hi / step + 1e-9)
            if last - first <= most:
                return [round(n * step, 10) for n in range(first, last + 1)]
    return [lo, hi]


def tick_text(values: list[float]) -> list[str]:
    """Tick labels with as many decimals as the step needs (0, 2.5, 5.0 ...), minus as U+2212."""
    # the step between ticks; a lone tick shows the digits of its own value
    step = min((abs(b - a) for a, b in itertools.pairwise(values)), default=abs(values[0]) if values else 1.0)
    decimals = 0
    while decimals < 6 and abs(step * 10**decimals - round(step * 10**decimals)) > 1e-6:
        decimals += 1
    return [f"{v:.{decimals}f}".replace("-", "\u2212") if v != 0 else f"{0:.{decimals}f}" for v in values]


def _metre_axes(
    draw: ImageDraw.ImageDraw, page: Image.Image, geo: GridGeometry, box: tuple[int, int, int, int], k: float
) -> None:
    """Ticks of x and y in metres below and left of the cells, and the axis names."""
    left, top, w_px, h_px = box
    font = _font(10 * k)
    size_pt = 10 * k
    tick, pad = _px(3.5 * k), _px(3.5 * k)
    width = _px(0.8 * k)
    base = top + h_px + 1  # the row below the frame
    em = _px(size_pt)
    xs = _spaced_ticks(geo.x0, geo.x1, w_px, _tick_room(w_px, size_pt * 3), lambda t: font.getlength(t) + em)
    label_bottom = base
    for v, text in zip(xs, tick_text(xs), strict=True):
        x = left + (v - geo.x0) / (geo.x1 - geo.x0) * w_px
        draw.line([(x, base), (x, base + tick)], fill="black", width=width)
        draw.text((x, base + tick + pad), text, fill="black", font=font, anchor="mt")
        label_bottom = max(label_bottom, base + tick + pad + _px(size_pt))
    draw.text((left + w_px / 2, label_bottom + pad), "x (m)", fill="black", font=font, anchor="mt")
    ys = _spaced_ticks(geo.y0, geo.y1, h_px, _tick_room(h_px, size_pt * 2), lambda _t: 1.5 * _line_height(font))
    edge = left - 2  # the column left of the frame
    widest = 0.0
    for v, text in zip(ys, tick_text(ys), strict=True):
        y = top + h_px - (v - geo.y0) / (geo.y1 - geo.y0) * h_px
        draw.line([(edge - tick, y), (edge, y)], fill="black", width=width)
        draw.text((edge - tick - pad, y), text, fill="black", font=font, anchor="rm")
        widest = max(widest, font.getlength(text))
    _vertical_text(page, "y (m)", font, (edge - tick - 2 * pad - widest, top + h_px / 2), anchor_right=True)


#: at most this many intervals between ticks on an axis (matplotlib's automatic locator has the same cap)
MAX_TICK_INTERVALS = 9


def _tick_room(length_px: int, label_pt: float) -> int:
    """Intervals between ticks along an axis of ``length_px``: one per ``label_pt`` of length, at most 9."""
    return int(max(1, min(MAX_TICK_INTERVALS, length_px * 72.0 / DPI // label_pt)))


def _spaced_ticks(lo: float, hi: float, length_px: int, most: int, room: Callable[[str], float]) -> list[float]:
    """:func:`nice_ticks` with as many intervals as fit: each label given ``room(label)`` pixels along the axis.

    Where not even two ticks fit (a map a few cells wide), the one tick nearest the middle.
    """
    ticks = [lo]
    for m in range(max(1, most), 0, -1):
        ticks = nice_ticks(lo, hi, m)
        if len(ticks) < 2:
            return ticks
        spacing = (ticks[1] - ticks[0]) / (hi - lo) * length_px
        if spacing >= max(room(t) for t in tick_text(ticks)):
            return ticks
    middle = (lo + hi) / 2
    return [min(ticks, key=lambda t: abs(t - middle))]


def _vertical_text(
    page: Image.Image,
    text: str,
    font: ImageFont.FreeTypeFont | ImageFont.ImageFont,
    at: tuple[float, float],
    *,
    anchor_right: bool,
) -> None:
    """``text`` turned 90 degrees (read bottom to top), centred on ``at[1]``, its right (or left) edge at ``at[0]``."""
    lines = text.split("\n")
    line_h = _line_height(font)
    w = max(1, math.ceil(max(font.getlength(line) for line in lines)))
    h = line_h * len(lines)
    band = Image.new("L", (w, h), 0)
    d = ImageDraw.Draw(band)
    for n, line in enumerate(lines):
        d.text((w / 2, n * line_h), line, fill=255, font=font, anchor="ma")
    turned = band.rotate(90, expand=True)
    x = round(at[0] - turned.width) if anchor_right else round(at[0])
    y = round(at[1] - turned.height / 2)
    page.paste((0, 0, 0), (x, y, x + turned.width, y + turned.height), turned)


def _line_height(font: ImageFont.FreeTypeFont | ImageFont.ImageFont) -> int:
    box = font.getbbox("Ag")
    return max(1, round((box[3] - box[1]) * 1.25))


def _legend(draw: ImageDraw.ImageDraw, at: tuple[float, float], k: float) -> None:
    """The four colours of the map and what they mean, from ``at`` (upper left) down."""
    font = _font(9 * k)
    em = _px(9 * k)
    swatch_w, swatch_h = round(1.2 * em), round(0.7 * em)
    x0, y = at[0] + round(0.4 * em), at[1] + round(0.4 * em)
    edge_grey = (102, 102, 102)
    bar_mid = tuple(int(v) for v in np.floor(np.asarray(change_cmap()(0.5))[:3] * 255.0 + 0.5))
    entries = (
        ((0, 0, 0), (0, 0, 0), "occupied"),
        ((255, 255, 255), edge_grey, "free"),
        (tuple(UNKNOWN_RGB), edge_grey, "unknown"),
        (bar_mid, edge_grey, "changes (colour bar)"),
    )
    for fill, edge, label in entries:
        cy = y + em / 2
        draw.rectangle([x0, cy - swatch_h / 2, x0 + swatch_w, cy + swatch_h / 2], fill=fill, outline=edge)
        draw.text((x0 + swatch_w + round(0.8 * em), cy), label, fill="black", font=font, anchor="lm")
        y += round(1.5 * em)


def _colour_bar(
    draw: ImageDraw.ImageDraw, page: Image.Image, norm: LogNorm, box: tuple[int, int, int, int], k: float
) -> None:
    """The colour bar of the time until change: seldom (dark) on top, often (light) below, log ticks right of it."""
    x, y, w, h = box
    h = max(h, 2)
    frac = 1.0 - (np.arange(h, dtype=np.float64) + 0.5) / h  # top row = vmax
    colours = np.floor(change_cmap()(frac)[:, :3] * 255.0 + 0.5).astype(np.uint8)
    strip = np.repeat(colours[:, None, :], w, axis=1)
    page.paste(Image.fromarray(strip, mode="RGB"), (x, y))
    draw.rectangle([x - 1, y - 1, x + w, y + h], outline="black")
    font = _font(10 * k)
    tick, pad = _px(3.5 * k), _px(3.5 * k)
    assert norm.vmin is not None
    assert norm.vmax is not None
    lo, hi = math.log10(float(norm.vmin)), math.log10(float(norm.vmax))
    widest = 0.0
    for t in time_ticks(norm):
        ty = y + h - (math.log10(t) - lo) / (hi - lo) * h
        draw.line([(x + w, ty), (x + w + tick, ty)], fill="black", width=_px(0.8 * k))
        text = tick_label(t)
        draw.text((x + w + tick + pad, ty), text, fill="black", font=font, anchor="lm")
        widest = max(widest, font.getlength(text))
    label = "time until change (s)\nlight: often, dark: seldom"
    _vertical_text(page, label, _font(9 * k), (x + w + tick + 2 * pad + widest, y + h / 2), anchor_right=False)


def text_scale(w_px: int, h_px: int) -> float:
    """How much larger than at ``TEXT_REF_PX`` the text and margins of a picture of these cells are.

    Text stays 10 point (about 10 px) on pictures up to ``TEXT_REF_PX`` on their longer
    side and grows with it beyond (at most ``MAX_TEXT_SCALE`` times), so that it keeps
    its size relative to the map when a large picture is fitted to a screen.
    """
    return float(min(MAX_TEXT_SCALE, max(1.0, max(w_px, h_px) / TEXT_REF_PX)))


def page_margins(w_px: int, h_px: int) -> tuple[int, int, int, int]:
    """``MARGINS`` (left, right, bottom, top) scaled with the text of a picture of these cells."""
    k = text_scale(w_px, h_px)
    left, right, bottom, top = MARGINS
    return round(left * k), round(right * k), round(bottom * k), round(top * k)


def meaning_palette(levels: int, greys: int) -> NDArray[np.uint8]:
    """A palette that keeps every meaning of ``map.png``; (N <= 256, 3) uint8.

    Black (occupied, text), white (free, background), the unknown blue and the frame
    grey exactly; ``levels`` evenly spaced colours of :func:`change_cmap` (dynamic
    cells and colour bar); ``greys`` evenly spaced greys for the occupancy between.
    """
    fixed = [(0, 0, 0), (255, 255, 255), UNKNOWN_RGB, (FRAME_GREY,) * 3]
    bar = np.floor(change_cmap()(np.linspace(0.0, 1.0, levels))[:, :3] * 255.0 + 0.5).astype(np.uint8)
    g = np.round(np.linspace(0.0, 255.0, greys + 2)[1:-1]).astype(np.uint8)
    pal = np.concatenate([np.array(fixed, dtype=np.uint8), bar, np.stack([g, g, g], axis=1)])
    return np.asarray(pal[:256])


def encode_png(page: NDArray[np.uint8]) -> bytes:
    """PNG bytes of an (H, W, 3) picture, top row first.

    A lossless palette when the picture has at most 256 colours, else RGB, else
    (over ``MAX_PNG_BYTES``) the palettes of :func:`meaning_palette`, each colour
    of the picture drawn as its nearest entry.
    """
    packed = page[..., 0].astype(np.uint32)
    packed <<= 8
    packed |= page[..., 1]
    packed <<= 8
    packed |= page[..., 2]
    # the colours in use from a table of every 24-bit colour (16 MB), not a sort of the picture (np.unique
    # with its int64 inverse costs some 30 bytes a pixel); the same sorted colours and palette indices
    seen = np.zeros(1 << 24, np.bool_)
    seen[packed] = True
    colours = np.flatnonzero(seen).astype(np.uint32)
    del seen
    rgb = np.stack([(colours >> 16) & 255, (colours >> 8) & 255, colours & 255], axis=1).astype(np.uint8)
    if colours.size <= 256:
        return _palette_png(_indexed(packed, colours, np.arange(colours.size, dtype=np.uint8)), rgb, compress_level=9)
    out = io.BytesIO()
    Image.fromarray(page, mode="RGB").save(out, format="PNG", compress_level=6)
    png = out.getvalue()
    for levels, greys in PALETTE_STEPS:  # a large noisy map: fewer levels until it is small
        if len(png) <= MAX_PNG_BYTES:
            break
        pal = meaning_palette(levels, greys)
        nearest = np.empty(colours.size, dtype=np.uint8)
        for i in range(0, colours.size, 4096):  # each distinct colour to its nearest entry
            d = rgb[i : i + 4096, None, :].astype(np.int32) - pal[None, :, :].astype(np.int32)
            nearest[i : i + 4096] = np.argmin((d * d).sum(axis=2), axis=1)
        png = _palette_png(_indexed(packed, colours, nearest), pal, compress_level=6)
    return png


def _indexed(packed: NDArray[np.uint32], colours: NDArray[np.uint32], values: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The palette index of each pixel: ``values[k]`` where the pixel's packed colour is ``colours[k]``."""
    lut = np.zeros(1 << 24, np.uint8)
    lut[colours] = values
    indexed: NDArray[np.uint8] = lut[packed]
    return indexed


def _palette_png(index: NDArray[np.uint8], palette: NDArray[np.uint8], *, compress_level: int) -> bytes:
    img = Image.fromarray(index, mode="P")
    img.putpalette(palette.reshape(-1).tolist())
    out = io.BytesIO()
    img.save(out, format="PNG", compress_level=compress_level)
    return out.getvalue()


def write_map_png(
    path: Path,
    geo: GridGeometry,
    data: NDArray[np.int8],
    dynamic: NDArray[np.uint32],
    *,
    dynamic_time_max: int,
    remove_time: int,
    occupancy: NDArray[np.int8] | None = None,
) -> None:
    """Write ``map.png`` (see :func:`render_map_png`)."""
    png = render_map_png(
        geo, data, dynamic, dynamic_time_max=dynamic_time_max, remove_time=remove_time, occupancy=occupancy
    )
    path.write_bytes(png)
