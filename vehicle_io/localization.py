"""Localization: RTK-GNSS fused with wheel speed and IMU yaw rate into a pose at the loop's own time.

§6.1: "The localization of the vehicle relies on a RTK-GNSS receiver and on-board sensors to measure
vehicle speed, accelerations and yaw rate", and the controllers run at 20 Hz on the pose it gives.

Frame: local ENU at the path's origin (``LocalFrame``): x East, y North [m]; psi from East,
counter-clockwise [rad]. All times are on one monotonic clock (the loop's; the GNSS reader stamps
its rx times with it).

Filter: an error-state Kalman filter on [x, y, psi] over a kinematic dead reckoning
(x' = v cos psi, y' = v sin psi, psi' = r, v from the wheel speeds, r from the IMU). The dead
reckoning is integrated once, in its own "raw" frame, as odometry arrives; the estimate is a rigid
transform (rotation theta, translation b) of it, valid from the last GNSS update on. Because the
kinematic trajectory from a given instant depends on the initial pose only through a rigid motion,
correcting the pose at a past instant t_m is *exact* by changing that transform -- so a GNSS fix
stamped at its measurement time t_m = rx time - latency is fused at t_m, and the pose at the loop
time costs one extrapolation and one transform (O(1), no re-integration).

Lever arm: the receiver measures its antenna, r = (``antenna_forward_m``, ``antenna_left_m``) from
the CoG in the vehicle frame (``LocalizationConfig.for_vehicle``: the vehicle TOML's
``[plant.gnss_lever_arm]``). The filter's state is the CoG's pose, and a fix is fused as the
antenna's: h(x) = p_cog + R(psi) r, its Jacobian H = [[1, 0, a], [0, 1, b]] with (a, b) = dR/dpsi r
(the heading error's share of the innovation), and a (re-)initialisation sets
p_cog = p_antenna - R(psi) r with the fix's heading. Uncompensated, the arm is a pose error of |r|
that turns with the car (tests/vehicle_io/test_localization_lever_arm.py).

Batched core: the filter is written once, for N vehicles (``BatchLocalization``, which the lockstep
simulation runs for up to 800 vehicles); ``Localization`` is the car's N = 1 use of it, an adapter
that turns the NMEA records into the core's input row (local ENU position, GST std, UTC of day,
measurement time). Its steps are scalar code per vehicle compiled with numba
(vehicle_io.localization_kernels), looped over the batch, each vehicle's record in one (N,)
structured array and its history in a ring. Why compiled: the gates branch per vehicle (epoch,
quality, consistency, latches, re-initialisation) and a late fix interpolates a history of its own,
so numpy with masks would compute every branch for all, and at N = 1 numpy costs 1.5-4 us a call on
(1,) arrays, a few hundred calls a cycle, more than the car's cycle budget; plain Python per vehicle
is 50 us each, 40 ms a step at N = 800. Measured on the T1 sequence (2 cores under load): the car's
cycle (odometry, GNSS, pose) 19 us median against 51 us for the previous pure-Python filter;
N = 800: 0.4 ms a step, a few % of a lockstep step. Compiled once per machine (numba's cache,
~15 s), loaded in ~0.5 s when this module is imported (not in the car's first cycle, nor after a
simulator node has started its clock: latctl.stack.run_virtual_demo builds the stack after that).

Gates, in this order, on every GGA received (``update_gnss``):

1. Epoch: the fix's UTC time of day (GGA) must advance past the last fix's (midnight rollover: a
   step of less than -12 h counts as +24 h). A fix without UTC time is rejected (``rejected_no_utc``).
   The same UTC as the last fix is a *repeat* when the fix is otherwise identical (position,
   quality: the receiver re-sending its last epoch verbatim) and *stale* otherwise; an earlier UTC
   is *backwards*. Each is rejected and counted (``rejected_utc_repeated``, ``rejected_utc_stale``,
   ``rejected_utc_backwards``), and the HDT/GST of that epoch go with it.
   - Stuck receiver: fixes keep coming with one UTC for ``stuck_after_s`` (0.12 s: the third copy at
     20 Hz, the second at 10 Hz) -> the pose is invalid, reason ``gnss_stuck``, until a fix with a
     new epoch arrives. Detection time after the last good epoch: <= 3 epochs at 20 Hz (0.15 s).
   - UTC backwards (a receiver clock reset) -> the pose is invalid at once, reason
     ``gnss_time_back``, latched until a re-initialisation (below); the receiver's new time line
     becomes the reference, so the epochs after the step count as advancing again.
2. Quality: only accepted fix qualities (RTK fixed by default) are fused.
3. Consistency with dead reckoning (a chi-square gate on the innovation). The innovation
   nu = z - h(x^-) of the antenna position is, under the filter's model, zero-mean Gaussian with
   covariance S = H P^- H^T + R + R_t: P^- is the estimate's covariance propagated from the last
   update with the odometry/IMU error model (position random walk, wheel-speed scale error per
   metre, gyro heading random walk, and the sideslip the kinematic model ignores, a lateral
   velocity bounded from the yaw rate and the lateral acceleration; ``_propagate``), R =
   diag(std_e^2, std_n^2) the fix's variance (GST, floored; ``pos_std_m`` without GST), and R_t =
   (v sigma_t)^2 u u^T, u the heading, the along-track error of a measurement time wrong by
   ``timing_std_s`` (receiver latency jitter, the reader thread's wake-up). Then d^2 =
   nu^T S^-1 nu is chi-square with 2 degrees of freedom, whose survival function is
   exp(-d^2 / 2): the gate d^2 <= -2 ln(alpha) rejects a consistent fix with probability
   alpha = ``gate_false_alarm`` (1e-6: d^2 <= 27.6, i.e. 5.3 sigma). With the simulator's sensors
   (1.5 cm GST, P^- of a few mm) the gate is ~0.1 m across the track (median over T1..T5; up to
   0.3-0.4 m in fast curves, where the sideslip term grows) and 0.5-3.5 m along it at 5-33 m/s
   (v sigma_t 5.3). Whatever S says, a fix more than ``gate_m`` (1 m) to the side of the
   prediction is rejected. (Along the track there is no such cap: the simulator node on a loaded
   machine delivers fixes up to ~70 ms late, 2.3 m at 33 m/s, and an along-track error moves the
   pose along the path, not off it.) Clean drives of the simulator, pid-1: offline
   (tests/support/gnss_replay.py: T1..T6 x 3 seeds, 36k fixes, stamps up to 30 ms late) no fix rejected,
   largest d^2 5.6; at real time (run_virtual_demo, T1..T6 once each on a loaded 2-core machine)
   no fix rejected on T1..T5 (largest d^2 2.8) and one on T6, 117 ms late during a stall of the
   machine that also timed out the CAN inputs.
   - ``reinit_after_rejections`` (5) consecutive rejected fixes (0.2 s at 20 Hz) mean the GNSS and
     the dead reckoning disagree: while disengaged the next fix re-initialises the position; while
     engaged (``set_engaged``) the pose turns invalid instead, reason ``gnss_inconsistent`` with
     the distance ("fix 1.52 m from dead reckoning"), latched until a re-initialisation.
   A heading (HDT) farther than ``gate_heading_rad`` from the prediction is rejected.

Re-initialisation (the position, and the heading from HDT or the course, set from one fix) happens
at the start, after an outage longer than ``reinit_after_outage_s``, after the consecutive
rejections above or to clear a ``gnss_time_back``/``gnss_inconsistent`` latch -- and only while
the loop is disengaged: a re-initialisation is a pose step the controller would chase. While
engaged, a fix after an outage goes through the consistency gate instead (its S has grown with the
gap), and the latches keep the pose invalid so the loop disengages first. Dead reckoning bridges
outages up to ``max_dead_reckoning_s``.

Detected: a receiver repeating or re-stamping one epoch (gnss_stuck after 0.12 s), a UTC step
backwards (at once), a position step the dead reckoning does not explain (across the track from
~0.1 m on straights, 0.3-0.4 m in fast curves; any step > 1 m), after 5 fixes. Not detected: a
slow drift the filter follows (a ramp below the gate per epoch, e.g. an RTK fix creeping onto a
wrong ambiguity), a step along the track within the timing term (v sigma_t 5.3: 1 m at 10 m/s,
3.5 m at 33 m/s), a frozen position while standing still, a receiver whose UTC advances
but whose solution is wrong consistently with the car's motion, and a fault shorter than 5
epochs (rejected fixes, dead reckoning meanwhile: harmless).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from datetime import time
from enum import StrEnum

import numpy as np
import pymap3d

from controllers.vehicle_params import VehicleParams
from vehicle_io import localization_kernels as kernels
from vehicle_io.nmea import (
    FixQuality,
    GnssAccuracy,
    GnssFix,
    GnssHeading,
    GnssVelocity,
    enu_yaw_from_true_heading,
)

_WGS84 = pymap3d.Ellipsoid.from_name("wgs84")


@dataclass(frozen=True)
class LocalFrame:
    """The path's local ENU frame: tangent plane at (lat0, lon0, h0) on the WGS84 ellipsoid."""

    lat0_deg: float
    lon0_deg: float
    h0_m: float = 0.0
    # Derived in __post_init__ (not arguments, not compared, not shown): the origin's ECEF [m], and
    # sin/cos of its latitude and longitude.
    _ecef0: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _trig0: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (abs(self.lat0_deg) < 90.0 and abs(self.lon0_deg) <= 180.0):
            raise ValueError(f"origin ({self.lat0_deg}, {self.lon0_deg}) is not a valid lat/lon")
        # the origin's ECEF once (pymap3d.geodetic2enu recomputes it on every call)
        object.__setattr__(self, "_ecef0", tuple(float(c) for c in pymap3d.geodetic2ecef(
            self.lat0_deg, self.lon0_deg, self.h0_m)))
        lat0, lon0 = math.radians(self.lat0_deg), math.radians(self.lon0_deg)
        object.__setattr__(self, "_trig0", (math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)))

    def to_enu(self, lat_deg, lon_deg, h_m=0.0):
        """Geodetic (deg, deg, m above the ellipsoid) -> (x East, y North, z Up) [m]; arrays broadcast."""
        if type(lat_deg) is float and type(lon_deg) is float and type(h_m) in (float, int):
            return self._to_enu_point(lat_deg, lon_deg, float(h_m))
        x, y, z = pymap3d.geodetic2ecef(lat_deg, lon_deg, h_m)
        x0, y0, z0 = self._ecef0
        return pymap3d.ecef2enuv(x - x0, y - y0, z - z0, self.lat0_deg, self.lon0_deg)

    def _to_enu_point(self, lat_deg: float, lon_deg: float, h_m: float) -> tuple[float, float, float]:
        """One fix on floats: pymap3d's geodetic2ecef and ecef2enuv formulas with math instead of
        numpy (which pymap3d uses whenever it is installed: ~20 ufunc calls on scalars a fix).
        Equal to pymap3d.geodetic2enu to 1e-8 m (tests/vehicle_io/test_localization.py)."""
        a, b = _WGS84.semimajor_axis, _WGS84.semiminor_axis
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        c_lat, s_lat = math.cos(lat), math.sin(lat)
        n = a * a / math.hypot(a * c_lat, b * s_lat)  # prime-vertical radius of curvature
        x0, y0, z0 = self._ecef0
        dx = (n + h_m) * c_lat * math.cos(lon) - x0
        dy = (n + h_m) * c_lat * math.sin(lon) - y0
        dz = (n * (b / a) ** 2 + h_m) * s_lat - z0
        s0, c0, sl0, cl0 = self._trig0
        t = cl0 * dx + sl0 * dy
        return -sl0 * dx + cl0 * dy, -s0 * t + c0 * dz, c0 * t + s0 * dz

    def to_geodetic(self, x_m, y_m, z_m=0.0):
        """(x East, y North, z Up) [m] -> (lat deg, lon deg, h m above the ellipsoid); arrays broadcast."""
        if type(x_m) is float and type(y_m) is float and type(z_m) in (float, int):
            return self._to_geodetic_point(x_m, y_m, float(z_m))
        return pymap3d.enu2geodetic(x_m, y_m, z_m, self.lat0_deg, self.lon0_deg, self.h0_m)

    def _to_geodetic_point(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
        """One point on floats: pymap3d's enu2uvw and ecef2geodetic (You 2000, no iterations) formulas
        in their order of operations, with math instead of numpy (~60 ufunc calls on scalars, the
        simulator's GNSS epoch's largest cost). Equal to pymap3d.enu2geodetic to 1e-12 deg and 1e-8 m
        (tests/vehicle_io/test_localization.py; math's and numpy's libm may differ in the last bit)."""
        a, b = _WGS84.semimajor_axis, _WGS84.semiminor_axis
        s0, c0, sl0, cl0 = self._trig0
        x0, y0, z0 = self._ecef0
        t = c0 * z_m - s0 * y_m  # enu2uvw, then + the origin's ECEF (enu2ecef)
        x = x0 + (cl0 * t - sl0 * x_m)
        y = y0 + (sl0 * t + cl0 * x_m)
        z = z0 + (s0 * z_m + c0 * y_m)
        r = math.sqrt(x**2 + y**2 + z**2)
        e = math.sqrt(a**2 - b**2)
        u = math.sqrt(0.5 * (r**2 - e**2) + 0.5 * math.hypot(r**2 - e**2, 2 * e * z))  # eqn. 4a
        hxy = math.hypot(x, y)
        hue = math.hypot(u, e)
        if abs(u) <= 1e-8 or abs(hxy) <= 1e-8:  # numpy.isclose(., 0): the centre or a pole
            beta = 0.0 if abs(z) <= 1e-8 else math.copysign(math.pi / 2, z)
        else:
            beta = math.atan(hue / u * z / hxy)  # eqn. 4b
            beta += ((b * u - a * hue + e**2) * math.sin(beta)) / (a * hue * 1 / math.cos(beta)
                                                                  - e**2 * math.cos(beta))  # eqn. 13
        lat = math.atan(a / b * math.tan(beta))  # eqn. 4c
        cos_beta = math.cos(beta)
        lim_pi2 = math.pi / 2 - sys.float_info.epsilon
        if abs(beta) >= lim_pi2:  # pymap3d's patch for the precision loss at a pole
            lat, cos_beta = math.copysign(math.pi / 2, beta), 0.0
        lon = math.atan2(y, x)
        alt = math.hypot(z - b * math.sin(beta), hxy - a * cos_beta)  # eqn. 7
        if x**2 / a**2 + y**2 / a**2 + z**2 / b**2 < 1:  # inside the ellipsoid
            alt = -alt
        return math.degrees(lat), math.degrees(lon), alt


class Reason(StrEnum):
    """Why a pose is (in)valid for control."""

    OK = "ok"
    NOT_INITIALISED = "not_initialised"
    """No accepted GNSS fix (with a heading) and odometry yet."""
    ODOMETRY_TIMEOUT = "odometry_timeout"
    """Wheel speed / yaw rate older than max_odometry_age_s."""
    FIX_QUALITY = "fix_quality"
    """The latest fix has a quality outside the accepted set (e.g. 5 = RTK float); see Pose.fix_quality."""
    GNSS_TIMEOUT = "gnss_timeout"
    """Dead reckoning for longer than max_dead_reckoning_s since the last accepted fix."""
    GNSS_STUCK = "gnss_stuck"
    """Fixes keep arriving with one UTC epoch (a receiver repeating itself) for stuck_after_s."""
    GNSS_TIME_BACK = "gnss_time_back"
    """A fix's UTC went backwards (receiver clock reset); latched until a re-initialisation."""
    GNSS_INCONSISTENT = "gnss_inconsistent"
    """Consecutive fixes outside the dead-reckoning gate while engaged; latched until a re-initialisation."""


@dataclass(frozen=True, slots=True)
class Pose:
    """The vehicle's CoG pose in the local ENU frame at the time asked for."""

    t_s: float
    """Time of the pose (the loop's monotonic clock) [s]."""
    x_m: float
    """East [m]."""
    y_m: float
    """North [m]."""
    psi_rad: float
    """Yaw from East, counter-clockwise, in (-pi, pi] [rad]."""
    v_mps: float
    """Speed from the wheel speeds [m/s]."""
    yaw_rate_radps: float
    """Yaw rate from the IMU [rad/s]."""
    valid: bool
    """True if the pose may be used for control."""
    reason: str
    """A Reason value; "ok" when valid."""
    fix_quality: int
    """Quality of the latest GNSS fix received (-1 before any)."""
    age_s: float
    """Time since the measurement time of the last fused GNSS fix [s] (inf before any)."""
    detail: str = ""
    """What the reason refers to, for the disengagement message ("" when there is nothing to add)."""


@dataclass(frozen=True)
class LocalizationConfig:
    gnss_latency_s: float = 0.05
    """Receiver latency: a fix's measurement time = its rx time - this [s]."""
    accepted_fix_qualities: frozenset[int] = frozenset({int(FixQuality.RTK_FIXED)})
    """Fix qualities fused and valid for control (4 = RTK fixed)."""
    max_dead_reckoning_s: float = 1.0
    """Longest bridge of a GNSS outage by dead reckoning before the pose is invalid [s]."""
    max_odometry_age_s: float = 0.2
    """Odometry older than this at the pose time makes the pose invalid [s]."""
    gate_m: float = 1.0
    """A fix farther than this to the side of the predicted antenna position (across the heading)
    is rejected, whatever the chi-square gate says [m]."""
    gate_heading_rad: float = math.radians(10.0)
    """An HDT heading farther than this from the prediction is rejected [rad]."""
    reinit_after_rejections: int = 5
    """After this many consecutive rejected fixes the next one re-initialises the position."""
    reinit_after_outage_s: float = 1.0
    """After an outage this long (no fix fused) the next fix re-initialises the position, while
    disengaged; while engaged it is gated instead [s]."""
    gate_false_alarm: float = 1e-6
    """Probability that the chi-square gate rejects a fix consistent with the filter's model [-]."""
    timing_std_s: float = 0.02
    """1-sigma error of a fix's measurement time (latency jitter, the rx stamp's thread wake-up;
    the simulator node on a loaded 2-core machine: 1st-99th percentile -30..+15 ms, outliers to
    70 ms): widens the gate along the track by v times it [s]."""
    stuck_after_s: float = 0.12
    """Fixes arriving with one UTC epoch for this long make the pose invalid (gnss_stuck) [s]."""
    antenna_forward_m: float = 0.0
    """Lever arm of the GNSS antenna from the CoG, forward [m] (0: antenna at the CoG)."""
    antenna_left_m: float = 0.0
    """Lever arm of the GNSS antenna from the CoG, to the left [m]."""
    pos_std_m: float = 0.02
    """1-sigma fix error used when no matching GST is given [m]."""
    min_pos_std_m: float = 0.005
    """Floor on the GST std devs (receivers are optimistic) [m]."""
    heading_std_rad: float = math.radians(0.3)
    """1-sigma HDT error [rad]."""
    course_init_std_rad: float = math.radians(5.0)
    """1-sigma of a heading initialised from the course over ground (no HDT) [rad]."""
    course_init_min_speed_mps: float = 2.0
    """Minimum speed for initialising the heading from the course over ground [m/s]."""
    pairing_window_s: float = 0.05
    """HDT/GST whose rx time is this close to the fix's belong to the same epoch [s]."""
    pos_noise_m2ps: float = 1e-4
    """Position random walk of the dead reckoning (tyre slip, road unevenness) [m^2/s]."""
    speed_scale_std: float = 0.005
    """Relative wheel-speed error (tyre radius): along-track error per metre travelled [-]."""
    sideslip_per_yaw_rate_m: float = 1.5
    """The dead reckoning moves the CoG along its heading, the car moves along its course: their
    difference, the lateral velocity v_y, is bounded by sideslip_per_yaw_rate_m |r| (kinematic: the
    CoG's lateral velocity when the rear wheels roll without slip is l_r r, l_r ~ 1.5 m) ..."""
    sideslip_per_lat_accel_s2pm: float = 0.01
    """... + sideslip_per_lat_accel_s2pm v |v r| (the rear tyres' slip angle, m l_f / (C_r L) per
    lateral acceleration: 0.007 s^2/m for the simulated car's tyres) [s^2/m]; taken as the 1-sigma
    of a lateral-velocity error integrated over each gap between updates."""
    yaw_noise_rad2ps: float = 1e-5
    """Heading random walk of the integrated gyro [rad^2/s]; also absorbs a yaw-rate offset of a few
    mrad/s, which is not estimated (1 mrad per 0.1 s GNSS period is 1 sigma here)."""
    history_s: float = 2.0
    """Dead-reckoning history kept for fusing late fixes [s]."""

    def __post_init__(self) -> None:
        if self.gnss_latency_s < 0 or self.max_dead_reckoning_s <= 0 or self.gate_m <= 0:
            raise ValueError("gnss_latency_s >= 0, max_dead_reckoning_s > 0 and gate_m > 0 are required")
        if self.history_s < self.gnss_latency_s + 0.2:
            raise ValueError("history_s must cover the GNSS latency plus one GNSS period")
        if not (0.0 < self.gate_false_alarm < 1.0 and self.timing_std_s >= 0.0 and self.stuck_after_s > 0.0):
            raise ValueError("0 < gate_false_alarm < 1, timing_std_s >= 0 and stuck_after_s > 0 are required")
        if not all(0 <= q < 63 for q in self.accepted_fix_qualities):
            raise ValueError("accepted_fix_qualities must be GGA qualities (0..62), "
                             f"got {sorted(self.accepted_fix_qualities)}")

    @classmethod
    def for_vehicle(cls, vehicle: VehicleParams, **settings) -> LocalizationConfig:
        """The car's localization as its vehicle TOML configures it: the antenna's lever arm of
        ``[plant.gnss_lever_arm]`` (what the car's owner measures; at the CoG when the section is
        off, as in ``--ideal``), the other ``settings`` as given (e.g. ``gnss_latency_s``)."""
        forward, left = vehicle.plant.gnss_lever_arm.effective_m
        return cls(antenna_forward_m=forward, antenna_left_m=left, **settings)

    def measured_at(self, rx_s):
        """A GNSS record's measurement time from its rx time: rx - gnss_latency_s (float or array) [s]."""
        return rx_s - self.gnss_latency_s

    @property
    def gate_chi2(self) -> float:
        """Gate on d^2 = nu^T S^-1 nu: the chi-square (2 dof) quantile at 1 - gate_false_alarm."""
        return -2.0 * math.log(self.gate_false_alarm)


@dataclass
class LocalizationStats:
    fixes_received: int = 0
    fixes_fused: int = 0
    headings_fused: int = 0
    rejected_quality: int = 0
    """Fixes not fused because of their quality (or no position)."""
    rejected_jump: int = 0
    """Fixes rejected by the innovation gate (chi-square or gate_m)."""
    rejected_no_utc: int = 0
    """Fixes without a UTC time (the epoch check cannot apply)."""
    rejected_utc_repeated: int = 0
    """Fixes identical to the last one, same UTC: the receiver repeating its last epoch."""
    rejected_utc_stale: int = 0
    """Fixes with the last fix's UTC but another content: a solution stamped with an old epoch."""
    rejected_utc_backwards: int = 0
    """Fixes whose UTC is earlier than the last fix's."""
    rejected_heading: int = 0
    rejected_stale: int = 0
    """Measurements older than the last update or than the odometry history."""
    waiting_heading: int = 0
    """Fixes not used for the first initialisation for lack of a heading (no HDT, no usable course)."""
    reinitialisations: int = 0
    reinit_reasons: dict[str, int] = field(default_factory=dict)
    reinit_deferred: int = 0
    """Re-initialisations refused while engaged (the pose went invalid instead)."""
    nis_max: float = 0.0
    """Largest d^2 = nu^T S^-1 nu of a fused fix (compare with LocalizationConfig.gate_chi2)."""


_REASONS = (Reason.OK, Reason.NOT_INITIALISED, Reason.ODOMETRY_TIMEOUT, Reason.FIX_QUALITY, Reason.GNSS_TIMEOUT,
            Reason.GNSS_STUCK, Reason.GNSS_TIME_BACK, Reason.GNSS_INCONSISTENT)
"""Reason of each code of the kernels (localization_kernels.R_*)."""
_NO_ROW = np.zeros(0)
"""localization_kernels.gnss_step's row for "the solution as it stands"."""
_HISTORY_CAPACITY = 64
"""Initial dead-reckoning history per vehicle (2 s at 20 Hz is 41 samples); doubled when full (a
power of two: the kernels index the ring with a mask)."""


def _config_record(cfg: LocalizationConfig) -> np.ndarray:
    mask = sum(1 << q for q in cfg.accepted_fix_qualities)
    return np.array([tuple(float(getattr(cfg, name)) for name in kernels.CONFIG_FIELDS)
                     + (cfg.reinit_after_rejections, mask)], kernels.CONFIG_DTYPE)


@dataclass(frozen=True)
class PoseBatch:
    """Each vehicle's pose at the time asked for, as Pose's fields in (N,) arrays."""

    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    psi_rad: np.ndarray
    v_mps: np.ndarray
    yaw_rate_radps: np.ndarray
    reason: np.ndarray
    """Reason codes (int): ``reasons`` names them; 0 is "ok"."""
    fix_quality: np.ndarray
    age_s: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """True where the pose may be used for control."""
        return self.reason == kernels.R_OK

    @property
    def reasons(self) -> list[str]:
        return [_REASONS[k].value for k in self.reason]


class BatchLocalization:
    """The localization filter for N vehicles at once (module docstring); each vehicle independent.

    Inputs per cycle, as the car's loop gives them: ``update_odometry`` (wheel speed, yaw rate),
    ``update_gnss`` (GNSS_DTYPE rows: ``fixes_from_enu`` for a simulated receiver, the N = 1
    ``Localization`` for NMEA records), then ``pose``.
    """

    def __init__(self, n: int, config: LocalizationConfig | None = None) -> None:
        if n < 1:
            raise ValueError(f"a localization batch needs at least one vehicle, got {n}")
        self.n = n
        self.cfg = config or LocalizationConfig()
        self._cfg = _config_record(self.cfg)
        self._state = kernels.initial_state(n)
        self._hist = np.zeros((n, _HISTORY_CAPACITY, 4))

    def set_engaged(self, engaged) -> None:
        """Whether each vehicle is steered from its pose (bool or (N,)): re-initialisations wait for
        False, and consecutive rejections while True make the pose invalid (module docstring)."""
        self._state["engaged"] = engaged

    def update_odometry(self, t_s, v_mps, yaw_rate_radps) -> None:
        """Wheel speed and yaw rate of every vehicle sampled at t_s ((N,) arrays, or t_s one float)."""
        longest = kernels.odometry_batch(self._state, self._hist, self._cfg, self._column(t_s),
                                         self._column(v_mps), self._column(yaw_rate_radps))
        self._room(longest)

    def _column(self, values) -> np.ndarray:
        """(N,) contiguous floats (the one array type the kernels are compiled for)."""
        return np.ascontiguousarray(np.broadcast_to(np.asarray(values, dtype=float), (self.n,)))

    def update_odometry_of(self, i: int, t_s: float, v_mps: float, yaw_rate_radps: float) -> None:
        """update_odometry of vehicle i alone (the car's N = 1 case: plain floats, no arrays)."""
        self._room(kernels.odometry_step(self._state, self._hist, self._cfg, i, t_s, v_mps, yaw_rate_radps))

    def _room(self, longest: int) -> None:
        """Keep a free slot in every history ring: a full one doubles (oldest sample first)."""
        cap = self._hist.shape[1]
        if longest < cap:
            return
        st = self._state
        idx = (st["hist_start"][:, None] + np.arange(cap)) % cap
        grown = np.zeros((self.n, 2 * cap, 4))
        grown[:, :cap] = np.take_along_axis(self._hist, idx[:, :, None], axis=1)
        st["hist_start"] = 0
        self._hist = grown

    def update_gnss(self, gnss: np.ndarray) -> np.ndarray:
        """Fuse each vehicle's latest GNSS solution (GNSS_DTYPE, (N,)); True where a fix was fused.
        A solution already seen (same rx time) is ignored, so the latest may be passed every cycle."""
        if gnss.shape != (self.n,) or gnss.dtype != kernels.GNSS_DTYPE:
            raise ValueError(f"GNSS input: {self.n} rows of localization_kernels.GNSS_DTYPE expected")
        fused = np.zeros(self.n, dtype=bool)
        kernels.gnss_batch(self._state, self._hist, self._cfg, gnss, fused)
        return fused

    def update_gnss_of(self, i: int, gnss: np.ndarray, row: np.ndarray) -> bool:
        """update_gnss of vehicle i alone (the car's N = 1 case): its solution ``row``
        (localization_kernels.gnss_step: GNSS_DTYPE's fields as floats; empty: ``gnss[i]`` as it
        stands) is written into ``gnss[i]`` and fused; True if a fix was fused."""
        return bool(kernels.gnss_step(self._state, self._hist, self._cfg, gnss, i, row))

    def pose(self, t_s) -> PoseBatch:
        """Every vehicle's pose predicted to t_s (one float or (N,)), with its validity for control."""
        t = self._column(t_s)
        out, reason, quality = np.empty((6, self.n)), np.empty(self.n, np.int64), np.empty(self.n, np.int64)
        kernels.pose_batch(self._state, self._hist, self._cfg, t, out, reason, quality)
        return PoseBatch(t, out[0], out[1], out[2], out[3], out[4], reason, quality, out[5])

    def pose_of(self, i: int, t_s: float) -> Pose:
        """Vehicle i's pose at t_s as a Pose, with the detail of an invalid one."""
        t_s = float(t_s)
        return self._pose(i, t_s, *kernels.pose_one(self._state, self._hist, self._cfg, i, t_s))

    def cycle_of(self, i: int, odometry: tuple[float, float, float] | None, engaged: bool, gnss: np.ndarray,
                 row: np.ndarray, t_s: float) -> Pose:
        """Vehicle i's cycle in one compiled call (the car's N = 1 case): ``update_odometry_of`` with
        ``odometry`` (t_s, v_mps, yaw_rate_radps) if given, ``set_engaged``, ``update_gnss_of`` (its
        ``gnss``, ``row``), then ``pose_of`` at t_s: the same steps, in this order."""
        t_s = float(t_s)
        t_odo, v, r = odometry if odometry is not None else (math.nan, math.nan, math.nan)
        longest, _fused, *pose = kernels.cycle_step(self._state, self._hist, self._cfg, i, odometry is not None,
                                                    t_odo, v, r, bool(engaged), gnss, row, t_s)
        self._room(longest)  # the next odometry sample needs a free slot (only odometry pushes history)
        return self._pose(i, t_s, *pose)

    def _pose(self, i: int, t_s: float, x: float, y: float, psi: float, v: float, r: float, code: int,
              quality: int, age: float) -> Pose:
        reason = _REASONS[code]
        detail = self._detail(i, code) if code >= kernels.R_GNSS_STUCK else ""
        return Pose(t_s, x, y, psi, v, r, code == kernels.R_OK, reason.value, int(quality), age, detail)

    def _detail(self, i: int, code: int) -> str:
        st = self._state[i]
        if code == kernels.R_GNSS_STUCK:
            return f"UTC {_hms(st['stuck_utc_s'])} received for {st['stuck_held_s']:.2f} s"
        if code == kernels.R_GNSS_TIME_BACK:
            return f"UTC {_hms(st['latch_a'])} is {st['latch_b']:.2f} s before the last fix's"
        return (f"fix {st['latch_a']:.2f} m from dead reckoning ({int(st['latch_b'])} in a row outside the "
                f"gate, {st['latch_c']:.2f} m in that direction)")

    def stats_of(self, i: int) -> LocalizationStats:
        """Vehicle i's counters (a snapshot)."""
        st = self._state[i]
        reasons = {why: int(st["reinit_" + why]) for why in kernels.REINIT_WHY if st["reinit_" + why]}
        return LocalizationStats(**{name: int(st[name]) for name in kernels.COUNTERS},
                                 nis_max=float(st["nis_max"]), reinit_reasons=reasons)

    @property
    def covariance(self) -> np.ndarray:
        """(N, 3, 3) covariance of [x, y, psi] at each vehicle's last GNSS update (m^2, m rad, rad^2)."""
        return self._state["P"].copy()


def fixes_from_enu(rx_s, t_meas_s, utc_s, quality, x_m, y_m, std_m, heading_psi_rad) -> np.ndarray:
    """GNSS inputs (N,) of a receiver whose solution is already in the local frame (the simulated
    one): the fix with its UTC time of day [s] (GGA resolution), quality, GST std [m] on both axes
    and the epoch's dual-antenna heading, all received at rx_s and measured at t_meas_s. The epoch
    check compares (x, y, quality) as the fix's content."""
    n = len(x_m)
    g = kernels.empty_gnss(n)
    g["fix"] = g["has_utc"] = g["has_position"] = g["heading"] = True
    g["fix_rx_s"] = g["heading_rx_s"] = rx_s
    g["fix_t_meas_s"] = g["heading_t_meas_s"] = t_meas_s
    g["utc_s"] = utc_s
    g["quality"] = quality
    g["x_m"], g["y_m"] = x_m, y_m
    g["std_e_m"] = g["std_n_m"] = std_m
    g["heading_psi_rad"] = heading_psi_rad
    g["key"][:, 0], g["key"][:, 1], g["key"][:, 3] = x_m, y_m, quality
    return g


class Localization:
    """The car's localization: the filter for one vehicle (N = 1 of BatchLocalization) fed the NMEA
    records (GGA, HDT, GST, RMC) as the GNSS reader gives them; called from one thread (the loop)."""

    def __init__(self, frame: LocalFrame, config: LocalizationConfig | None = None) -> None:
        self.frame = frame
        self._core = BatchLocalization(1, config)
        self.cfg = self._core.cfg
        self._gnss = kernels.empty_gnss(1)
        self._packed: tuple = (None, None, None, None)
        """The records in self._gnss (the loop passes the reader's latest every cycle)."""

    def set_engaged(self, engaged: bool) -> None:
        """Tell whether the loop is engaged (steering from this pose): re-initialisations wait for
        False, and consecutive rejections while True make the pose invalid (module docstring)."""
        self._core.set_engaged(bool(engaged))

    def update_odometry(self, t_s: float, v_mps: float, yaw_rate_radps: float) -> None:
        """Wheel speed and IMU yaw rate sampled at t_s; integrates the dead reckoning (trapezoidal)."""
        self._core.update_odometry_of(0, float(t_s), float(v_mps), float(yaw_rate_radps))

    def update_gnss(self, fix: GnssFix | None, heading: GnssHeading | None = None,
                    accuracy: GnssAccuracy | None = None, velocity: GnssVelocity | None = None) -> bool:
        """Fuse the latest GNSS solution; returns True if a fix was fused.

        Records already seen (same rx time) are ignored, so the loop may pass the reader's latest
        solution every cycle. ``heading``/``accuracy`` are used with the fix when their rx times are
        within ``pairing_window_s`` of it; a newer HDT alone is fused at its own measurement time.
        ``velocity`` (course over ground) only serves to initialise the heading without HDT.
        """
        return self._core.update_gnss_of(0, self._gnss, self._row(fix, heading, accuracy, velocity))

    def cycle(self, t_s: float, odometry: tuple[float, float, float] | None, engaged: bool, fix: GnssFix | None,
              heading: GnssHeading | None = None, accuracy: GnssAccuracy | None = None,
              velocity: GnssVelocity | None = None) -> Pose:
        """The loop's cycle in one call: ``update_odometry(*odometry)`` (if given), ``set_engaged``,
        ``update_gnss`` with the records, then ``pose(t_s)``; the same steps in this order, one
        compiled call (BatchLocalization.cycle_of)."""
        row = self._row(fix, heading, accuracy, velocity)
        if odometry is not None:
            odometry = (float(odometry[0]), float(odometry[1]), float(odometry[2]))
        return self._core.cycle_of(0, odometry, engaged, self._gnss, row, t_s)

    def _row(self, fix: GnssFix | None, heading: GnssHeading | None, accuracy: GnssAccuracy | None,
             velocity: GnssVelocity | None) -> np.ndarray:
        """The records packed for the kernels, or the empty row when they are the last call's (then
        self._gnss holds them already)."""
        packed = self._packed
        if fix is packed[0] and heading is packed[1] and accuracy is packed[2] and velocity is packed[3]:
            return _NO_ROW
        self._packed = (fix, heading, accuracy, velocity)
        return np.array(self._pack(fix, heading, accuracy, velocity), dtype=np.float64)

    def _pack(self, fix: GnssFix | None, heading: GnssHeading | None, accuracy: GnssAccuracy | None,
              velocity: GnssVelocity | None) -> tuple:
        """The records as one GNSS_DTYPE row, flat (localization_kernels.gnss_step): the fix in the
        local frame at its measurement time (rx - gnss_latency_s), its UTC of day, content and GST
        (when paired by rx time)."""
        cfg, nan = self.cfg, math.nan
        fix_row: tuple = (False, nan, nan, False, nan) + (nan,) * kernels.KEY_FIELDS + (-1, False, nan, nan, nan, nan)
        if fix is not None:
            x, y = (self.frame.to_enu(fix.lat_deg, fix.lon_deg, fix.height_m)[:2] if fix.has_position
                    else (nan, nan))
            std_e = std_n = nan
            if accuracy is not None and abs(accuracy.rx_time_s - fix.rx_time_s) <= cfg.pairing_window_s:
                std_e, std_n = accuracy.std_lon_m, accuracy.std_lat_m
            u = fix.utc_time
            fix_row = (True, fix.rx_time_s, cfg.measured_at(fix.rx_time_s), u is not None,
                       _seconds_of_day(u) if u is not None else nan,
                       fix.lat_deg, fix.lon_deg, fix.alt_msl_m, fix.quality, fix.num_sats,  # the key (KEY_FIELDS)
                       int(fix.quality), fix.has_position, float(x), float(y), std_e, std_n)
        heading_row = ((True, heading.rx_time_s, cfg.measured_at(heading.rx_time_s), heading.psi_rad)
                       if heading is not None else (False, nan, nan, nan))
        course_row: tuple = (False, nan, nan, nan)
        if velocity is not None and velocity.valid and math.isfinite(velocity.course_deg):
            course_row = (True, velocity.rx_time_s, velocity.speed_mps, enu_yaw_from_true_heading(velocity.course_deg))
        return fix_row + heading_row + course_row

    def pose(self, t_s: float) -> Pose:
        """The pose predicted to t_s (the loop's time), with its validity for control."""
        return self._core.pose_of(0, t_s)

    @property
    def stats(self) -> LocalizationStats:
        return self._core.stats_of(0)

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of [x, y, psi] at the last GNSS update (m^2, m rad, rad^2)."""
        return self._core.covariance[0]


def _seconds_of_day(u: time) -> float:
    return u.hour * 3600.0 + u.minute * 60.0 + u.second + u.microsecond * 1e-6


def _hms(seconds_of_day: float) -> str:
    """hh:mm:ss.ss, the GGA resolution."""
    h, rest = divmod(float(seconds_of_day), 3600.0)
    m, s = divmod(rest, 60.0)
    return f"{int(h):02d}:{int(m):02d}:{s:05.2f}"


kernels.warm_up(_config_record(LocalizationConfig()))  # at import: module docstring (Batched core)
