"""Thesis dilation filter (§5.5.5, spec §3.7)."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, nogil=True)
def _fill(
    dyn: NDArray[np.uint32], known: NDArray[np.bool_], out: NDArray[np.uint32], k: int, limit: int, axis: int
) -> None:
    """One pass along ``axis`` (0: columns, 1: rows), reading ``dyn`` and writing ``out``."""
    h, w = dyn.shape
    lines = w if axis == 0 else h
    length = h if axis == 0 else w
    for line in range(lines):
        prev = -1  # position of the last dynamic cell on this line, -1 none
        for pos in range(length):
            y, x = (pos, line) if axis == 0 else (line, pos)
            v = dyn[y, x]
            if 0 < v <= limit:
                if prev >= 0 and 1 < pos - prev <= 2 * k:
                    # a known non-dynamic cell between with both ends within k?
                    ok = False
                    for r in range(max(prev + 1, pos - k), min(pos, prev + k + 1)):
                        ry, rx = (r, line) if axis == 0 else (line, r)
                        if known[ry, rx]:
                            ok = True
                            break
                    if ok:
                        py, px = (prev, line) if axis == 0 else (line, prev)
                        fill = np.uint32((np.uint64(dyn[py, px]) + np.uint64(v)) // np.uint64(2))
                        for r in range(prev + 1, pos):
                            ry, rx = (r, line) if axis == 0 else (line, r)
                            u = dyn[ry, rx]
                            if known[ry, rx] and not (0 < u <= limit):
                                out[ry, rx] = fill
                prev = pos


def dilate(dynamic: NDArray[np.uint32], known: NDArray[np.bool_], dilate_size: int, limit: int) -> NDArray[np.uint32]:
    """The thesis dilation: fill known non-dynamic cells between two nearby dynamic cells.

    For a known cell with dynamic = 0 (or above ``limit``, i.e. not dynamic), A is
    the nearest dynamic cell above within k = dilate_size // 2 and B the nearest
    below within k; if both exist, every known non-dynamic cell strictly between A
    and B gets (dynamic_A + dynamic_B) // 2.  Then the same left/right, on the
    result of the vertical pass.  Each pass reads a copy, so the result does not
    depend on the order cells are visited.

    Args:
        dynamic: uint32 (H, W), ms; not modified.
        known: bool (H, W), cells known in the dynamic map.
        dilate_size: the thesis' window size.
        limit: ``dynamic_remove_time``: values above it are not dynamic.

    Returns:
        A new uint32 (H, W) array.
    """
    k = dilate_size // 2
    if k < 1:
        return dynamic.copy()
    src = np.ascontiguousarray(dynamic)
    known = np.ascontiguousarray(known)
    vertical = src.copy()
    _fill(src, known, vertical, k, limit, 0)
    out = vertical.copy()
    _fill(vertical, known, out, k, limit, 1)
    return out
