"""The disturbances the simulated cars drive through, one realisation per vehicle: the crosswind, a
world-frame wind, its mean plus Gauss-Markov gusts per horizontal component
(controllers.plant_params.Crosswind), and the road roughness's lateral force and yaw moment
(controllers.plant_params.RoadRoughness).

Both are drawn like the sensor noise (sim.sensors.NoiseStreams, in a domain of its own so that the wind and
the sensors are independent): one generator per vehicle keyed by its noise-stream key, indexed by
the time on the 10 ms grid, the Gauss-Markov recursion run from t = 0 on every grid point. A
vehicle's gusts and roughness therefore depend on (seed, key, time) only: neither on its slot in a batch, nor on
whether the runner stepped it during its pre-roll (the lockstep does not, the simulator node does).

The per-grid-point arithmetic (the Gauss-Markov step, the roughness's axle loads) is compiled
kernels, written term for term as the numpy expressions they replace (the same results, bit for
bit), run per element for the N = 1 node and the N = 800 batch alike, a step's substeps in one call
(``gusts_over``, ``cross_slopes_over``): on (1,) arrays numpy's per-call overhead was most of the
node's wind and roughness cost, and the per-substep Python loop a sixth of a realistic batch's
vehicle step. Kernels call kernels of this module only
(controllers.elementwise: the disk cache's staleness check).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from controllers.elementwise import kernel
from controllers.plant_params import Crosswind, RoadRoughness
from controllers.vehicle_params import GRAVITY_MPS2
from sim.sensors import NOISE_TICK_S, NoiseStreams

_WIND_DOMAIN = (1,)
"""The wind's spawn-key suffix (the sensors' streams have none)."""
_CHANNELS = ("gust_e", "gust_n")
_ROUGHNESS_DOMAIN = (2,)
"""The road roughness's spawn-key suffix."""
_NO_DRAWS = np.zeros((0, 0, 2))
"""The draws of a call whose grid points are all done already."""


@kernel
def gauss_markov_step(prev: np.ndarray, z: np.ndarray, a: float, b: np.ndarray, out: np.ndarray) -> None:
    """out = a prev + b z per element ((C, N) arrays, any layout; ``out`` may be ``prev``; b (N,), each
    vehicle's): one exact first-order Gauss-Markov step, a = exp(-dt / tau), b = sigma sqrt(1 - a^2),
    z ~ N(0, 1)."""
    for c in range(prev.shape[0]):
        for j in range(prev.shape[1]):
            out[c, j] = a * prev[c, j] + b[j] * z[c, j]


@kernel
def gusts_over(gust: np.ndarray, mean: np.ndarray, draws: np.ndarray, a: float, b: np.ndarray, tick: int,
               ticks: np.ndarray, out: np.ndarray) -> None:
    """The wind (n_sub, 2, N) ``out`` at the substeps' grid points ``ticks``: the gusts (2, N) ``gust``
    at grid point ``tick`` advanced in place by one ``gauss_markov_step`` per grid point up to each
    (``draws`` (points, N, 2): the points after ``tick`` in turn), plus the ``mean``."""
    k = 0
    for j in range(ticks.shape[0]):
        while tick < ticks[j]:
            tick += 1
            gauss_markov_step(gust, draws[k].T, a, b, gust)
            k += 1
        for c in range(gust.shape[0]):
            for v in range(gust.shape[1]):
                out[j, c, v] = gust[c, v] + mean[c, v]


@kernel
def roughness_load(front: np.ndarray, rear: np.ndarray, w_front: np.ndarray, w_rear: np.ndarray, lf: float,
                   lr: float, out: np.ndarray) -> None:
    """(2, N) ``out``: the lateral force F_f + F_r at the CoG and the yaw moment l_f F_f - l_r F_r, with
    F = -w sin(phi) of each axle's weight share w and cross slope phi ((N,) arrays)."""
    for j in range(front.shape[0]):
        f_front = -w_front[j] * math.sin(front[j])
        f_rear = -w_rear[j] * math.sin(rear[j])
        out[0, j] = f_front + f_rear
        out[1, j] = lf * f_front - lr * f_rear


@kernel
def cross_slopes_over(ring: np.ndarray, newest: int, count: int, draws: np.ndarray, a: float, b: np.ndarray,
                      tick: int, ticks: np.ndarray, out: np.ndarray) -> tuple[int, int]:
    """The (front, rear) cross slopes (n_sub, 2, N) ``out`` at the substeps' grid points ``ticks``. The
    front axle's last ``count`` points are rows of the ring (lag + 1, N), ``newest`` the row of grid
    point ``tick``; each later point is one Gauss-Markov step of the newest (``draws`` (points, N, 1)
    in turn) and displaces the oldest once the ring is full. The rear axle meets the oldest row.
    Returns the new (newest, count)."""
    rows = ring.shape[0]
    k = 0
    for j in range(ticks.shape[0]):
        while tick < ticks[j]:
            tick += 1
            nxt = (newest + 1) % rows
            gauss_markov_step(ring[newest:newest + 1], draws[k].T[:1], a, b, ring[nxt:nxt + 1])
            newest, count, k = nxt, min(count + 1, rows), k + 1
        oldest = (newest - count + 1) % rows
        for v in range(ring.shape[1]):
            out[j, 0, v] = ring[newest, v]
            out[j, 1, v] = ring[oldest, v]
    return newest, count


@kernel
def roughness_loads(slopes: np.ndarray, w_front: np.ndarray, w_rear: np.ndarray, lf: float, lr: float,
                    out: np.ndarray) -> None:
    """``roughness_load`` of each substep's (front, rear) ``slopes`` (n_sub, 2, N) into (n_sub, 2, N)."""
    for j in range(slopes.shape[0]):
        roughness_load(slopes[j, 0], slopes[j, 1], w_front, w_rear, lf, lr, out[j])


class CrosswindField:
    """Each vehicle's wind [m/s] (East, North) at the grid points, ``at`` in increasing time.

    ``mean_speed_mps``, ``mean_from_deg``, ``gust_sigma_mps``: each vehicle's own (N,) values (the
    Monte Carlo's draws, sim.variants), default the ``wind``'s."""

    def __init__(self, wind: Crosswind, seed: int | None, keys: Sequence[int],
                 mean_speed_mps: np.ndarray | None = None, mean_from_deg: np.ndarray | None = None,
                 gust_sigma_mps: np.ndarray | None = None) -> None:
        self.wind = wind
        self.n = len(keys)
        speed = np.full(self.n, wind.mean_speed_mps) if mean_speed_mps is None else np.asarray(mean_speed_mps)
        origin = np.full(self.n, wind.mean_from_deg) if mean_from_deg is None else np.asarray(mean_from_deg)
        sigma = np.full(self.n, wind.gust_sigma_mps) if gust_sigma_mps is None else np.asarray(gust_sigma_mps)
        # "from" a compass bearing: the air moves the opposite way, East = sin, North = cos
        to = np.radians(origin) + math.pi
        self._mean = np.ascontiguousarray(np.stack([speed * np.sin(to), speed * np.cos(to)]), dtype=float)  # (2, N)
        self._a = math.exp(-NOISE_TICK_S / wind.gust_time_constant_s)
        self._b = np.ascontiguousarray(sigma * math.sqrt(1.0 - self._a * self._a), dtype=float)
        self._streams = NoiseStreams(seed, keys, channels=_CHANNELS, n_initial=2, domain=_WIND_DOMAIN)
        self._gust = np.ascontiguousarray(sigma * self._streams.initial(), dtype=float)  # stationary at point 0
        self._tick = 0

    def at(self, t_s: float, out: np.ndarray | None = None) -> np.ndarray:
        """The wind (2, N) at grid point floor(t / 10 ms): the recursion advanced to it (into ``out``
        when given)."""
        return self.over(t_s, 1, 0.0, None if out is None else out[None])[0]

    def over(self, t0_s: float, n_sub: int, h_s: float, out: np.ndarray | None = None) -> np.ndarray:
        """The wind of ``n_sub`` substeps from ``t0_s``, (n_sub, 2, N) (their grid points' draws in
        one call; into ``out`` when given: no temporaries per substep, most of the N = 1 node's wind
        cost)."""
        ticks = _grid_points(t0_s, n_sub, h_s, self._tick, "wind")
        out = np.empty((n_sub, 2, self.n)) if out is None else out
        draws = (self._streams.span((self._tick + 1) * NOISE_TICK_S, int(ticks[-1]) - self._tick)
                 if ticks[-1] > self._tick else _NO_DRAWS)
        gusts_over(self._gust, self._mean, draws, self._a, self._b, self._tick, ticks, out)
        self._tick = int(ticks[-1])
        return out


class RoughnessField:
    """Each vehicle's lateral force [N] and yaw moment [N m] from the road's unevenness at the grid
    points, ``at`` in increasing time (controllers.plant_params.RoadRoughness).

    The front axle's cross slope is a Gauss-Markov recursion on the 10 ms grid (variance sigma^2,
    correlation time L_c / v_ref), started stationary ``lag`` points before t = 0; the rear axle
    meets the front's value ``lag`` = round(wheelbase / v_ref / 10 ms) points later. Each axle's
    load acts normal to its cross slope: F_f = -m g (l_r / L) sin(phi_f), F_r = -m g (l_f / L)
    sin(phi_r); the force is F_f + F_r at the CoG and the moment l_f F_f - l_r F_r."""

    def __init__(self, rough: RoadRoughness, seed: int | None, keys: Sequence[int], mass_kg: np.ndarray,
                 cog_to_front_m: float, cog_to_rear_m: float) -> None:
        self.n = len(keys)
        wb = cog_to_front_m + cog_to_rear_m
        self.lag = round(wb / rough.reference_speed_mps / NOISE_TICK_S)
        self._a = math.exp(-NOISE_TICK_S / rough.time_constant_s)
        self._sigma = rough.cross_slope_sigma_rad
        self._b = np.full(self.n, self._sigma * math.sqrt(1.0 - self._a * self._a))
        weight = np.asarray(mass_kg, dtype=float) * GRAVITY_MPS2
        self._w_front, self._w_rear = weight * cog_to_rear_m / wb, weight * cog_to_front_m / wb
        self._lf, self._lr = cog_to_front_m, cog_to_rear_m
        self._streams = NoiseStreams(seed, keys, channels=("cross_slope",), n_initial=1, domain=_ROUGHNESS_DOMAIN)
        self._tick = -self.lag
        # the front axle's cross slope of the last lag + 1 grid points (a ring; cross_slopes_over)
        self._ring = np.zeros((self.lag + 1, self.n))
        self._ring[0] = self._sigma * self._streams.initial()[0]
        self._newest, self._count = 0, 1

    def cross_slope_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(front, rear) axles' cross slope phi_r (N,) [rad] at grid point floor(t / 10 ms)."""
        front, rear = self._slopes_over(t_s, 1, 0.0)[0]
        return front, rear

    def _slopes_over(self, t0_s: float, n_sub: int, h_s: float) -> np.ndarray:
        """``cross_slope_at`` of ``n_sub`` substeps from ``t0_s``, (n_sub, 2, N) (their grid points'
        draws in one call). From grid point 0 on, the rear axle's is the front's of lag points before."""
        ticks = _grid_points(t0_s, n_sub, h_s, self._tick, "roughness")
        draws = (self._streams.span((self._tick + 1) * NOISE_TICK_S, int(ticks[-1]) - self._tick)
                 if ticks[-1] > self._tick else _NO_DRAWS[..., :1])
        out = np.empty((n_sub, 2, self.n))
        self._newest, self._count = cross_slopes_over(self._ring, self._newest, self._count, draws, self._a,
                                                      self._b, self._tick, ticks, out)
        self._tick = int(ticks[-1])
        return out

    def at(self, t_s: float, out: np.ndarray | None = None) -> np.ndarray:
        """(2, N): the lateral force at the CoG [N] and the yaw moment [N m] at the grid point (into
        ``out`` when given)."""
        return self.over(t_s, 1, 0.0, None if out is None else out[None])[0]

    def over(self, t0_s: float, n_sub: int, h_s: float, out: np.ndarray | None = None) -> np.ndarray:
        """Force and moment of ``n_sub`` substeps from ``t0_s``, (n_sub, 2, N) (into ``out`` when given)."""
        out = np.empty((n_sub, 2, self.n)) if out is None else out
        roughness_loads(self._slopes_over(t0_s, n_sub, h_s), self._w_front, self._w_rear, self._lf, self._lr, out)
        return out


def _grid_points(t0_s: float, n_sub: int, h_s: float, last: int, what: str) -> np.ndarray:
    """The grid points floor(t / 10 ms) of the substeps t0 + j h (never before ``last``, the field's)."""
    points = [math.floor((t0_s + j * h_s) / NOISE_TICK_S + 1e-6) for j in range(n_sub)]
    if points[0] < last:  # on the Python ints: numpy's scalars cost more than the list
        raise ValueError(f"{what} asked at t = {t0_s} s, before its last grid point")
    return np.array(points, dtype=np.int64)
