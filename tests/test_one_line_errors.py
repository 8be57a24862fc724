"""Bad input gives one line ``Error: <file>: <problem>`` and exit 2, never "internal error"."""

from __future__ import annotations

import itertools
import json
import math
import shutil
import warnings
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from dynmap_cli.cli import main
from dynmap_cli.records import Scan, Transform
from dynmap_cli.replay import TF_DEPTH, Replay
from tests.conftest import SAMPLES
from tests.test_bad_data import _rewrite_maps

BAG = SAMPLES / "box_removed.bag"


def one_line_error(args: list[Any], path: Path | str | None, problem: str) -> str:
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1, res.output
    prefix = f"Error: {path}: " if path is not None else "Error: "
    assert lines[0].startswith(prefix), lines[0]
    assert "internal error" not in lines[0]
    assert problem in lines[0], lines[0]
    assert len(lines[0]) < 600
    return lines[0]


@pytest.fixture(scope="module")
def small_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("m") / "map"
    res = CliRunner().invoke(main, ["-q", "process", str(BAG), "-o", str(out)])
    assert res.exit_code == 0, res.output
    return out / "map.yaml"


def copy_map(src: Path, dst: Path) -> Path:
    shutil.copytree(src.parent, dst)
    return dst / "map.yaml"


def edit_yaml(path: Path, key: str, value: str) -> None:
    lines = [line for line in path.read_text().splitlines() if not line.startswith(f"{key}:")]
    path.write_text("\n".join([*lines, f"{key}: {value}"]) + "\n")


@pytest.mark.parametrize(
    ("key", "value", "problem"),
    [
        ("origin", "[.nan, 0, 0]", "'origin' must hold finite numbers"),
        ("origin", "[0, .inf, 0]", "'origin' must hold finite numbers"),
        ("resolution", "1e-300", "'resolution' 1e-300 is not between"),
        ("resolution", "1e300", "'resolution' 1e+300 is not between"),
        ("resolution", ".nan", "'resolution' is not finite"),
    ],
)
def test_map_origin_and_resolution_out_of_range(
    small_map: Path, tmp_path: Path, key: str, value: str, problem: str
) -> None:
    path = copy_map(small_map, tmp_path / "m")
    edit_yaml(path, key, value)
    one_line_error(["areas", path], path, problem)
    one_line_error(["diff", small_map, path], path, problem)


def test_duplicate_keys_in_a_map_yaml(small_map: Path, tmp_path: Path) -> None:
    path = copy_map(small_map, tmp_path / "m")
    path.write_text(path.read_text() + "resolution: 0.1\n")
    one_line_error(["areas", path], path, "duplicate key 'resolution'")
    text = path.read_text().replace("resolution: 0.1\n", "")
    line = next(x for x in text.splitlines() if x.startswith("dynamic: ["))
    path.write_text(text + line + "\n")  # the array lines are read apart from the rest: the same check
    one_line_error(["areas", path], path, "duplicate key 'dynamic'")


def test_duplicate_keys_in_a_config_file(tmp_path: Path) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text("max_gap: 2\nthesis:\n  area_size: 3\n  area_size: 4\n")
    one_line_error(["process", BAG, "-o", tmp_path / "o", "--config", cfg], cfg, "duplicate key 'area_size'")


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("max_urange: .inf\n", "max_urange must be a finite number"),
        ("tf_tolerance: .nan\n", "tf_tolerance must be a finite number"),
        ("map_weight: .nan\n", "map_weight must be a finite number"),
        ("estimator: [x]\n", "estimator must be a string, not ['x']"),
        ("max_cells: 1.0e+300\n", "max_cells must be between 1 and"),
        ("max_cells: 1e300\n", "invalid parameter value"),
        ("area_size: .inf\n", "invalid parameter value"),
    ],
)
def test_bad_config_values(tmp_path: Path, text: str, problem: str) -> None:
    cfg = tmp_path / "c.yaml"
    cfg.write_text(text)
    line = one_line_error(["process", BAG, "-o", tmp_path / "o", "--config", cfg], None, problem)
    assert max(len(w) for w in line.split()) < 80  # no number of hundreds of digits
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("flag", "value", "problem"),
    [
        ("--start", "nan", "start must be a finite number, not nan"),
        ("--end", "inf", "end must be a finite number, not inf"),
        ("--tf-tolerance", "inf", "tf_tolerance must be a finite number"),
        ("--max-urange", "inf", "max_urange must be a finite number"),
    ],
)
def test_non_finite_flags_are_refused_before_the_run(tmp_path: Path, flag: str, value: str, problem: str) -> None:
    one_line_error(["process", BAG, "-o", tmp_path / "o", flag, value], None, problem)
    assert not (tmp_path / "o").exists()


def test_a_carmen_stamp_of_1e19(tmp_path: Path) -> None:
    log = tmp_path / "x.log"
    log.write_text("FLASER 3 1 1 1 0 0 0 0 0 0 1e19 host 1.0\n")
    one_line_error(["process", log, "-o", tmp_path / "o"], log, "line 1: timestamp '1e19' is out of range")


def test_an_mcap_log_time_of_2_to_the_63(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "x.mcap"
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        schema = w.register_schema(name="sensor_msgs/msg/LaserScan", encoding="ros2msg", data=b"")
        ch = w.register_channel(topic="/scan", message_encoding="cdr", schema_id=schema)
        w.add_message(channel_id=ch, log_time=2**63, publish_time=2**63, data=b"\0" * 8)
        w.finish()  # type: ignore[no-untyped-call]
    one_line_error(["info", path], path, "topic '/scan': a stamp of 9223372036854775808 ns is beyond 64 bits")
    one_line_error(["process", path, "-o", tmp_path / "o", "--fixed-frame", "laser"], path, "is beyond 64 bits")


def _npz_with(src: Path, dst: Path, **members: Any) -> None:
    with zipfile.ZipFile(src) as zs, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zd:
        for info in zs.infolist():
            if info.filename[:-4] not in members:
                zd.writestr(info.filename, zs.read(info))
        for name, arr in members.items():
            if arr is None:  # the member left out
                continue
            with zd.open(f"{name}.npy", "w") as f:
                np.lib.format.write_array(f, np.asarray(arr), allow_pickle=False)


def test_garbled_and_inconsistent_npz(small_map: Path, tmp_path: Path) -> None:
    path = copy_map(small_map, tmp_path / "m")
    npz = path.parent / "map.stats.npz"
    good = npz.read_bytes()
    npz.write_bytes(good[:100] + bytes(range(256)) * 4 + good[1200:])
    one_line_error(["areas", path], npz, "cannot read the map statistics")
    npz.write_bytes(b"not a zip at all")
    one_line_error(["areas", path], npz, "cannot read the map statistics (not a zip archive: damaged or cut off)")
    orig = tmp_path / "orig.npz"
    orig.write_bytes(good)
    _npz_with(orig, npz, timing=np.zeros(3, np.int64))
    one_line_error(["areas", path], npz, "'timing' has 3 values, not 5")
    _npz_with(orig, npz, info=np.array("!!python/object/apply:os.system ['echo hi']"))
    one_line_error(["areas", path], npz, "its info is not valid YAML")
    state_t_occ = np.load(orig)["state_t_occ"].copy()
    state_t_occ[:] = np.nan
    _npz_with(orig, npz, state_t_occ=state_t_occ)
    one_line_error(["areas", path], npz, "layer 't_occ' holds NaN or infinite values")
    out = tmp_path / "merged"
    one_line_error(["merge", small_map, path, "-o", out], npz, "NaN")
    assert not out.exists()


def test_an_empty_report_json(small_map: Path, tmp_path: Path) -> None:
    path = copy_map(small_map, tmp_path / "m")
    (path.parent / "report.json").write_text("")
    one_line_error(["report", path], path.parent / "report.json", "cannot read the earlier report")


def test_occupancy_grids_with_a_nan_origin_or_an_infinite_resolution_are_skipped_and_counted(tmp_path: Path) -> None:
    def change(msg: Any, i: int) -> Any:
        info = msg.info
        if i == 2:
            origin = replace(info.origin, position=replace(info.origin.position, x=math.nan))
            return replace(msg, info=replace(info, origin=origin))
        if i == 4:
            return replace(msg, info=replace(info, resolution=math.inf))
        return msg

    bag = tmp_path / "maps.bag"
    _rewrite_maps(BAG, bag, change)
    out = tmp_path / "o"
    res = CliRunner().invoke(main, ["process", str(bag), "-o", str(out), "--map-topic", "/slam_map"])
    assert res.exit_code == 0, res.output
    report = json.loads((out / "report.json").read_text())
    assert report["maps"]["skipped"] == {"origin or resolution not finite": 2}


def test_a_tf_chain_deeper_than_the_limit_is_named() -> None:
    replay = Replay(
        fixed_frame="map",
        tf_tolerance_ns=10**8,
        laser_offset=(0.0, 0.0, 0.0),
        clock="log",
        start_ns=None,
        end_ns=None,
        initial_pose=None,
    )
    frames = ["map", *(f"f{i}" for i in range(TF_DEPTH + 5)), "laser"]
    records: list[Any] = [
        Transform(0, 0, "/tf_static", p, c, 0.1, 0.0, 0.0, True) for p, c in itertools.pairwise(frames)
    ]
    ranges = np.full(10, 2.0, np.float32)
    records += [
        Scan(10**9 * (k + 1), 10**9 * (k + 1), "/scan", "laser", -0.5, 0.1, 0.1, 10.0, ranges) for k in range(3)
    ]
    used = list(replay.feed(iter(records)))
    assert used == []
    assert replay.stats.skipped == {f"TF chain deeper than {TF_DEPTH} frames": 3}


def test_a_grid_too_large_names_the_log_without_hundreds_of_digits(tmp_path: Path) -> None:
    log = tmp_path / "far.log"
    log.write_text("FLASER 3 1 1 1 0 0 0 0 0 0 10.0 host 10.0\nFLASER 3 1 1 1 1e200 1e200 0 0 0 0 11.0 host 11.0\n")
    line = one_line_error(["process", log, "-o", tmp_path / "o"], log, "more than --max-cells 50,000,000")
    assert "about 10^" in line
    assert max(len(w) for w in line.replace(str(log), "").split()) < 40


@pytest.mark.filterwarnings("default")
def test_library_warnings_do_not_reach_stderr(small_map: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from dynmap_cli.commands import reports

    real = reports.map_areas

    def noisy(*args: Any, **kwargs: Any) -> Any:
        warnings.warn("invalid value encountered in divide", RuntimeWarning, stacklevel=1)
        return real(*args, **kwargs)

    monkeypatch.setattr(reports, "map_areas", noisy)
    res = CliRunner().invoke(main, ["areas", "--json", str(small_map)])
    assert res.exit_code == 0, res.output
    json.loads(res.output)  # nothing but the JSON


def test_yaml_and_repr_helpers_are_strict() -> None:
    from dynmap_cli.bounds import load_yaml, short

    assert load_yaml("a: &x 1\nb: 2\n") == {"a": 1, "b": 2}  # an anchor alone is harmless
    with pytest.raises(yaml.YAMLError, match="aliases"):
        load_yaml("a: &x 1\nb: *x\n")
    with pytest.raises(yaml.YAMLError, match="duplicate key 'a'"):
        load_yaml("a: 1\na: 2\n")
    assert len(short("x" * 10**6)) <= 60
    assert len(short(list(range(10**5)))) <= 60
    assert len(short(10**300)) <= 60


def test_numbers_of_too_many_digits(small_map: Path, tmp_path: Path) -> None:
    path = copy_map(small_map, tmp_path / "m")
    edit_yaml(path, "width", "9" * 100_000)
    one_line_error(["areas", path], path, "a number of 100000 digits is too long")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("resolution: " + "1" * 5_000_000 + "\n")
    one_line_error(["process", BAG, "-o", tmp_path / "o", "--config", cfg], cfg, "a number of 5000000 digits")
    assert not (tmp_path / "o").exists()


def test_an_extent_of_1e308(tmp_path: Path) -> None:
    one_line_error(
        ["process", BAG, "-o", tmp_path / "o", "--extent", "0,0,1e308,1e308"], None, "extent must lie within ±1e+09 m"
    )


@pytest.mark.parametrize(
    ("members", "problem"),
    [
        ({"info": np.array("[" * 100_000)}, "its info is not valid YAML (nested too deeply)"),
        (
            {"events_t": np.zeros(10, np.int64), "events_x": np.zeros(3, np.float32)},
            "the event arrays disagree in length (events_t 10, events_x 3, events_y",
        ),
        ({"events_x": np.full(0, np.nan, np.float32)}, "the event arrays disagree in length"),
        ({"geometry": np.float64(0.05)}, "'geometry' has shape () float64, expected 5 numbers"),
        ({"events_t": None}, "the event log lacks events_t (it has events_x, events_y)"),
        ({"polygon": np.zeros((2, 20_000_000), np.float32)}, "'polygon' has 20,000,000 points, more than 1,048,577"),
        ({"polygon": np.zeros(7)}, "'polygon' has shape (7,) float64, expected (2, N) floats"),
        ({"info": np.array("x" * 2_000_000)}, "'info' holds 2,000,000 characters"),
        ({"state_t_occ": np.zeros((128, 256), np.complex64)}, "expected (128, 256) float64"),
        ({"state_visits": np.zeros((128, 256), np.int64)}, "expected (128, 256) uint32"),
    ],
)
def test_hostile_npz_members(small_map: Path, tmp_path: Path, members: dict[str, Any], problem: str) -> None:
    path = copy_map(small_map, tmp_path / "m")
    npz = path.parent / "map.stats.npz"
    orig = tmp_path / "orig.npz"
    shutil.copyfile(npz, orig)
    shape = np.load(orig)["state_visits"].shape
    if "state_t_occ" in members or "state_visits" in members:
        members = {k: np.zeros(shape, v.dtype) for k, v in members.items()}
        problem = problem.replace("(128, 256)", str(shape))
    _npz_with(orig, npz, **members)
    for cmd in (["areas", path], ["export", path, "-o", tmp_path / "e"], ["report", path, "-o", tmp_path / "r"]):
        one_line_error(cmd, npz, problem)
    one_line_error(["merge", small_map, path, "-o", tmp_path / "merged"], npz, problem)
    one_line_error(["diff", small_map, path], npz, problem)
    assert not (tmp_path / "merged").exists()
    assert not (tmp_path / "e").exists()


def test_event_logs_longer_than_the_counted_events_or_not_finite(small_map: Path, tmp_path: Path) -> None:
    path = copy_map(small_map, tmp_path / "m")
    npz = path.parent / "map.stats.npz"
    orig = tmp_path / "orig.npz"
    shutil.copyfile(npz, orig)
    z = np.load(orig)
    counted = int(z["state_events"].sum(dtype=np.int64))
    n = counted + 1
    _npz_with(
        orig, npz, events_t=np.zeros(n, np.int64), events_x=np.zeros(n, np.float32), events_y=np.zeros(n, np.float32)
    )
    one_line_error(["areas", path], npz, f"the event log has {n:,} entries, more than the {counted:,} events")
    assert counted > 0
    x = z["events_x"].copy()
    x[0] = np.nan
    _npz_with(orig, npz, events_x=x)
    one_line_error(["areas", path], npz, "the event log holds NaN or infinite coordinates")


def test_nan_rate_layers_are_refused_where_the_rate_is_defined(small_map: Path, tmp_path: Path) -> None:
    path = copy_map(small_map, tmp_path / "m")
    npz = path.parent / "map.stats.npz"
    orig = tmp_path / "orig.npz"
    shutil.copyfile(npz, orig)
    z = np.load(orig)
    assert np.isnan(z["rate_lambda_e"]).any()  # NaN where no free time was observed: what dynmap writes
    defined = int((z["state_t_free"] > 0).sum())
    _npz_with(orig, npz, rate_lambda_e=np.full(z["rate_lambda_e"].shape, np.nan, np.float32))
    problem = f"layer 'rate_lambda_e' holds NaN in {defined:,} cells where the rate is defined"
    for cmd in (["areas", path], ["export", path, "-o", tmp_path / "e"], ["report", path, "-o", tmp_path / "r"]):
        one_line_error(cmd, npz, problem)
    one_line_error(["merge", small_map, path, "-o", tmp_path / "merged"], npz, problem)
    assert not (tmp_path / "merged").exists()
    inf = z["rate_wait_to_clear"].copy()
    inf[0, 0] = np.inf
    _npz_with(orig, npz, rate_wait_to_clear=inf)
    one_line_error(["areas", path], npz, "layer 'rate_wait_to_clear' holds infinite values")


def test_a_pgm_with_long_tokens_is_named_in_clean_text(small_map: Path, tmp_path: Path) -> None:
    path = copy_map(small_map, tmp_path / "m")
    edit_yaml(path, "image", "map.pgm")
    edit_yaml(path, "dynmap_encoding", "grey")
    (path.parent / "map.pgm").write_text("P2\n256 128\n255\n" + ("1" * 5000 + " ") * 10)
    line = one_line_error(["areas", path], path.parent / "map.pgm", "cannot read the map image (Token too long")
    assert "b'" not in line


@pytest.mark.parametrize(
    ("address", "problem"),
    [
        ("tcp://127.0.0.1:99999", "not a valid address (Port out of range 0-65535)"),
        ("tcp://[::1", "not a valid address (Invalid IPv6 URL)"),
        ("tcp://10.0.0.5:87x6", "not a valid address (Port could not be cast"),
    ],
)
def test_invalid_scheduler_addresses(tmp_path: Path, address: str, problem: str) -> None:
    line = one_line_error(["batch", BAG, "-o", tmp_path / "o", "--scheduler", address], None, problem)
    assert "cannot reach" not in line
