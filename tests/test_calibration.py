"""benchmarks/calibration.py: the coverage section is computed from the rows and replaces only itself."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from benchmarks.calibration import HEADER, section, splice


def _row(case: str, door: str, changes: float, covered: bool, width: float) -> dict[str, Any]:
    return {
        "case": case,
        "door": door,
        "seed": 0,
        "true_s": 20.0,
        "found": True,
        "changes": changes,
        "covered": covered,
        "rel_width": width,
    }


def test_section_counts_coverage_width_and_few_change_doors() -> None:
    rows = [
        _row("doors-markov-120s", "door_a", 3, True, 2.0),
        _row("doors-markov-120s", "door_a", 5, False, 1.0),
        _row("doors-markov-120s", "door_a", 30, True, 0.5),
        {"case": "doors-markov-120s", "door": "door_a", "seed": 1, "true_s": 20.0, "found": False},
    ]
    text = "\n".join(section(rows, seeds=4))
    assert "| `doors-markov-120s` |" in text
    assert "| door_a | 3 / 4 | 5 (3-30) | 67% | 1.17 | 2 | 50% | 1.50 |" in text
    assert "- Overall: 67% of 3 found doors covered (target 85%-95%: NOT met)" in text
    assert "- Few changes (2-6 seen): 50% of 2 covered (target at least 80%: NOT met)" in text
    assert "1 door runs without an area" in text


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
