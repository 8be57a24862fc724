"""The sample scenarios (thesis §6.3 experiments, plus a driving robot) and their ground truth."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dynmap_cli.sim.world import Box, Door, Person, Point, World, room, thick_wall


@dataclass(frozen=True)
class Scenario:
    """Everything that defines one simulated log.

    The robot either stands at ``pose`` or drives the closed polyline ``path``
    at ``speed``; odometry drifts by ``odom_scale`` (distance) and ``odom_yaw_drift``
    (rad per metre driven), and a ``map -> odom`` transform corrects it.
    """

    name: str
    world: World
    duration: float
    scan_rate: float = 5.0
    beams: int = 181
    fov: float = math.radians(270.0)
    max_range: float = 8.0
    noise: float = 0.01
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    path: tuple[Point, ...] = ()
    speed: float = 0.5
    odom_rate: float = 5.0
    tf_rate: float = 10.0
    odom_scale: float = 1.0
    odom_yaw_drift: float = 0.0
    laser_offset: tuple[float, float, float] = (0.2, 0.0, 0.0)
    slam_map: bool = False
    slam_map_interval: float = 2.0
    slam_map_resolution: float = 0.1
    notes: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    #: when the robot watches the place, (start, end) s in time order; empty: the whole log
    visits: tuple[tuple[float, float], ...] = ()
    #: seconds added to the simulator's epoch (a scenario whose t = 0 is a given local time)
    clock_offset: float = 0.0

    def robot_pose(self, t: float) -> tuple[float, float, float]:
        """True pose of ``base_link`` in ``map`` at time ``t``."""
        if not self.path:
            return self.pose
        pts = (*self.path, self.path[0])
        lengths = [math.dist(pts[i], pts[i + 1]) for i in range(len(pts) - 1)]
        total = sum(lengths)

        def at(s: float) -> Point:
            s %= total
            for i, d in enumerate(lengths):
                if s <= d:
                    f = s / d if d > 0 else 0.0
                    return (pts[i][0] + f * (pts[i + 1][0] - pts[i][0]), pts[i][1] + f * (pts[i + 1][1] - pts[i][1]))
                s -= d
            return pts[0]

        s = t * self.speed
        p, q, r = at(s - 0.3), at(s), at(s + 0.3)
        return q[0], q[1], math.atan2(r[1] - p[1], r[0] - p[0])


#: the walls of the doors office (two rooms off a corridor): the doors, patrol and office-days scenarios
DOORS_WALLS = (
    ((-4.0, -2.0), (4.0, -2.0)),
    ((-4.0, -2.0), (-4.0, 4.5)),
    ((4.0, -2.0), (4.0, 4.5)),
    ((-4.0, 4.5), (4.0, 4.5)),
    ((0.0, 2.0), (0.0, 4.5)),
    ((-4.0, 2.0), (-2.5, 2.0)),
    ((-1.5, 2.0), (1.5, 2.0)),
    ((2.5, 2.0), (4.0, 2.0)),
)


def _jittered(start: float, interval: float, end: float, rng: np.random.Generator) -> tuple[float, ...]:
    times = []
    t = start
    while True:
        t += interval * float(rng.uniform(0.8, 1.2))
        if t >= end:
            break
        times.append(round(t, 3))
    return tuple(times)


def make_scenario(
    name: str,
    *,
    duration: float | None = None,
    scan_rate: float | None = None,
    beams: int | None = None,
    seed: int = 0,
    solid_walls: bool = False,
) -> Scenario:
    """One scenario by name (``dynmap simulate --help`` lists them).

    ``solid_walls``: the walls of the scenarios drawn with line walls on round coordinates
    (``box-removed``, ``box-placed``, ``walking``, ``doors``, ``doors-markov``, ``patrol``)
    become :data:`WALL_THICKNESS` thick and the whole world moves by :data:`WALL_SHIFT`
    (:func:`solid`); ``drive`` and the ``rooms`` have solid walls already.

    Raises:
        ValueError: unknown name.
    """
    sc = _make_scenario(name, duration=duration, scan_rate=scan_rate, beams=beams, seed=seed)
    return solid(sc) if solid_walls and name not in SOLID_ALREADY else sc


#: scenarios whose walls are solid and off the cell boundaries as built
SOLID_ALREADY = frozenset({"drive", "rooms", "rooms-b", "rooms-c"})
#: the thickness (m) of :func:`solid` walls: a light interior wall
WALL_THICKNESS = 0.10
#: how far (m) :func:`solid` moves a world: half a cell of 0.05 m, a quarter of 0.1 m
WALL_SHIFT = 0.025


def solid(sc: Scenario) -> Scenario:
    """The scenario with walls as real walls are: ``WALL_THICKNESS`` thick, their faces off the cell boundaries.

    A line wall on round coordinates lies on a cell boundary of a 0.05 m or 0.1 m grid:
    its hits fall alternately into the cells on either side (range noise), and the wall
    reads as a dotted line, which buildings do not give. Here each wall becomes the four
    faces of its rectangle (:func:`~dynmap_cli.sim.world.thick_wall`) and everything in the
    world (walls, doors, boxes, people, the robot) moves by ``WALL_SHIFT`` in x and y, so a
    wall's centre line, a door leaf (in the middle of its wall) and, with a thickness of
    two cells, both faces of a wall run through the middle of the cells of a 0.05 m grid.
    The doors, boxes and people keep their shape; the ground truth is the moved geometry.
    """
    o = WALL_SHIFT

    def sh(p: Point) -> Point:
        return (round(p[0] + o, 9), round(p[1] + o, 9))

    w = sc.world
    world = World(
        walls=[face for a, b in w.walls for face in thick_wall(sh(a), sh(b), WALL_THICKNESS)],
        doors=[dataclasses.replace(d, a=sh(d.a), b=sh(d.b)) for d in w.doors],
        boxes=[
            dataclasses.replace(
                b, x0=round(b.x0 + o, 9), y0=round(b.y0 + o, 9), x1=round(b.x1 + o, 9), y1=round(b.y1 + o, 9)
            )
            for b in w.boxes
        ],
        people=[dataclasses.replace(p, path=tuple(sh(q) for q in p.path)) for p in w.people],
    )
    x, y, yaw = sc.pose
    return dataclasses.replace(
        sc,
        world=world,
        pose=(round(x + o, 9), round(y + o, 9), yaw),
        path=tuple(sh(q) for q in sc.path),
        notes=f"{sc.notes}; walls {WALL_THICKNESS:g} m thick, the world moved by {o:g} m off the cell boundaries",
        extra={**sc.extra, "wall_thickness": WALL_THICKNESS, "wall_shift": o},
    )


def _make_scenario(
    name: str,
    *,
    duration: float | None,
    scan_rate: float | None,
    beams: int | None,
    seed: int,
) -> Scenario:
    """:func:`make_scenario` without ``solid_walls``."""
    rng = np.random.default_rng(seed)
    walls = room(-4.0, -3.0, 4.0, 3.0)
    kw: dict[str, Any] = {}
    if scan_rate is not None:
        kw["scan_rate"] = scan_rate
    if beams is not None:
        kw["beams"] = beams
    if name in {"box-removed", "box-placed"}:
        d = duration or 60.0
        half = d / 2
        box = (
            Box("box", 1.0, -0.5, 1.6, 0.3, vanish=half)
            if name == "box-removed"
            else Box("box", 1.0, -0.5, 1.6, 0.3, appear=half)
        )
        world = World(walls=walls, boxes=[box])
        return Scenario(
            name,
            world,
            d,
            pose=(-2.5, 0.0, 0.0),
            slam_map=name == "box-removed",
            notes=f"box {name.split('-')[1]} at t = {half:.1f} s (thesis experiments 1-2)",
            **kw,
        )
    if name == "walking":
        d = duration or 120.0
        person = Person("person", ((-2.0, -2.0), (2.5, 1.8)), speed=1.0, pause=1.0)
        world = World(walls=walls, people=[person])
        kw.setdefault("scan_rate", 10.0)
        return Scenario(
            name,
            world,
            d,
            pose=(-3.2, 2.2, -0.6),
            odom_rate=5.0,
            tf_rate=5.0,
            notes="one person walking the same path back and forth (thesis experiment 3)",
            **kw,
        )
    if name in {"doors", "doors-markov"}:
        d = duration or 180.0
        # Two rooms off a corridor; door A toggles about every 6 s, door B every 18 s.
        walls = list(DOORS_WALLS)
        doors = [
            Door("door_a", (-2.5, 2.0), (-1.5, 2.0), _jittered(0.0, 6.0, d, rng)),
            Door("door_b", (1.5, 2.0), (2.5, 2.0), _jittered(0.0, 18.0, d, rng)),
        ]
        if name == "doors-markov":
            return _doors_markov(d, walls, rng, kw)
        world = World(walls=walls, doors=doors)
        return Scenario(
            name,
            world,
            d,
            pose=(0.0, -1.2, math.pi / 2),
            notes="two doors toggling at known intervals, about 6 s and 18 s (thesis experiment 4)",
            **kw,
        )
    if name == "drive":
        d = duration or 120.0
        # Round coordinates would put every wall face and end on a cell boundary of a 0.05 m grid (a worst
        # case real buildings do not have): the world is shifted by a quarter of 0.1 m.
        o = 0.025

        def sh(p: Point) -> Point:
            return (round(p[0] + o, 9), round(p[1] + o, 9))

        # Four rooms; the robot's loop passes through permanent openings (x = +-5 and y = +-5.5), the two
        # doors close openings of their own.  Walls are 0.12 m thick, their faces off the cell boundaries.
        inner = [
            ((-10.0, 0.0), (-5.6, 0.0)),
            ((-4.4, 0.0), (-3.0, 0.0)),
            ((-2.0, 0.0), (2.0, 0.0)),
            ((3.0, 0.0), (4.4, 0.0)),
            ((5.6, 0.0), (10.0, 0.0)),
            ((0.0, -10.0), (0.0, -6.1)),
            ((0.0, -4.9), (0.0, -1.0)),
            ((0.0, 1.0), (0.0, 4.9)),
            ((0.0, 6.1), (0.0, 10.0)),
        ]
        walls = [face for a, b in room(-10.0, -10.0, 10.0, 10.0) + inner for face in thick_wall(sh(a), sh(b), 0.12)]
        doors = [
            Door("door_w", sh((-3.0, 0.0)), sh((-2.0, 0.0)), _jittered(0.0, 5.0, d, rng), closed_at_start=False),
            Door("door_e", sh((2.0, 0.0)), sh((3.0, 0.0)), _jittered(0.0, 15.0, d, rng), closed_at_start=False),
        ]
        people = [
            Person("p1", (sh((-8.0, -8.0)), sh((-8.0, -1.0))), speed=1.0),
            Person("p2", (sh((8.0, 8.0)), sh((2.0, 8.0)), sh((2.0, 3.0))), speed=0.8, start=5.0),
        ]
        boxes = [Box("crate", 6.0 + o, -7.0 + o, 7.0 + o, -6.0 + o, vanish=d / 2)]
        world = World(walls=walls, doors=doors, boxes=boxes, people=people)
        kw.setdefault("scan_rate", 10.0)
        kw.setdefault("beams", 541)  # 0.5 degree, the thesis' LMS1xx: free space is seen out to 17 m
        return Scenario(
            name,
            world,
            d,
            path=(sh((-5.0, -5.5)), sh((5.0, -5.5)), sh((5.0, 5.5)), sh((-5.0, 5.5))),
            speed=0.6,
            odom_rate=kw.get("scan_rate", 10.0),
            tf_rate=kw.get("scan_rate", 10.0),
            odom_scale=1.02,
            odom_yaw_drift=0.01,
            max_range=10.0,
            notes="a robot driving a loop through four rooms with doors, people and a crate; drifting odometry "
            "corrected by map -> odom",
            **kw,
        )
    if name in {"rooms", "rooms-b", "rooms-c"}:
        return _rooms(name, duration, seed, kw)
    if name == "patrol":
        return _patrol(duration, rng, kw)
    if name == "office-days":
        return _office_days(duration, rng, kw)
    raise ValueError(f"unknown scenario {name!r}")


#: the doors of ``doors-markov``: name, P(closed), mean time between changes (s)
MARKOV_DOORS = (("door_a", 0.5, 20.0), ("door_b", 0.3, 60.0))


def _markov_toggles(p_closed: float, interval: float, end: float, rng: np.random.Generator) -> tuple[float, ...]:
    """Toggles of a two-state Markov chain that starts closed: exponential dwells of mean 2·p·τ closed, 2·(1-p)·τ open.

    The mean time between changes is τ and the long-run fraction of time closed p.
    """
    times: list[float] = []
    t, closed = 0.0, True
    while True:
        t += float(rng.exponential(2.0 * interval * (p_closed if closed else 1.0 - p_closed)))
        if t >= end:
            return tuple(times)
        if not times or round(t, 3) > times[-1]:
            times.append(round(t, 3))
            closed = not closed


def _doors_markov(d: float, walls: list[tuple[Point, Point]], rng: np.random.Generator, kw: dict[str, Any]) -> Scenario:
    """The ``doors`` office with doors that are true two-state Markov chains (:data:`MARKOV_DOORS`).

    The dwell times are exponential, so the number of changes seen in a run is random (Poisson-like)
    and the door's true rate is the chain's, which the rate intervals are calibrated against.
    """
    ends = {"door_a": ((-2.5, 2.0), (-1.5, 2.0)), "door_b": ((1.5, 2.0), (2.5, 2.0))}
    doors = [Door(n, *ends[n], _markov_toggles(p, tau, d, rng), model_mean_interval=tau) for n, p, tau in MARKOV_DOORS]
    return Scenario(
        "doors-markov",
        World(walls=walls, doors=doors),
        d,
        pose=(0.0, -1.2, math.pi / 2),
        notes="the doors office with two-state Markov doors: A 20 s between changes (P closed 0.5), "
        "B 60 s (P closed 0.3), exponential dwell times",
        **kw,
    )


#: the doors of thesis Figure 4.6: name, ends, P(closed), mean time until change (s)
ROOMS_DOORS = (
    ("door_ab", (1.0, 3.5), (2.0, 3.5), 0.4, 120.0),
    ("door_bc", (4.0, 6.0), (4.0, 7.0), 0.3, 60.0),
    ("door_ac", (6.0, 3.5), (7.0, 3.5), 0.7, 30.0),
)


def _dwell_toggles(p_closed: float, interval: float, end: float, rng: np.random.Generator) -> tuple[float, ...]:
    """Toggles of a door that starts closed, stays closed 2·p·τ and open 2·(1-p)·τ on average (±20 %).

    The mean time between changes is then τ and the fraction of time closed p.
    """
    times: list[float] = []
    t, closed = 0.0, True
    while True:
        t += 2.0 * interval * (p_closed if closed else 1.0 - p_closed) * float(rng.uniform(0.8, 1.2))
        if t >= end:
            return tuple(times)
        times.append(round(t, 3))
        closed = not closed


def _rooms(name: str, duration: float | None, seed: int, kw: dict[str, Any]) -> Scenario:
    """Thesis Figure 4.6: three rooms and the doors A-B, B-C, A-C of :data:`ROOMS_DOORS`.

    Room A is the south part (8 x 3.5 m), B the north-west and C the north-east (4 x 4.5 m each).

    A robot standing in one room sees that room and its two doors only: ``rooms`` stands in A,
    ``rooms-b`` in B, ``rooms-c`` in C, all with the same door schedule for one seed; ``dynmap
    merge`` adds the sessions into one map of the three rooms and doors.
    """
    rng = np.random.default_rng(seed)
    d = duration or 2400.0
    # a quarter of a 0.1 m cell off the round coordinates, as in the drive scenario
    o = 0.025

    def sh(p: Point) -> Point:
        return (round(p[0] + o, 9), round(p[1] + o, 9))

    inner = [
        ((0.0, 3.5), (1.0, 3.5)),
        ((2.0, 3.5), (6.0, 3.5)),
        ((7.0, 3.5), (8.0, 3.5)),
        ((4.0, 3.5), (4.0, 6.0)),
        ((4.0, 7.0), (4.0, 8.0)),
    ]
    walls = [face for a, b in room(0.0, 0.0, 8.0, 8.0) + inner for face in thick_wall(sh(a), sh(b), 0.12)]
    doors = [Door(n, sh(a), sh(b), _dwell_toggles(p, tau, d, rng)) for n, a, b, p, tau in ROOMS_DOORS]
    kw.setdefault("scan_rate", 2.0)
    kw.setdefault("beams", 360)
    room_name = {"rooms": "A", "rooms-b": "B", "rooms-c": "C"}[name]
    pose = {"A": (4.0, 1.5, math.pi / 2), "B": (2.0, 5.75, 0.0), "C": (6.0, 5.75, math.pi)}[room_name]
    return Scenario(
        name,
        World(walls=walls, doors=doors),
        d,
        fov=math.radians(359.0),
        pose=pose,
        odom_rate=kw["scan_rate"],
        tf_rate=kw["scan_rate"],
        notes="thesis Figure 4.6: three rooms, doors A-B (P closed 0.4, 120 s between changes), B-C (0.3, 60 s) "
        "and A-C (0.7, 30 s); the robot stands in room " + room_name,
        **kw,
    )


#: the doors of the patrol scenario: name, ends, mean time closed, mean time open (s)
PATROL_DOORS = (
    ("door_a", (-2.5, 2.0), (-1.5, 2.0), 240.0, 120.0),
    ("door_b", (1.5, 2.0), (2.5, 2.0), 600.0, 600.0),
)
#: the patrol robot's visits: one every PATROL_EVERY s (±20 %), PATROL_VISIT s long
PATROL_EVERY = 90.0
PATROL_VISIT = 4.0


def _chain_toggles(mean_closed: float, mean_open: float, end: float, rng: np.random.Generator) -> tuple[float, ...]:
    """Toggles of a door that is a two-state Markov chain: exponential stays, closed at the start."""
    times: list[float] = []
    t, closed = 0.0, True
    while True:
        t += float(rng.exponential(mean_closed if closed else mean_open))
        if t >= end:
            return tuple(times)
        times.append(round(t, 3))
        closed = not closed


def _patrol(duration: float | None, rng: np.random.Generator, kw: dict[str, Any]) -> Scenario:
    """The doors office watched by a patrolling robot: a few seconds every minute and a half, for hours.

    Both doors are two-state chains with the rates of :data:`PATROL_DOORS`; a box in
    the corridor is taken away while the robot is elsewhere, half way through.
    """
    d = duration or 6 * 3600.0
    walls = list(DOORS_WALLS)
    # the chain's mean time between changes is the mean of its two mean stays
    doors = [
        Door(n, a, b, _chain_toggles(mc, mo, d, rng), model_mean_interval=(mc + mo) / 2)
        for n, a, b, mc, mo in PATROL_DOORS
    ]
    visits: list[tuple[float, float]] = []
    t = 0.0
    while t + PATROL_VISIT <= d:
        visits.append((round(t, 3), round(t + PATROL_VISIT, 3)))
        t += PATROL_EVERY * float(rng.uniform(0.8, 1.2))
    if len(visits) < 2:
        least = PATROL_EVERY * 1.2 + PATROL_VISIT
        plural = "" if len(visits) == 1 else "s"
        raise ValueError(
            f"a patrol of {d:g} s has {len(visits)} visit{plural}; the box is taken away between two visits: "
            f"give --duration {least:g} or more"
        )
    # the box goes while the robot is away: half way between the visits around the middle
    k = len(visits) // 2
    gone = round((visits[k - 1][1] + visits[k][0]) / 2, 3)
    boxes = [Box("box", 2.4, -1.0, 3.0, -0.4, vanish=gone)]
    return Scenario(
        "patrol",
        World(walls=walls, doors=doors, boxes=boxes),
        d,
        pose=(0.0, -1.2, math.pi / 2),
        visits=tuple(visits),
        notes=f"the doors office seen {PATROL_VISIT:.0f} s every {PATROL_EVERY:.0f} s (±20 %) for {d / 3600:.1f} h; "
        "doors are two-state chains (A: mean closed 240 s, open 120 s; B: 600 s, 600 s); "
        f"a box taken away at t = {gone:.1f} s while the robot was away",
        **kw,
    )


#: office-days: the time zone of its local time, and t = 0 (Monday 2023-11-20 00:00 there) after the epoch
OFFICE_TIMEZONE = "Europe/Berlin"
OFFICE_CLOCK_OFFSET = 434_800.0
#: the visits: one every OFFICE_EVERY s, OFFICE_VISIT s long, for OFFICE_DAYS days
OFFICE_EVERY = 600.0
OFFICE_VISIT = 4.0
OFFICE_DAYS = 4
#: the office-hours door: closed at night, opened at 08:00 and closed at 18:00 (each ± OFFICE_JITTER_S,
#: uniform); in between a two-state chain (mean closed, mean open, s), open when the day starts
OFFICE_OPEN_H, OFFICE_CLOSE_H, OFFICE_JITTER_S = 8.0, 18.0, 1200.0
OFFICE_DAY_CHAIN = (720.0, 2880.0)
#: the other door: a stationary two-state chain all day (mean closed, mean open, s)
OFFICE_STATIONARY = (1800.0, 1800.0)
OFFICE_DOORS = (("door_office", (-2.5, 2.0), (-1.5, 2.0)), ("door_chain", (1.5, 2.0), (2.5, 2.0)))


def _office_door(days: int, rng: np.random.Generator) -> tuple[float, ...]:
    """Toggles of the office-hours door over ``days`` days (closed at the start, at midnight)."""
    times: list[float] = []
    for day in range(days):
        base = day * 86400.0
        opens = base + OFFICE_OPEN_H * 3600 + float(rng.uniform(-OFFICE_JITTER_S, OFFICE_JITTER_S))
        closes = base + OFFICE_CLOSE_H * 3600 + float(rng.uniform(-OFFICE_JITTER_S, OFFICE_JITTER_S))
        times.append(round(opens, 3))
        t, closed = opens, False
        while True:
            t += float(rng.exponential(OFFICE_DAY_CHAIN[0] if closed else OFFICE_DAY_CHAIN[1]))
            if t >= closes:
                break
            times.append(round(t, 3))
            closed = not closed
        if not closed:
            times.append(round(closes, 3))
    return tuple(times)


def _hour_shares(door_toggles: tuple[float, ...], end: float) -> NDArray[np.float64]:
    """The share of each hour of [0, end) a door (closed at 0) is closed, shape (hours,)."""
    edges = np.asarray([0.0, *[t for t in door_toggles if 0 < t < end], end])
    closed = np.arange(len(edges) - 1) % 2 == 0
    cum = np.concatenate([[0.0], np.cumsum(np.where(closed, np.diff(edges), 0.0))])
    hours = np.arange(round(end / 3600.0) + 1) * 3600.0
    at = np.interp(hours, edges, cum)
    return np.asarray(np.diff(at) / np.diff(hours), np.float64)


def office_hour_truth(days: int = 2000, seed: int = 12345) -> dict[str, list[float]]:
    """The doors' expected occupancy (closed share) in each local hour, from ``days`` days of their models."""
    rng = np.random.default_rng(seed)
    end = days * 86400.0
    office = _office_door(days, rng)
    chain = _chain_toggles(*OFFICE_STATIONARY, end, rng)
    return {
        name: [round(float(v), 4) for v in _hour_shares(tog, end).reshape(days, 24).mean(axis=0)]
        for name, tog in (("door_office", office), ("door_chain", chain))
    }


def _office_days(duration: float | None, rng: np.random.Generator, kw: dict[str, Any]) -> Scenario:
    """A standing robot sees the doors office for a few seconds every ten minutes, for days.

    ``door_office`` follows office hours (closed at night, mostly open by day), ``door_chain`` is a
    stationary two-state chain; the log's t = 0 is Monday 00:00 in :data:`OFFICE_TIMEZONE`.
    """
    d = duration or OFFICE_DAYS * 86400.0
    days = math.ceil(d / 86400.0)
    walls = list(DOORS_WALLS)
    office = _office_door(days, rng)
    chain = _chain_toggles(*OFFICE_STATIONARY, d, rng)
    doors = [
        Door(OFFICE_DOORS[0][0], OFFICE_DOORS[0][1], OFFICE_DOORS[0][2], tuple(t for t in office if t < d)),
        Door(OFFICE_DOORS[1][0], OFFICE_DOORS[1][1], OFFICE_DOORS[1][2], chain),
    ]
    visit = kw.pop("visit", OFFICE_VISIT)
    visits = tuple((round(t, 3), round(t + visit, 3)) for t in np.arange(0.0, d - visit + 1e-9, OFFICE_EVERY))
    return Scenario(
        "office-days",
        World(walls=walls, doors=doors),
        d,
        pose=(0.0, -1.2, math.pi / 2),
        visits=visits,
        clock_offset=OFFICE_CLOCK_OFFSET,
        notes=f"the doors office seen {visit:.0f} s every {OFFICE_EVERY:.0f} s for {d / 86400:.1f} days from "
        f"Monday 00:00 {OFFICE_TIMEZONE}; door_office closed at night, opened about 08:00 and closed about 18:00, "
        f"by day a chain (mean closed {OFFICE_DAY_CHAIN[0]:.0f} s, open {OFFICE_DAY_CHAIN[1]:.0f} s); door_chain "
        f"a stationary chain (mean closed {OFFICE_STATIONARY[0]:.0f} s, open {OFFICE_STATIONARY[1]:.0f} s)",
        **kw,
    )


def _hourly(sc: Scenario) -> dict[str, Any]:
    """Ground truth per local hour of the office-days scenario: the models' expectation and these days' share."""
    model = office_hour_truth()
    hours = math.floor(sc.duration / 3600.0)
    seen: dict[str, list[float | None]] = {}
    for door in sc.world.doors:
        share = _hour_shares(door.toggles, hours * 3600.0)
        seen[door.name] = [round(float(share[h::24].mean()), 4) if share[h::24].size else None for h in range(24)]
    return {
        "timezone": OFFICE_TIMEZONE,
        "start_local": "2023-11-20T00:00:00+01:00",
        "occupancy_per_hour": model,
        "occupancy_per_hour_these_days": seen,
        "note": "occupancy = share of the hour a door is closed; per_hour: the doors' models over 2000 days, "
        "these_days: the simulated days",
    }


def ground_truth(sc: Scenario) -> dict[str, Any]:
    """What the simulator knows: geometry, toggle times and true mean intervals."""
    doors = []
    for d in sc.world.doors:
        times = list(d.toggles)
        gaps = [b - a for a, b in zip([0.0, *times], times, strict=False)]
        doors.append(
            {
                "name": d.name,
                "a": list(d.a),
                "b": list(d.b),
                "closed_at_start": d.closed_at_start,
                "toggles": times,
                "changes": len(times),
                "true_mean_interval_s": round(float(np.mean(gaps)), 4) if gaps else None,
            }
        )
        if d.model_mean_interval is not None:
            doors[-1]["model_mean_interval_s"] = d.model_mean_interval
    return {
        "scenario": sc.name,
        "notes": sc.notes,
        "duration": sc.duration,
        "scan_rate": sc.scan_rate,
        "beams": sc.beams,
        "fov_rad": sc.fov,
        "max_range": sc.max_range,
        "range_noise_sigma": sc.noise,
        "laser_offset": list(sc.laser_offset),
        "robot": {"pose": list(sc.pose)}
        if not sc.path
        else {
            "path": [list(p) for p in sc.path],
            "speed": sc.speed,
            "odom_scale": sc.odom_scale,
            "odom_yaw_drift_per_m": sc.odom_yaw_drift,
        },
        "walls": [[list(a), list(b)] for a, b in sc.world.walls],
        "doors": doors,
        "boxes": [
            {
                "name": b.name,
                "rect": [b.x0, b.y0, b.x1, b.y1],
                "appear": None if math.isinf(b.appear) else b.appear,
                "vanish": None if math.isinf(b.vanish) else b.vanish,
            }
            for b in sc.world.boxes
        ],
        "people": [
            {
                "name": p.name,
                "path": [list(q) for q in p.path],
                "speed": p.speed,
                "pause": p.pause,
                "start": p.start,
                "leg_radius": p.leg_radius,
            }
            for p in sc.world.people
        ],
        "slam_map": sc.slam_map,
        **{k: sc.extra[k] for k in ("wall_thickness", "wall_shift") if k in sc.extra},
        **({"visits": [list(v) for v in sc.visits]} if sc.visits else {}),
        **(
            {"door_rates": {n: {"mean_closed_s": mc, "mean_open_s": mo} for n, _a, _b, mc, mo in PATROL_DOORS}}
            if sc.name == "patrol"
            else {}
        ),
        **({"hourly": _hourly(sc)} if sc.name == "office-days" else {}),
    }
