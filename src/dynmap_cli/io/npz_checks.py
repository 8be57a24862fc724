"""Checks of ``map.stats.npz`` beyond the grid layers: the small arrays, the event log, the rate layers.

The rules (docs/robustness.md, "Small files and bounded cost"):

- ``version`` is a 0-d integer, ``geometry`` and ``timing`` hold 5 numbers, ``info`` is one string of at
  most :data:`MAX_INFO_CHARS` characters, ``polygon`` is ``(2, N)`` floats with ``N`` at most
  :data:`MAX_POLYGON_POINTS` (the last scan's origin and beam ends);
- ``events_t``, ``events_x``, ``events_y`` are 1-D numbers of one length, no longer than the change events the
  map counted (the sum of ``state_events``: one entry per counted event), all checked from the ``.npy`` headers;
- ``events_x`` / ``events_y`` are finite;
- the rate layers are float and hold no infinity; NaN only where the rate is undefined (no time observed in the
  state it leaves, no change counted, no rate to divide by), exactly where dynmap writes NaN.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.errors import MapFileError

#: The most characters ``info`` may hold (dynmap writes about a kilobyte: version, estimator, parameters).
MAX_INFO_CHARS = 1 << 20
#: The most points ``polygon`` may hold: the origin and one end per beam of a scan of up to 2**20 beams.
MAX_POLYGON_POINTS = 1 + (1 << 20)

_Members = dict[str, tuple[tuple[int, ...], np.dtype[Any]]]
_SMALL = {"version": (), "geometry": (5,), "timing": (5,)}
_EVENTS = ("events_t", "events_x", "events_y")


def _dtype_name(dtype: np.dtype[Any]) -> str:
    return str(dtype) if dtype.kind in "biufcUS" else dtype.kind


def check_members(path: Path, members: _Members, *, checkpoint: bool = False) -> None:
    """Refuse non-grid members of a shape, dtype or size dynmap never writes (from the npy headers).

    In a checkpoint's ``state.npz`` ``events_t`` holds one stamp per scan with events (their sizes are in
    ``event_sizes.npy``), so only ``events_x`` and ``events_y`` must agree in length.

    Raises:
        MapFileError: naming the member and what is expected.
    """
    for name, shape in _SMALL.items():
        if name in members:
            got, dtype = members[name]
            kind = "i" if name == "version" else "if"
            if len(got) == 1 and shape and got != shape and dtype.kind in kind:
                raise MapFileError(f"{path}: {name!r} has {got[0]} values, not {shape[0]}")
            if got != shape or dtype.kind not in kind:
                want = "a 0-d integer" if name == "version" else f"{shape[0]} numbers"
                raise MapFileError(f"{path}: {name!r} has shape {got} {_dtype_name(dtype)}, expected {want}")
    if "info" in members:
        got, dtype = members["info"]
        if got != () or dtype.kind != "U":
            raise MapFileError(f"{path}: 'info' has shape {got} {_dtype_name(dtype)}, expected one string")
        if dtype.itemsize // 4 > MAX_INFO_CHARS:
            raise MapFileError(f"{path}: 'info' holds {dtype.itemsize // 4:,} characters, more than {MAX_INFO_CHARS:,}")
    if "polygon" in members:
        got, dtype = members["polygon"]
        if len(got) != 2 or got[0] != 2 or dtype.kind not in "if":
            raise MapFileError(f"{path}: 'polygon' has shape {got} {_dtype_name(dtype)}, expected (2, N) floats")
        if got[1] > MAX_POLYGON_POINTS:
            raise MapFileError(f"{path}: 'polygon' has {got[1]:,} points, more than {MAX_POLYGON_POINTS:,}")
    present = [n for n in _EVENTS if n in members]
    if present and len(present) < len(_EVENTS) and not checkpoint:  # a merge would drop the whole event log
        missing = [n for n in _EVENTS if n not in members]
        raise MapFileError(f"{path}: the event log lacks {', '.join(missing)} (it has {', '.join(present)})")
    lengths = set()
    for name in _EVENTS:
        if name in members:
            got, dtype = members[name]
            if len(got) != 1 or dtype.kind not in ("i" if name == "events_t" else "f"):
                want = "int64" if name == "events_t" else "float32"
                raise MapFileError(f"{path}: {name!r} has shape {got} {_dtype_name(dtype)}, expected (N,) {want}")
            if not (checkpoint and name == "events_t"):
                lengths.add(got[0])
    if len(lengths) > 1:
        sizes = ", ".join(f"{n} {members[n][0][0]}" for n in _EVENTS if n in members)
        raise MapFileError(f"{path}: the event arrays disagree in length ({sizes})")


def check_event_count(path: Path, members: _Members, counted: int) -> None:
    """Refuse an event log longer than the ``counted`` change events of the map (from the npy headers).

    Raises:
        MapFileError: the event log is longer.
    """
    n = members["events_x"][0][0] if "events_x" in members else 0
    if n > counted:
        raise MapFileError(f"{path}: the event log has {n:,} entries, more than the {counted:,} events the map counted")


def check_event_values(path: Path, x: NDArray[Any], y: NDArray[Any]) -> None:
    """Refuse event coordinates that are not finite.

    Raises:
        MapFileError: NaN or infinite coordinates.
    """
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise MapFileError(f"{path}: the event log holds NaN or infinite coordinates")


def check_rates(path: Path, z: Any, layers: dict[str, NDArray[Any]], shape: tuple[int, ...]) -> None:
    """Refuse rate layers that are not float of the grid's shape, hold infinity, or NaN where a rate is defined.

    ``z`` is the open npz, ``layers`` the state layers (``t_occ``, ``t_free``, ``n_entry``, ``n_exit``).

    Raises:
        MapFileError: naming the layer.
    """
    names = [n for n in z.files if n.startswith("rate_")]
    if not names:
        return
    # one rate layer in memory at a time (and the two the long-run occupancy needs): the counts of NaN
    # where a rate is defined are kept, and reported in the layers' order once every layer passed
    # the shape and infinity checks (the same first error as checking all layers at once)
    keys = [name[5:] for name in names]
    needs_both = ("occupancy_long_run", "wait_to_clear")
    kept: dict[str, NDArray[Any]] = {}
    held: dict[str, NDArray[Any]] = {}
    bad: dict[str, int] = {}
    for name, key in zip(names, keys, strict=True):
        arr = z[name]
        if arr.shape != shape or arr.dtype.kind != "f":
            raise MapFileError(f"{path}: layer {name!r} has shape {arr.shape} {arr.dtype}, expected {shape} float32")
        if np.isinf(arr).any():
            raise MapFileError(f"{path}: layer {name!r} holds infinite values")
        if key in ("lambda_e", "lambda_x"):
            kept[key] = arr
        if key in needs_both:
            held[key] = arr  # checked once both rates are read
        else:
            ok = _rate_defined(key, layers)
            if ok is not None:
                bad[key] = int(np.count_nonzero(np.isnan(arr) & ok))
    if "lambda_e" in kept and "lambda_x" in kept:
        with np.errstate(invalid="ignore"):
            total = kept["lambda_e"].astype(np.float64) + kept["lambda_x"]
            both = {"occupancy_long_run": total > 0, "wait_to_clear": kept["lambda_x"] > 0}
        del total
        for key, arr in held.items():
            bad[key] = int(np.count_nonzero(np.isnan(arr) & both[key]))
    for key in keys:
        if bad.get(key):
            raise MapFileError(f"{path}: layer 'rate_{key}' holds NaN in {bad[key]:,} cells where the rate is defined")


def _rate_defined(key: str, layers: dict[str, NDArray[Any]]) -> NDArray[np.bool_] | None:
    """Where the rate layer ``key`` is defined (its observed time or its changes), None for other keys."""
    for rate, t in (("lambda_e", "t_free"), ("lambda_x", "t_occ")):
        if key in (rate, f"{rate}_lo", f"{rate}_hi"):
            return np.asarray(layers[t] > 0)
    if key == "mean_time_until_change":  # n_entry + n_exit > 0 (both counts are unsigned)
        return np.asarray((layers["n_entry"] > 0) | (layers["n_exit"] > 0))
    return None


__all__ = [
    "MAX_INFO_CHARS",
    "MAX_POLYGON_POINTS",
    "check_event_count",
    "check_event_values",
    "check_members",
    "check_rates",
]
