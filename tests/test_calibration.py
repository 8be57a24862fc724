"""benchmarks/calibration.py: the coverage section is computed from the rows and replaces only itself."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from benchmarks.calibration import HEADER, real_lines, section, splice


def _row(
    case: str,
    door: str,
    changes: float,
    covered: bool,
    width: float,
    point: float = 20.0,
    seed: int = 0,
    true_changes: int = 6,
) -> dict[str, Any]:
    return {
        "case": case,
        "door": door,
        "seed": seed,
        "true_s": 20.0,
        "true_changes": true_changes,
        "found": True,
        "changes": changes,
        "point_s": point,
        "low_s": point / 2,
        "high_s": point * 2,
        "covered": covered,
        "rel_width": width,
    }


def test_section_counts_coverage_width_and_few_change_doors() -> None:
    rows = [
        _row("doors-markov-120s", "door_a", 3, True, 2.0, point=18.0),
        _row("doors-markov-120s", "door_a", 5, False, 1.0, point=22.0),
        # 20 changes in the case's 120 s: an observer of every change would not cover the 20 s truth
        _row("doors-markov-120s", "door_a", 30, True, 0.5, point=30.0, true_changes=20),
        {"case": "doors-markov-120s", "door": "door_a", "seed": 1, "true_s": 20.0, "found": False},
    ]
    text = "\n".join(section(rows, seeds=4))
    assert "| `doors-markov-120s` |" in text
    assert "| door_a | 3 / 4 | 5 (3-30) | 6 | 0.83 | 1.10 | - | 67% | 67% | 1.17 | 2 | 50% | 1.50 |" in text
    assert "- Overall: 67% of 3 found doors covered (target 85%-95%: NOT met)" in text
    assert "- Few changes (2-6 seen): 50% of 2 covered (target at least 80%: NOT met)" in text
    assert "1 door runs without an area" in text


def test_merged_visits_are_compared_with_the_one_log_seed_by_seed() -> None:
    rows = [
        _row("patrol-1h", "door_a", 9, True, 1.0, seed=0),
        _row("patrol-1h-visits", "door_a", 9, True, 1.0, seed=0),
        _row("patrol-1h", "door_a", 9, True, 1.0, seed=1),
        _row("patrol-1h-visits", "door_a", 9, True, 1.0, point=21.0, seed=1),
    ]
    text = "\n".join(section(rows, seeds=2))
    assert "1 of 2 door runs have the same point and interval" in text
    assert "- Markov-chain doors only (`doors-markov` and `patrol`" in text


def _area(kind: str, point: float, low: float, high: float) -> dict[str, Any]:
    return {
        "cells": 40,
        "kind": kind,
        "time_until_change_s": point,
        "time_until_change_interval_s": [low, high],
        "lambda_e": (0.1, 0.05, 0.2),
        "lambda_x": (1.0, 1.0, 1.0),
        "posterior": {"counts": "median cell", "changes": 4.0, "observed_s": 80.0},
    }


def test_the_real_log_lines_count_the_points_outside_their_interval() -> None:
    areas = [_area("walking path", 10.0, 5.0, 20.0), _area("door-like", 30.0, 31.0, 40.0)]
    text = "\n".join(real_lines(areas, Path("demo.bag")))
    assert "2 dynamic areas, 2 with an interval" in text
    assert "1 of 2 points lie inside their own interval" in text
    assert "| walking path | 1 | median cell | 4 | 80.0 | 10.00 | 1.50 (1.50-1.50) |" in text
    assert "absent" in "\n".join(real_lines(None, Path("demo.bag")))


def test_splice_replaces_only_its_section(tmp_path: Path) -> None:
    doc = tmp_path / "accuracy.md"
    doc.write_text("# A\n\n## Doors\n\nx\n\n## Real people: the leg_tracker stationary demo\n\ny\n")
    splice(doc, [HEADER, "", "first", ""])
    splice(doc, [HEADER, "", "second", ""])
    text = doc.read_text()
    assert text.count(HEADER) == 1
    assert "first" not in text
    assert text.index("## Doors") < text.index("second") < text.index("## Real people")
    assert text.endswith("y\n")
