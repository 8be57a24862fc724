"""The localisation-noise model of ``dynmap simulate --pose-noise amcl``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from dynmap_cli.bags import open_bag
from dynmap_cli.records import Transform
from dynmap_cli.sim import simulate_to
from dynmap_cli.sim.localisation import MODELS, NoisyLocaliser


def test_errors_have_the_localiser_spread_and_jump_at_updates() -> None:
    model = MODELS["amcl"]
    times, err = model.errors(3600.0, seed=0)
    assert np.diff(times) == pytest.approx(1.0 / model.rate)
    sx, sy, syaw = err.std(axis=0)
    assert 0.025 < sx < 0.045
    assert 0.025 < sy < 0.045
    assert math.radians(0.4) < syaw < math.radians(0.7)
    big = np.hypot(np.diff(err[:, 0]), np.diff(err[:, 1])) > 0.1  # relocalisation jumps happen, seldom
    assert 0 < big.mean() < 0.05
    loc = NoisyLocaliser(model, 10.0, seed=0)
    assert loc.at(0.26) == loc.at(0.49)  # constant between updates ...
    assert loc.at(0.49) != loc.at(0.51)  # ... and a jump at each


def test_noise_changes_only_map_to_odom(tmp_path: Path) -> None:
    clean, noisy = tmp_path / "a.mcap", tmp_path / "b.mcap"
    simulate_to("drive", clean, duration=5.0)
    simulate_to("drive", noisy, duration=5.0, pose_noise="amcl")
    truth = json.loads((tmp_path / "b.mcap.truth.json").read_text())
    assert truth["pose_noise"]["model"] == "amcl"
    assert "pose_noise" not in json.loads((tmp_path / "a.mcap.truth.json").read_text())

    def edges(path: Path) -> dict[tuple[str, str], list[tuple[float, float, float]]]:
        out: dict[tuple[str, str], list[tuple[float, float, float]]] = {}
        with open_bag([path]) as bag:
            for rec in bag.records():
                if isinstance(rec, Transform) and not rec.static:
                    out.setdefault((rec.parent, rec.child), []).append((rec.x, rec.y, rec.yaw))
        return out

    a, b = edges(clean), edges(noisy)
    assert a[("odom", "base_link")] == b[("odom", "base_link")]
    d = np.array(a[("map", "odom")]) - np.array(b[("map", "odom")])
    assert 0.005 < float(np.abs(d[:, :2]).mean()) < 0.1
