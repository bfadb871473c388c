"""The crosswind the simulated cars drive through: a world-frame wind, its mean plus Gauss-Markov gusts
per horizontal component (controllers.plant_params.Crosswind), one realisation per vehicle.

Drawn like the sensor noise (sim.sensors.NoiseStreams, in a domain of its own so that the wind and
the sensors are independent): one generator per vehicle keyed by its noise-stream key, indexed by
the time on the 10 ms grid, the Gauss-Markov recursion run from t = 0 on every grid point. A
vehicle's gusts therefore depend on (seed, key, time) only: neither on its slot in a batch, nor on
whether the runner stepped it during its pre-roll (the lockstep does not, the simulator node does).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controllers.plant_params import Crosswind
from sim.sensors import NOISE_TICK_S, NoiseStreams

_WIND_DOMAIN = (1,)
"""The wind's spawn-key suffix (the sensors' streams have none)."""
_CHANNELS = ("gust_e", "gust_n")


class CrosswindField:
    """Each vehicle's wind [m/s] (East, North) at the grid points, ``at`` in increasing time."""

    def __init__(self, wind: Crosswind, seed: int | None, keys: Sequence[int]) -> None:
        self.wind = wind
        self.n = len(keys)
        # "from" a compass bearing: the air moves the opposite way, East = sin, North = cos
        to = math.radians(wind.mean_from_deg) + math.pi
        self._mean = (wind.mean_speed_mps * math.sin(to), wind.mean_speed_mps * math.cos(to))
        self._a = math.exp(-NOISE_TICK_S / wind.gust_time_constant_s)
        self._b = wind.gust_sigma_mps * math.sqrt(1.0 - self._a * self._a)
        self._streams = NoiseStreams(seed, keys, channels=_CHANNELS, n_initial=2, domain=_WIND_DOMAIN)
        self._gust = wind.gust_sigma_mps * self._streams.initial()  # stationary at grid point 0
        self._tick = 0

    def at(self, t_s: float) -> np.ndarray:
        """The wind (2, N) at grid point floor(t / 10 ms): the recursion advanced to it."""
        i = math.floor(t_s / NOISE_TICK_S + 1e-6)
        if i < self._tick:
            raise ValueError(f"wind asked at t = {t_s} s, before its last grid point")
        while self._tick < i:
            self._tick += 1
            z = self._streams.at(self._tick * NOISE_TICK_S)
            self._gust = self._a * self._gust + self._b * np.stack([z["gust_e"], z["gust_n"]])
        return np.stack([self._gust[0] + self._mean[0], self._gust[1] + self._mean[1]])

    def over(self, t0_s: float, n_sub: int, h_s: float) -> np.ndarray:
        """The wind of ``n_sub`` substeps from ``t0_s``, (n_sub, 2, N)."""
        return np.stack([self.at(t0_s + j * h_s) for j in range(n_sub)])
