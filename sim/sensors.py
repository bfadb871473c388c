"""Simulated sensors as the real car has them: RTK-GNSS position and heading with cm-level noise and
a latency, IMU yaw rate and accelerations with noise and bias, wheel speeds, steering-wheel angle.

The GNSS solution carries what the receiver's NMEA gives the car's localization (vehicle_io.localization):
its output (rx) time, UTC time of day (GGA resolution), fix quality and GST std, beside
the position and dual-antenna heading; ``Measurements.gnss_fixes`` hands it over in the filter's form.

Reproducible and switchable off (``enabled=False`` returns the truth with no latency). Each vehicle
of a batch has its own random stream, keyed by (seed, its stream key): a vehicle's noise does not
depend on its slot in the batch or on the other vehicles in it (the lockstep's keys are
``VehicleVariants.noise_stream``: Monte Carlo vehicle j has key j in every setup's group). The draws
are indexed by the sample's time on a 10 ms grid (``NOISE_TICK_S``), not by the call count: the
simulator node, sampling every 10 ms tick, and the lockstep, every 50 ms cycle, give a vehicle of the
same seed and key the same noise at the same time, so the CAN demo and the bench see one sensor stream.

The vehicle's sensor effects (its ``[plant.*]`` sensor sections, controllers.plant_params, sources in
docs/plant.md) act here, for both runners: the GNSS antenna's lever arm (the fix is the antenna's
position), the RTK receiver's data-sheet accuracy, rate and latency (``SensorConfig.with_receiver``),
the IMU's gyro bias random walk, angle random walk, scale errors and accelerometer bias, and the
wheel-speed scale error. Their random parts (the bias walk and the accelerometer bias) are drawn
from a stream domain of their own (``_IMU_DOMAIN``), keyed and time-indexed like the noise, so that
with the effects off the noise is bit for bit the paper-era stream. The scale errors and the lever
arm are systematic: they stay with the noise off (``enabled=False``), as the plant's effects do.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from controllers.elementwise import column, kernel
from controllers.plant_params import GnssRtk, ImuErrors, PlantParams
from controllers.sampling import CONTROL_PERIOD_S
from vehicle_io.localization import LocalizationConfig, fixes_from_enu
from vehicle_io.nmea import FixQuality

GST_FLOOR_M = 0.005
"""The smallest GST std a receiver reports (they claim 5 mm at best), e.g. with the noise off [m]."""
_GGA_TIME_RESOLUTION_S = 0.01


@dataclass(frozen=True)
class SensorConfig:
    enabled: bool = True
    gnss_rate_hz: float = 20.0
    """Dual-antenna RTK receivers output 10-20 Hz; 20 Hz matches the loop."""
    gnss_latency_s: float = 0.05
    """Measurement-to-output delay of an RTK solution (typ. 20-60 ms)."""
    gnss_position_sigma_m: float = 0.015
    """RTK fixed horizontal accuracy, 1 sigma: a Gauss-Markov error (multipath and atmosphere wander
    slowly, so an RTK track is smooth from one epoch to the next) ..."""
    gnss_position_correlation_s: float = 2.0
    """... with this correlation time ..."""
    gnss_position_jitter_m: float = 0.002
    """... plus white epoch-to-epoch jitter."""
    gnss_heading_sigma_rad: float = 0.0035
    """Dual-antenna heading, about 0.2 deg on a 1-2 m baseline (Gauss-Markov, correlation 1 s) ..."""
    gnss_heading_jitter_rad: float = 0.001
    """... plus white jitter."""
    imu_yaw_rate_sigma_radps: float = 0.002
    imu_yaw_rate_bias_sigma_radps: float = 0.001
    """Per-run constant bias drawn from N(0, sigma): an automotive MEMS gyro after calibration."""
    imu_accel_sigma_mps2: float = 0.05
    wheel_speed_sigma_mps: float = 0.02
    sw_angle_sigma_rad: float = 0.002
    utc_start_s: float = 12 * 3600.0
    """UTC time of day at t = 0 [s] (GGA times are this + the measurement time, modulo a day)."""

    @property
    def gnss_output_latency_s(self) -> float:
        """The receiver's real latency: ``gnss_latency_s``, 0 with the noise off [s]. The car's
        localization is configured with it (its fixes' measurement time = rx time - latency)."""
        return self.gnss_latency_s if self.enabled else 0.0

    @property
    def gst_sigma_m(self) -> float:
        """The position std the receiver reports in GST: its RTK accuracy, floored at GST_FLOOR_M [m]."""
        sigma = math.hypot(self.gnss_position_sigma_m, self.gnss_position_jitter_m) if self.enabled else 0.0
        return max(sigma, GST_FLOOR_M)

    def with_receiver(self, rtk: GnssRtk) -> SensorConfig:
        """This config with a vehicle's RTK receiver (its ``[plant.gnss_rtk]``; unchanged when off):
        the data sheet's rate and latency, and its position accuracy as the error's total per-axis
        sigma (CEP / sqrt(2 ln 2)), split into the Gauss-Markov part beside the same white jitter."""
        if not rtk.enabled:
            return self
        jitter = min(self.gnss_position_jitter_m, rtk.sigma_m)
        return replace(self, gnss_rate_hz=rtk.rate_hz, gnss_latency_s=rtk.latency_s,
                       gnss_position_sigma_m=math.sqrt(rtk.sigma_m**2 - jitter**2))

    def receiver_latency_s(self, plant: PlantParams) -> float:
        """The latency the car's localization is configured with on a vehicle with ``plant``: its
        receiver's (``with_receiver``), 0 with the noise off [s]."""
        return self.with_receiver(plant.gnss_rtk).gnss_output_latency_s


@dataclass
class Measurements:
    """One sample of every sensor (batched, shape (N,)). The GNSS fields are the latest solution:
    ``gnss_new`` flags a new one (output at this sample's time)."""

    gnss_x_m: np.ndarray
    """Antenna position East in the local frame [m]."""
    gnss_y_m: np.ndarray
    """... North [m]."""
    gnss_psi_rad: np.ndarray
    """Dual-antenna heading (HDT) as ENU yaw [rad]."""
    gnss_age_s: float
    """Time since the solution's measurement [s]."""
    gnss_new: bool
    yaw_rate_radps: np.ndarray
    accel_x_mps2: np.ndarray
    accel_y_mps2: np.ndarray
    speed_mps: np.ndarray
    sw_angle_rad: np.ndarray
    gnss_output_s: np.ndarray
    """When the receiver output the solution (the car's rx time) [s]."""
    gnss_utc_s: np.ndarray
    """Its UTC time of day (GGA, 10 ms resolution) [s]."""
    gnss_quality: np.ndarray
    """Its GGA fix quality (4: RTK fixed)."""
    gnss_std_m: np.ndarray
    """Its GST std of latitude and longitude [m]."""

    def gnss_fixes(self, localization: LocalizationConfig) -> np.ndarray:
        """The solution as vehicle_io.localization's GNSS input rows (GGA + HDT + GST), stamped as
        the car stamps them: measured at rx time - the localization's configured latency."""
        return fixes_from_enu(self.gnss_output_s, localization.measured_at(self.gnss_output_s), self.gnss_utc_s,
                              self.gnss_quality,
                              self.gnss_x_m, self.gnss_y_m, self.gnss_std_m, self.gnss_psi_rad)


def _gauss_markov_coefficients(sigma: float, tau_s: float, dt_s: float) -> tuple[float, float]:
    """(a, b) of the exact first-order Gauss-Markov step e' = a e + b z with stationary standard
    deviation sigma, correlation time tau_s and step dt_s (fixed for a sensor: computed once)."""
    a = np.exp(-dt_s / tau_s)
    return a, sigma * np.sqrt(1.0 - a * a)


def _gauss_markov(e: np.ndarray, z: np.ndarray, coefficients: tuple[float, float]) -> np.ndarray:
    """One Gauss-Markov step of ``e`` with the N(0, 1) draws ``z`` (``_gauss_markov_coefficients``)."""
    a, b = coefficients
    return a * e + b * z


_INIT_DRAWS = 4
"""Per vehicle at the start: gyro bias, the GNSS Gauss-Markov errors x, y and heading."""
_STEP_CHANNELS = ("gm_x", "gm_y", "gm_psi", "jitter_x", "jitter_y", "jitter_psi", "yaw_rate", "accel_x",
                  "accel_y", "speed", "sw_angle")
"""The N(0, 1) draws of one grid point per vehicle, always all of them (the GNSS ones unused between
epochs, every one unused at grid points nobody samples), so a draw is a function of its time alone."""
_STEP_INDEX = {name: j for j, name in enumerate(_STEP_CHANNELS)}
"""Each channel's row in ``NoiseStreams.draws``."""
_GM_XY = slice(_STEP_INDEX["gm_x"], _STEP_INDEX["gm_y"] + 1)
"""The (gm_x, gm_y) rows, adjacent."""
NOISE_TICK_S = 0.01
"""The time grid the draws are indexed by (the simulator node's tick) [s]."""
_BLOCK_TICKS = 64
"""The grid the blocks start on (a stream's first block starts at the sample's grid point rounded
down to a multiple of it), and the grid points of one block of the sensors' 11 channels."""
_BLOCK_DRAWS = _BLOCK_TICKS * len(_STEP_CHANNELS)
"""Draws per vehicle and generator call: a stream of fewer channels takes more grid points a block
(a generator's draws are one sequence, whatever the blocks: the values stay those of 64-point
blocks), so that a call's fixed cost (~2 us, 800 vehicles) is spread over as many draws."""


class NoiseStreams:
    """One numpy Generator per vehicle, ``SeedSequence(seed, spawn_key=(key,) + domain)``; the draws
    of grid point i (time i * NOISE_TICK_S) come from its generator in blocks of _BLOCK_TICKS points.
    ``channels`` and ``n_initial``: the draws per grid point and at the start (default: the
    sensors'); ``domain``: another consumer's streams (sim.disturbances), independent of these.
    Vehicles of one key (a campaign's setups on the same variants: common random numbers) share one
    generator, whose draws each of them gets: a batch draws per distinct key, not per vehicle."""

    def __init__(self, seed: int | None, keys: Sequence[int], channels: tuple[str, ...] = _STEP_CHANNELS,
                 n_initial: int = _INIT_DRAWS, domain: tuple[int, ...] = ()) -> None:
        entropy = np.random.SeedSequence(seed).entropy  # seed None: fresh entropy, shared by the batch
        distinct, self._of_vehicle = np.unique(np.asarray(keys, dtype=np.int64), return_inverse=True)
        self._gens = [np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(int(k), *domain)))
                      for k in distinct]
        self._identity = bool(np.array_equal(self._of_vehicle, np.arange(len(keys))))
        """Distinct keys in increasing order (the node's one, a batch of distinct variants): no gather."""
        self._channels, self._n_initial = channels, n_initial
        self._block = np.zeros((len(keys), 0, len(channels)))
        """(vehicles, grid points, channels): each generator's block drawn in place (``out=``), then
        given to each of its vehicles once per block (not per call)."""
        self._block_ticks = _BLOCK_TICKS * max(1, _BLOCK_DRAWS // (_BLOCK_TICKS * len(channels)))
        self._block_start: int | None = None
        """Grid index of the block's first row (the first sample's block: runs may start before 0)."""

    def _per_vehicle(self, rows: np.ndarray) -> np.ndarray:
        """Rows of the keys (first axis) as rows of the vehicles."""
        return rows if self._identity else rows[self._of_vehicle]

    def initial(self) -> np.ndarray:
        """The start draws, shape (n_initial, N): call once, before ``at``."""
        return self._per_vehicle(np.stack([g.standard_normal(self._n_initial) for g in self._gens])).T

    def at(self, t_s: float) -> dict[str, np.ndarray]:
        """The draws of the grid point at ``t_s`` by channel, each shape (N,); times never go back."""
        return dict(zip(self._channels, self.draws(t_s), strict=True))

    def draws(self, t_s: float) -> np.ndarray:
        """The draws of the grid point at ``t_s``, (channels, N) in ``channels``' order (a view: do not
        write into it); times never go back. ``at`` without the dict, for the per-tick
        callers with one or two channels (a dict per 10 ms tick is most of their cost)."""
        j = self._row(self._index(t_s), t_s)  # first: it may draw a new block
        return self._block[:, j].T

    def span(self, t_s: float, count: int) -> np.ndarray:
        """The draws of ``count`` consecutive grid points from the one at ``t_s``, (count, N, channels)
        (a batch's several grid points in one call: the vehicle's substeps); times never go back."""
        i = self._index(t_s)
        j = self._row(i, t_s)
        if count <= self._block.shape[1] - j:  # within the block (a 10 ms tick's one point): a view
            return self._block[:, j:j + count].transpose(1, 0, 2)
        parts = []
        while count > 0:
            j = self._row(i, t_s)
            take = min(count, self._block.shape[1] - j)
            parts.append(self._block[:, j:j + take].transpose(1, 0, 2))
            i, count = i + take, count - take
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    @staticmethod
    def _index(t_s: float) -> int:
        i = round(t_s / NOISE_TICK_S)
        if abs(i * NOISE_TICK_S - t_s) > 1e-6:
            raise ValueError(f"sensor sample at t = {t_s} s is not on the {NOISE_TICK_S * 1e3:g} ms noise grid")
        return i

    def _row(self, i: int, t_s: float) -> int:
        """The block's row of grid point i, drawing the blocks up to it (every block in turn: the
        stream stays one)."""
        if self._block_start is None:
            self._block_start = i - i % _BLOCK_TICKS
        if i < self._block_start:
            raise ValueError(f"sensor sample at t = {t_s} s is older than the last one")
        while i >= self._block_start + self._block.shape[1]:
            self._block_start += self._block.shape[1]
            drawn = np.empty((len(self._gens), self._block_ticks, len(self._channels)))
            for g, rows in zip(self._gens, drawn, strict=True):
                g.standard_normal(out=rows)
            self._block = self._per_vehicle(drawn)
        return i - self._block_start


@kernel
def bias_walk(walk: np.ndarray, step: float, z: np.ndarray) -> None:
    """walk (N,) += step z_k for the points k of ``z`` (points, N, 1) in turn (in place): the terms
    summed in the order of the grid points, as every runner sums them."""
    for k in range(z.shape[0]):
        for v in range(walk.shape[0]):
            walk[v] = walk[v] + step * z[k, v, 0]


_YAW, _ACCEL_X, _ACCEL_Y, _SPEED, _SW = (_STEP_INDEX[ch] for ch in ("yaw_rate", "accel_x", "accel_y", "speed",
                                                                     "sw_angle"))


@kernel
def vehicle_sensors(yaw, ax, ay, v, sw, white, gyro_bias, imu_on: bool, gyro_scale, walk, accel_scale, accel_bias,
                    wheel_scaled: bool, wheel_factor, out: np.ndarray) -> None:
    """The 10 ms sensors of every vehicle into ``out`` (5, N): yaw rate, accelerations (x, y), wheel
    speed (floored at 0) and steering-wheel angle, from the true values (N,), the grid point's white
    noise ``white`` (channels, N), the turn-on gyro bias and, with ``imu_on``, the IMU's scale errors,
    bias walk and accelerometer bias (``accel_bias`` (2, N)), with ``wheel_scaled`` the wheel-speed
    factor: the operations of one sample in one call, in the order numpy ran them on the arrays."""
    for i in range(yaw.shape[0]):
        y, a, b, s = yaw[i], ax[i], ay[i], v[i]
        if imu_on:
            y = gyro_scale[i] * y + walk[i]
            a, b = accel_scale[i] * a + accel_bias[0, i], accel_scale[i] * b + accel_bias[1, i]
        if wheel_scaled:
            s = wheel_factor[i] * s
        out[0, i] = y + gyro_bias[i] + white[_YAW, i]
        out[1, i] = a + white[_ACCEL_X, i]
        out[2, i] = b + white[_ACCEL_Y, i]
        s = s + white[_SPEED, i]
        out[3, i] = s if s > 0.0 or s != s else 0.0  # np.maximum(s, 0.0): NaN kept, -0.0 -> 0.0
        out[4, i] = sw[i] + white[_SW, i]


_IMU_DOMAIN = (2,)
"""The IMU errors' spawn-key suffix (the sensors' noise has none, the wind (1,): sim.disturbances)."""


class _ImuErrorModel:
    """The IMU's errors of ``[plant.imu_errors]`` for N vehicles. The gyro bias walk is
    b(t_i) = K sqrt(NOISE_TICK_S) (z_1 + ... + z_i), one N(0, 1) draw per 10 ms grid point from
    t = 0 (added to the turn-on bias), so a vehicle's walk at a time is the same whichever grid
    points its runner samples; ``noisy=False`` keeps the scale errors only."""

    def __init__(self, imu: ImuErrors, noisy: bool, seed: int | None, keys: Sequence[int],
                 scale_pct: tuple[float | np.ndarray, float | np.ndarray] | None = None) -> None:
        """``scale_pct``: each vehicle's (gyro, accelerometer) scale errors [%] (the Monte Carlo's
        draws); default the section's."""
        n = len(keys)
        gyro_pct, accel_pct = scale_pct or (imu.gyro_scale_error_pct, imu.accel_scale_error_pct)
        self.gyro_scale = 1.0 + gyro_pct / 100.0
        self.accel_scale = 1.0 + accel_pct / 100.0
        self.arw_sigma_radps = imu.gyro_arw_rad_per_sqrt_s / math.sqrt(NOISE_TICK_S) if noisy else 0.0
        """The part's white rate noise per 10 ms sample: ARW / sqrt(10 ms) [rad/s]."""
        self._walk_step = imu.gyro_bias_walk_radps_per_sqrt_s * math.sqrt(NOISE_TICK_S)
        self.walk = np.zeros(n)
        self.accel_bias = np.zeros((2, n))
        self._streams = None
        self._tick: int | None = None
        if noisy:
            self._streams = NoiseStreams(seed, keys, channels=("gyro_walk",), n_initial=2, domain=_IMU_DOMAIN)
            self.accel_bias = imu.accel_bias_sigma_mps2 * self._streams.initial()

    def gyro_walk(self, t_s: float) -> np.ndarray:
        """The bias walk (N,) at the grid point of ``t_s`` [rad/s] (times never go back)."""
        if self._streams is None:
            return self.walk
        i = round(t_s / NOISE_TICK_S)
        if self._tick is None:
            self._tick = min(i, 0)  # walked from t = 0 (from the first sample if that is earlier)
        if self._tick < i:  # one grid point at a time: every runner sums the same terms in order
            z = self._streams.span((self._tick + 1) * NOISE_TICK_S, i - self._tick)
            self.walk = self.walk.copy()  # a new array: callers may hold the last one
            bias_walk(self.walk, self._walk_step, z)
            self._tick = i
        return self.walk


@dataclass(frozen=True)
class ScaleErrors:
    """Each vehicle's sensor scale errors, shape (N,) [%]: the wheel speed's k, the gyro's and the
    accelerometers' s (``[plant.wheel_speed_scale]``, ``[plant.imu_errors]``)."""

    wheel_speed_pct: np.ndarray
    gyro_pct: np.ndarray
    accel_pct: np.ndarray


class SensorModel:
    """Samples the sensors from a history of true states kept by the caller.

    ``streams``: each vehicle's noise stream key (default 0 .. n-1; module docstring). ``plant``: the
    vehicle's effects, whose sensor sections act here (module docstring; None: none of them, as
    ``PlantParams.ideal()``). ``scale_errors``: each vehicle's own scale errors (the Monte Carlo's
    draws, ``VehicleVariants.sensor_scale_errors``) in place of the sections' values; they act
    where their section is on."""

    def __init__(self, config: SensorConfig, n: int, seed: int | None = 0,
                 streams: Sequence[int] | None = None, plant: PlantParams | None = None,
                 scale_errors: ScaleErrors | None = None) -> None:
        if plant is not None:
            config = config.with_receiver(plant.gnss_rtk)
        self.config = config
        self.n = n
        c = config
        keys = range(n) if streams is None else streams
        if len(keys) != n:
            raise ValueError(f"{len(keys)} noise stream keys for {n} vehicles")
        cycles = CONTROL_PERIOD_S * c.gnss_rate_hz
        if c.enabled and abs(1.0 / cycles - round(1.0 / cycles)) > 1e-6:
            raise ValueError(f"GNSS rate {c.gnss_rate_hz:g} Hz: its period must be a whole number of the "
                             f"{CONTROL_PERIOD_S * 1e3:g} ms control cycles (20, 10, 5, 4, ... Hz)")
        self._arm = plant.gnss_lever_arm.effective_m if plant is not None else (0.0, 0.0)
        self._wheel_factor: float | np.ndarray = plant.wheel_speed_scale.factor if plant is not None else 1.0
        imu_scales = None
        if plant is not None and scale_errors is not None:  # the Monte Carlo's per-vehicle values
            if plant.wheel_speed_scale.enabled:
                self._wheel_factor = 1.0 + scale_errors.wheel_speed_pct / 100.0
            imu_scales = (scale_errors.gyro_pct, scale_errors.accel_pct)
        self._wheel_scaled = bool(np.any(self._wheel_factor != 1.0))
        """Any wheel-speed scale error at all (the factor is fixed: asked once, not every sample)."""
        self._imu = (_ImuErrorModel(plant.imu_errors, c.enabled, seed, keys, imu_scales)
                     if plant is not None and plant.imu_errors.enabled else None)
        self._streams = NoiseStreams(seed, keys) if c.enabled else None
        yaw_sigma = c.imu_yaw_rate_sigma_radps
        if self._imu is not None:  # the part's ARW beside the paper-era white noise
            yaw_sigma = math.hypot(yaw_sigma, self._imu.arw_sigma_radps)
        white = {"jitter_x": c.gnss_position_jitter_m, "jitter_y": c.gnss_position_jitter_m,
                 "jitter_psi": c.gnss_heading_jitter_rad, "yaw_rate": yaw_sigma, "accel_x": c.imu_accel_sigma_mps2,
                 "accel_y": c.imu_accel_sigma_mps2, "speed": c.wheel_speed_sigma_mps, "sw_angle": c.sw_angle_sigma_rad}
        self._white_sigma = np.array([[white.get(ch, 0.0)] for ch in _STEP_CHANNELS])
        """Each channel's white-noise sigma, (channels, 1): one product with a grid point's draws."""
        self._white_off = [_STEP_INDEX[ch] for ch, sigma in white.items() if not sigma > 0]
        """Rows of a white noise switched off: exactly zero (not 0 * z, which may be -0)."""
        self.gyro_bias = np.zeros(n)
        self._gm_xy = np.zeros((2, n))
        self._gm_psi = np.zeros(n)
        gnss_dt_s = 1.0 / c.gnss_rate_hz
        self._gm_xy_coefficients = _gauss_markov_coefficients(c.gnss_position_sigma_m, c.gnss_position_correlation_s,
                                                              gnss_dt_s)
        self._gm_psi_coefficients = _gauss_markov_coefficients(c.gnss_heading_sigma_rad, 1.0, gnss_dt_s)
        if self._streams is not None:  # start the Gauss-Markov errors in their stationary distribution
            z0 = self._streams.initial()
            self.gyro_bias = c.imu_yaw_rate_bias_sigma_radps * z0[0]
            self._gm_xy = c.gnss_position_sigma_m * z0[1:3]
            self._gm_psi = c.gnss_heading_sigma_rad * z0[3]
        # the kernel's per-vehicle (N,) forms of the scale errors and the accelerometer bias
        self._gyro_scale = column(self._imu.gyro_scale if self._imu is not None else 1.0, n)
        self._accel_scale = column(self._imu.accel_scale if self._imu is not None else 1.0, n)
        self._accel_bias = np.ascontiguousarray(self._imu.accel_bias if self._imu is not None else np.zeros((2, n)),
                                                dtype=np.float64)
        self._wheel_factors = column(self._wheel_factor, n)
        self._history: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self._last_gnss_t = -np.inf
        self._gnss: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._gnss_t = 0.0
        self._gnss_epoch: tuple[np.ndarray, ...] = ()
        """The latest solution's output time, UTC, quality and std, each (N,)."""

    def measure(self, t_s: float, x_m, y_m, psi_rad, v_x_mps, yaw_rate_radps, accel_x_mps2, accel_y_mps2,
                sw_angle_rad) -> Measurements:
        c = self.config
        z = self._streams.draws(t_s) if self._streams is not None else None  # (channels, N)
        if z is None:
            white = np.zeros((len(_STEP_CHANNELS), self.n))
        else:  # every white noise of the grid point in one product
            white = np.multiply(self._white_sigma, z, order="C")  # the kernel's one (C) layout, also for N > 1
            if self._white_off:
                white[self._white_off] = 0.0

        # The CoG's pose: the antenna's is made of the one sample an epoch takes (below), not of each
        self._history.append((t_s, np.array(x_m), np.array(y_m), np.array(psi_rad)))
        latency = c.gnss_output_latency_s
        # Keep only what the latency needs: the newest sample at least the latency old first (with no
        # latency, this sample itself).
        while len(self._history) > 1 and self._history[1][0] <= t_s - latency + 1e-9:
            self._history.pop(0)
        new = t_s - self._last_gnss_t >= 1.0 / c.gnss_rate_hz - 1e-9 or not c.enabled
        if new:
            self._last_gnss_t = t_s
            # the newest sample at least the latency old (at the start of a run, the first: younger)
            th, hx, hy, hpsi = self._history[0]
            if self._arm != (0.0, 0.0):  # the receiver measures the antenna: p_cog + R(psi) (forward, left)
                (fwd, left), cs, sn = self._arm, np.cos(hpsi), np.sin(hpsi)
                hx, hy = hx + cs * fwd - sn * left, hy + sn * fwd + cs * left
            if z is not None:
                self._gm_xy = _gauss_markov(self._gm_xy, z[_GM_XY], self._gm_xy_coefficients)
                self._gm_psi = _gauss_markov(self._gm_psi, z[_STEP_INDEX["gm_psi"]], self._gm_psi_coefficients)
            self._gnss = (hx + self._gm_xy[0] + white[_STEP_INDEX["jitter_x"]],
                          hy + self._gm_xy[1] + white[_STEP_INDEX["jitter_y"]],
                          hpsi + self._gm_psi + white[_STEP_INDEX["jitter_psi"]])
            self._gnss_t = th
            # round() on a float: half to even, as np.round, without numpy's dispatch for one number
            utc = (round((c.utc_start_s + th) / _GGA_TIME_RESOLUTION_S) * _GGA_TIME_RESOLUTION_S) % 86400.0
            self._gnss_epoch = (np.full(self.n, float(t_s)), np.full(self.n, utc),
                                np.full(self.n, int(FixQuality.RTK_FIXED)), np.full(self.n, c.gst_sigma_m))
        assert self._gnss is not None  # the first call always samples a fix (_last_gnss_t = -inf)
        gx, gy, gpsi = self._gnss
        out_s, utc_s, quality, std = self._gnss_epoch
        imu = self._imu  # scale, the bias walk beside the turn-on bias (the ARW: white)
        out = np.empty((5, self.n))
        vehicle_sensors(column(yaw_rate_radps, self.n), column(accel_x_mps2, self.n), column(accel_y_mps2, self.n),
                        column(v_x_mps, self.n), column(sw_angle_rad, self.n), white, self.gyro_bias,
                        imu is not None, self._gyro_scale, imu.gyro_walk(t_s) if imu is not None else self.gyro_bias,
                        self._accel_scale, self._accel_bias, self._wheel_scaled, self._wheel_factors, out)
        yaw, ax, ay, v, sw = out
        return Measurements(
            gnss_x_m=gx, gnss_y_m=gy, gnss_psi_rad=gpsi, gnss_age_s=t_s - self._gnss_t, gnss_new=new,
            yaw_rate_radps=yaw, accel_x_mps2=ax, accel_y_mps2=ay, speed_mps=v, sw_angle_rad=sw,
            gnss_output_s=out_s, gnss_utc_s=utc_s, gnss_quality=quality, gnss_std_m=std,
        )
