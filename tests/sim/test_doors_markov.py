"""The ``doors-markov`` scenario: its doors are two-state Markov chains with the stated mean."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.sim.scenarios import MARKOV_DOORS, PATROL_DOORS, ground_truth, make_scenario


def test_markov_doors_have_exponential_dwells_with_the_stated_means() -> None:
    truth = ground_truth(make_scenario("doors-markov", duration=40_000.0, seed=7))
    for d, (name, p_closed, tau) in zip(truth["doors"], MARKOV_DOORS, strict=True):
        assert d["name"] == name
        assert d["model_mean_interval_s"] == tau
        t = np.array([0.0, *d["toggles"]])
        gaps = np.diff(t)
        closed, opened = gaps[0::2], gaps[1::2]
        assert abs(gaps.mean() / tau - 1) < 0.1
        assert abs(closed.mean() / (2 * p_closed * tau) - 1) < 0.1
        assert abs(opened.mean() / (2 * (1 - p_closed) * tau) - 1) < 0.1
        # exponential: the standard deviation of a dwell equals its mean (a jittered door's is about 0.1 of it)
        assert 0.85 < closed.std() / closed.mean() < 1.15


def test_the_seed_draws_other_toggles_and_the_doors_scenario_is_unchanged() -> None:
    a = ground_truth(make_scenario("doors-markov", duration=600.0, seed=1))["doors"][0]["toggles"]
    b = ground_truth(make_scenario("doors-markov", duration=600.0, seed=2))["doors"][0]["toggles"]
    assert a != b
    doors = ground_truth(make_scenario("doors", duration=180.0))["doors"]
    assert all("model_mean_interval_s" not in d for d in doors)


def test_the_patrol_doors_state_their_chain_mean() -> None:
    """The patrol's doors are chains too: the truth gives the mean time between changes the intervals are scored on."""
    truth = ground_truth(make_scenario("patrol", duration=200_000.0, seed=3))
    for d, (name, _a, _b, mean_closed, mean_open) in zip(truth["doors"], PATROL_DOORS, strict=True):
        assert d["name"] == name
        assert d["model_mean_interval_s"] == (mean_closed + mean_open) / 2
        assert abs(d["true_mean_interval_s"] / d["model_mean_interval_s"] - 1) < 0.1


def test_a_patrol_too_short_for_two_visits_is_one_clear_error(tmp_path: Path) -> None:
    """The box of a patrol goes between two visits: fewer are refused, naming the file and the least duration."""
    out = tmp_path / "p.bag"
    result = CliRunner().invoke(main, ["simulate", "patrol", "-o", str(out), "--duration", "3"])
    assert result.exit_code == 2
    assert str(out) in result.output
    assert "0 visits" in result.output
    assert "--duration 112 or more" in result.output
    assert not list(tmp_path.iterdir())
