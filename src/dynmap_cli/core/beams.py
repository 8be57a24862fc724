"""What each beam of a scan saw, by REP 117 (docs/algorithm.md, "Beams").

=========================================  =================  ==========================================
reading                                    kind               evidence
=========================================  =================  ==========================================
NaN                                        invalid            none (counted in ``nan``)
-Inf                                       invalid            none: too close (counted in ``neg_inf``)
finite, below ``range_min``, or <= 0       invalid            none (counted in ``below_min``)
+Inf                                       no return          free up to the no-return length
finite, at or above ``range_max``          no return          free up to the no-return length
``range_min`` .. ``max_range``             hit                free up to the end cell, the end cell hit
above ``max_range``, below ``range_max``   beyond max range   free up to the no-return length
=========================================  =================  ==========================================

A reading of 0 or less is no distance (drivers and loggers whose ``range_min`` is 0 write 0
for a failed reading): invalid whatever ``range_min`` says.

The no-return length is ``min(no_return_range, max_range, range_max)``: a
no-return reading only says that nothing was within ``range_max``, and is
trusted as free space no farther than ``no_return_range``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

#: default ``--no-return-range`` (m): free space trusted along a beam that saw no return
NO_RETURN_RANGE = 10.0


@dataclass
class BeamStats:
    """What happened to the beams (for the report and ``info``)."""

    beams: int = 0
    hits: int = 0
    nan: int = 0
    inf: int = 0
    below_min: int = 0
    beyond_max: int = 0
    neg_inf: int = 0
    no_return: int = 0

    def as_dict(self) -> dict[str, int]:
        """Plain numbers."""
        return dict(self.__dict__)

    @classmethod
    def from_dict(cls, counts: dict[str, int]) -> BeamStats:
        """The counts of :meth:`as_dict` (a checkpoint's) back."""
        return cls(**{k: int(v) for k, v in counts.items()})


@dataclass(frozen=True)
class Beams:
    """One scan's beams classified.

    Attributes:
        dist: float64 (n,), where each beam's evidence ends (m): the range of a hit, the
            no-return length of a beam that saw nothing, 0 for an invalid reading.
        hit: bool (n,), whether the beam ends in a hit.
    """

    dist: NDArray[np.float64] = field(repr=False)
    hit: NDArray[np.bool_] = field(repr=False)


def classify(
    ranges: NDArray[np.floating],
    range_min: float,
    range_max: float,
    *,
    max_range: float | None = None,
    no_return_range: float = NO_RETURN_RANGE,
    stats: BeamStats | None = None,
) -> Beams:
    """Classify one scan's readings (module docstring table) and count them into ``stats``.

    Args:
        ranges: the readings (m), any float dtype, shape (n,); not modified.
        range_min: the scan's ``range_min``.
        range_max: the scan's ``range_max`` (for CARMEN logs the detected cap).
        max_range: hits are used up to this range (default ``range_max``).
        no_return_range: free space trusted along a beam without a return (m).
        stats: counters to add to.
    """
    r = np.asarray(ranges, dtype=np.float64)
    limit = range_max if max_range is None else min(range_max, max_range)
    free_len = max(0.0, min(no_return_range, limit))
    with np.errstate(invalid="ignore"):
        nan = np.isnan(r)
        pos_inf = np.isposinf(r)
        neg_inf = np.isneginf(r)
        finite = np.isfinite(r)
        below = finite & ((r < range_min) | (r <= 0.0))
        no_ret = pos_inf | (finite & (r >= range_max) & ~below)
        valid = finite & ~below & (r < range_max)
        hit = valid & (r <= limit)
        beyond = valid & (r > limit)
    dist = np.where(hit, r, np.where(no_ret | beyond, free_len, 0.0))
    if stats is not None:
        stats.beams += int(r.size)
        stats.hits += int(hit.sum())
        stats.nan += int(nan.sum())
        stats.inf += int(pos_inf.sum() + neg_inf.sum())
        stats.neg_inf += int(neg_inf.sum())
        stats.below_min += int(below.sum())
        stats.no_return += int(no_ret.sum())
        stats.beyond_max += int(beyond.sum())
    return Beams(dist, hit)
