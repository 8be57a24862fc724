"""``dynmap merge``: exact, associative and commutative fusion of Markov statistics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.commands.merge import merge_maps
from dynmap_cli.core.merge import ADDITIVE, place
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mapfile import LoadedMap, load_map

FLOATS = ("t_occ", "t_free")


def _same(x: LoadedMap, y: LoadedMap, layers: tuple[str, ...]) -> None:
    assert x.state is not None
    assert y.state is not None
    for k in layers:
        a = x.state.layers[k]
        b = place(y.state.layers[k], y.geometry, x.geometry, 0)
        if k in FLOATS:
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9, err_msg=k)
        else:
            assert np.array_equal(a, b), k


def test_merge_of_two_sessions_equals_one_run_over_both(sessions: dict[str, Path], tmp_path: Path) -> None:
    merge_maps([sessions["A"], sessions["B"]], tmp_path / "M")
    merged, joint = load_map(tmp_path / "M" / "map.yaml"), load_map(sessions["AB"])
    assert merged.geometry == joint.geometry
    _same(merged, joint, ADDITIVE)
    assert merged.state is not None
    assert merged.state.layers["n_entry"].sum() > 50  # people walked: there is something to add
    assert np.array_equal(merged.data, joint.data)  # occupancy from the summed counting map
    assert merged.output is not None
    assert joint.output is not None
    assert np.array_equal(merged.output["dynamic"] > 0, joint.output["dynamic"] > 0)
    assert merged.events is not None
    assert joint.events is not None
    assert merged.events[0].size == joint.events[0].size


def test_merge_is_associative_and_commutative(sessions: dict[str, Path], tmp_path: Path) -> None:
    a, b, c = sessions["A"], sessions["B"], sessions["C"]
    merge_maps([a, b], tmp_path / "AB")
    merge_maps([tmp_path / "AB" / "map.yaml", c], tmp_path / "AB_C")
    merge_maps([b, c], tmp_path / "BC")
    merge_maps([a, tmp_path / "BC" / "map.yaml"], tmp_path / "A_BC")
    merge_maps([c, b, a], tmp_path / "CBA")
    left, right, back = (load_map(tmp_path / n / "map.yaml") for n in ("AB_C", "A_BC", "CBA"))
    everything = (*ADDITIVE, "m_state", "m_logodds", "m_last_obs_ns", "m_last_flip_ns", "data")
    _same(left, right, everything)
    _same(left, back, everything)
    assert left.output is not None
    assert back.output is not None
    assert np.array_equal(left.output["dynamic"], back.output["dynamic"])


def test_merge_command(sessions: dict[str, Path], tmp_path: Path) -> None:
    res = CliRunner().invoke(main, ["merge", str(sessions["A"]), str(sessions["B"]), "-o", str(tmp_path / "F")])
    assert res.exit_code == 0, res.output
    assert res.stdout.strip().endswith("map.yaml")
    for name in ("map.yaml", "map.png", "map.stats.npz", "report.json", "report.html", "config.yaml"):
        assert (tmp_path / "F" / name).exists()
    # a merged map has no log, topics or timing of its own: report.md says "-", never "None"
    md = (tmp_path / "F" / "report.md").read_text()
    assert "None" not in md
    assert "- topics: scan -, odometry -" in md
    # it is the merge's report, and it read no beams (not "beams: 0")
    assert md.startswith("# dynmap merge report\n")
    assert "- beams: none read (merge reads maps, not logs; each session's report counts its own)" in md
    assert f"- session 1: {sessions['A']}" in md  # each session: its map, logs, window and scans
    page = (tmp_path / "F" / "report.html").read_text()
    assert "<h1>dynmap merge report</h1>" in page
    assert "None" not in page  # no field of a log's run (scans in the log, real-time factor) shows as None
    assert "beams: none read" in page


def test_merge_refuses_maps_without_statistics(sessions: dict[str, Path], tmp_path: Path) -> None:
    CliRunner().invoke(main, ["export", str(sessions["A"]), "-o", str(tmp_path / "grey"), "--grey"])
    with pytest.raises(DynmapError, match=r"no map\.stats\.npz"):
        merge_maps([sessions["A"], tmp_path / "grey" / "map.yaml"], tmp_path / "M")
    assert not (tmp_path / "M").exists()


def test_merge_refuses_thesis_maps_and_other_resolutions(sessions: dict[str, Path], tmp_path: Path) -> None:
    from dynmap_cli.commands.process import process
    from dynmap_cli.config import build_config

    process([sessions["a"]], tmp_path / "T", build_config(estimator="thesis"))
    with pytest.raises(DynmapError, match="estimator thesis"):
        merge_maps([sessions["A"], tmp_path / "T" / "map.yaml"], tmp_path / "M")
    process([sessions["a"]], tmp_path / "R", build_config(resolution=0.1))
    res = CliRunner().invoke(main, ["merge", str(sessions["A"]), str(tmp_path / "R" / "map.yaml"), "-o", "x"])
    assert res.exit_code == 2
    assert "resolution 0.1 differs" in res.output
    process([sessions["b"]], tmp_path / "G", build_config(max_gap=2.0))
    with pytest.raises(DynmapError, match="max-gap"):
        merge_maps([sessions["A"], tmp_path / "G" / "map.yaml"], tmp_path / "M")
