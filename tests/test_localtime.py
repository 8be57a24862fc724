"""Local time of the time profiles: IANA zones, summer time, ``--at`` parsing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dynmap_cli.errors import DynmapError
from dynmap_cli.localtime import LocalClock, format_local, parse_time

S = 10**9


def utc(text: str) -> int:
    return parse_time(text + "Z", "UTC")


def test_slots_follow_the_change_to_summer_time() -> None:
    clock = LocalClock("hours", "Europe/Berlin")
    # 2024-03-31: 02:00 CET becomes 03:00 CEST (01:00 UTC)
    assert clock.slot(utc("2024-03-31T00:30:00")) == 1
    assert clock.slot(utc("2024-03-31T01:30:00")) == 3
    # 2024-10-27: 03:00 CEST becomes 02:00 CET (01:00 UTC): 02:xx twice
    assert clock.slot(utc("2024-10-27T00:30:00")) == 2
    assert clock.slot(utc("2024-10-27T01:30:00")) == 2
    assert clock.slot(utc("2024-10-27T02:30:00")) == 3
    ns = np.asarray([utc("2024-03-31T00:30:00"), utc("2024-03-31T01:30:00"), utc("2024-07-01T12:00:00")])
    assert clock.slots(ns).tolist() == [1, 3, 14]


def test_weekday_slots_and_quarter_hour_zones() -> None:
    clock = LocalClock("weekday-hours", "Asia/Kathmandu")  # UTC+05:45
    # Friday 2027-01-15 18:20 UTC is Saturday 00:05 in Kathmandu: a weekend slot
    assert clock.slot(utc("2027-01-15T18:20:00")) == 24
    assert clock.slot(utc("2027-01-15T18:10:00")) == 23  # Friday 23:55
    assert clock.hour_of_week(utc("2027-01-11T00:00:00")) == pytest.approx(5.75)  # Monday 05:45


def test_parse_time_local_offsets_and_errors() -> None:
    assert parse_time("2027-01-11T03:00", "UTC") == utc("2027-01-11T03:00:00")
    assert parse_time("2027-01-11T03:00", "Europe/Berlin") == utc("2027-01-11T02:00:00")
    assert parse_time("2027-01-11T03:00+01:00", "UTC") == utc("2027-01-11T02:00:00")
    # a local time passed twice: the first of the two (summer time)
    assert parse_time("2024-10-27T02:30", "Europe/Berlin") == utc("2024-10-27T00:30:00")
    with pytest.raises(DynmapError, match="does not exist in Europe/Berlin"):
        parse_time("2024-03-31T02:30", "Europe/Berlin")
    with pytest.raises(DynmapError, match="--at 'noon': not a time"):
        parse_time("noon", "UTC")
    with pytest.raises(DynmapError, match="--timezone 'Mars/Olympus': not an IANA time zone"):
        parse_time("2027-01-11T03:00", "Mars/Olympus")
    with pytest.raises(DynmapError, match="not an IANA time zone"):
        LocalClock("hours", "../etc/passwd")
    assert format_local(utc("2027-07-01T10:00:00"), "Europe/Berlin") == "2027-07-01T12:00:00+02:00"


def test_predict_checks_its_arguments_before_reading_the_map(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from dynmap_cli.cli import main

    absent = tmp_path / "nothing" / "map.yaml"  # never read: the arguments are wrong first
    for args, said in (
        (["--at", "tomorrow"], "--at 'tomorrow': not a time"),
        (["--at", "2027-01-11T03:00", "--timezone", "Moon/Base"], "not an IANA time zone"),
    ):
        res = CliRunner().invoke(main, ["predict", str(absent), *args, "-o", str(tmp_path / "p")])
        assert res.exit_code != 0
        assert said in res.output
        assert not (tmp_path / "p").exists()
