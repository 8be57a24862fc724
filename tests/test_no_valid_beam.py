"""A scan without a single valid beam is read but not used: ``report.json`` counts it as skipped, with its reason."""

from __future__ import annotations

import json
import random
from pathlib import Path

from dynmap_cli.config import build_config
from dynmap_cli.mapping.run import NO_VALID_BEAM, process_to_folder


def test_scans_of_failed_readings_are_skipped_and_counted(tmp_path: Path) -> None:
    rng = random.Random(1)
    lines = ["# CARMEN Laser Message File"]
    for i in range(30):
        t = 10.0 + 0.1 * i
        # every third scan: every reading 0 (a failed reading of a logger whose range_min is 0)
        ranges = " ".join("0.0" if i % 3 == 0 else f"{rng.uniform(1.0, 3.0):.3f}" for _ in range(181))
        lines.append(f"FLASER 181 {ranges} {0.01 * i} 0 0 {0.01 * i} 0 0 {t} host {t}")
    log = tmp_path / "run.log"
    log.write_text("\n".join(lines) + "\n")
    process_to_folder([log], tmp_path / "out", build_config(), overwrite=False, figures=False)
    r = json.loads((tmp_path / "out" / "report.json").read_text())
    assert r["scans"]["used"] == 20
    assert r["scans"]["skipped"] == {NO_VALID_BEAM: 10}
    assert r["scans"]["in_log"] == r["scans"]["used"] + r["scans"]["skipped_total"]
    assert r["beams"]["below_min"] == 10 * 181  # not hits at the sensor's own cell
    assert r["beams"]["hits"] == 20 * 181
