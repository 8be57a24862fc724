"""Thesis dilation filter (§5.5.5, spec §3.7)."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, nogil=True)
def _pass_columns(dyn: NDArray[np.uint32], known: NDArray[np.bool_], k: int, limit: int) -> NDArray[np.uint32]:
    """One vertical pass: read ``dyn``, return a new array (the rule does not see its own writes)."""
    h, w = dyn.shape
    out = dyn.copy()
    for x in range(w):
        prev = -1  # row of the last dynamic cell below the current row, -1 none
        for y in range(h):
            v = dyn[y, x]
            if 0 < v <= limit:
                if prev >= 0 and y - prev > 1 and y - prev <= 2 * k:
                    # is there a known non-dynamic cell between with both within k?
                    ok = False
                    for r in range(max(prev + 1, y - k), min(y, prev + k + 1)):
                        if known[r, x]:
                            ok = True
                            break
                    if ok:
                        fill = (np.uint64(dyn[prev, x]) + np.uint64(v)) // np.uint64(2)
                        for r in range(prev + 1, y):
                            if known[r, x] and not (0 < dyn[r, x] <= limit):
                                out[r, x] = np.uint32(fill)
                prev = y
    return out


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
    vertical = _pass_columns(np.ascontiguousarray(dynamic), np.ascontiguousarray(known), k, limit)
    horizontal = _pass_columns(np.ascontiguousarray(vertical.T), np.ascontiguousarray(known.T), k, limit)
    return np.ascontiguousarray(horizontal.T)
