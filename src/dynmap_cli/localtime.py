"""Local time of a time profile: IANA time zones (``--timezone``) and times given on the command line (``--at``)."""

from __future__ import annotations

import datetime as dt
import zoneinfo

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.core.timeofday import n_slots, slot_of
from dynmap_cli.errors import DynmapError

#: every UTC offset of the time zone database is a multiple of 15 minutes, and so is every transition
_BIN_NS = 900 * 1_000_000_000
#: the ordinal parity of 1970-01-01 (day 0 of the epoch's day numbers is even)
_EVEN = dt.date(1970, 1, 1).toordinal() % 2


def zone(name: str) -> zoneinfo.ZoneInfo:
    """The IANA time zone ``name``.

    Raises:
        DynmapError: not a time zone the system's database knows.
    """
    try:
        if not name or name != name.strip() or name.startswith(("/", ".")) or ".." in name:
            raise ValueError(name)
        return zoneinfo.ZoneInfo(name)
    except (zoneinfo.ZoneInfoNotFoundError, ValueError, IsADirectoryError, OSError):
        raise DynmapError(f"--timezone {name!r}: not an IANA time zone (such as UTC or Europe/Berlin)") from None


class LocalClock:
    """The slot of instants under ``profile`` in time zone ``timezone`` (a ``core.timeofday.SlotClock``).

    Instants are looked up per quarter of an hour (UTC offsets and their changes are multiples of 15 min), so a
    scan's thousands of cells cost one look-up.
    """

    def __init__(self, profile: str, timezone: str) -> None:
        self.profile = profile
        self.timezone = timezone
        self.tz = zone(timezone)
        self._n = n_slots(profile)
        self._cache: dict[int, tuple[int, bool]] = {}

    @property
    def n_slots(self) -> int:
        """Slots of the profile."""
        return self._n

    def local(self, ns: int) -> dt.datetime:
        """The local time of an instant."""
        return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).astimezone(self.tz)

    def _lookup(self, ns: int) -> tuple[int, bool]:
        """The slot of one instant and whether its local date is even (days since 1970-01-01)."""
        b = ns // _BIN_NS
        s = self._cache.get(b)
        if s is None:
            t = self.local(b * _BIN_NS)
            s = (slot_of(self.profile, t.weekday(), t.hour), t.date().toordinal() % 2 == _EVEN)
            self._cache[b] = s
        return s

    def slot(self, ns: int) -> int:
        """The slot of one instant."""
        return self._lookup(ns)[0]

    def slots(self, ns: NDArray[np.int64]) -> NDArray[np.int64]:
        """The slot of each instant."""
        bins, inv = np.unique(np.asarray(ns, np.int64) // _BIN_NS, return_inverse=True)
        vals = np.asarray([self._lookup(int(b) * _BIN_NS)[0] for b in bins], np.int64)
        return vals[inv.reshape(-1)].reshape(np.shape(ns))

    def even_days(self, ns: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Whether each instant's local date has an even day number (the held-out fold by day)."""
        bins, inv = np.unique(np.asarray(ns, np.int64) // _BIN_NS, return_inverse=True)
        vals = np.asarray([self._lookup(int(b) * _BIN_NS)[1] for b in bins], np.bool_)
        return vals[inv.reshape(-1)].reshape(np.shape(ns))

    def hour_of_week(self, ns: int) -> float:
        """Local hours since Monday 00:00 of the instant's week."""
        t = self.local(ns)
        return t.weekday() * 24 + t.hour + t.minute / 60 + (t.second + t.microsecond / 1e6) / 3600


def parse_time(text: str, timezone: str) -> int:
    """An ISO 8601 time (``2027-01-11T03:00``, with seconds or an offset such as ``Z``, ``+01:00``) in ns.

    A time without an offset is local time in ``timezone``; one that the clocks skip (the hour a change to
    summer time leaves out) is refused, one they pass twice (the change back) is the first of the two.

    Raises:
        DynmapError: not such a time, or a local time that does not exist.
    """
    try:
        t = dt.datetime.fromisoformat(text.strip())
    except ValueError:
        raise DynmapError(
            f"--at {text!r}: not a time (use ISO 8601, such as 2027-01-11T03:00 or 2027-01-11T03:00+01:00)"
        ) from None
    if t.tzinfo is None:
        tz = zone(timezone)
        local = t.replace(tzinfo=tz, fold=0)
        back = local.astimezone(dt.UTC).astimezone(tz)
        if back.replace(tzinfo=None) != t:
            raise DynmapError(f"--at {text!r}: that local time does not exist in {timezone} (the clocks skip it)")
        t = local
    return round(t.timestamp() * 1e9)


def format_local(ns: int, timezone: str) -> str:
    """An instant as local ISO 8601 with its offset."""
    return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).astimezone(zone(timezone)).isoformat(timespec="seconds")


__all__ = ["LocalClock", "format_local", "parse_time", "zone"]
