"""Path fitting (reference.path_fit): a noisy recording of a known curve -> its curvature, and a
feedforward that stays smooth.

The references are analytic: a clothoid's points from scipy.special.fresnel (curvature linear in
s), a circle's from cos/sin. Noise is GNSS-like: Gaussian, SIGMA_M per axis, seeded.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import fresnel

from controllers.geometry import Path, feedforward
from controllers.vehicle_params import default_vehicle
from reference.path_fit import DEFAULT_POSITION_SIGMA_M, chord_curvature, path_difference
from reference.path_fit import fit_path as fit_any_path
from reference.trajectories import (
    MAX_KAPPA_1PM,
    STRAIGHT_KAPPA_1PM,
    SpeedLimits,
    Straight,
    Trajectory,
    Turn,
    build_path,
    get_trajectory,
    speed_profile,
)

SIGMA_M = DEFAULT_POSITION_SIGMA_M  # RTK-grade, 0.02 m
SPACING_M = 0.25
SEEDS = range(8)
KAPPA_TOL_1PM = STRAIGHT_KAPPA_1PM
"""The requirement on the fitted curvature [1/m]: within 0.01 1/m of the true one everywhere, the
curvature below which §5.1.3 calls a road straight (a fitted straight stays a straight for M_eps and
M_zeta, and a curve's feedforward errs by at most what a 100 m radius asks for, L * 0.01 = 25 mrad
of road-wheel angle at the peak, L = 2.46 m). Measured over SEEDS at SIGMA_M: at most 0.0035 (clothoid), 0.0021
(arc), 0.0003 1/m (full circle), 0.0030 (the recorded turns), a margin of >= 2.8x."""
KAPPA_RMS_TOL_1PM = 0.003
"""RMS requirement [1/m] (the feedforward's typical error, 7 mrad); measured at most 0.0016."""
CLOTHOID_A2_M2 = 40.0 * 60.0
"""Clothoid parameter A^2 = R L [m^2]: curvature s / A^2, 1/40 m after 60 m (T1's tightest turn is 1/30)."""


def fit_path(*args, **kwargs):
    """reference.path_fit.fit_path with the trajectories' curvature limit, as -t fits a path."""
    return fit_any_path(*args, max_kappa_1pm=MAX_KAPPA_1PM, **kwargs)


def _clothoid_points(rng: np.random.Generator, s_from: float, s_to: float):
    """Unevenly spaced points (0.1-0.5 m apart, a 10 Hz receiver between 1 and 5 m/s) of the
    clothoid through the origin, and the points with noise."""
    s = s_from + np.cumsum(rng.uniform(0.1, 0.5, int((s_to - s_from) / 0.1)))
    s = s[s < s_to]
    scale = np.sqrt(np.pi * CLOTHOID_A2_M2)
    fs, fc = fresnel(s / scale)
    x, y = scale * fc, scale * fs
    return s, x + rng.normal(0.0, SIGMA_M, len(s)), y + rng.normal(0.0, SIGMA_M, len(s))


def _true_clothoid(s_from: float, s_to: float) -> Path:
    s = np.linspace(s_from, s_to, int((s_to - s_from) / 0.05) + 1)
    scale = np.sqrt(np.pi * CLOTHOID_A2_M2)
    fs, fc = fresnel(s / scale)
    return Path(s, scale * fc, scale * fs, s * s / (2.0 * CLOTHOID_A2_M2), s / CLOTHOID_A2_M2)


@pytest.mark.parametrize("seed", SEEDS)
def test_clothoid_with_gnss_noise_gives_its_curvature(seed):
    """Points of a clothoid over s in [-20, 80] m with SIGMA_M noise: the fitted curvature within
    KAPPA_TOL_1PM (max) and KAPPA_RMS_TOL_1PM (RMS) of s / A^2 over [0, 60] m (20 m from the ends,
    where the natural spline's curvature is pulled to 0); the fit's figures are what the noise
    predicts (orthogonal residual RMS sigma, within 15 %) and its path within 2 sigma of the true one."""
    rng = np.random.default_rng(seed)
    _, x, y = _clothoid_points(rng, -20.0, 80.0)
    fit = fit_path(x, y, np.full(len(x), 5.0), SIGMA_M, SPACING_M)
    truth = _true_clothoid(-25.0, 85.0)
    proj = truth.project(fit.path.x_m, fit.path.y_m, s_guess=fit.path.s_m - 20.0)
    inner = (proj.s_m > 0.0) & (proj.s_m < 60.0)
    err = fit.path.kappa_1pm[inner] - proj.s_m[inner] / CLOTHOID_A2_M2
    assert np.abs(err).max() < KAPPA_TOL_1PM
    assert np.sqrt(np.mean(err**2)) < KAPPA_RMS_TOL_1PM
    assert np.abs(proj.e_y_m[inner]).max() < 2.0 * SIGMA_M
    assert fit.report.residual_rms_m == pytest.approx(SIGMA_M, rel=0.15)
    assert fit.report.max_deviation_m < fit.report.tolerance_m


@pytest.mark.parametrize("seed", SEEDS[:4])
def test_circle_arc_gives_one_over_r(seed):
    """A 120 deg arc of R = 50 m, points every 0.5 m with noise: curvature 1/R within KAPPA_TOL_1PM
    15 m from the ends (mean within a tenth of it); a full circle as a closed path: 1/R everywhere,
    the start included (the periodic fit has no ends), and it ends where it starts."""
    rng = np.random.default_rng(seed)
    r = 50.0
    th = np.arange(0.0, np.radians(120.0), 0.5 / r)
    x, y = r * np.sin(th) + rng.normal(0, SIGMA_M, len(th)), r * (1 - np.cos(th)) + rng.normal(0, SIGMA_M, len(th))
    fit = fit_path(x, y, np.full(len(x), 5.0), SIGMA_M, SPACING_M)
    inner = (fit.path.s_m > 15.0) & (fit.path.s_m < fit.path.length_m - 15.0)
    k = fit.path.kappa_1pm[inner]
    assert np.abs(k - 1.0 / r).max() < KAPPA_TOL_1PM
    assert abs(k.mean() - 1.0 / r) < 0.1 * KAPPA_TOL_1PM
    th = np.arange(0.0, 2.0 * np.pi, 0.5 / r)
    x, y = r * np.sin(th) + rng.normal(0, SIGMA_M, len(th)), r * (1 - np.cos(th)) + rng.normal(0, SIGMA_M, len(th))
    ring = fit_path(x, y, np.full(len(x), 5.0), SIGMA_M, SPACING_M, closed=True)
    assert ring.path.closed and (ring.path.x_m[-1], ring.path.y_m[-1]) == (ring.path.x_m[0], ring.path.y_m[0])
    assert np.abs(ring.path.kappa_1pm - 1.0 / r).max() < KAPPA_TOL_1PM
    assert ring.path.length_m == pytest.approx(2.0 * np.pi * r, abs=0.05)


def _feedforward_rate(traj: Trajectory, path: Path) -> np.ndarray:
    """|d u_ff / dt| [1/s] of the loop's feedforward (Eq. 25, controllers.geometry.feedforward, as
    controllers.observe calls it) on ``path`` while the car drives ``traj``'s speed profile, one
    value per 20 Hz cycle; the curvature taken at the car (the preview point moves at the same speed,
    plus t_p dv/dt)."""
    veh = default_vehicle()
    t = np.arange(0.0, traj.duration_s, 0.05)
    s = np.interp(t, traj.time_s(), traj.path.s_m)
    s = np.clip(s - traj.path.s_m[0] + path.s_m[0], path.s_m[0], path.s_m[-1])
    u = feedforward(path.curvature_at(s), veh.wheelbase_m, veh.steering_ratio, veh.max_steering_wheel_angle_rad)
    return np.abs(np.diff(u)) / 0.05


def test_feedforward_on_a_fitted_recording_is_smooth():
    """T1-like turns (clothoids of 15 m into R = 30 and 35 m) recorded as Trajectory.recorded does
    (a point a metre, SIGMA_M noise), driven at the planned speed (<= 35 km/h): the feedforward's
    rate stays below 1.5 b, b = R_S/delta_max * L * max|dkappa/ds| * v_max the true path's bound
    (d atan(L kappa)/d kappa <= L): the fit spreads a clothoid's ramp rather than steepening it,
    and the noise it leaves adds slope; 1.5 b is the requirement (measured over 4 seeds: at most
    0.79 b, the true path 0.72 b). The unfitted points (curvature through 3 points) reach 85 b:
    the test can fail."""
    veh = default_vehicle()
    lim = SpeedLimits(35 / 3.6, 0.4, 0.7, 1.0)
    path = build_path([Straight(60), Turn(90, 30, 15), Straight(60), Turn(-90, 35, 15), Straight(0)], 300.0)
    traj = Trajectory("turns", "test", path, speed_profile(path, lim), lim)
    gain = veh.steering_ratio / veh.max_steering_wheel_angle_rad
    bound = 1.5 * gain * veh.wheelbase_m * np.abs(np.diff(path.kappa_1pm) / np.diff(path.s_m)).max() * lim.max_speed_mps
    assert _feedforward_rate(traj, path).max() <= bound / 1.5 + 1e-9  # the bound holds for the true path
    for seed in range(4):
        rec = traj.recorded(SIGMA_M, seed)
        assert rec.fit is not None and rec.fit.max_deviation_m < rec.fit.tolerance_m
        assert _feedforward_rate(traj, rec.path).max() < bound
        diff = path_difference(rec.path, path)
        assert diff.offset_max_m < 3.0 * SIGMA_M and diff.kappa_max_1pm < KAPPA_TOL_1PM
    pts = rec.fit.points_xy_m
    s_raw = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    psi = np.unwrap(np.arctan2(*np.diff(pts, axis=0).T[::-1]))
    raw = Path(s_raw, pts[:, 0], pts[:, 1], np.append(psi, psi[-1]), chord_curvature(pts[:, 0], pts[:, 1]))
    assert _feedforward_rate(traj, raw).max() > 10.0 * bound


def test_a_standstill_in_the_recording_changes_nothing():
    """200 fixes of a car standing at the clothoid's start (noise only) before it drives: the points
    closer than MIN_SPACING_SIGMAS sigma are dropped, and the curvature meets KAPPA_TOL_1PM as
    without them (kept, their noisy chords zig-zag the parameter: 0.16 1/m of error, measured)."""
    rng = np.random.default_rng(11)
    _, x, y = _clothoid_points(rng, -20.0, 80.0)
    x0, y0 = x[0] + rng.normal(0, SIGMA_M, 200), y[0] + rng.normal(0, SIGMA_M, 200)
    fit = fit_path(np.concatenate([x0, x]), np.concatenate([y0, y]), np.full(len(x) + 200, 5.0), SIGMA_M, SPACING_M)
    assert fit.report.n_points < len(x) + 5
    truth = _true_clothoid(-25.0, 85.0)
    proj = truth.project(fit.path.x_m, fit.path.y_m, s_guess=fit.path.s_m - 20.0)
    inner = (proj.s_m > 0.0) & (proj.s_m < 60.0)
    assert np.abs(fit.path.kappa_1pm[inner] - proj.s_m[inner] / CLOTHOID_A2_M2).max() < KAPPA_TOL_1PM


def test_fit_checks_its_input():
    """Too few points, a too short path and a 1 m outlier are one-line ValueErrors; a bad sigma too."""
    rng = np.random.default_rng(0)
    x = np.linspace(0.0, 100.0, 201)
    y = rng.normal(0.0, SIGMA_M, len(x))
    v = np.full(len(x), 5.0)
    with pytest.raises(ValueError, match="needs >= 10 points"):
        fit_path(x[:5], y[:5], v[:5], SIGMA_M, SPACING_M)
    with pytest.raises(ValueError, match=r"over >= 5 m"):
        fit_path(x[:10] * 0.01, y[:10], v[:10], SIGMA_M, SPACING_M)
    for spike_m in (0.3, 1.0, 100.0):  # the spline's residual alone would miss each (see _outlier_problem)
        y_spike = y.copy()
        y_spike[100] += spike_m
        with pytest.raises(ValueError, match=r"point 100 lies [\d.]+ m off the line through its neighbours"):
            fit_path(x, y_spike, v, SIGMA_M, SPACING_M)
    with pytest.raises(ValueError, match="sigma must be finite and > 0"):
        fit_path(x, y, v, 0.0, SPACING_M)
    assert fit_path(x, y, v, SIGMA_M, SPACING_M).path.length_m == pytest.approx(100.0, abs=0.05)


def _write_points(file, cols: dict[str, np.ndarray], header: str = "") -> None:
    names = list(cols)
    rows = np.column_stack([cols[k] for k in names])
    file.write_text(header + ",".join(names) + "\n" + "\n".join(",".join(f"{v:.9f}" for v in r) for r in rows) + "\n")


def test_a_path_csv_is_fitted_unless_smooth(tmp_path):
    """-t FILE.csv (get_trajectory): a recording of s,x,y,psi,kappa,v or lat,lon,v is fitted (its
    curvature from the fit, not its kappa column), both giving the same path; path_sigma_m 0 takes
    s,x,y,psi,kappa,v as given; a file to_csv wrote (smooth=1) is taken as given, curvature and all."""
    t3 = get_trajectory("T3")
    rng = np.random.default_rng(3)
    s = np.arange(0.0, t3.length_m, 0.5)
    x, y, psi, kappa = t3.path.evaluate(s)
    x, y = x + rng.normal(0, SIGMA_M, len(s)), y + rng.normal(0, SIGMA_M, len(s))
    v = np.interp(s, t3.path.s_m, t3.speed_mps)
    _write_points(tmp_path / "xy.csv", {"s": s, "x": x, "y": y, "psi": psi, "kappa": kappa, "v": v})
    fitted = get_trajectory(str(tmp_path / "xy.csv"))
    assert fitted.fit is not None and fitted.fit.n_points == len(s)
    diff = path_difference(fitted.path, t3.path)  # T3's 8 m clothoids into R = 28 m: kinks rounded, 0.0055
    assert diff.kappa_max_1pm < KAPPA_TOL_1PM and diff.kappa_rms_1pm < KAPPA_RMS_TOL_1PM
    as_given = get_trajectory(str(tmp_path / "xy.csv"), path_sigma_m=0.0)
    assert as_given.fit is None and np.abs(as_given.path.kappa_1pm - kappa).max() < 1e-8  # the column, 9 digits
    from_geo = tmp_path / "geo.csv"
    tr_noisy = Trajectory("n", "t", Path(s, x, y, psi, kappa), v, t3.limits)
    lat, lon = tr_noisy.geodetic()
    _write_points(from_geo, {"lat": lat, "lon": lon, "v": v},
                  f"# origin_lat_deg={t3.origin_lat_deg!r} origin_lon_deg={t3.origin_lon_deg!r}\n")
    geo = get_trajectory(str(from_geo))
    assert np.abs(geo.path.x_m - fitted.path.x_m).max() < 1e-4  # the ENU round trip of the points
    assert np.abs(geo.path.kappa_1pm - fitted.path.kappa_1pm).max() < 1e-4
    fitted.to_csv(tmp_path / "out.csv")
    back = get_trajectory(str(tmp_path / "out.csv"))
    assert back.fit is None and np.abs(back.path.kappa_1pm - fitted.path.kappa_1pm).max() < 1e-9
