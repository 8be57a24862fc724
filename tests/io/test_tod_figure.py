"""The time-of-day figure draws the chosen periodic model as it is."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import numpy as np

from dynmap_cli.core.timeofday import slot_names
from dynmap_cli.io.tod_figure import _model, draw_time_of_day


def _steps(profile: str, values: list[float]) -> dict[str, Any]:
    return {
        "kind": "steps",
        "chosen": "2 steps",
        "harmonics": 0,
        "mean": float(np.mean(values)),
        "periods_h": [],
        "amplitudes": [],
        "coef": [float(np.mean(values))],
        "bounds": [0.02, 0.98],
        "slot_values": values,
    }


def test_a_step_model_is_drawn_as_its_steps_not_as_its_mean() -> None:
    office = [0.9 if h < 8 or h >= 18 else 0.1 for h in range(24)]
    v = _model(_steps("hours", office), "hours", np.asarray([3.5, 12.5, 20.5]))
    np.testing.assert_allclose(v, [0.9, 0.1, 0.9])
    # weekday-hours: the weekend's slots on Saturday, the weekdays' on any weekday (not Monday only)
    week = office + [0.5] * 24
    v = _model(_steps("weekday-hours", week), "weekday-hours", np.asarray([3 * 24 + 12.5, 5 * 24 + 12.5]))
    np.testing.assert_allclose(v, [0.1, 0.5])


def test_a_harmonic_model_is_its_formula(tmp_path: Path) -> None:
    periodic = {"kind": "harmonics", "chosen": "1 harmonic", "periods_h": [24.0], "coef": [0.5, 0.3, 0.0]}
    periodic["bounds"] = [0.02, 0.98]
    v = _model(periodic, "hours", np.asarray([0.0, 12.0]))
    np.testing.assert_allclose(v, [0.8, 0.2])
    slots = [{"occupancy": 0.5, "occupancy_interval": [0.4, 0.6]} for _ in slot_names("weekday-hours")]
    tod = {"profile": "weekday-hours", "periodic": _steps("weekday-hours", [0.5] * 48), "slots": slots}
    area = SimpleNamespace(id=1, kind="door", time_of_day=tod)
    out = tmp_path / "time_of_day.png"
    assert draw_time_of_day(out, cast("Any", [area]))
    assert out.stat().st_size > 0
