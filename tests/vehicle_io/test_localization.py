"""Localization: geodetic <-> ENU against independent references; the filter on an analytic circle."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timedelta

import numpy as np
import pytest

from vehicle_io.localization import LocalFrame, Localization, LocalizationConfig, Pose
from vehicle_io.nmea import GnssFix, GnssHeading, GnssVelocity, true_heading_from_enu_yaw

FRAME = LocalFrame(40.3129, -3.4834, 0.0)  # near Arganda del Rey (§6.1)
UTC0 = datetime(2024, 5, 6, 12, 0, 0)


def utc_at(t_s: float, start: datetime = UTC0):
    """The GGA UTC time of day of a measurement t_s seconds after ``start``."""
    return (start + timedelta(seconds=t_s)).time()
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


# ------------------------------------------------------------------ geodetic <-> ENU
def ecef(lat_deg, lon_deg, h_m):
    """Independent WGS84 geodetic -> ECEF (textbook formulas)."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(lat) ** 2)
    return np.array([(n + h_m) * np.cos(lat) * np.cos(lon), (n + h_m) * np.cos(lat) * np.sin(lon),
                     (n * (1 - WGS84_E2) + h_m) * np.sin(lat)])


def enu_reference(lat_deg, lon_deg, h_m, frame: LocalFrame):
    lat0, lon0 = math.radians(frame.lat0_deg), math.radians(frame.lon0_deg)
    d = ecef(lat_deg, lon_deg, h_m) - ecef(frame.lat0_deg, frame.lon0_deg, frame.h0_m)[:, None]
    rot = np.array([[-math.sin(lon0), math.cos(lon0), 0.0],
                    [-math.sin(lat0) * math.cos(lon0), -math.sin(lat0) * math.sin(lon0), math.cos(lat0)],
                    [math.cos(lat0) * math.cos(lon0), math.cos(lat0) * math.sin(lon0), math.sin(lat0)]])
    return rot @ d


def grid(radius_m: float, n: int = 15):
    g = np.linspace(-radius_m, radius_m, n)
    x, y = np.meshgrid(g, g)
    z = np.random.default_rng(3).uniform(-50.0, 50.0, x.shape)
    return x.ravel(), y.ravel(), z.ravel()


def test_enu_equals_pymap3d_geodetic2enu() -> None:
    import pymap3d

    frame = LocalFrame(40.3129, -3.4834, 612.0)
    rng = np.random.default_rng(3)
    lat = frame.lat0_deg + rng.uniform(-0.03, 0.03, 50)
    lon = frame.lon0_deg + rng.uniform(-0.03, 0.03, 50)
    h = 612.0 + rng.uniform(-20, 20, 50)
    got = np.array(frame.to_enu(lat, lon, h))
    ref = np.array(pymap3d.geodetic2enu(lat, lon, h, frame.lat0_deg, frame.lon0_deg, frame.h0_m))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-8)
    # one fix at a time (plain floats: the loop's case, computed without numpy)
    one = np.array([frame.to_enu(float(a), float(b), float(c)) for a, b, c in zip(lat, lon, h, strict=True)]).T
    np.testing.assert_allclose(one, ref, rtol=0, atol=1e-8)


def test_geodetic_of_one_point_equals_pymap3d_enu2geodetic() -> None:
    """The float path of ``to_geodetic`` (the simulator's GNSS epoch) is pymap3d's formulas with math
    instead of numpy: equal to pymap3d.enu2geodetic up to the last bits of the two libms. 1e-12 deg
    is 0.1 um of arc, 1e-8 m a hundred ulps of a 600 m height (the height is a difference of
    6.4e6 m magnitudes: its ulp there is 1e-9 m); both far below the NMEA's 0.19 mm resolution.
    Points up to 3 km around the origin and 50 m above or below it (inside the ellipsoid: the
    height's sign), and the array path, which stays pymap3d's."""
    import pymap3d

    frame = LocalFrame(40.3129, -3.4834, 612.0)
    rng = np.random.default_rng(5)
    x, y = rng.uniform(-3000.0, 3000.0, (2, 200))
    z = rng.uniform(-700.0, 50.0, 200)  # down to below the ellipsoid (h0 = 612 m)
    ref = np.array(pymap3d.enu2geodetic(x, y, z, frame.lat0_deg, frame.lon0_deg, frame.h0_m))
    assert ref[2].min() < 0.0 < ref[2].max()
    one = np.array([frame.to_geodetic(float(a), float(b), float(c)) for a, b, c in zip(x, y, z, strict=True)]).T
    assert all(type(v) is float for v in frame.to_geodetic(1.0, 2.0, 0))
    np.testing.assert_allclose(one[:2], ref[:2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(one[2], ref[2], rtol=0, atol=1e-8)
    np.testing.assert_array_equal(np.array(frame.to_geodetic(x, y, z)), ref)


def test_enu_round_trip_below_1mm_over_3km() -> None:
    x, y, z = grid(3000.0)
    lat, lon, h = FRAME.to_geodetic(x, y, z)
    x2, y2, z2 = FRAME.to_enu(lat, lon, h)
    assert np.max(np.sqrt((x2 - x) ** 2 + (y2 - y) ** 2 + (z2 - z) ** 2)) < 1e-3
    # and the independent ECEF reference agrees with pymap3d to < 1 mm
    xr, yr, zr = enu_reference(lat, lon, h, FRAME)
    assert np.max(np.sqrt((xr - x) ** 2 + (yr - y) ** 2 + (zr - z) ** 2)) < 1e-3


def test_flat_earth_agrees_to_cm_at_1km() -> None:
    """Equirectangular approximation with the WGS84 radii of curvature. Its main error is the
    convergence of the parallels in the tangent plane, y_enu - y_flat = x^2 tan(lat0) / (2 N):
    6.6 cm at 1 km East of Arganda; we check both the agreement and that second-order term."""
    lat0 = math.radians(FRAME.lat0_deg)
    s2 = math.sin(lat0) ** 2
    n = WGS84_A / math.sqrt(1 - WGS84_E2 * s2)
    m = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
    ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    for dist in (100.0, 500.0, 1000.0):
        xf, yf = dist * np.cos(ang), dist * np.sin(ang)  # flat-earth coordinates
        lat = FRAME.lat0_deg + np.degrees(yf / m)
        lon = FRAME.lon0_deg + np.degrees(xf / (n * math.cos(lat0)))
        x, y, _ = FRAME.to_enu(lat, lon, 0.0)
        err = np.hypot(x - xf, y - yf)
        assert np.max(err) < 0.08 * (dist / 1000.0) ** 2 + 1e-3
        pred = xf**2 * math.tan(lat0) / (2 * n)
        assert np.max(np.abs((y - yf) - pred)) < 0.01 * (dist / 1000.0) ** 2 + 1e-3
    assert np.max(err) > 0.03  # a few cm at 1 km: the check above is not vacuous


# ------------------------------------------------------------------ the filter on a circle
R_M, V_MPS = 40.0, 10.0
W_RADPS = V_MPS / R_M


def truth(t: float) -> tuple[float, float, float]:
    """CoG on a circle of 40 m radius at 10 m/s (CCW): x, y [m], ENU yaw [rad]."""
    ph = W_RADPS * t
    return R_M * math.cos(ph) + 100.0, R_M * math.sin(ph) - 50.0, ph + math.pi / 2


@dataclass
class Run:
    t: np.ndarray
    poses: list[Pose]
    err_m: np.ndarray
    """Pose error vs truth at the loop time."""
    err_psi_rad: np.ndarray
    raw_err_m: np.ndarray
    """Error of the latest raw GNSS fix (as received) vs truth at the loop time."""
    loc: Localization
    fused: list[bool] = field(default_factory=list)


FixMod = Callable[[float, float, float], tuple[float, float, int] | None]
"""(t_meas, x, y) -> (x, y, quality) as the receiver reports it, or None: no fix at that epoch."""


def run_circle(duration_s: float = 12.0, fix_mod: FixMod | None = None, *, with_hdt: bool = True,
               latency_s: float = 0.05, lever_arm_m: tuple[float, float] = (0.0, 0.0),
               config: LocalizationConfig | None = None, course_err_deg: float = 0.0, score_from_s: float = 1.0,
               seed: int = 1) -> Run:
    """GNSS 10 Hz (latency 50 ms, 1 cm noise, HDT 0.3 deg), wheel speed + IMU 100 Hz (noise, gyro
    bias 1 mrad/s), loop 20 Hz at times unrelated to both; the first second is start-up."""
    rng = np.random.default_rng(seed)
    cfg = config or LocalizationConfig(gnss_latency_s=latency_s, antenna_forward_m=lever_arm_m[0],
                                       antenna_left_m=lever_arm_m[1])
    loc = Localization(FRAME, cfg)
    events: list[tuple[float, int, float]] = [(t, 0, t) for t in np.arange(0.0, duration_s, 0.01)]
    events += [(t + latency_s, 1, t) for t in np.arange(0.0, duration_s, 0.1) + 0.004]
    events.sort()
    loops = np.arange(0.0, duration_s, 0.05) + 0.017
    ei, last_fix, poses, err, err_psi, raw_err, fused = 0, None, [], [], [], [], []
    fix = heading = vel = None
    for tl in loops:
        while ei < len(events) and events[ei][0] <= tl:
            t_ev, kind, t_meas = events[ei]
            ei += 1
            if kind == 0:
                loc.update_odometry(t_ev, V_MPS + rng.normal(0, 0.02), W_RADPS + 1e-3 + rng.normal(0, 2e-3))
                continue
            x, y, psi = truth(t_meas)
            ax = x + math.cos(psi) * lever_arm_m[0] - math.sin(psi) * lever_arm_m[1]
            ay = y + math.sin(psi) * lever_arm_m[0] + math.cos(psi) * lever_arm_m[1]
            ax, ay = ax + rng.normal(0, 0.01), ay + rng.normal(0, 0.01)
            quality = 4
            if fix_mod is not None:
                mod = fix_mod(t_meas, ax, ay)
                if mod is None:
                    continue
                ax, ay, quality = mod
            lat, lon, h = FRAME.to_geodetic(ax, ay, 0.0)
            fix = GnssFix(t_ev, utc_at(t_meas), "GN", float(lat), float(lon), float(h), 0.0, quality, 18, 0.6, 1.0)
            heading = GnssHeading(t_ev, "GN", true_heading_from_enu_yaw(psi + rng.normal(0, math.radians(0.3)))) \
                if with_hdt else None
            course = true_heading_from_enu_yaw(psi) + course_err_deg
            vel = GnssVelocity(t_ev, None, None, "GN", "RMC", V_MPS, course, True)
            last_fix = (ax, ay)
        # the loop hands over the reader's latest solution every cycle (duplicates are ignored)
        fused.append(loc.update_gnss(fix, heading, None, vel))
        p = loc.pose(tl)
        if tl < score_from_s:  # start-up, not scored
            continue
        x, y, psi = truth(tl)
        poses.append(p)
        err.append(math.hypot(p.x_m - x, p.y_m - y))
        err_psi.append(abs(math.remainder(p.psi_rad - psi, 2 * math.pi)))
        raw_err.append(math.hypot(last_fix[0] - x, last_fix[1] - y) if last_fix else math.nan)
    return Run(loops[loops >= score_from_s], poses, np.array(err), np.array(err_psi), np.array(raw_err), loc, fused)


def test_prediction_beats_the_raw_fix() -> None:
    """Stated bound: the pose predicted to the loop time is within 5 cm (RMS 2 cm) and 0.5 deg of the
    truth, whereas the latest raw fix lags by latency + age, v*(0.05..0.15 s) = 0.5..1.5 m."""
    r = run_circle()
    assert all(p.valid and p.reason == "ok" for p in r.poses)
    assert np.max(r.err_m) < 0.05 and np.sqrt(np.mean(r.err_m**2)) < 0.02
    assert np.max(r.err_psi_rad) < math.radians(0.5)
    assert np.min(r.raw_err_m) > 0.3 and np.sqrt(np.mean(r.raw_err_m**2)) > 0.6
    assert np.all(r.err_m < 0.1 * r.raw_err_m)
    ages = np.array([p.age_s for p in r.poses])
    assert np.all((ages >= 0.0) & (ages <= 0.05 + 0.1 + 0.05 + 1e-9))  # latency + GNSS period + loop period
    assert r.loc.stats.rejected_jump == 0 and r.loc.stats.fixes_fused == r.loc.stats.fixes_received


def test_latency_matters() -> None:
    """The same data with the latency ignored (fix taken as current) is several times worse."""
    good = run_circle()
    naive = run_circle(config=LocalizationConfig(gnss_latency_s=0.0))
    assert np.sqrt(np.mean(naive.err_m**2)) > 5 * np.sqrt(np.mean(good.err_m**2))


def test_single_jump_is_rejected() -> None:
    def jump(t, x, y):
        return (x + 10.0, y, 4) if abs(t - 5.004) < 1e-6 else (x, y, 4)

    r = run_circle(fix_mod=jump)
    assert r.loc.stats.rejected_jump == 1 and r.loc.stats.reinitialisations == 0
    assert np.max(r.err_m) < 0.05 and all(p.valid for p in r.poses)


def test_persistent_jump_reinitialises_after_k_rejections() -> None:
    """A receiver that really moved (e.g. new reference station): 5 rejections, then re-init."""
    def shift(t, x, y):
        return (x + 10.0, y, 4) if t > 5.0 else (x, y, 4)

    r = run_circle(fix_mod=shift)
    st = r.loc.stats
    assert st.rejected_jump == 5 and st.reinitialisations == 1 and st.reinit_reasons == {"rejections": 1}
    late = r.t > 5.0 + 0.1 * 6 + 0.2
    shifted = np.array([math.hypot(p.x_m - truth(t)[0] - 10.0, p.y_m - truth(t)[1])
                        for p, t in zip(r.poses, r.t, strict=True)])
    assert np.max(shifted[late]) < 0.05


def test_rtk_float_is_invalid_and_not_fused() -> None:
    """RTK float for 0.5 s (with a 0.5 m bias): invalid, reason fix_quality, the estimate not pulled."""
    def floaty(t, x, y):
        return (x + 0.5, y, 5) if 5.0 < t < 5.5 else (x, y, 4)

    r = run_circle(fix_mod=floaty)
    in_float = np.array([p.fix_quality == 5 for p in r.poses])
    assert in_float.sum() >= 9
    assert all(not p.valid and p.reason == "fix_quality" for p, f in zip(r.poses, in_float, strict=True) if f)
    assert all(p.valid for p, f in zip(r.poses, in_float, strict=True) if not f)
    assert np.max(r.err_m) < 0.05
    assert r.loc.stats.rejected_quality == 5


def test_outage_bridged_below_1s_invalid_beyond() -> None:
    """Fixes lost for 0.8 s: dead reckoning keeps the pose valid within 10 cm (gyro bias 1 mrad/s,
    speed noise 2 cm/s: the analytic drift is ~ v*b*t^2/2 + v*t*sigma_psi = 0.5 + 4 cm at t = 1 s).
    Lost for 2 s: invalid with gnss_timeout once the last fused fix is 1 s old; recovers by re-init."""
    short = run_circle(fix_mod=lambda t, x, y: None if 5.0 < t < 5.8 else (x, y, 4))
    assert all(p.valid for p in short.poses)
    assert max(p.age_s for p in short.poses) > 0.8
    assert np.max(short.err_m) < 0.10

    long = run_circle(fix_mod=lambda t, x, y: None if 5.0 < t < 7.0 else (x, y, 4))
    for p in long.poses:
        if p.age_s > 1.0:
            assert not p.valid and p.reason == "gnss_timeout"
        else:
            assert p.valid
    assert sum(not p.valid for p in long.poses) >= 15
    assert long.loc.stats.reinit_reasons == {"outage": 1}
    recovered = long.t > 7.3
    assert all(p.valid for p, ok in zip(long.poses, recovered, strict=True) if ok)
    assert np.max(long.err_m[recovered]) < 0.05


def test_lever_arm() -> None:
    """Antenna 1.2 m ahead and 0.3 m left of the CoG: the pose is the CoG's, not the antenna's."""
    r = run_circle(lever_arm_m=(1.2, 0.3))
    assert np.max(r.err_m) < 0.05
    assert np.max(r.err_psi_rad) < math.radians(0.5)


def test_heading_from_course_without_hdt() -> None:
    """No HDT (single antenna): the heading starts from the course over ground, here 3 deg off (as
    with sideslip), and the position track (1 m between fixes, 1 cm noise) corrects it to better
    than 0.5 deg within a second."""
    r = run_circle(duration_s=8.0, with_hdt=False, course_err_deg=3.0, score_from_s=0.0)
    assert r.loc.stats.headings_fused == 0 and r.loc.stats.waiting_heading == 0
    started = [i for i, p in enumerate(r.poses) if p.valid][0]
    assert r.err_psi_rad[started] == pytest.approx(math.radians(3.0), abs=math.radians(0.3))
    assert np.max(r.err_psi_rad[r.t > 1.0]) < math.radians(0.5)
    assert np.max(r.err_m[r.t > 1.0]) < 0.05


def test_not_initialised_and_odometry_timeout() -> None:
    loc = Localization(FRAME)
    p = loc.pose(0.0)
    assert not p.valid and p.reason == "not_initialised" and math.isnan(p.x_m)
    loc.update_odometry(0.0, 5.0, 0.0)
    loc.update_odometry(0.01, 5.0, 0.0)
    lat, lon, h = FRAME.to_geodetic(1.0, 2.0, 0.0)
    fix = GnssFix(0.06, utc_at(0.01), "GN", float(lat), float(lon), float(h), 0.0, 4, 18, 0.6, 1.0)
    assert not loc.update_gnss(fix)  # no heading yet: cannot start
    assert loc.stats.waiting_heading == 1
    assert loc.update_gnss(fix, GnssHeading(0.061, "GN", 90.0))  # its HDT, one cycle later
    p = loc.pose(0.01)
    assert p.valid and p.x_m == pytest.approx(1.0 + 5.0 * 0.0, abs=1e-3) and p.psi_rad == pytest.approx(0.0)
    assert loc.pose(0.05).x_m == pytest.approx(1.0 + 5.0 * 0.04, abs=1e-3)  # extrapolated at 5 m/s East
    p = loc.pose(0.5)
    assert not p.valid and p.reason == "odometry_timeout"


@pytest.mark.parametrize("std_m", [None, 0.3])
def test_gst_std_sets_the_measurement_weight(std_m: float | None) -> None:
    """Standing still, a fix 5 cm East of the estimate moves it by K*nu, and for the optimal gain
    K = P+ H^T R^-1 (P+ the posterior covariance): R comes from the epoch's GST, else pos_std_m."""
    from vehicle_io.nmea import GnssAccuracy

    loc = Localization(FRAME)
    for i in range(201):
        loc.update_odometry(i * 0.01, 0.0, 0.0)
    def fix_at(x: float, rx: float) -> GnssFix:
        lat, lon, h = FRAME.to_geodetic(x, 0.0, 0.0)
        return GnssFix(rx, utc_at(rx - 0.05), "GN", float(lat), float(lon), float(h), 0.0, 4, 18, 0.6, 1.0)
    assert loc.update_gnss(fix_at(0.0, 0.1), GnssHeading(0.1, "GN", 90.0))
    acc = None if std_m is None else GnssAccuracy(1.0, None, "GN", 0.3, std_m, std_m, 0.0, std_m, std_m, 0.5)
    assert loc.update_gnss(fix_at(0.05, 1.0), None, acc)
    shift = loc.pose(1.5).x_m
    r_e = (std_m if std_m is not None else loc.cfg.pos_std_m) ** 2
    assert shift == pytest.approx(loc.covariance[0, 0] * 0.05 / r_e, rel=1e-6)
    assert (shift < 0.01) if std_m is not None else (shift > 0.02)


def test_sequential_update_equals_the_joint_kalman_update() -> None:
    # independent reference: the textbook joint update K = P H^T (H P H^T + R)^-1 with numpy
    from vehicle_io.localization_kernels import kalman_update, propagate_cov

    rng = np.random.default_rng(5)
    for _ in range(50):
        a = rng.normal(size=(3, 3))
        P = a @ a.T + 0.1 * np.eye(3)
        H = rng.normal(size=(3, 3))[: rng.integers(1, 4)]
        R = np.diag(rng.uniform(0.01, 1.0, len(H)))
        x, nu = rng.normal(size=3), rng.normal(size=len(H))
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        xs, Ps = x.copy(), P.copy()
        kalman_update(xs, Ps, H, nu, np.diag(R).copy())  # in place
        np.testing.assert_allclose(xs, x + K @ nu, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(Ps, P - K @ H @ P, rtol=1e-9, atol=1e-12)
        dx, dy, q1, q2, q3, psi = rng.normal(size=6)
        F = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
        n = np.array([-math.sin(psi), math.cos(psi), 0.0])
        out = np.empty((3, 3))
        propagate_cov(P, dx, dy, q1, q2, q3, math.cos(psi), math.sin(psi), out)
        np.testing.assert_allclose(out, F @ P @ F.T + np.diag([q1, q1, q2]) + q3 * np.outer(n, n),
                                   rtol=1e-12, atol=1e-12)


def test_the_compiled_wrap_equals_nmea_wrap_pi() -> None:
    """The kernels' wrap_pi (no math.remainder in numba) equals vehicle_io.nmea.wrap_pi bit for bit,
    on random angles and on the multiples of pi/2 where the remainder's ties and the (-pi, pi] end
    are decided."""
    from vehicle_io.localization_kernels import wrap_pi as compiled
    from vehicle_io.nmea import wrap_pi

    rng = np.random.default_rng(9)
    angles = list(rng.uniform(-60.0, 60.0, 20000)) + [k * math.pi / 2 for k in range(-40, 41)]
    angles += [math.nextafter(a, d) for a in (math.pi, -math.pi, 3 * math.pi) for d in (0.0, 10.0)]
    assert [compiled(float(a)) for a in angles] == [wrap_pi(float(a)) for a in angles]


def test_one_call_cycle_equals_the_separate_steps() -> None:
    """Localization.cycle (the loop's one compiled call) against the separate calls it stands for,
    update_odometry (when the cycle has odometry), set_engaged, update_gnss, pose, on two filters
    fed the same records: every pose, the counters and the covariance equal exactly, through
    start-up, cycles without odometry, repeated records, a jumped fix, an outage and engage edges."""
    from dataclasses import astuple

    sep, one = Localization(FRAME), Localization(FRAME)
    rng = np.random.default_rng(5)
    fix = heading = vel = None
    for k in range(160):
        t = 0.05 * k + 0.013
        odometry = None if k % 7 == 3 else (t - 0.004, V_MPS + rng.normal(0, 0.02), W_RADPS + rng.normal(0, 2e-3))
        if k % 2 == 0 and not 90 <= k < 115:  # 10 Hz GNSS, an outage of 1.25 s
            x, y, psi = truth(t - 0.05)
            if k == 60:
                x += 3.0  # one jump: rejected
            lat, lon, h = FRAME.to_geodetic(x + rng.normal(0, 0.01), y + rng.normal(0, 0.01), 0.0)
            fix = GnssFix(t, utc_at(t - 0.05), "GN", float(lat), float(lon), float(h), 0.0, 4, 18, 0.6, 1.0)
            heading = GnssHeading(t, "GN", true_heading_from_enu_yaw(psi)) if k % 4 == 0 else heading
            vel = GnssVelocity(t, None, None, "GN", "RMC", V_MPS, true_heading_from_enu_yaw(psi), True)
        engaged = 30 <= k < 120
        if odometry is not None:
            sep.update_odometry(*odometry)
        sep.set_engaged(engaged)
        sep.update_gnss(fix, heading, None, vel)
        expected = sep.pose(t)
        got = one.cycle(t, odometry, engaged, fix, heading, None, vel)
        np.testing.assert_equal(astuple(got), astuple(expected), err_msg=f"cycle {k}")
    assert one.stats == sep.stats
    assert sep.stats.fixes_fused > 50 and sep.stats.rejected_jump >= 1  # the cases above were reached
    np.testing.assert_array_equal(one.covariance, sep.covariance)
