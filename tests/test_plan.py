"""``dynmap plan``: the thesis example of §4.3.1 (Figure 4.6) with learned rates, outputs and errors.

The map is the ``rooms_map`` fixture (``tests/conftest.py``): three rooms A, B, C whose doors
were learned from simulated logs.  The plan starts in room A at (4.0, 1.5) and goes to
(6.0, 5.5) in room C at 0.5 m/s with 0.2 m clearance: 5.24 m and 10.6 s of travel (with the
slow-down in the door) through the door A-C, 9.22 m and 18.5 s through A-B and B-C.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from mcap.reader import make_reader
from PIL import Image
from rosbags.typesys import Stores, get_typestore

from dynmap_cli.cli import main
from dynmap_cli.io.outdir import MANIFEST
from dynmap_cli.sim.scenarios import ROOMS_DOORS
from tests.conftest import shared_path

START, GOAL = "4.0,1.5", "6.0,5.5"
COMMON = ("--speed", "0.5", "--clearance", "0.2")


@pytest.fixture(scope="module")
def rooms(rooms_map: Path) -> Path:
    return rooms_map


def _plan(map_yaml: Path, out: Path, *args: str) -> dict[str, Any]:
    result = CliRunner().invoke(
        main, ["plan", str(map_yaml), "--start", START, "--goal", GOAL, "-o", str(out), *COMMON, *args]
    )
    assert result.exit_code == 0, result.output
    data: dict[str, Any] = json.loads((out / "plan.json").read_text())
    return data


def _door_gates(plan: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The gate nearest to each door's middle (ids are by size, so they are looked up)."""
    out = {}
    for name, a, b, _p, _tau in ROOMS_DOORS:
        mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
        gate = min(plan["gates"], key=lambda g: math.dist(g["centroid"], mid))
        assert math.dist(gate["centroid"], mid) < 0.2
        assert gate["class"] == "door-like"
        out[name] = gate
    return out


@pytest.fixture(scope="module")
def base(rooms: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    return _plan(rooms, tmp_path_factory.mktemp("plan") / "time")


def test_door_rates_are_learned_within_their_intervals(base: dict[str, Any]) -> None:
    doors = _door_gates(base)
    for name, _a, _b, p_closed, tau in ROOMS_DOORS:
        g = doors[name]
        (e_lo, e_hi), (x_lo, x_hi) = g["lambda_interval"]
        # closed 2·p·τ and open 2·(1-p)·τ on average: λx = 1 / (2pτ), λe = 1 / (2(1-p)τ)
        assert e_lo <= 1 / (2 * (1 - p_closed) * tau) <= e_hi, name
        assert x_lo <= 1 / (2 * p_closed * tau) <= x_hi, name
        assert g["p_blocked_long_run"] == pytest.approx(p_closed, abs=0.08), name
        assert g["expected_wait_s"] > g["wait_1_over_mean_rate_s"]


def test_probability_goes_via_b_and_time_goes_direct(base: dict[str, Any]) -> None:
    doors = _door_gates(base)
    ab, bc, ac = (doors[n]["id"] for n in ("door_ab", "door_bc", "door_ac"))
    routes = base["routes"]
    # the thesis' first reading: P(all open) 0.42 through B against 0.30 direct
    assert set(routes["probability"]["gates"]) == {ab, bc}
    assert routes["time"]["gates"] == [ac]
    assert routes["probability"]["p_all_open"] == pytest.approx(0.42, abs=0.06)
    assert routes["time"]["p_all_open"] == pytest.approx(0.30, abs=0.06)
    assert routes["probability"]["p_all_open"] > routes["time"]["p_all_open"]
    # "waiting is a good solution": the direct door is expected to cost less despite P(closed) 0.7
    assert routes["time"]["expected_time_s"] < routes["probability"]["expected_time_s"]
    assert routes["time"]["length_m"] == pytest.approx(5.24, abs=0.2)
    assert routes["time"]["travel_time_s"] == pytest.approx(10.6, abs=0.5)
    assert routes["probability"]["length_m"] == pytest.approx(9.22, abs=0.3)
    assert routes["probability"]["travel_time_s"] == pytest.approx(18.5, abs=0.7)
    assert base["criterion"] == "time"
    assert [c["gate"] for c in base["crossings"]] == [ac]
    crossing = base["crossings"][0]
    assert crossing["decision"] == "wait"
    assert crossing["detour"]["gates"] == [ab, bc]
    assert crossing["detour"]["extra_s"] > 0
    assert crossing["expected_delay_s"] == pytest.approx(
        crossing["p_blocked_at_arrival"] * crossing["expected_wait_if_blocked_s"], rel=1e-3
    )


def test_probability_criterion_plans_via_b(rooms: Path, tmp_path: Path, base: dict[str, Any]) -> None:
    plan = _plan(rooms, tmp_path / "p", "--criterion", "probability")
    doors = _door_gates(plan)
    assert [c["gate"] for c in plan["crossings"]] == [doors["door_ab"]["id"], doors["door_bc"]["id"]]
    assert plan["expected_time_s"] == pytest.approx(base["routes"]["probability"]["expected_time_s"])


def test_seen_open_just_before_arrival_lowers_the_delay(rooms: Path, tmp_path: Path, base: dict[str, Any]) -> None:
    ac = _door_gates(base)["door_ac"]["id"]
    arrival = base["crossings"][0]["arrival_s"]
    seen = _plan(rooms, tmp_path / "open", "--observe", f"{ac}=open@{arrival - 2:.1f}")
    before, after = base["crossings"][0], seen["crossings"][0]
    assert after["gate"] == ac
    assert after["p_blocked_at_arrival"] < 0.2 * before["p_blocked_at_arrival"]
    assert after["expected_delay_s"] < 0.2 * before["expected_delay_s"]
    assert seen["expected_time_s"] < base["expected_time_s"]


def test_found_closed_it_waits_when_the_wait_is_shorter(rooms: Path, tmp_path: Path, base: dict[str, Any]) -> None:
    doors = _door_gates(base)
    ac = doors["door_ac"]["id"]
    arrival = base["crossings"][0]["arrival_s"]
    seen = _plan(rooms, tmp_path / "closed", "--observe", f"{ac}=closed@{arrival:.2f}")
    c = seen["crossings"][0]
    assert c["gate"] == ac
    assert c["p_blocked_at_arrival"] > 0.95
    assert c["decision"] == "wait"
    assert c["expected_delay_s"] == pytest.approx(doors["door_ac"]["expected_wait_s"], rel=0.05)
    assert c["detour"]["expected_time_s"] > seen["expected_time_s"]


def test_found_closed_it_detours_when_the_other_doors_are_seen_open(rooms: Path, tmp_path: Path) -> None:
    plan0 = _plan(rooms, tmp_path / "0")
    doors = _door_gates(plan0)
    ab, bc, ac = (doors[n]["id"] for n in ("door_ab", "door_bc", "door_ac"))
    seen = _plan(
        rooms, tmp_path / "d", "--observe", f"{ac}=closed@0", "--observe", f"{ab}=open@0", "--observe", f"{bc}=open@0"
    )
    assert [c["gate"] for c in seen["crossings"]] == [ab, bc]
    assert seen["routes"]["time"]["gates"] == [ab, bc]


def test_outputs(base: dict[str, Any], rooms: Path, tmp_path: Path) -> None:
    out = tmp_path / "o"
    plan = _plan(rooms, out)
    assert {p.name for p in out.iterdir()} == {"plan.json", "plan.md", "plan.png", "plan.mcap", MANIFEST}
    with Image.open(out / "plan.png") as img:
        assert img.format == "PNG"
    md = (out / "plan.md").read_text()
    assert "| time |" in md
    assert "| probability |" in md
    store = get_typestore(Stores.ROS2_HUMBLE)
    with (out / "plan.mcap").open("rb") as f:
        reader = make_reader(f)
        messages = list(reader.iter_messages())
    assert len(messages) == 1
    schema, channel, message = messages[0]
    assert schema is not None
    assert channel.topic == "/plan"
    assert schema.name == "nav_msgs/msg/Path"
    msg: Any = store.deserialize_cdr(message.data, "nav_msgs/msg/Path")
    assert msg.header.frame_id == "map"
    assert len(msg.poses) == len(plan["path"])
    first, last = msg.poses[0].pose.position, msg.poses[-1].pose.position
    assert math.dist((first.x, first.y), (4.0, 1.5)) < 0.05
    assert math.dist((last.x, last.y), (6.0, 5.5)) < 0.05
    steps = np.diff(np.array([[p["x"], p["y"]] for p in plan["path"]]), axis=0)
    assert np.hypot(*steps.T).max() <= 0.05 * math.sqrt(2) + 1e-3  # neighbouring cells
    assert plan == base | {"map": plan["map"]}


def _tiny_map(folder: Path) -> Path:
    """A map_server map, 0.1 m cells: free left and right of a wall with no gap, unknown top rows."""
    folder.mkdir()
    px = np.full((20, 30), 254, np.uint8)
    px[:, 14:16] = 0
    px[:3, :] = 205
    Image.fromarray(px).save(folder / "map.pgm")
    meta = {"image": "map.pgm", "resolution": 0.1, "origin": [0.0, 0.0, 0.0], "negate": 0}
    meta |= {"occupied_thresh": 0.65, "free_thresh": 0.196}
    (folder / "map.yaml").write_text(yaml.safe_dump(meta))
    return folder / "map.yaml"


@pytest.mark.parametrize(
    ("start", "goal", "message"),
    [
        ("-1,0.5", "0.5,0.5", "start (-1, 0.5) is outside the map"),
        ("0.5,0.5", "0.5,9", "goal (0.5, 9) is outside the map"),
        ("1.45,0.5", "0.5,0.5", "start (1.45, 0.5) is in an obstacle"),
        ("0.5,0.5", "0.5,1.95", "goal (0.5, 1.95) is in unknown space"),
        ("0.5,0.5", "2.5,0.5", "no path from start (0.5, 0.5) to goal (2.5, 0.5)"),
    ],
)
def test_errors_name_start_goal_or_no_path(tmp_path: Path, start: str, goal: str, message: str) -> None:
    y = _tiny_map(tmp_path / "m")
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["plan", str(y), "--start", start, "--goal", goal, "-o", str(out)])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"Error: {y}: ")
    assert message in lines[0]
    assert not out.exists()


def test_a_plain_map_server_map_plans_without_gates(tmp_path: Path) -> None:
    y = _tiny_map(tmp_path / "m")
    res = CliRunner().invoke(
        main, ["plan", str(y), "--start", "0.5,0.5", "--goal", "1.0,1.5", "-o", str(tmp_path / "o")]
    )
    assert res.exit_code == 0, res.output
    plan = json.loads((tmp_path / "o" / "plan.json").read_text())
    assert plan["gates"] == []
    assert plan["p_all_open"] == 1.0
    assert plan["expected_time_s"] == pytest.approx(plan["travel_time_s"])
    # through unknown space when allowed: across the top rows, still not through the wall
    res = CliRunner().invoke(
        main, ["plan", str(y), "--start", "0.5,0.5", "--goal", "0.5,1.95", "-o", str(tmp_path / "u"), "--allow-unknown"]
    )
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--observe", "9=closed@0"], "no dynamic area 9"),
        (["--observe", "1=ajar@0"], "is not AREA=open|closed@TIME"),
        (["--observe", "1=open@08:30"], "give --at"),
        (["--start", "1;2"], "is not X,Y"),
        (["--at", "yesterday"], "is not an ISO date and time"),
    ],
)
def test_bad_options(rooms: Path, tmp_path: Path, args: list[str], message: str) -> None:
    base_args = ["plan", str(rooms), "--start", START, "--goal", GOAL, "-o", str(tmp_path / "x")]
    result = CliRunner().invoke(main, [*base_args, *args])
    assert result.exit_code == 2
    assert message in result.output


def test_clock_times_with_at(rooms: Path, tmp_path: Path, base: dict[str, Any]) -> None:
    ac = _door_gates(base)["door_ac"]["id"]
    arrival = base["crossings"][0]["arrival_s"]
    plan = _plan(
        rooms, tmp_path / "a", "--at", "2027-01-11T08:30:00", "--observe", f"{ac}=closed@08:30:{arrival:05.2f}"
    )
    assert plan["departure"] == "2027-01-11T08:30:00"
    assert plan["gates"][ac - 1]["observation"]["t_s"] == pytest.approx(arrival, abs=0.01)
    assert plan["crossings"][0]["p_blocked_at_arrival"] > 0.95


def test_plan_on_the_doors_sample(processed: dict[str, Path], tmp_path: Path) -> None:
    y = processed["doors"] / "map.yaml"
    result = CliRunner().invoke(
        main, ["plan", str(y), "--start", "-2.0,-1.0", "--goal", "2.0,-1.0", "-o", str(tmp_path / "s")]
    )
    assert result.exit_code == 0, result.output
    plan = json.loads((tmp_path / "s" / "plan.json").read_text())
    assert plan["length_m"] == pytest.approx(4.0, abs=0.3)
    assert len(plan["gates"]) >= 2


def test_plan_on_a_real_log(tmp_path: Path) -> None:
    from dynmap_cli.commands.process import process
    from dynmap_cli.config import build_config

    bag = shared_path("real", "bags", "leg_tracker", "demos__demo_stationary_simple_environment.bag")
    process([bag], tmp_path / "leg", build_config(fixed_frame="laser"))
    y = tmp_path / "leg" / "map.yaml"
    plan = _plan_at(y, tmp_path / "p", "0.5,0.3", "3.5,0.5")
    assert all(g["class"] in {"walking path", "unclassified", "moved object", "door-like"} for g in plan["gates"])
    # where people walked is one walking path (the traffic layer) that holds start and goal: the way runs
    # inside it, slowed by its occupancy, and never enters it through a gate
    walk = plan["gates"][0]
    assert walk["class"] == "walking path"
    assert walk["cells"] > 2000
    assert walk["slowdown_factor"] > 1.0
    assert plan["expected_time_s"] >= plan["travel_time_s"]
    assert plan["travel_time_s"] > plan["length_m"] / plan["speed_m_s"]  # the slowdown


def _plan_at(y: Path, out: Path, start: str, goal: str) -> dict[str, Any]:
    result = CliRunner().invoke(main, ["plan", str(y), "--start", start, "--goal", goal, "-o", str(out)])
    assert result.exit_code == 0, result.output
    data: dict[str, Any] = json.loads((out / "plan.json").read_text())
    return data


def test_clearance_keeps_start_off_the_wall(tmp_path: Path) -> None:
    y = _tiny_map(tmp_path / "m")
    args = ["plan", str(y), "--start", "1.3,0.5", "--goal", "0.5,0.5", "-o", str(tmp_path / "o")]
    assert CliRunner().invoke(main, args).exit_code == 0
    result = CliRunner().invoke(main, [*args, "--clearance", "0.2", "--overwrite"])
    assert result.exit_code == 2
    assert "start (1.3, 0.5) is in an obstacle (within --clearance 0.2 m of one)" in result.output
