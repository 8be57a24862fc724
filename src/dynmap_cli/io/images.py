"""PGM/PPM (binary netpbm) and PNG images, and their pixel encodings.

The colour map (``map.ppm``) is the thesis' Eq. 5.1-5.3 with the two corrections of
the project's contract, ``shared/spec/formats.md``, "Colour map (PPM P6)"; the grey
maps in its "Grey maps" section.

Images are written with the top row = highest ``iy`` (map_server); arrays in
this module are (H, W) with row 0 = lowest y, and are flipped on the way.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from dynmap_cli.bounds import DEFAULT_MAX_CELLS, cut, require_regular_file
from dynmap_cli.errors import MapFileError

UNKNOWN_RGB = (200, 200, 255)


def _half_up(x: NDArray[np.float64]) -> NDArray[np.int64]:
    return np.floor(x + 0.5).astype(np.int64)


def grey_of(data: NDArray[np.int8]) -> NDArray[np.int64]:
    """Eq. 5.1: round((100 - data) * 255 / 100)."""
    return _half_up(np.asarray((100.0 - data.astype(np.float64)) * 255.0 / 100.0, dtype=np.float64))


def grey_u8(data: NDArray[np.int8]) -> NDArray[np.uint8]:
    """``clip(grey_of(data), 0, 255)`` as uint8, through a 256-entry table (one byte per cell of work)."""
    levels = np.arange(-128, 128, dtype=np.int64).astype(np.int8)
    lut = np.clip(grey_of(levels), 0, 255).astype(np.uint8)
    return lut[data.astype(np.int16) + 128]


def encode_colour(
    data: NDArray[np.int8], dynamic: NDArray[np.uint32], dynamic_time_max: int, remove_time: int
) -> NDArray[np.uint8]:
    """The thesis colour map (Eq. 5.1-5.3) with the corrections of shared/spec/formats.md; (H, W, 3), row 0 = lowest y.

    Per-cell values come from 256-entry tables of the int8 occupancy and the red
    shade is computed at the dynamic cells only, so the work arrays stay a few
    bytes per cell on large maps.
    """
    levels = np.arange(-128, 128, dtype=np.int64).astype(np.int8)
    grey = grey_of(levels)  # index: data + 128
    grey_lut = np.clip(grey, 0, 255).astype(np.uint8)
    gb_lut = (grey // 5).astype(np.uint8)
    idx = data.astype(np.int16) + 128
    rgb = np.empty((*data.shape, 3), dtype=np.uint8)
    rgb[...] = grey_lut[idx][..., None]
    dyn = (dynamic > 0) & (dynamic <= remove_time) & (data >= 0)
    cells = np.nonzero(dyn)
    red = np.clip(
        _half_up(np.asarray(255.0 * (1.0 - dynamic[cells].astype(np.float64) / dynamic_time_max), np.float64)), 60, 255
    )
    gb = gb_lut[idx[cells]]
    rgb[cells[0], cells[1], 0] = red.astype(np.uint8)
    rgb[cells[0], cells[1], 1] = gb
    rgb[cells[0], cells[1], 2] = gb
    rgb[data < 0] = UNKNOWN_RGB
    return rgb


def decode_colour(rgb: NDArray[np.uint8]) -> NDArray[np.int8]:
    """Occupancy from a colour map (Eq. 5.5 corrected): blue dominant unknown, red dominant dynamic."""
    r = rgb[..., 0].astype(np.int64)
    g = rgb[..., 1].astype(np.int64)
    b = rgb[..., 2].astype(np.int64)
    out = 100 - _half_up(np.asarray(r * 100.0 / 255.0, np.float64))
    red = (r > g) & (r > b)
    out[red] = (100 - _half_up(np.asarray(g * 5 * 100.0 / 255.0, np.float64)))[red]
    out = np.clip(out, 0, 100)
    out[(b > r) & (b > g)] = -1
    return out.astype(np.int8)


def write_pnm(path: Path, pixels: NDArray[np.uint8]) -> None:
    """Binary PGM (H, W) or PPM (H, W, 3), written by Pillow; row 0 of ``pixels`` is the lowest y (written last).

    The header is ``P5``/``P6``, width and height, then 255, each on its own line (netpbm).
    """
    Image.fromarray(np.ascontiguousarray(pixels[::-1])).save(path, format="PPM")


def write_png(path: Path, pixels: NDArray[np.uint8]) -> None:
    """PNG of grey (H, W), grey+alpha (H, W, 2), RGB or RGBA; row 0 = lowest y."""
    Image.fromarray(np.ascontiguousarray(pixels[::-1])).save(path, format="PNG", compress_level=6)


def png_bytes(pixels: NDArray[np.uint8]) -> bytes:
    """The PNG file as bytes (for embedding)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(pixels[::-1])).save(buf, format="PNG")
    return buf.getvalue()


def _text(err: BaseException) -> str:
    """The message of ``err`` as clean text (Pillow gives some as bytes: ``b'Token too long ...'``)."""
    if isinstance(err, OSError) and err.strerror:
        return err.strerror  # "Permission denied", without "[Errno 13]" and the path
    arg = err.args[0] if len(err.args) == 1 else None
    if isinstance(arg, bytes):
        return arg.decode("ascii", errors="replace")
    return str(err)


def read_image(
    path: Path, *, max_cells: int = DEFAULT_MAX_CELLS
) -> tuple[NDArray[np.uint8], NDArray[np.uint8] | None, bool]:
    """Pixels of a PGM/PPM/PNG map image as (H, W) grey or (H, W, 3) colour, row 0 = lowest y.

    The pixel count is read from the header and checked against ``max_cells``
    before the image is decoded.

    Returns:
        (pixels, alpha or None, whether the image is colour).

    Raises:
        MapFileError: not a regular file, more pixels than ``max_cells``, unreadable, truncated
            or of an unsupported kind.
    """
    require_regular_file(path, "map image", MapFileError)
    try:
        pil_limit = Image.MAX_IMAGE_PIXELS
        Image.MAX_IMAGE_PIXELS = None  # the check against max_cells below replaces Pillow's own
        try:
            img = Image.open(path)
        finally:
            Image.MAX_IMAGE_PIXELS = pil_limit
        with img:
            w, h = img.size
            if w * h > max_cells:
                raise MapFileError(
                    f"{path}: the image is {w} x {h} = {w * h:,} pixels, more than --max-cells {max_cells:,}"
                )
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                Image.MAX_IMAGE_PIXELS = None
                try:
                    img.load()
                finally:
                    Image.MAX_IMAGE_PIXELS = pil_limit
            mode = img.mode
            if mode in {"L", "P"} and "transparency" not in img.info:
                arr = np.asarray(img.convert("L"), dtype=np.uint8)
                return arr[::-1].copy(), None, False
            if mode in {"LA", "La"} or (mode in {"L", "P"} and "transparency" in img.info):
                la = np.asarray(img.convert("LA"), dtype=np.uint8)
                return la[::-1, :, 0].copy(), la[::-1, :, 1].copy(), False
            if mode in {"I;16", "I", "F"}:
                raise MapFileError(f"{path}: 16-bit map images are not supported")
            if mode in {"RGBA", "PA"}:
                rgba = np.asarray(img.convert("RGBA"), dtype=np.uint8)
                return rgba[::-1, :, :3].copy(), rgba[::-1, :, 3].copy(), True
            rgb = np.asarray(img.convert("RGB"), dtype=np.uint8)
            return rgb[::-1].copy(), None, True
    except MapFileError:
        raise
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as err:
        raise MapFileError(f"{path}: cannot read the map image ({cut(_text(err))})") from err
