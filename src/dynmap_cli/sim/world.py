"""A small deterministic 2D world: walls, doors, boxes, walking people, a laser.

Everything is a pure function of time, so a scenario is reproducible from its
parameters and seed alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Point = tuple[float, float]


@dataclass(frozen=True)
class Door:
    """A door leaf: a wall segment present while the door is closed.

    ``toggles`` are the times (s) at which it changes state; it starts ``closed``.
    """

    name: str
    a: Point
    b: Point
    toggles: tuple[float, ...]
    closed_at_start: bool = True
    #: the mean time between changes (s) of the two-state Markov chain that drew ``toggles``, when one did
    model_mean_interval: float | None = None

    def closed(self, t: float) -> bool:
        """Whether the door is closed at time ``t``."""
        n = sum(1 for x in self.toggles if x <= t)
        return self.closed_at_start ^ (n % 2 == 1)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box present during ``[appear, vanish)``."""

    name: str
    x0: float
    y0: float
    x1: float
    y1: float
    appear: float = -math.inf
    vanish: float = math.inf

    def present(self, t: float) -> bool:
        """Whether the box is in the world at ``t``."""
        return self.appear <= t < self.vanish

    def segments(self) -> list[tuple[Point, Point]]:
        """The four sides."""
        c = [(self.x0, self.y0), (self.x1, self.y0), (self.x1, self.y1), (self.x0, self.y1)]
        return [(c[i], c[(i + 1) % 4]) for i in range(4)]


@dataclass(frozen=True)
class Person:
    """A person walking a polyline back and forth at ``speed``, as two leg circles."""

    name: str
    path: tuple[Point, ...]
    speed: float = 1.0
    pause: float = 1.0
    start: float = 0.0
    leg_radius: float = 0.06
    leg_spread: float = 0.25

    def _length(self) -> float:
        return sum(math.dist(self.path[i], self.path[i + 1]) for i in range(len(self.path) - 1))

    def position(self, t: float) -> tuple[Point, float] | None:
        """Body centre and heading at ``t`` (None before the start)."""
        if t < self.start:
            return None
        length = self._length()
        leg = length / self.speed
        period = 2 * (leg + self.pause)
        phase = (t - self.start) % period
        if phase < leg:
            s, forward = phase * self.speed, True
        elif phase < leg + self.pause:
            s, forward = length, True
        elif phase < 2 * leg + self.pause:
            s, forward = length - (phase - leg - self.pause) * self.speed, False
        else:
            s, forward = 0.0, False
        for i in range(len(self.path) - 1):
            p, q = self.path[i], self.path[i + 1]
            d = math.dist(p, q)
            if s <= d or i == len(self.path) - 2:
                f = min(s / d, 1.0) if d > 0 else 0.0
                heading = math.atan2(q[1] - p[1], q[0] - p[0]) + (0.0 if forward else math.pi)
                return (p[0] + f * (q[0] - p[0]), p[1] + f * (q[1] - p[1])), heading
            s -= d
        return None  # pragma: no cover

    def legs(self, t: float) -> list[Point]:
        """Centres of the two legs at ``t`` (a simple alternating gait)."""
        pos = self.position(t)
        if pos is None:
            return []
        (x, y), h = pos
        swing = 0.15 * math.sin(2 * math.pi * 1.8 * t)
        nx, ny = -math.sin(h), math.cos(h)
        fx, fy = math.cos(h), math.sin(h)
        half = self.leg_spread / 2
        return [
            (x + half * nx + swing * fx, y + half * ny + swing * fy),
            (x - half * nx - swing * fx, y - half * ny - swing * fy),
        ]


@dataclass
class World:
    """Static walls plus the moving things."""

    walls: list[tuple[Point, Point]]
    doors: list[Door] = field(default_factory=list)
    boxes: list[Box] = field(default_factory=list)
    people: list[Person] = field(default_factory=list)

    def segments(self, t: float) -> NDArray[np.float64]:
        """All segments present at ``t``, shape (M, 4): ax, ay, bx, by."""
        segs = list(self.walls)
        segs += [(d.a, d.b) for d in self.doors if d.closed(t)]
        for box in self.boxes:
            if box.present(t):
                segs += box.segments()
        return np.array([[a[0], a[1], b[0], b[1]] for a, b in segs], dtype=np.float64).reshape(-1, 4)

    def circles(self, t: float) -> NDArray[np.float64]:
        """Leg circles at ``t``, shape (K, 3): cx, cy, r."""
        out = [(x, y, p.leg_radius) for p in self.people for (x, y) in p.legs(t)]
        return np.array(out, dtype=np.float64).reshape(-1, 3)


def cast(
    world: World,
    t: float,
    origin: Point,
    angles: NDArray[np.float64],
    max_range: float,
) -> NDArray[np.float64]:
    """Distances along world-frame ``angles`` from ``origin`` to the nearest surface.

    Returns ``inf`` where nothing lies within ``max_range``.
    """
    ox, oy = origin
    dx, dy = np.cos(angles), np.sin(angles)
    best = np.full(angles.shape, np.inf)
    segs = world.segments(t)
    if segs.size:
        ax, ay = segs[:, 0][None, :], segs[:, 1][None, :]
        ex, ey = (segs[:, 2] - segs[:, 0])[None, :], (segs[:, 3] - segs[:, 1])[None, :]
        ddx, ddy = dx[:, None], dy[:, None]
        denom = ddx * ey - ddy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            wx, wy = ax - ox, ay - oy
            tt = (wx * ey - wy * ex) / denom
            uu = (wx * ddy - wy * ddx) / denom
        ok = (np.abs(denom) > 1e-12) & (tt > 1e-9) & (uu >= 0.0) & (uu <= 1.0)
        tt = np.where(ok, tt, np.inf)
        best = np.minimum(best, tt.min(axis=1))
    circ = world.circles(t)
    if circ.size:
        fx, fy = ox - circ[:, 0][None, :], oy - circ[:, 1][None, :]
        b = fx * dx[:, None] + fy * dy[:, None]
        c = fx * fx + fy * fy - (circ[:, 2] ** 2)[None, :]
        disc = b * b - c
        with np.errstate(invalid="ignore"):
            tt = -b - np.sqrt(disc)
        tt = np.where((disc >= 0) & (tt > 1e-9), tt, np.inf)
        best = np.minimum(best, tt.min(axis=1))
    best[best > max_range] = np.inf
    return best


def room(x0: float, y0: float, x1: float, y1: float) -> list[tuple[Point, Point]]:
    """The four walls of a rectangle."""
    c = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return [(c[i], c[(i + 1) % 4]) for i in range(4)]


def thick_wall(a: Point, b: Point, width: float) -> list[tuple[Point, Point]]:
    """A wall of ``width`` (m) centred on the segment ``a``-``b``: the four faces of its rectangle.

    Real walls have a thickness; a zero-thickness wall is a line that a beam
    travelling along it (a robot passing its end, a grazing view through a
    doorway) crosses without touching.
    """
    length = math.dist(a, b)
    nx, ny = (-(b[1] - a[1]) / length * width / 2, (b[0] - a[0]) / length * width / 2) if length else (0.0, 0.0)
    c = [(a[0] + nx, a[1] + ny), (b[0] + nx, b[1] + ny), (b[0] - nx, b[1] - ny), (a[0] - nx, a[1] - ny)]
    return [(c[i], c[(i + 1) % 4]) for i in range(4)]
