"""Localisation noise: the ``map -> odom`` correction of a particle-filter localiser, with its errors.

A localiser such as AMCL publishes ``map -> odom`` after each filter update, a
few times a second; between updates the correction is constant, so the map pose
of the robot jumps at every update by the change of the filter's error.  The
error is modelled per update as a first-order autoregressive process (each
update keeps ``correlation`` of the last error and adds fresh noise, so that
its spread stays ``sigma_xy`` per axis and ``sigma_yaw``), plus now and then a
larger jump (a resampling that lands a few sigma away) that fades over the next
updates.  The noise has its own random generator: a log simulated without it
is the same byte for byte as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Pose = tuple[float, float, float]


@dataclass(frozen=True)
class LocalisationNoise:
    """Parameters of the noise model (m, rad, Hz)."""

    sigma_xy: float = 0.03
    sigma_yaw: float = math.radians(0.5)
    rate: float = 4.0
    correlation: float = 0.7
    jump_probability: float = 0.02
    jump_sigmas: float = 3.0

    def errors(self, duration: float, seed: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Update times (s) and the pose error (x, y, yaw) of the localiser from each on: (n,), (n, 3)."""
        rng = np.random.default_rng([seed, 0x10CA1])
        n = max(1, math.ceil(duration * self.rate) + 1)
        times = np.arange(n) / self.rate
        sigma = np.array([self.sigma_xy, self.sigma_xy, self.sigma_yaw])
        a = self.correlation
        out = np.zeros((n, 3))
        err = rng.normal(0.0, sigma)
        for i in range(n):
            err = a * err + math.sqrt(1.0 - a * a) * rng.normal(0.0, sigma)
            if rng.random() < self.jump_probability:
                err = err + rng.normal(0.0, self.jump_sigmas * sigma)
            out[i] = err
        return times, out


#: The models of ``dynmap simulate --pose-noise``.
MODELS = {"amcl": LocalisationNoise()}


class NoisyLocaliser:
    """The error of the localiser's pose estimate at any time of a log."""

    def __init__(self, model: LocalisationNoise, duration: float, seed: int) -> None:
        self.times, self.err = model.errors(duration, seed)

    def at(self, t: float) -> Pose:
        """The error (in the robot's frame) held since the last update at or before ``t``."""
        i = max(0, int(np.searchsorted(self.times, t, side="right")) - 1)
        e = self.err[i]
        return (float(e[0]), float(e[1]), float(e[2]))


__all__ = ["MODELS", "LocalisationNoise", "NoisyLocaliser"]
