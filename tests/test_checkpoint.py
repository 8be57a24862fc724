"""``--checkpoint-every`` and ``--resume``: an interrupted run continues to the same map."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.commands.process import process
from dynmap_cli.config import ProcessConfig, build_config
from dynmap_cli.core.state import LAYERS
from dynmap_cli.errors import DynmapError
from dynmap_cli.io.mapfile import load_map
from tests.conftest import SAMPLES


def same_maps(a: Path, b: Path) -> None:
    x, y = load_map(a / "map.yaml"), load_map(b / "map.yaml")
    assert x.state is not None
    assert y.state is not None
    for k in LAYERS:
        assert np.array_equal(x.state.layers[k], y.state.layers[k]), k
    assert x.output is not None
    assert y.output is not None
    for k in ("data", "dynamic", "dynamic_trend", "dynamic_time", "events_t"):
        assert np.array_equal(x.output[k], y.output[k]), k
    assert (a / "map.ppm").read_bytes() == (b / "map.ppm").read_bytes()


def _stopped_at_scan_700(bag: Path, out: Path, cfg: ProcessConfig) -> None:
    """``process`` with a checkpoint every 10 s of log, stopped (Ctrl-C) at scan 700 of the log's 1200."""

    def stop(scans: int, _total: int | None) -> None:
        if scans >= 700:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        process([bag], out, cfg, progress=stop, checkpoint_every=10.0)


@pytest.mark.parametrize("estimator", ["markov", "thesis"])
def test_an_interrupted_run_resumes_to_the_same_map(tmp_path: Path, estimator: str) -> None:
    bag = SAMPLES / "walking"
    cfg = build_config(estimator=estimator)
    process([bag], tmp_path / "whole", cfg)
    out = tmp_path / "run"
    _stopped_at_scan_700(bag, out, cfg)
    assert not out.exists()
    ckpt = tmp_path / "run.checkpoint"
    assert (ckpt / "checkpoint.json").exists()
    result = process([bag], out, cfg, resume=True)
    assert result.report["resumed_from_s"] > 0
    assert not ckpt.exists()  # removed once the run is complete
    same_maps(out, tmp_path / "whole")


def test_a_resumed_run_reports_the_counts_of_the_whole_run(tmp_path: Path) -> None:
    """The report's notes and scan counts go on from the checkpoint: they equal those of a run never stopped."""
    import json

    bag = SAMPLES / "walking"
    # every scan interval is longer than --max-gap (counted in the notes), every hit beyond the free reach
    cfg = build_config(max_gap=0.05)
    whole = process([bag], tmp_path / "whole", cfg).report
    out = tmp_path / "run"
    _stopped_at_scan_700(bag, out, cfg)
    meta = json.loads((tmp_path / "run.checkpoint" / "checkpoint.json").read_text())
    assert meta["counts"]["estimator"]["long_intervals"] > 0
    resumed = process([bag], out, cfg, resume=True).report
    assert any("max-gap" in k for k in whole["notes"])
    assert resumed["notes"] == whole["notes"]
    assert resumed["scans"] == whole["scans"]
    assert resumed["beams"] == whole["beams"]


def test_resume_refuses_another_run(tmp_path: Path) -> None:
    bag = SAMPLES / "walking"

    def stop(scans: int, _total: int | None) -> None:
        if scans >= 400:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        process([bag], tmp_path / "run", build_config(), progress=stop, checkpoint_every=5.0)
    with pytest.raises(DynmapError, match="other parameters"):
        process([bag], tmp_path / "run", build_config(min_events=3), resume=True)
    with pytest.raises(DynmapError, match="not of"):
        process([SAMPLES / "box_placed"], tmp_path / "run", build_config(), resume=True)
    with pytest.raises(DynmapError, match="no checkpoint"):
        process([bag], tmp_path / "other", build_config(), resume=True)
    res = CliRunner().invoke(main, ["process", str(bag), "-o", str(tmp_path / "x"), "--checkpoint-every", "soon"])
    assert res.exit_code == 2
    assert "duration" in res.output


@pytest.mark.slow
def test_sigterm_then_resume(tmp_path: Path) -> None:
    """A real process killed with SIGTERM after its first checkpoint; the resumed map equals a whole run."""
    bag = tmp_path / "drive.bag"
    res = CliRunner().invoke(main, ["simulate", "drive", "-o", str(bag), "--duration", "300"])
    assert res.exit_code == 0, res.output
    process([bag], tmp_path / "whole", build_config())
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "dynmap_cli.cli",
        "-q",
        "process",
        str(bag),
        "-o",
        str(out),
        "--checkpoint-every",
        "20s",
    ]
    child = subprocess.Popen(cmd, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    marker = tmp_path / "run.checkpoint" / "checkpoint.json"
    deadline = time.monotonic() + 120
    while not marker.exists() and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert child.poll() is None, "the run ended before its first checkpoint"
    child.send_signal(signal.SIGTERM)
    assert child.wait(timeout=60) == 143
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if ".partial-" in p.name]
    res = CliRunner().invoke(main, ["-q", "process", str(bag), "-o", str(out), "--resume"])
    assert res.exit_code == 0, res.output
    same_maps(out, tmp_path / "whole")
