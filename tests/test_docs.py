"""Numbers the README quotes are the numbers ``make figures`` wrote into docs/scenarios.md."""

from __future__ import annotations

import re

from tests.conftest import ROOT


def test_readme_door_intervals_are_the_generated_ones() -> None:
    readme = (ROOT / "README.md").read_text()
    scenarios = (ROOT / "docs" / "scenarios.md").read_text()
    quoted = re.search(r"measures ([\d.]+) s and ([\d.]+) s", readme)
    assert quoted, "the README quotes the doors sample's measured intervals"
    row = next(line for line in scenarios.splitlines() if line.startswith("| `doors.mcap`"))
    generated = re.findall(r"(door_[ab]): [^;]*?median dynamic ([\d.]+) s", row)
    assert [name for name, _ in generated] == ["door_a", "door_b"]
    assert list(quoted.groups()) == [value for _, value in generated]
