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
   (tests/gnss_replay.py: T1..T6 x 3 seeds, 36k fixes, stamps up to 30 ms late) no fix rejected,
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
from collections import deque
from dataclasses import dataclass, field
from datetime import time
from enum import StrEnum
from typing import cast

import numpy as np
import pymap3d

from vehicle_io.nmea import (
    FixQuality,
    GnssAccuracy,
    GnssFix,
    GnssHeading,
    GnssVelocity,
    enu_yaw_from_true_heading,
    wrap_pi,
)

_WGS84 = pymap3d.Ellipsoid.from_name("wgs84")


@dataclass(frozen=True)
class LocalFrame:
    """The path's local ENU frame: tangent plane at (lat0, lon0, h0) on the WGS84 ellipsoid."""

    lat0_deg: float
    lon0_deg: float
    h0_m: float = 0.0
    _ecef0: tuple[float, float, float] = field(init=False, repr=False, compare=False)  # set in __post_init__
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
        Equal to pymap3d.geodetic2enu to 1e-8 m (tests/test_localization.py)."""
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
        """(x East, y North, z Up) [m] -> (lat deg, lon deg, h m above the ellipsoid)."""
        return pymap3d.enu2geodetic(x_m, y_m, z_m, self.lat0_deg, self.lon0_deg, self.h0_m)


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


def _rot(theta: float, x: float, y: float) -> tuple[float, float]:
    c, s = math.cos(theta), math.sin(theta)
    return c * x - s * y, s * x + c * y


class Localization:
    """GNSS + odometry fusion; one instance per vehicle, called from one thread (the loop)."""

    def __init__(self, frame: LocalFrame, config: LocalizationConfig | None = None) -> None:
        self.frame = frame
        self.cfg = config or LocalizationConfig()
        self.stats = LocalizationStats()
        # raw dead reckoning: latest state and inputs, and its history (t, x, y, psi), psi unwrapped
        self._odo_t: float | None = None
        self._raw = (0.0, 0.0, 0.0)
        self._v = 0.0
        self._r = 0.0
        self._hist: deque[tuple[float, float, float, float]] = deque()
        # raw -> estimate transform, and the filter at the last update
        self._theta = 0.0
        self._bx = 0.0
        self._by = 0.0
        self._initialised = False
        self._t_k = -math.inf
        self._p_k = (0.0, 0.0)
        self._P: Cov = _zero_cov()
        self._consecutive_rejections = 0
        self._last_fix_rx = -math.inf
        self._last_heading_rx = -math.inf
        self._latest_quality = -1
        self._latest_quality_t = -math.inf
        self._arm = (self.cfg.antenna_forward_m, self.cfg.antenna_left_m)
        self._engaged = False
        # epoch check: the last fix's UTC (seconds of the day) and content, when that UTC was first seen
        self._utc_s: float | None = None
        self._fix_key: tuple | None = None
        self._utc_first_rx = -math.inf
        self._epoch_rejected_rx = -math.inf
        self._stuck: str | None = None
        """Why the receiver counts as stuck (None: it is not)."""
        self._latch: tuple[Reason, str] | None = None
        """gnss_time_back / gnss_inconsistent and its detail, until a re-initialisation."""

    def set_engaged(self, engaged: bool) -> None:
        """Tell whether the loop is engaged (steering from this pose): re-initialisations wait for
        False, and consecutive rejections while True make the pose invalid (module docstring)."""
        self._engaged = bool(engaged)

    # ---------------------------------------------------------------- odometry
    def update_odometry(self, t_s: float, v_mps: float, yaw_rate_radps: float) -> None:
        """Wheel speed and IMU yaw rate sampled at t_s; integrates the dead reckoning (trapezoidal)."""
        t_s, v_mps, yaw_rate_radps = float(t_s), float(v_mps), float(yaw_rate_radps)
        if self._odo_t is None:
            self._odo_t, self._v, self._r = t_s, v_mps, yaw_rate_radps
            self._hist.append((t_s, 0.0, 0.0, 0.0))
            return
        dt = t_s - self._odo_t
        if dt <= 0.0:  # duplicate or out of order: keep the newest inputs only
            self._v, self._r = v_mps, yaw_rate_radps
            return
        x, y, psi = self._raw
        v_avg = 0.5 * (self._v + v_mps)
        dpsi = 0.5 * (self._r + yaw_rate_radps) * dt
        psi_mid = psi + 0.5 * dpsi
        x += v_avg * dt * math.cos(psi_mid)
        y += v_avg * dt * math.sin(psi_mid)
        psi += dpsi
        self._raw = (x, y, psi)
        self._odo_t, self._v, self._r = t_s, v_mps, yaw_rate_radps
        hist = self._hist
        hist.append((t_s, x, y, psi))
        horizon = t_s - self.cfg.history_s
        while len(hist) > 2 and hist[1][0] < horizon:
            hist.popleft()

    def _raw_at(self, t: float) -> tuple[float, float, float] | None:
        """The raw dead-reckoned pose at t: interpolated in the history, extrapolated past its end."""
        if self._odo_t is None:
            return None
        if t >= self._odo_t:
            x, y, psi = self._raw
            dt = t - self._odo_t
            psi_mid = psi + 0.5 * self._r * dt
            return (x + self._v * dt * math.cos(psi_mid), y + self._v * dt * math.sin(psi_mid),
                    psi + self._r * dt)
        hist = self._hist
        if t < hist[0][0]:
            return None
        i = len(hist) - 2
        while hist[i][0] > t:  # late fixes are recent: scan from the newest end
            i -= 1
        t0, x0, y0, p0 = hist[i]
        t1, x1, y1, p1 = hist[i + 1]
        a = (t - t0) / (t1 - t0)
        return x0 + a * (x1 - x0), y0 + a * (y1 - y0), p0 + a * (p1 - p0)

    def _estimate_from_raw(self, raw: tuple[float, float, float]) -> tuple[float, float, float]:
        x, y = _rot(self._theta, raw[0], raw[1])
        return x + self._bx, y + self._by, raw[2] + self._theta

    def _anchor(self, t: float, raw: tuple[float, float, float], est: tuple[float, float, float],
                P: Cov) -> None:
        """Make ``est`` the estimate at t: new raw -> estimate transform, new filter anchor."""
        raw = (float(raw[0]), float(raw[1]), float(raw[2]))
        ex, ey, epsi = float(est[0]), float(est[1]), float(est[2])
        self._theta = epsi - raw[2]
        rx, ry = _rot(self._theta, raw[0], raw[1])
        self._bx, self._by = ex - rx, ey - ry
        self._t_k, self._p_k, self._P = float(t), (ex, ey), P

    # ---------------------------------------------------------------- GNSS
    def update_gnss(self, fix: GnssFix | None, heading: GnssHeading | None = None,
                    accuracy: GnssAccuracy | None = None, velocity: GnssVelocity | None = None) -> bool:
        """Fuse the latest GNSS solution; returns True if a fix was fused.

        Records already seen (same rx time) are ignored, so the loop may pass the reader's latest
        solution every cycle. ``heading``/``accuracy`` are used with the fix when their rx times are
        within ``pairing_window_s`` of it; a newer HDT alone is fused at its own measurement time.
        ``velocity`` (course over ground) only serves to initialise the heading without HDT.
        """
        fused = False
        if fix is not None and fix.rx_time_s > self._last_fix_rx:
            self._last_fix_rx = fix.rx_time_s
            self.stats.fixes_received += 1
            if self._epoch_advances(fix):
                fused = self._on_fix(fix, heading, accuracy, velocity)
            else:
                self._epoch_rejected_rx = fix.rx_time_s
        if heading is not None and heading.rx_time_s > self._last_heading_rx:
            if (abs(heading.rx_time_s - self._epoch_rejected_rx) <= self.cfg.pairing_window_s
                    or self._stuck is not None or self._latch is not None):
                self._last_heading_rx = heading.rx_time_s  # dropped with its epoch / while the GNSS is suspect
            elif self._initialised:
                self._last_heading_rx = heading.rx_time_s
                self._fuse_heading(heading.rx_time_s - self.cfg.gnss_latency_s, heading.psi_rad)
            elif fix is not None and abs(heading.rx_time_s - fix.rx_time_s) <= self.cfg.pairing_window_s:
                # the fix came a cycle before its epoch's HDT: start from both now
                self._last_heading_rx = heading.rx_time_s
                fused = self._on_fix(fix, heading, accuracy, velocity)
        return fused

    def _epoch_advances(self, fix: GnssFix) -> bool:
        """The epoch check (module docstring, gate 1): True if the fix's UTC is past the last fix's."""
        st, u = self.stats, fix.utc_time
        if u is None:
            st.rejected_no_utc += 1
            return False
        sec = _seconds_of_day(u)
        key = tuple(None if math.isnan(v) else v for v in (fix.lat_deg, fix.lon_deg, fix.alt_msl_m)) + (
            fix.quality, fix.num_sats)
        rx = float(fix.rx_time_s)
        d = math.inf if self._utc_s is None else _utc_step_s(self._utc_s, sec)
        if d > _UTC_RESOLUTION_S / 2:  # a new epoch
            self._utc_s, self._fix_key, self._utc_first_rx, self._stuck = sec, key, rx, None
            return True
        if d >= -_UTC_RESOLUTION_S / 2:  # the same epoch again
            if key == self._fix_key:
                st.rejected_utc_repeated += 1
            else:
                st.rejected_utc_stale += 1
            held = rx - self._utc_first_rx
            if held >= self.cfg.stuck_after_s:
                self._stuck = f"UTC {_hms(u)} received for {held:.2f} s"
            return False
        st.rejected_utc_backwards += 1
        self._latch = (Reason.GNSS_TIME_BACK, f"UTC {_hms(u)} is {-d:.2f} s before the last fix's")
        self._utc_s, self._fix_key, self._utc_first_rx, self._stuck = sec, key, rx, None  # the new time line
        return False

    def _on_fix(self, fix: GnssFix, heading: GnssHeading | None, accuracy: GnssAccuracy | None,
                velocity: GnssVelocity | None) -> bool:
        cfg, st = self.cfg, self.stats
        t_m = float(fix.rx_time_s) - cfg.gnss_latency_s
        self._latest_quality, self._latest_quality_t = fix.quality, t_m
        if fix.quality not in cfg.accepted_fix_qualities or not fix.has_position:
            st.rejected_quality += 1
            return False
        raw = self._raw_at(t_m)
        if raw is None or t_m <= self._t_k:
            st.rejected_stale += 1
            return False
        zx, zy, _ = self.frame.to_enu(fix.lat_deg, fix.lon_deg, fix.height_m)
        std = cfg.pos_std_m
        std_e = std_n = std
        if accuracy is not None and abs(accuracy.rx_time_s - fix.rx_time_s) <= cfg.pairing_window_s:
            std_e = max(accuracy.std_lon_m, cfg.min_pos_std_m) if math.isfinite(accuracy.std_lon_m) else std
            std_n = max(accuracy.std_lat_m, cfg.min_pos_std_m) if math.isfinite(accuracy.std_lat_m) else std
        hdg_psi = None
        if heading is not None and abs(heading.rx_time_s - fix.rx_time_s) <= cfg.pairing_window_s:
            hdg_psi = heading.psi_rad
            self._last_heading_rx = max(self._last_heading_rx, heading.rx_time_s)

        reinit = None
        if not self._initialised:
            reinit = "init"
        elif self._engaged:  # never re-initialise under the controller: the latch disengages first
            if self._latch is not None:
                return False
        elif self._latch is not None:
            reinit = "time_back" if self._latch[0] is Reason.GNSS_TIME_BACK else "inconsistent"
        elif t_m - self._t_k > cfg.reinit_after_outage_s:
            reinit = "outage"
        elif self._consecutive_rejections >= cfg.reinit_after_rejections:
            reinit = "rejections"
        if reinit is not None:
            return self._initialise(t_m, raw, float(zx), float(zy), std_e, std_n, hdg_psi, velocity, reinit)

        # predict the estimate and its covariance to t_m
        est = self._estimate_from_raw(raw)
        P = self._propagate(t_m, est)
        px, py, psi = est
        lf, ll = self._arm
        c, s = math.cos(psi), math.sin(psi)
        hx, hy = px + c * lf - s * ll, py + s * lf + c * ll
        nu = (float(zx) - hx, float(zy) - hy)
        rows = [[1.0, 0.0, -s * lf - c * ll], [0.0, 1.0, c * lf - s * ll]]
        d2, radius = self._gate(P, nu, rows[0][2], rows[1][2], std_e**2, std_n**2, c, s)
        dist = math.hypot(nu[0], nu[1])
        across = c * nu[1] - s * nu[0]
        if abs(across) > cfg.gate_m or d2 > cfg.gate_chi2:
            st.rejected_jump += 1
            self._consecutive_rejections += 1
            if self._engaged and self._consecutive_rejections >= cfg.reinit_after_rejections:
                st.reinit_deferred += 1
                self._latch = (Reason.GNSS_INCONSISTENT, f"fix {dist:.2f} m from dead reckoning "
                               f"({self._consecutive_rejections} in a row outside the gate, "
                               f"{min(radius, cfg.gate_m * dist / max(abs(across), 1e-9)):.2f} m "
                               "in that direction)")
            return False
        self._consecutive_rejections = 0
        st.nis_max = max(st.nis_max, d2)
        innov, var = [float(nu[0]), float(nu[1])], [std_e**2, std_n**2]
        if hdg_psi is not None:  # the epoch's HDT in the same update
            nu_psi = wrap_pi(hdg_psi - psi)
            if abs(nu_psi) <= cfg.gate_heading_rad:
                rows.append([0.0, 0.0, 1.0])
                innov.append(nu_psi)
                var.append(cfg.heading_std_rad**2)
                st.headings_fused += 1
            else:
                st.rejected_heading += 1
        x, P = kalman_update(est, P, rows, innov, var)
        self._anchor(t_m, raw, x, P)
        st.fixes_fused += 1
        return True

    def _gate(self, P: Cov, nu: tuple[float, float], a: float, b: float, var_e: float, var_n: float,
              c: float, s: float) -> tuple[float, float]:
        """d^2 = nu^T S^-1 nu of an antenna-position innovation, and the gate's radius along nu [m].

        S = H P H^T + R + R_t with H = [[1, 0, a], [0, 1, b]] (a, b: the lever arm's d/dpsi),
        R = diag(var_e, var_n) and R_t = (v timing_std_s)^2 u u^T, u = (c, s) the heading."""
        vt2 = (self._v * self.cfg.timing_std_s) ** 2
        s11 = P[0][0] + 2.0 * a * P[0][2] + a * a * P[2][2] + var_e + vt2 * c * c
        s22 = P[1][1] + 2.0 * b * P[1][2] + b * b * P[2][2] + var_n + vt2 * s * s
        s12 = P[0][1] + b * P[0][2] + a * P[1][2] + a * b * P[2][2] + vt2 * c * s
        det = s11 * s22 - s12 * s12
        x, y = nu
        d2 = (s22 * x * x - 2.0 * s12 * x * y + s11 * y * y) / det
        n2 = x * x + y * y
        radius = math.sqrt(self.cfg.gate_chi2 * n2 / d2) if d2 > 0.0 else math.inf
        return d2, radius

    def _propagate(self, t_m: float, est: tuple[float, float, float]) -> Cov:
        """Covariance of the estimate at t_m from the one at the last update (closed-form over the gap)."""
        cfg = self.cfg
        dt = t_m - self._t_k
        dx, dy = est[0] - self._p_k[0], est[1] - self._p_k[1]
        # a heading error at t_k displaces the pose at t_m by the travelled vector turned by 90 deg:
        # F = [[1, 0, -dy], [0, 1, dx], [0, 0, 1]], P' = F P F^T + diag(q_pos, q_pos, q_psi)
        q_pos = cfg.pos_noise_m2ps * dt + (cfg.speed_scale_std**2) * (dx * dx + dy * dy)
        v, r = abs(self._v), abs(self._r)
        vy_std = cfg.sideslip_per_yaw_rate_m * r + cfg.sideslip_per_lat_accel_s2pm * v * v * r
        return propagate_cov(self._P, dx, dy, q_pos, cfg.yaw_noise_rad2ps * dt, (vy_std * dt) ** 2, est[2])

    def _fuse_heading(self, t_m: float, psi_meas: float) -> None:
        cfg = self.cfg
        if t_m < self._t_k - cfg.pairing_window_s:
            self.stats.rejected_stale += 1
            return
        t_m = max(t_m, self._t_k)
        raw = self._raw_at(t_m)
        if raw is None:
            self.stats.rejected_stale += 1
            return
        est = self._estimate_from_raw(raw)
        P = self._propagate(t_m, est) if t_m > self._t_k else self._P
        nu = wrap_pi(psi_meas - est[2])
        if abs(nu) > cfg.gate_heading_rad:
            self.stats.rejected_heading += 1
            return
        x, P = kalman_update(est, P, [(0.0, 0.0, 1.0)], [nu], [cfg.heading_std_rad**2])
        self._anchor(t_m, raw, x, P)
        self.stats.headings_fused += 1

    def _initialise(self, t_m: float, raw: tuple[float, float, float], zx: float, zy: float,
                    std_e: float, std_n: float, hdg_psi: float | None, velocity: GnssVelocity | None,
                    why: str) -> bool:
        cfg = self.cfg
        if hdg_psi is not None:
            psi, psi_var = hdg_psi, cfg.heading_std_rad**2
        elif (velocity is not None and velocity.valid and velocity.speed_mps >= cfg.course_init_min_speed_mps
              and math.isfinite(velocity.course_deg)
              and abs(velocity.rx_time_s - self._last_fix_rx) <= cfg.pairing_window_s):
            psi, psi_var = enu_yaw_from_true_heading(velocity.course_deg), cfg.course_init_std_rad**2
        elif self._initialised:  # re-initialisation: keep the dead-reckoned heading
            est = self._estimate_from_raw(raw)
            psi, psi_var = est[2], self._propagate(t_m, est)[2][2]
        else:
            self.stats.waiting_heading += 1  # no heading to start from yet: wait for HDT or motion
            return False
        lf, ll = self._arm
        c, s = math.cos(psi), math.sin(psi)
        est = (zx - (c * lf - s * ll), zy - (s * lf + c * ll), psi)
        self._anchor(t_m, raw, est, ((std_e**2, 0.0, 0.0), (0.0, std_n**2, 0.0), (0.0, 0.0, psi_var)))
        self._initialised = True
        self._consecutive_rejections = 0
        self._latch = None
        st = self.stats
        st.fixes_fused += 1
        if why != "init":
            st.reinitialisations += 1
            st.reinit_reasons[why] = st.reinit_reasons.get(why, 0) + 1
        return True

    # ---------------------------------------------------------------- output
    def pose(self, t_s: float) -> Pose:
        """The pose predicted to t_s (the loop's time), with its validity for control."""
        cfg = self.cfg
        t_s = float(t_s)
        raw = self._raw_at(t_s)
        if not self._initialised or raw is None:
            return Pose(t_s, math.nan, math.nan, math.nan, self._v, self._r, False,
                        Reason.NOT_INITIALISED.value, self._latest_quality, math.inf)
        x, y, psi = self._estimate_from_raw(raw)
        age = t_s - self._t_k
        detail = ""
        if self._odo_t is None or t_s - self._odo_t > cfg.max_odometry_age_s:
            reason = Reason.ODOMETRY_TIMEOUT
        elif self._latch is not None:
            reason, detail = self._latch
        elif self._stuck is not None:
            reason, detail = Reason.GNSS_STUCK, self._stuck
        elif (self._latest_quality not in cfg.accepted_fix_qualities
              and t_s - self._latest_quality_t <= cfg.max_dead_reckoning_s):
            reason = Reason.FIX_QUALITY
        elif age > cfg.max_dead_reckoning_s:
            reason = Reason.GNSS_TIMEOUT
        else:
            reason = Reason.OK
        return Pose(t_s, x, y, wrap_pi(psi), self._v, self._r, reason is Reason.OK, reason.value,
                    self._latest_quality, age, detail)

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of [x, y, psi] at the last GNSS update (m^2, m rad, rad^2)."""
        return np.array(self._P)


_UTC_RESOLUTION_S = 0.01
"""GGA time resolution (hhmmss.ss): UTCs closer than half of it are one epoch."""
_DAY_S = 86400.0


def _seconds_of_day(u: time) -> float:
    return u.hour * 3600.0 + u.minute * 60.0 + u.second + u.microsecond * 1e-6


def _hms(u: time) -> str:
    """hh:mm:ss.ss, the GGA resolution."""
    return f"{u.hour:02d}:{u.minute:02d}:{u.second + u.microsecond * 1e-6:05.2f}"


def _utc_step_s(last_s: float, now_s: float) -> float:
    """now - last for two UTC times of day [s], across midnight: in [-12 h, 12 h)."""
    return (now_s - last_s + _DAY_S / 2) % _DAY_S - _DAY_S / 2


Cov = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
"""A 3x3 covariance of [x, y, psi] as nested tuples: the filter's matrices are tiny, and plain floats
cost a fraction of numpy's per-call overhead in the 20 Hz cycle."""


def _zero_cov() -> Cov:
    return ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def propagate_cov(P: Cov, dx: float, dy: float, q_pos: float, q_psi: float, q_across: float = 0.0,
                  psi: float = 0.0) -> Cov:
    """F P F^T + diag(q_pos, q_pos, q_psi) + q_across n n^T with F = [[1, 0, -dy], [0, 1, dx], [0, 0, 1]]
    and n = (-sin psi, cos psi, 0), the normal to the heading psi."""
    fp = [[P[0][j] - dy * P[2][j] for j in range(3)], [P[1][j] + dx * P[2][j] for j in range(3)], list(P[2])]
    out = [(r[0] - dy * r[2], r[1] + dx * r[2], r[2]) for r in fp]
    nx, ny = -math.sin(psi), math.cos(psi)
    qxy = q_across * nx * ny
    return ((out[0][0] + q_pos + q_across * nx * nx, out[0][1] + qxy, out[0][2]),
            (out[1][0] + qxy, out[1][1] + q_pos + q_across * ny * ny, out[1][2]),
            (out[2][0], out[2][1], out[2][2] + q_psi))


def kalman_update(x: tuple[float, float, float], P: Cov, rows, innov, var) -> tuple[tuple[float, float, float], Cov]:
    """Kalman measurement update with independent measurements (R diagonal), one at a time.

    ``rows[i]`` is H's row i, ``innov[i]`` its innovation against the prior ``x``, ``var[i]`` its
    variance. With R diagonal the sequential scalar updates equal the joint update; each innovation
    is corrected for what the earlier ones already moved (H linear). P symmetrised at the end.
    """
    x0 = x
    xs = list(x)
    Pm = [list(r) for r in P]
    for h, nu0, r in zip(rows, innov, var, strict=True):
        ph = [Pm[i][0] * h[0] + Pm[i][1] * h[1] + Pm[i][2] * h[2] for i in range(3)]
        s = h[0] * ph[0] + h[1] * ph[1] + h[2] * ph[2] + r
        nu = nu0 - sum(h[i] * (xs[i] - x0[i]) for i in range(3))
        k = [v / s for v in ph]
        xs = [xs[i] + k[i] * nu for i in range(3)]
        Pm = [[Pm[i][j] - k[i] * ph[j] for j in range(3)] for i in range(3)]
    sym = tuple(tuple(0.5 * (Pm[i][j] + Pm[j][i]) for j in range(3)) for i in range(3))
    return (xs[0], xs[1], xs[2]), cast(Cov, sym)  # 3 x 3 by construction
