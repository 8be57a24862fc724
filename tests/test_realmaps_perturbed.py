"""``python -m benchmarks.realmaps --perturb`` on the intel and aces logs: refinement brings the walls back."""

from __future__ import annotations

from pathlib import Path

import pytest
from benchmarks.realmaps_perturbed import TARGETS, measure, section, splice

from dynmap_cli.poses import read_tum
from tests.conftest import shared_path


@pytest.mark.slow
def test_refinement_on_perturbed_intel(tmp_path: Path) -> None:
    log = shared_path("real", "carmen", "intel-corrected.log.gz")
    r = measure(log, tmp_path)
    traj = read_tum(tmp_path / "intel-corrected.tum")
    assert len(traj.stamps) == r.scans
    # the perturbation leaks walls (measured 0.78%); refinement removes most of it (0.30%: the targets met),
    # keeping the walls; the unperturbed poses refined leak less again (0.06%): the matcher's consensus
    assert r.refined["leaks"] <= TARGETS["leaks"]
    assert r.refined["leaks"] < 0.75 * r.plain["leaks"]
    assert r.floor["leaks"] < r.refined["leaks"]
    assert r.refined["wall_recall"] >= TARGETS["wall_recall"]
    assert r.refined["wall_recall"] >= r.plain["wall_recall"]
    tr = r.corrections["translation_m"]
    assert isinstance(tr, dict)
    assert 0.005 < tr["median"] < 0.06  # the noise is about 3 cm per axis
    doc = tmp_path / "realmaps.md"
    doc.write_text("# head\n\ntext\n", encoding="utf-8")
    splice(doc, section([r]))
    splice(doc, section([r]))  # replaced between the markers, not appended twice
    text = doc.read_text(encoding="utf-8")
    assert text.startswith("# head\n\ntext\n")
    assert text.count("| intel-corrected |") == 1


@pytest.mark.slow
def test_refinement_on_perturbed_aces_meets_the_targets(tmp_path: Path) -> None:
    # a sparse log (440 scans, 2.2 s apart): the perturbation leaks 2.2% of the walls, refined 0.79% (measured)
    r = measure(shared_path("real", "carmen", "aces-corrected.log.gz"), tmp_path)
    assert r.plain["leaks"] > TARGETS["leaks"]
    assert r.refined["leaks"] <= TARGETS["leaks"]
    assert r.refined["wall_recall"] >= TARGETS["wall_recall"]
    assert r.meets()
