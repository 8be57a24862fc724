"""Thesis dilation filter (§5.5.5, spec §3.7)."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, nogil=True)
def _fill_columns(
    dyn: NDArray[np.uint32], known: NDArray[np.bool_], out: NDArray[np.uint32], k: int, limit: int
) -> None:
    """The vertical pass, row by row (contiguous reads), reading ``dyn`` and writing ``out``."""
    h, w = dyn.shape
    prev = np.full(w, -1, np.int64)  # row of the last dynamic cell in each column
    for y in range(h):
        for x in range(w):
            v = dyn[y, x]
            if 0 < v <= limit:
                p = prev[x]
                if p >= 0 and 1 < y - p <= 2 * k:
                    ok = False
                    for r in range(max(p + 1, y - k), min(y, p + k + 1)):
                        if known[r, x]:
                            ok = True
                            break
                    if ok:
                        fill = np.uint32((np.uint64(dyn[p, x]) + np.uint64(v)) // np.uint64(2))
                        for r in range(p + 1, y):
                            u = dyn[r, x]
                            if known[r, x] and not (0 < u <= limit):
                                out[r, x] = fill
                prev[x] = y


@numba.njit(cache=True, nogil=True)
def _fill_rows(dyn: NDArray[np.uint32], known: NDArray[np.bool_], out: NDArray[np.uint32], k: int, limit: int) -> None:
    """The horizontal pass, reading ``dyn`` and writing ``out``."""
    h, w = dyn.shape
    for y in range(h):
        p = -1
        for x in range(w):
            v = dyn[y, x]
            if 0 < v <= limit:
                if p >= 0 and 1 < x - p <= 2 * k:
                    ok = False
                    for r in range(max(p + 1, x - k), min(x, p + k + 1)):
                        if known[y, r]:
                            ok = True
                            break
                    if ok:
                        fill = np.uint32((np.uint64(dyn[y, p]) + np.uint64(v)) // np.uint64(2))
                        for r in range(p + 1, x):
                            u = dyn[y, r]
                            if known[y, r] and not (0 < u <= limit):
                                out[y, r] = fill
                p = x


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
    _fill_columns(src, known, vertical, k, limit)
    out = vertical.copy()
    _fill_rows(vertical, known, out, k, limit)
    return out
