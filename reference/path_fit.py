"""Fitting a recorded or planned path: noisy (x, y) points -> a smooth Path with its curvature.

A path recorded in the field (GNSS points while driving it) or exported by a planner carries
position noise, and curvature taken from noisy points by differences is noise amplified twice
(kappa ~ sigma / h^2: 0.02 m over 0.25 m spacing is 0.3 1/m), which the feedforward of Eq. 25 would
turn straight into steering. So a path CSV is fitted first: x(u) and y(u), u the points' chord
length, as cubic smoothing splines (scipy's ``make_smoothing_spline``: every point a knot, a penalty
lam on the second derivative; curvature is then continuous and its derivative bounded), with lam
chosen for the stated position noise sigma by the discrepancy principle (``_smoothing_spline``).
Heading and curvature come from the spline's derivatives, the path is resampled by arc length, and
the fit is checked: every point within MAX_DEVIATION_SIGMAS sigma of the fitted path (orthogonal
distance), else the recording has an outlier or is noisier than sigma. The natural spline's
curvature goes to 0 at an open path's ends: a recording should start and end on a straight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controllers.geometry import Path

DEFAULT_POSITION_SIGMA_M = 0.02
"""Position noise of a path recording [m, 1 sigma per axis] when none is given: an RTK-fixed GNSS
receiver (u-blox ZED-F9P datasheet: 0.01 m + 1 ppm CEP, i.e. ~0.009 m 1 sigma) with margin for a
moving antenna's multipath and the car's roll; a float solution (~0.5 m) needs its own sigma."""
MAX_DEVIATION_SIGMAS = 8.0
"""Fit tolerance: a point farther than this many sigma from the fitted path fails the fit. A point's
orthogonal residual is ~N(0, sigma) (P(|r| > 6 sigma) = 2e-9 per point) plus the fit's bias, which
is largest where an open path ends in a curve (the natural spline's curvature is 0 at its ends): up
to 6.7 sigma measured there on a clothoid ending at 1/40 m (20 seeds of tests/reference/
test_path_fit.py). Beyond 8 sigma the point is an outlier or the recording is noisier than sigma."""
MIN_SPACING_SIGMAS = 5.0
"""Points closer than this many sigma to the previous kept one are dropped (a car standing still, a
receiver faster than the car): their chord is mostly noise, which the chord-length parameter would
carry into the fit as a zig-zag (curvature errors of 0.1 1/m and more, measured). A 10 Hz receiver
at >= 1 m/s keeps every point at sigma = 0.02 m."""
MIN_POINTS = 10
MIN_LENGTH_M = 5.0
PERIODIC_MARGIN_M = 50.0
_LOG_LAM_RANGE = (-8.0, 12.0)  # log10 of the smoothing weight [m^3]: from interpolating to a straight line
_FINE_PER_SAMPLE = 8  # the arc-length integral's grid: 8 steps per output sample (error ~1e-10 m)


@dataclass(frozen=True)
class FitReport:
    """How well a fitted path matches the points it was fitted to."""

    n_points: int
    sigma_m: float
    """Position noise the smoothing was chosen for [m, 1 sigma per axis]."""
    residual_rms_m: float
    """RMS orthogonal distance of the points from the fitted path [m]."""
    max_deviation_m: float
    """Largest orthogonal distance of a point from the fitted path [m]."""
    points_xy_m: np.ndarray = field(repr=False, compare=False)
    """The points fitted (those MIN_SPACING_SIGMAS apart), (n, 2) [m] (the plot of ``latctl path fit``)."""

    @property
    def tolerance_m(self) -> float:
        return MAX_DEVIATION_SIGMAS * self.sigma_m

    def summary(self) -> str:
        return (f"path fit: {self.n_points} points, sigma {self.sigma_m:g} m: residual RMS "
                f"{self.residual_rms_m:.4f} m, max deviation {self.max_deviation_m:.4f} m "
                f"(tolerance {self.tolerance_m:.3g} m)")


@dataclass(frozen=True)
class PathFit:
    path: Path
    speed_mps: np.ndarray
    """The points' speed, interpolated at the fitted samples' arc lengths [m/s]."""
    report: FitReport


def fit_path(x_m: np.ndarray, y_m: np.ndarray, speed_mps: np.ndarray, sigma_m: float, spacing_m: float,
             closed: bool = False, *, max_kappa_1pm: float) -> PathFit:
    """Fit points (x, y) [m] with position noise sigma_m [m] and resample every ~spacing_m of arc length.

    ``closed``: the points go round a circuit (the last may repeat the first): a periodic spline.
    ``max_kappa_1pm``: the tightest curvature a path may have (the outlier test, ``_outlier_problem``).
    ValueError (one line) for too few points, a too short path, an outlier, or a fit that misses a
    point by more than the tolerance.
    """
    if not (math.isfinite(sigma_m) and sigma_m > 0.0):
        raise ValueError(f"position sigma must be finite and > 0 m (got {sigma_m!r})")
    pts = np.column_stack([x_m, y_m]).astype(float)
    v = np.asarray(speed_mps, dtype=float)
    keep = _thinned(pts, MIN_SPACING_SIGMAS * sigma_m)
    pts, v = pts[keep], v[keep]
    if closed and np.hypot(*(pts[-1] - pts[0])) < MIN_SPACING_SIGMAS * sigma_m:
        pts, v = pts[:-1], v[:-1]  # the first point again: the periodic spline closes it
    chord = np.hypot(*np.diff(pts, axis=0).T)
    if len(pts) < MIN_POINTS or chord.sum() < MIN_LENGTH_M:
        raise ValueError(f"path fit: {len(pts)} points {MIN_SPACING_SIGMAS:g} sigma apart over {chord.sum():.3g} m; "
                         f"needs >= {MIN_POINTS} points over >= {MIN_LENGTH_M:g} m")
    if problem := _outlier_problem(pts, sigma_m, max_kappa_1pm):
        raise ValueError(problem)
    if closed:
        pts, v = np.vstack([pts, pts[:1]]), np.append(v, v[0])
        chord = np.append(chord, np.hypot(*(pts[-1] - pts[-2])))
    u = np.concatenate([[0.0], np.cumsum(chord)])
    spline = _smoothing_spline(u, pts, sigma_m, closed)
    # Arc length of the spline on a fine grid (Simpson), then samples evenly spaced in it.
    n_out = max(2, int(math.ceil(u[-1] / spacing_m)) + 1)
    u_fine = np.linspace(0.0, u[-1], _FINE_PER_SAMPLE * (n_out - 1) + 1)
    from scipy.integrate import cumulative_simpson

    d1 = spline(u_fine, 1)
    s_fine = cumulative_simpson(np.hypot(d1[0], d1[1]), x=u_fine, initial=0.0)
    s = np.linspace(0.0, s_fine[-1], n_out)
    uu = np.interp(s, s_fine, u_fine)
    (x, y), (dx, dy), (ddx, ddy) = (spline(uu, nu) for nu in range(3))
    speed2 = dx * dx + dy * dy
    cross = dx * ddy - dy * ddx
    kappa = cross / speed2**1.5
    psi = np.unwrap(np.arctan2(dy, dx))
    if closed:
        x[-1], y[-1] = x[0], y[0]
    path = Path(s, x, y, psi, kappa, closed=closed)
    s_of_point = np.interp(u, u_fine, s_fine)
    speed = np.interp(s, s_of_point, v)
    e_y = path.project(pts[:, 0], pts[:, 1], s_guess=s_of_point).e_y_m
    report = FitReport(len(pts) - int(closed), float(sigma_m), float(np.sqrt(np.mean(e_y**2))),
                       float(np.abs(e_y).max()), pts)
    if report.max_deviation_m > report.tolerance_m:
        i = int(np.argmax(np.abs(e_y)))
        raise ValueError(f"path fit: point {i} (s = {s_of_point[i]:.2f} m) is {abs(e_y[i]):.3g} m from the fitted "
                         f"path, beyond the tolerance {report.tolerance_m:.3g} m ({MAX_DEVIATION_SIGMAS:g} x sigma "
                         f"{sigma_m:g} m): an outlier, or a recording noisier than sigma")
    return PathFit(path, speed, report)


def _thinned(pts: np.ndarray, min_spacing_m: float) -> np.ndarray:
    """Mask of the points kept: each at least min_spacing_m from the previous kept one."""
    keep = np.zeros(len(pts), dtype=bool)
    keep[0], last = True, pts[0]
    for i in range(1, len(pts)):
        if math.hypot(pts[i, 0] - last[0], pts[i, 1] - last[1]) >= min_spacing_m:
            keep[i], last = True, pts[i]
    return keep


def _outlier_problem(pts: np.ndarray, sigma_m: float, max_kappa_1pm: float) -> str | None:
    """A point farther from the line through its two neighbours than noise and curvature allow:
    MAX_DEVIATION_SIGMAS x sqrt(2) sigma (that distance's standard deviation is sigma sqrt(1 + w1^2 +
    w2^2) <= sqrt(2) sigma, w the neighbours' interpolation weights) plus the sagitta of the
    tightest allowed curve over the neighbours' chord c, max_kappa c^2 / 8 (not the middle point's
    own distances: an outlier would widen its own allowance). Checked before the fit because one outlier lowers
    the smoothing of the whole path (lam is global): the spline bends towards it until its residual
    is a few sigma, and the curvature everywhere gets noisier. None if there is none."""
    a, b, c = pts[:-2], pts[1:-1], pts[2:]
    ac = c - a
    chord = np.hypot(*ac.T)
    off = np.abs(ac[:, 0] * (b - a)[:, 1] - ac[:, 1] * (b - a)[:, 0]) / np.maximum(chord, 1e-12)
    allowed = MAX_DEVIATION_SIGMAS * math.sqrt(2.0) * sigma_m + max_kappa_1pm * chord**2 / 8.0
    if not np.any(off > allowed):
        return None
    i = int(np.argmax(off - allowed))
    return (f"path fit: point {i + 1} lies {off[i]:.3g} m off the line through its neighbours (allowed "
            f"{allowed[i]:.3g} m at sigma {sigma_m:g} m and curvature <= {max_kappa_1pm:g} 1/m): an outlier, "
            "or a recording noisier than sigma")


def _smoothing_spline(u: np.ndarray, pts: np.ndarray, sigma_m: float, closed: bool):
    """x(u), y(u) as cubic smoothing splines with one smoothing weight lam: the smoothest pair whose
    residual sum of squares (both coordinates) is still plausible as noise, m + 2 sqrt(2 m) times
    sigma^2 (Reinsch's criterion, the mean of chi-square with m degrees of freedom plus two of its
    standard deviations; m, not 2 m: the chord-length parameter carries each point's along-track
    noise with it, so only the normal component is left in the residuals). At the mean alone the
    choice of lam follows each draw's noise energy and the curvature error varies 5x between seeds.
    A closed path is fitted with half a lap (at most PERIODIC_MARGIN_M) of points wrapped on each
    side, so its ends join smoothly.
    Returns f(u, nu) -> (2, len(u)): the nu-th derivative."""
    from scipy.interpolate import make_smoothing_spline
    from scipy.optimize import brentq

    m = len(u)
    target = m + 2.0 * math.sqrt(2.0 * m)
    uf, pf = u, pts
    if closed:  # u[-1] is the lap and pts[-1] repeats pts[0]
        lap, base_u, base_p = u[-1], u[:-1], pts[:-1]
        margin = min(0.5 * lap, PERIODIC_MARGIN_M)
        head, tail = base_u < margin, base_u > lap - margin
        uf = np.concatenate([base_u[tail] - lap, base_u, base_u[head] + lap])
        pf = np.vstack([base_p[tail], base_p, base_p[head]])

    fitted: dict[float, list] = {}  # per lam: brentq evaluates the bracket's ends again, the root maybe too

    def splines(log_lam: float):
        if log_lam not in fitted:
            fitted[log_lam] = [make_smoothing_spline(uf, pf[:, j], lam=10.0**log_lam) for j in (0, 1)]
        return fitted[log_lam]

    def excess(log_lam: float) -> float:
        fx, fy = splines(log_lam)
        return float(np.sum((fx(u) - pts[:, 0]) ** 2 + (fy(u) - pts[:, 1]) ** 2)) / sigma_m**2 - target

    lo, hi = _LOG_LAM_RANGE
    if excess(hi) <= 0.0:  # a straight line already fits within sigma
        log_lam = hi
    elif excess(lo) >= 0.0:
        log_lam = lo
    else:
        log_lam = brentq(excess, lo, hi, xtol=0.02)  # lam within 5 %
    fx, fy = splines(log_lam)
    return lambda uu, nu: np.array([fx(uu, nu), fy(uu, nu)])


@dataclass(frozen=True)
class PathDifference:
    """How far a path (e.g. a fitted recording) lies from another (the true one)."""

    offset_rms_m: float
    """RMS lateral offset of its samples from the other path [m]."""
    offset_max_m: float
    kappa_rms_1pm: float
    """RMS of its curvature minus the other's at the samples' projections [1/m]."""
    kappa_max_1pm: float


def path_difference(path: Path, truth: Path) -> PathDifference:
    """Offsets and curvature errors of path's samples against truth (projected onto it; the two
    paths' arc lengths agree to within the search window, 10 m)."""
    proj = truth.project(path.x_m, path.y_m, s_guess=path.s_m - path.s_m[0] + truth.s_m[0])
    dk = path.kappa_1pm - truth.curvature_at(proj.s_m)
    return PathDifference(float(np.sqrt(np.mean(proj.e_y_m**2))), float(np.abs(proj.e_y_m).max()),
                          float(np.sqrt(np.mean(dk**2))), float(np.abs(dk).max()))


def chord_curvature(x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
    """Curvature of unfitted points [1/m]: the circle through each point and its two neighbours
    (Menger curvature; the ends copy their neighbour), what a path's points say without a fit."""
    p = np.column_stack([x_m, y_m]).astype(float)
    a, b, c = p[:-2], p[1:-1], p[2:]
    ab, bc = b - a, c - b
    cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
    k = 2.0 * cross / (np.hypot(*ab.T) * np.hypot(*bc.T) * np.hypot(*(c - a).T))
    return np.concatenate([k[:1], k, k[-1:]])
