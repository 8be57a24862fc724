"""The duration grammar of ``--timeline`` and ``--checkpoint-every``."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.durations import parse_duration


@pytest.mark.parametrize(
    ("text", "seconds"),
    [
        ("10", 10.0),
        ("10s", 10.0),
        ("1ms", 0.001),
        ("500ms", 0.5),
        ("1.5min", 90.0),
        ("2m", 120.0),
        ("1h", 3600.0),
        (" 2 H ", 7200.0),
        (".5s", 0.5),
        ("1e3ms", 1.0),
    ],
)
def test_durations_of_the_grammar(text: str, seconds: float) -> None:
    assert parse_duration(text) == pytest.approx(seconds, rel=1e-12)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("inf", "expected a duration"),
        ("nan", "expected a duration"),
        ("infs", "expected a duration"),
        ("-1s", "expected a duration"),
        ("1x", "expected a duration"),
        ("1 s s", "expected a duration"),
        ("", "expected a duration"),
        ("1e999s", "finite"),
        ("0s", "positive"),
        ("0.0h", "positive"),
    ],
)
def test_what_is_not_a_duration(text: str, problem: str) -> None:
    with pytest.raises(ValueError, match=problem):
        parse_duration(text)


def test_minimum() -> None:
    assert parse_duration("100ms", minimum=0.1) == pytest.approx(0.1)
    with pytest.raises(ValueError, match=r"at least 0\.1 s"):
        parse_duration("99ms", minimum=0.1)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("1ms", "at least 0.1 s (each frame holds the whole grid), got '1ms'"),
        ("1e-9s", "at least 0.1 s (each frame holds the whole grid), got '1e-9s'"),
        ("inf", "expected a duration like 500ms, 10s, 1.5min or 1h, got 'inf'"),
        ("soon", "expected a duration like 500ms, 10s, 1.5min or 1h, got 'soon'"),
    ],
)
def test_cli_timeline_refuses_bad_intervals(value: str, message: str, tmp_path: Path) -> None:
    res = CliRunner().invoke(
        main, ["process", str(tmp_path / "no.bag"), "-o", str(tmp_path / "o"), "--timeline", value]
    )
    assert res.exit_code == 2
    assert res.output.rstrip().splitlines()[-1] == f"Error: Invalid value for '--timeline': {message}"


def test_cli_timeline_accepts_minutes_with_a_fraction(tmp_path: Path) -> None:
    """``1.5min`` passes the option (the run then fails on the missing log, not on the duration)."""
    log = tmp_path / "no.bag"
    res = CliRunner().invoke(main, ["process", str(log), "-o", str(tmp_path / "o"), "--timeline", "1.5min"])
    assert res.exit_code == 2
    assert "--timeline" not in res.output
    assert res.output.startswith(f"Error: {log}:")
    assert sorted(tmp_path.iterdir()) == []
