"""``--time-profile`` end to end on a small office-days log: exact merge and resume, ``predict``, the errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.io.mapfile import load_map
from tests.test_one_line_errors import one_line_error

pytestmark = pytest.mark.slow
TZ = "Europe/Berlin"
PROFILE = ["--time-profile", "hours", "--timezone", TZ]


def run(*args: Any) -> None:
    res = CliRunner().invoke(main, ["-q", *[str(a) for a in args]])
    assert res.exit_code == 0, res.output


@pytest.fixture(scope="module")
def office(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Three hours of office-days (18 visits, 1 scan a second): whole, in two halves, and without a profile."""
    tmp = tmp_path_factory.mktemp("tod")
    log = tmp / "office.mcap"
    run("simulate", "office-days", "-o", log, "--duration", 10800, "--scan-rate", 1)
    out = {"log": log, "whole": tmp / "whole", "a": tmp / "a", "b": tmp / "b", "plain": tmp / "plain"}
    run("process", log, "-o", out["whole"], *PROFILE)
    run("process", log, "-o", out["a"], "--end", 5100, *PROFILE)
    run("process", log, "-o", out["b"], "--start", 5100, *PROFILE)
    run("process", log, "-o", out["plain"], "--end", 700)
    return out


def stats(folder: Path) -> dict[str, np.ndarray]:
    with np.load(folder / "map.stats.npz") as z:
        return {k: z[k] for k in z.files if k.startswith(("state_tod_", "state_pair_", "state_n_"))}


def same_statistics(a: Path, b: Path) -> None:
    sa, sb = stats(a), stats(b)
    assert sorted(sa) == sorted(sb)
    assert any(k.startswith("state_tod_") for k in sa)
    differ = [k for k in sa if not np.array_equal(sa[k], sb[k])]
    assert not differ, differ[:5]


def test_profile_is_written_in_the_map(office: dict[str, Path]) -> None:
    meta = yaml.safe_load((office["whole"] / "map.yaml").read_text().split("\ndynamic:")[0])
    assert (meta["time_profile"], meta["timezone"]) == ("hours", TZ)
    cfg = yaml.safe_load((office["whole"] / "config.yaml").read_text())
    assert (cfg["time_profile"], cfg["timezone"]) == ("hours", TZ)
    plain = (office["plain"] / "map.yaml").read_text()
    assert "time_profile" not in plain
    assert "time_profile" not in (office["plain"] / "config.yaml").read_text()
    with np.load(office["plain"] / "map.stats.npz") as z:
        assert not [k for k in z.files if "tod_" in k or k == "time_profile"]


def test_per_slot_statistics_sum_to_the_whole_day(office: dict[str, Path]) -> None:
    with np.load(office["whole"] / "map.stats.npz") as z:
        occ = sum(z[f"state_tod_{s:03d}_occ_ms"].astype(np.int64) for s in range(24))
        assert np.abs(occ / 1000 - z["state_t_occ"]).max() < 0.01
        for ds in ("00", "01", "10", "11"):
            slots = sum(z[f"state_tod_{s:03d}_p{ds}"].astype(np.int64) for s in range(24))
            bins = sum(z[f"state_pair_{b}_{ds}"].astype(np.int64) for b in range(6))
            assert np.array_equal(slots, bins)


def test_sessions_merge_exactly(office: dict[str, Path], tmp_path: Path) -> None:
    # two windows of one log: the same content key, so --allow-duplicates
    a, b = office["a"] / "map.yaml", office["b"] / "map.yaml"
    run("merge", b, a, "-o", tmp_path / "m", "--time-profile", "hours", "--allow-duplicates")
    same_statistics(office["whole"], tmp_path / "m")


def test_import_continues_exactly(office: dict[str, Path], tmp_path: Path) -> None:
    run("process", office["log"], "-o", tmp_path / "r", "--start", 5100, "--import", office["a"] / "map.yaml", *PROFILE)
    same_statistics(office["whole"], tmp_path / "r")


def test_predict_end_to_end(office: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "night"
    res = CliRunner().invoke(
        main, ["predict", str(office["whole"] / "map.yaml"), "--at", "2023-11-20T03:00", "-o", str(out)]
    )
    assert res.exit_code == 0, res.output
    meta = yaml.safe_load((out / "map.yaml").read_text())
    assert set(meta) == {"image", "mode", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"}
    grid = load_map(out / "map.yaml")  # map_server's trinary map reads back
    with np.load(out / "layers.npz") as z:
        assert sorted(z.files) == sorted(["occupancy", "lambda_e", "lambda_x", "mean_time_until_change"])
        occ = z["occupancy"]
        assert occ.shape == grid.geometry.shape
        assert np.nanmin(occ) >= 0
        assert np.nanmax(occ) <= 1
    summary = json.loads((out / "predict.json").read_text())
    assert summary["at"] == "2023-11-20T03:00:00+01:00"
    assert summary["slot"] == "03"
    assert summary["areas"]
    assert all(0 <= a["occupancy"] <= 1 for a in summary["areas"])
    assert all(isinstance(a["model_size"], int) for a in summary["areas"])
    assert all(a["model_kind"] in ("flat", "harmonics", "steps", "slots") for a in summary["areas"])
    assert all(a["model_size"] > 0 or a["model_kind"] == "flat" for a in summary["areas"])
    assert (out / "map.yaml").read_text().endswith("\n")
    # a time before the last scan: both times since are negative, and agree in sign
    before = tmp_path / "before"
    run("predict", office["whole"] / "map.yaml", "--at", "2023-11-20T00:30", "-o", before)
    early = json.loads((before / "predict.json").read_text())
    assert early["since_last_scan_s"] < 0
    assert all(a["since_last_seen_s"] is None or a["since_last_seen_s"] < 0 for a in early["areas"])
    # the log covers 00:00-03:00 local: slot 03 was never observed, and predict says so
    assert any("slot '03'" in n and "never observed" in n for n in summary["notes"]), summary["notes"]
    assert "never observed" in res.output
    assert (out / "dynmap" / "map.yaml").exists()
    # the areas' profiles are in areas --json and the report has the figure
    res = CliRunner().invoke(main, ["areas", str(office["whole"] / "map.yaml"), "--json"])
    areas = json.loads(res.output)
    tod = areas[0]["time_of_day"]
    assert tod["profile"] == "hours"
    assert len(tod["slots"]) == 24
    assert "harmonics" in tod["periodic"]
    report = json.loads((office["whole"] / "report.json").read_text())
    assert report["figures"]["time_of_day"] == "figures/time_of_day.png"


def test_errors(office: dict[str, Path], tmp_path: Path) -> None:
    whole, plain = office["whole"] / "map.yaml", office["plain"] / "map.yaml"
    one_line_error(
        ["predict", plain, "--at", "2023-11-20T03:00", "-o", tmp_path / "p"], plain, "made without --time-profile"
    )
    one_line_error(["predict", whole, "--at", "tomorrow", "-o", tmp_path / "p"], None, "--at 'tomorrow': not a time")
    one_line_error(
        ["predict", whole, "--at", "2024-03-31T02:30", "-o", tmp_path / "p"], None, "does not exist in Europe/Berlin"
    )
    one_line_error(
        ["predict", whole, "--at", "2023-11-20T03:00", "--timezone", "Moon/Base", "-o", tmp_path / "p"],
        None,
        "not an IANA time zone",
    )
    one_line_error(["merge", whole, plain, "-o", tmp_path / "m"], None, "time profile")
    # --timezone without a time profile would change nothing: refused, naming --time-profile
    one_line_error(["merge", plain, "-o", tmp_path / "m", "--timezone", TZ], plain, "has no effect")
    line = one_line_error(["process", office["log"], "-o", tmp_path / "i", "--timezone", TZ], None, "no effect")
    assert "--time-profile" in line
    assert not (tmp_path / "i").exists()
    one_line_error(["merge", whole, "-o", tmp_path / "m", "--timezone", "UTC"], whole, "not --timezone UTC")
    one_line_error(
        ["process", office["log"], "-o", tmp_path / "i", "--import", plain, *PROFILE],
        plain,
        "made with no time profile",
    )
    one_line_error(
        ["process", office["log"], "-o", tmp_path / "t", "--time-profile", "hours", "--timezone", "Nowhere"],
        None,
        "Nowhere",
    )
    assert not (tmp_path / "p").exists()
    assert not (tmp_path / "m").exists()
