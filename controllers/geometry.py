"""Path-tracking geometry (Fig. 2): projection of poses onto a path, errors, curvature, feedforward.

A path is sampled (s, x, y, psi, kappa). Between two samples it is taken to be the clothoid whose
curvature varies linearly from kappa_i to kappa_{i+1}: exact for paths built from straights, arcs
and clothoids (the benchmark trajectories), and second-order accurate for any recorded path. The
projection is continuous: a pose is projected with Newton's method on the local clothoid, after a
nearest-sample search restricted to a window around the previous projection, so closed circuits
and paths that pass near themselves are handled. Each step is written once, on one pose's floats
(the ``_..._one`` kernels, controllers.elementwise); the public functions run their batch kernel,
which calls them per pose, for N poses and for the 20 Hz loop's one pose alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controllers.elementwise import column, kernel

# 5-point Gauss-Legendre on [0, 1]: integrates the clothoid's cos/sin to ~1e-12 over a 1 m step.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)
_GL_NODE, _GL_WEIGHT = 0.5 * (_GL_X + 1.0), 0.5 * _GL_W
FAST_WINDOW_M = 2.5
"""Narrow first search of the projection [m]: covers a 20 Hz step at 50 m/s (see Path.nearest_sample)."""
NEWTON_ITERATIONS = 2
"""Newton iterations of a projection (see Path.project)."""
# Typed constants, not literals: a literal argument makes numba compile an inner kernel a second time.
_GUESSED = np.bool_(True)
_NO_GUESS = np.empty(0)
"""s_guess of a kernel that searches the whole path."""
# Columns of Path._anchors (see Path._anchor_table).
_X, _Y, _PSI, _KAPPA, _DK_FWD, _DK_BWD, _LO, _HI, _S = range(9)


@kernel
def _wrap(a: float) -> float:
    """Wrap an angle to [-pi, pi) (numba's float ``%`` is Python's and numpy's: the divisor's sign)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@kernel
def _wrap_batch(a: np.ndarray) -> np.ndarray:
    out = np.empty_like(a)
    for k in range(a.shape[0]):
        out[k] = _wrap(a[k])
    return out


def wrap_angle(a):
    """Wrap to [-pi, pi) (arrays of any shape, or a float)."""
    shape = np.shape(a)
    return _wrap_batch(column(a)).reshape(shape)[()]


@kernel
def _clothoid_point(x0, y0, psi0, k0, sigma, dk):
    """Point, heading and curvature at offset sigma on the clothoid through (x0, y0) with heading psi0,
    curvature k0 and curvature slope dk (5-point Gauss-Legendre on cos/sin of the heading)."""
    cx = cy = 0.0
    for j in range(_GL_NODE.shape[0]):
        tau = sigma * _GL_NODE[j]
        ang = psi0 + tau * (k0 + 0.5 * dk * tau)
        cx = cx + _GL_WEIGHT[j] * math.cos(ang)
        cy = cy + _GL_WEIGHT[j] * math.sin(ang)
    return x0 + sigma * cx, y0 + sigma * cy, psi0 + sigma * (k0 + 0.5 * dk * sigma), k0 + dk * sigma


@kernel
def _segment_one(s_m, closed, s, hint):
    """Segment index i and local offset sigma in [0, ds_i] for the arc length s (wrapped on a closed
    path, clamped to an open one's ends). i is np.searchsorted(s_m, s, "right") - 1 capped at n - 2,
    found by a short walk forward from ``hint`` where s lies at or past sample ``hint`` (the next
    point of a profile ahead: a bisection costs ~100 ns on a 2 km path), else by bisection."""
    n, s_first = s_m.shape[0], s_m[0]
    if closed:
        s = s_first + (s - s_first) % (s_m[n - 1] - s_first)
    else:
        s = np.minimum(np.maximum(s, s_first), s_m[n - 1])
    i = -1
    if 0 <= hint and s_m[hint] <= s:
        i = hint
        for _ in range(8):
            if i >= n - 2 or s_m[i + 1] > s:
                break
            i += 1
        else:
            i = -1
    if i < 0:
        i = min(np.searchsorted(s_m, s, side="right") - 1, n - 2)  # s >= s_m[0]: i >= 0
    return i, s - s_m[i]


@kernel
def _window_argmin(tab, closed, x, y, i0, w):
    """Nearest sample among i0 - w .. i0 + w (the first minimum, as np.argmin) and its column in the
    window. A closed path's last sample duplicates the first: wrap over n - 1 distinct samples."""
    n = tab.shape[0]
    best_d2, best, best_col = 0.0, 0, 0
    for col in range(2 * w + 1):
        k = i0 - w + col
        k = k % (n - 1) if closed else min(max(k, 0), n - 1)
        dx, dy = tab[k, _X] - x, tab[k, _Y] - y
        d2 = dx * dx + dy * dy
        if col == 0 or d2 < best_d2:
            best_d2, best, best_col = d2, k, col
    return best, best_col


@kernel
def _whole_path_argmin(tab, x, y):
    """The nearest sample of the whole path (the first minimum)."""
    best_d2, best = 0.0, 0
    for k in range(tab.shape[0]):
        dx, dy = tab[k, _X] - x, tab[k, _Y] - y
        d2 = dx * dx + dy * dy
        if k == 0 or d2 < best_d2:
            best_d2, best = d2, k
    return best


@kernel
def _nearest_one(tab, s_m, closed, x, y, s_guess, has_guess, w_narrow, w_wide):
    """Path.nearest_sample for one point: windows of w_narrow then w_wide samples (w_narrow = 0: the
    wide one only), or the whole path without a guess."""
    if not has_guess:
        return _whole_path_argmin(tab, x, y)
    i0 = _segment_one(s_m, closed, s_guess, np.int64(-1))[0]
    if w_narrow == 0:
        return _window_argmin(tab, closed, x, y, i0, w_wide)[0]
    best, col = _window_argmin(tab, closed, x, y, i0, w_narrow)
    if col == 0 or col == 2 * w_narrow:  # on the narrow window's edge: the minimum may lie beyond
        best = _window_argmin(tab, closed, x, y, i0, w_wide)[0]
    return best


@kernel
def _foot_point(tab, i, x, y, iterations):
    """Newton's method for the foot point of (x, y) on the clothoids around anchor sample i.

    Starts at the anchor (sigma = 0) and keeps sigma in [lo, hi] (the two segments around it).
    Returns (sigma, e_y, psi, kappa) at the foot point.
    """
    x0, y0, psi0, k0 = tab[i, _X], tab[i, _Y], tab[i, _PSI], tab[i, _KAPPA]
    dk_fwd, dk_bwd, lo, hi = tab[i, _DK_FWD], tab[i, _DK_BWD], tab[i, _LO], tab[i, _HI]
    sigma = 0.0
    px, py, psi, kappa = x0, y0, psi0, k0  # sigma = 0: the clothoid point is the sample itself
    for it in range(iterations):
        if it:
            px, py, psi, kappa = _clothoid_point(x0, y0, psi0, k0, sigma, dk_fwd if sigma >= 0.0 else dk_bwd)
        dx, dy = x - px, y - py
        c, s = math.cos(psi), math.sin(psi)
        f = dx * c + dy * s  # along-track residual; its sigma-derivative is -fp below
        fp = 1.0 + (dx * s - dy * c) * kappa
        step = f / (fp if abs(fp) > 1e-9 else 1.0)
        sigma = np.minimum(np.maximum(sigma + step, lo), hi)
    px, py, psi, kappa = _clothoid_point(x0, y0, psi0, k0, sigma, dk_fwd if sigma >= 0.0 else dk_bwd)
    e_y = -(x - px) * math.sin(psi) + (y - py) * math.cos(psi)
    return sigma, e_y, psi, kappa


@kernel
def _project_one(tab, s_m, closed, x, y, s_guess, has_guess, w_narrow, w_wide, iterations):
    """Path.project for one point: (s, e_y, psi_path wrapped, kappa)."""
    i = _nearest_one(tab, s_m, closed, x, y, s_guess, has_guess, w_narrow, w_wide)
    sigma, e_y, psi, kappa = _foot_point(tab, i, x, y, iterations)
    s_proj = tab[i, _S] + sigma
    if closed:
        s_first = s_m[0]
        s_proj = s_first + (s_proj - s_first) % (s_m[s_m.shape[0] - 1] - s_first)
    return s_proj, e_y, _wrap(psi), kappa


@kernel
def _project_batch(tab, s_m, closed, x, y, s_guess, w_narrow, w_wide, iterations):
    """(4, N): s, e_y, psi_path, kappa of N points (s_guess empty: search the whole path)."""
    n, has_guess = x.shape[0], s_guess.shape[0] > 0
    out = np.empty((4, n))
    for k in range(n):
        g = s_guess[k] if has_guess else 0.0
        out[0, k], out[1, k], out[2, k], out[3, k] = _project_one(tab, s_m, closed, x[k], y[k], g, has_guess,
                                                                  w_narrow, w_wide, iterations)
    return out


@kernel
def _nearest_batch(tab, s_m, closed, x, y, s_guess, w_narrow, w_wide):
    n, has_guess = x.shape[0], s_guess.shape[0] > 0
    out = np.empty(n, dtype=np.int64)
    for k in range(n):
        out[k] = _nearest_one(tab, s_m, closed, x[k], y[k], s_guess[k] if has_guess else 0.0, has_guess,
                              w_narrow, w_wide)
    return out


@kernel
def _errors_one(tab, s_m, closed, x, y, psi, d_p, g, has_guess, w_narrow, w_wide, it):
    """One pose's TrackingErrors fields; the preview point P_p = CoG + d_p (cos psi, sin psi) is
    projected with the guess s + d_p."""
    s, e_y, psi_path, kappa = _project_one(tab, s_m, closed, x, y, g, has_guess, w_narrow, w_wide, it)
    xp, yp = x + d_p * math.cos(psi), y + d_p * math.sin(psi)
    s_p, e_y_p, _, kappa_p = _project_one(tab, s_m, closed, xp, yp, s + d_p, _GUESSED, w_narrow, w_wide, it)
    return s, e_y, _wrap(psi - psi_path), kappa, s_p, e_y_p, kappa_p, d_p


@kernel
def _errors_batch(tab, s_m, closed, x, y, psi, preview, s_guess, w_narrow, w_wide):
    """(8, N) in TrackingErrors' field order."""
    n, has_guess, it = x.shape[0], s_guess.shape[0] > 0, np.int64(NEWTON_ITERATIONS)  # typed (see _GUESSED)
    out = np.empty((8, n))
    for k in range(n):
        g = s_guess[k] if has_guess else 0.0
        (out[0, k], out[1, k], out[2, k], out[3, k], out[4, k], out[5, k], out[6, k],
         out[7, k]) = _errors_one(tab, s_m, closed, x[k], y[k], psi[k], preview[k], g, has_guess, w_narrow, w_wide,
                                  it)
    return out


@kernel
def _frenet_one(e_y, e_psi, kappa, v, vy, r):
    """(e_y rate, e_psi rate): the Frenet kinematics of the CoG (controllers.observe.observe)."""
    c, s = math.cos(e_psi), math.sin(e_psi)
    s_dot = (v * c - vy * s) / np.maximum(1.0 - kappa * e_y, 0.1)
    return vy * c + v * s, r - kappa * s_dot


OBSERVATION_ROWS = 12
"""Rows of ``_observation_batch``'s first result: TrackingErrors' 8 fields, u_ff, v_y, e_y rate, e_psi rate."""


@kernel
def _observation_batch(tab, kappa_dk, s_m, closed, x, y, psi, v, vy, r, preview, s_guess, w_narrow, w_wide, ff_gain,
                       wheelbase_m, spacing_dt_s, samples):
    """What controllers.observe derives from N poses, in one call: (OBSERVATION_ROWS, N) and the
    curvature ahead (N, samples) at s + k v dt (samples > 1; (N, 0) otherwise)."""
    n, has_guess, it = x.shape[0], s_guess.shape[0] > 0, np.int64(NEWTON_ITERATIONS)  # typed (see _GUESSED)
    out = np.empty((OBSERVATION_ROWS, n))
    ahead = np.empty((n, samples if samples > 1 else 0))
    for k in range(n):
        g = s_guess[k] if has_guess else 0.0
        s, e_y, e_psi, kappa, s_p, e_y_p, kappa_p, d_p = _errors_one(tab, s_m, closed, x[k], y[k], psi[k], preview[k],
                                                                     g, has_guess, w_narrow, w_wide, it)
        out[0, k], out[1, k], out[2, k], out[3, k], out[4, k], out[5, k], out[6, k], out[7, k] = \
            s, e_y, e_psi, kappa, s_p, e_y_p, kappa_p, d_p
        out[8, k] = _feedforward_one(kappa_p, ff_gain, wheelbase_m)
        out[9, k] = vy[k]
        out[10, k], out[11, k] = _frenet_one(e_y, e_psi, kappa, v[k], vy[k], r[k])
        if samples > 1:
            i = np.int64(-1)  # typed: a literal first value compiles _curvature_one twice
            spacing = v[k] * spacing_dt_s
            for j in range(samples):
                ahead[k, j], i = _curvature_one(kappa_dk, s_m, closed, s + spacing * j, i)
    return out, ahead


@kernel
def _evaluate_batch(tab, s_m, closed, s):
    """(4, M): x, y, psi (wrapped), kappa at arc lengths s."""
    out = np.empty((4, s.shape[0]))
    for k in range(s.shape[0]):
        i, sigma = _segment_one(s_m, closed, s[k], np.int64(-1))
        x, y, psi, kappa = _clothoid_point(tab[i, _X], tab[i, _Y], tab[i, _PSI], tab[i, _KAPPA], sigma,
                                           tab[i, _DK_FWD])
        out[0, k], out[1, k], out[2, k], out[3, k] = x, y, _wrap(psi), kappa
    return out


@kernel
def _curvature_one(kappa_dk, s_m, closed, s, hint):
    """(curvature at arc length s (linear over a segment), its segment index); kappa_dk: (n, 2)
    curvature and slope per sample (Path._kappa_dk: a sixth of the anchor table's cache lines)."""
    i, sigma = _segment_one(s_m, closed, s, hint)
    return sigma * kappa_dk[i, 1] + kappa_dk[i, 0], i


@kernel
def _curvature_batch(kappa_dk, s_m, closed, s):
    out = np.empty(s.shape[0])
    for k in range(s.shape[0]):
        out[k] = _curvature_one(kappa_dk, s_m, closed, s[k], np.int64(-1))[0]
    return out


@kernel
def _curvature_ahead_batch(kappa_dk, s_m, closed, s, spacing, samples):
    """(N, K): curvature at s + k * spacing, k = 0 .. samples - 1."""
    out = np.empty((s.shape[0], samples))
    for k in range(s.shape[0]):
        i = np.int64(-1)  # typed: a literal first value compiles _curvature_one twice
        for j in range(samples):
            out[k, j], i = _curvature_one(kappa_dk, s_m, closed, s[k] + spacing[k] * j, i)
    return out


@kernel
def _feedforward_one(kappa, gain, wheelbase_m):
    return np.minimum(np.maximum(gain * math.atan(wheelbase_m * kappa), -1.0), 1.0)


@kernel
def _feedforward_batch(kappa, gain, wheelbase_m):
    out = np.empty_like(kappa)
    for k in range(kappa.shape[0]):
        out[k] = _feedforward_one(kappa[k], gain, wheelbase_m)
    return out


@dataclass(frozen=True)
class Path:
    """A reference path sampled by arc length (ENU metres, yaw from East counter-clockwise)."""

    s_m: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    psi_rad: np.ndarray
    kappa_1pm: np.ndarray
    closed: bool = False
    """A closed circuit: the last sample coincides with the first and s wraps at ``length_m``."""
    # Derived in __post_init__ (not arguments, not compared, not shown):
    _anchors: np.ndarray = field(init=False, repr=False, compare=False)  # the kernels' tables (_anchor_table)
    _kappa_dk: np.ndarray = field(init=False, repr=False, compare=False)
    _half_widths: dict[float | None, int] = field(init=False, repr=False, compare=False)  # _half_width's cache

    def __post_init__(self) -> None:
        for name in ("s_m", "x_m", "y_m", "psi_rad", "kappa_1pm"):  # the kernels' one array form
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.float64))
        object.__setattr__(self, "closed", bool(self.closed))
        n = len(self.s_m)
        if n < 2 or self.s_m.ndim != 1 or any(a.shape != (n,) for a in (self.x_m, self.y_m, self.psi_rad,
                                                                         self.kappa_1pm)):
            raise ValueError("path: s, x, y, psi, kappa must have one common length >= 2")
        if not np.all(np.isfinite(np.stack([self.s_m, self.x_m, self.y_m, self.psi_rad, self.kappa_1pm]))):
            raise ValueError("path: non-finite values")
        if np.any(np.diff(self.s_m) <= 0.0):
            raise ValueError("path: s must be strictly increasing")
        object.__setattr__(self, "_anchors", self._anchor_table())
        object.__setattr__(self, "_kappa_dk", np.ascontiguousarray(self._anchors[:, [_KAPPA, _DK_FWD]]))
        object.__setattr__(self, "_half_widths", {})

    def _anchor_table(self) -> np.ndarray:
        """Per sample i, what a projection anchored there needs, (n, 9): x, y, psi (unwrapped, so
        interpolation never jumps by 2 pi), kappa, curvature slope forward (the slope of segment i)
        and backward, the sigma bounds lo, hi (1.5 segments back and forward; 0 past an open path's
        ends) and s."""
        ds = np.diff(self.s_m)
        dk = np.diff(self.kappa_1pm) / ds
        if self.closed:  # sample n-1 duplicates sample 0
            dk_fwd, dk_bwd = np.append(dk, dk[0]), np.insert(dk, 0, dk[-1])
            ds_fwd, ds_bwd = np.append(ds, ds[0]), np.insert(ds, 0, ds[-1])
            lo, hi = -1.5 * ds_bwd, 1.5 * ds_fwd
        else:
            dk_fwd, dk_bwd = np.append(dk, dk[-1]), np.insert(dk, 0, dk[0])
            lo, hi = -1.5 * np.insert(ds, 0, 0.0), 1.5 * np.append(ds, 0.0)
        psi_u = np.unwrap(self.psi_rad)
        return np.column_stack([self.x_m, self.y_m, psi_u, self.kappa_1pm, dk_fwd, dk_bwd, lo, hi, self.s_m])

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1] - self.s_m[0])

    @property
    def n_samples(self) -> int:
        return len(self.s_m)

    @property
    def mean_spacing_m(self) -> float:
        return self.length_m / (self.n_samples - 1)

    # -- evaluation at arc length -------------------------------------------------------------

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, psi, kappa) at arc lengths s (any shape; psi wrapped)."""
        shape = np.shape(s)
        out = _evaluate_batch(self._anchors, self.s_m, self.closed, column(s))
        x, y, psi, kappa = (row.reshape(shape)[()] for row in out)
        return x, y, psi, kappa

    def curvature_at(self, s: np.ndarray) -> np.ndarray:
        """Curvature at arc lengths s (any shape)."""
        return _curvature_batch(self._kappa_dk, self.s_m, self.closed, column(s)).reshape(np.shape(s))[()]

    def curvature_ahead(self, s_m: np.ndarray, spacing_m: np.ndarray, samples: int) -> np.ndarray:
        """(N, samples): the curvature at s + k * spacing, k = 0 .. samples - 1, per point."""
        s = column(s_m)
        return _curvature_ahead_batch(self._kappa_dk, self.s_m, self.closed, s, column(spacing_m, len(s)),
                                      int(samples))

    # -- projection -----------------------------------------------------------------------------

    def _half_width(self, window_m: float | None) -> int:
        """Samples each side of a search window of +-window_m (0 for None), cached: the 20 Hz loop asks
        every cycle."""
        w = self._half_widths.get(window_m)
        if w is None:
            w = self._half_widths[window_m] = 0 if window_m is None else max(
                1, math.ceil(window_m / self.mean_spacing_m))
        return w

    def _windows(self, window_m: float, fast_window_m: float | None) -> tuple[int, int]:
        """(narrow, wide) half widths in samples; narrow 0: the wide search only."""
        if fast_window_m is None or fast_window_m >= window_m:
            return 0, self._half_width(window_m)
        return self._half_width(fast_window_m), self._half_width(window_m)

    def _guess(self, s_guess, n: int) -> np.ndarray:
        return _NO_GUESS if s_guess is None else column(s_guess, n)

    def nearest_sample(
        self,
        x: np.ndarray,
        y: np.ndarray,
        s_guess: np.ndarray | None,
        window_m: float,
        fast_window_m: float | None = FAST_WINDOW_M,
    ) -> np.ndarray:
        """Index of the nearest sample, searched within +-window_m of s_guess (whole path if None).

        The search looks within +-fast_window_m first and widens to +-window_m for the points whose
        nearest sample there lies on the narrow window's edge: the narrow window holds the wide
        one's minimum whenever the squared distance to the samples is unimodal over the wide window
        (a point within a few metres of a path whose radius is tens of metres, tests/controllers/test_geometry.py),
        which gives the wide search's index at a fraction of its cost.
        """
        x = column(x)
        y = column(y, len(x))
        return _nearest_batch(self._anchors, self.s_m, self.closed, x, y, self._guess(s_guess, len(x)),
                              *self._windows(window_m, fast_window_m))

    def project(
        self,
        x: np.ndarray,
        y: np.ndarray,
        s_guess: np.ndarray | None = None,
        window_m: float = 10.0,
        newton_iterations: int = NEWTON_ITERATIONS,
        fast_window_m: float | None = FAST_WINDOW_M,
    ) -> Projection:
        """Continuous orthogonal projection of points (x, y) onto the path (batched; a float is one point).

        Newton starts at the nearest sample (sigma = 0, at most half a spacing from the foot point)
        and converges quadratically: two iterations leave < 1e-9 m in s and < 1e-12 m in e_y for
        points within 3.5 m of the benchmark paths (radii >= 28 m; tests/controllers/test_geometry.py), a third
        changes IAE/MLE of a closed-loop run by ~1e-12 relative and costs a quarter of the call.
        """
        x = column(x)
        y = column(y, len(x))
        out = _project_batch(self._anchors, self.s_m, self.closed, x, y, self._guess(s_guess, len(x)),
                             *self._windows(window_m, fast_window_m), int(newton_iterations))
        return Projection(*out)


@dataclass(frozen=True)
class Projection:
    """Result of projecting points onto a path (batched arrays)."""

    s_m: np.ndarray
    """Arc length of the projection."""
    e_y_m: np.ndarray
    """Signed lateral error, positive when the point is left of the path."""
    psi_path_rad: np.ndarray
    """Path heading at the projection."""
    kappa_1pm: np.ndarray
    """Path curvature at the projection."""


@dataclass(frozen=True)
class TrackingErrors:
    """Errors of Fig. 2 for a batch of poses (all (N,) arrays)."""

    s_m: np.ndarray
    e_y_cog_m: np.ndarray
    e_psi_rad: np.ndarray
    kappa_1pm: np.ndarray
    s_preview_m: np.ndarray
    e_y_preview_m: np.ndarray
    kappa_preview_1pm: np.ndarray
    preview_m: np.ndarray


def tracking_errors(
    path: Path,
    x_m: np.ndarray | float,
    y_m: np.ndarray | float,
    psi_rad: np.ndarray | float,
    preview_m: np.ndarray | float,
    s_guess: np.ndarray | float | None = None,
    window_m: float = 10.0,
    fast_window_m: float | None = FAST_WINDOW_M,
) -> TrackingErrors:
    """Lateral error at the CoG and at the preview point P_p = CoG + d_p*(cos psi, sin psi) (Fig. 2).

    d_p = d_p0 + v_x*t_p (§5.1.1) is passed in as ``preview_m``. Heading error is taken at the CoG
    projection. ``fast_window_m``: the projections' narrow first search (Path.nearest_sample); a
    caller whose guess is good to a few centimetres (predicted) may narrow it. Poses are (N,)
    arrays or one pose's floats; the result holds (N,) arrays.
    """
    x = column(x_m)
    n = len(x)
    out = _errors_batch(path._anchors, path.s_m, path.closed, x, column(y_m, n), column(psi_rad, n),
                        column(preview_m, n), path._guess(s_guess, n), *path._windows(window_m, fast_window_m))
    return TrackingErrors(*out)


def observation_terms(
    path: Path,
    x: np.ndarray,
    y: np.ndarray,
    psi: np.ndarray,
    v: np.ndarray,
    vy: np.ndarray,
    r: np.ndarray,
    preview: np.ndarray,
    s_guess: np.ndarray | float | None,
    fast_window_m: float | None,
    ff_gain: float,
    wheelbase_m: float,
    spacing_dt_s: float,
    samples: int,
    window_m: float = 10.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``tracking_errors``, ``feedforward`` (gain R_S / delta_max), the Frenet rates and
    ``Path.curvature_ahead`` (spacing v dt, ``samples`` > 1) of N poses in one kernel call, for
    controllers.observe: ((OBSERVATION_ROWS, N), (N, samples or 0)). Inputs are (N,) arrays of the
    kernels' form (controllers.elementwise.column)."""
    return _observation_batch(path._anchors, path._kappa_dk, path.s_m, path.closed, x, y, psi, v, vy, r, preview,
                              path._guess(s_guess, len(x)), *path._windows(window_m, fast_window_m), float(ff_gain),
                              float(wheelbase_m), float(spacing_dt_s), int(samples))


def feedforward(kappa_1pm, wheelbase_m: float, steering_ratio: float, max_sw_angle_rad: float):
    """u_ff = R_S/delta_max * atan(L*kappa) (Eq. 25), clipped to [-1, 1]; kappa of any shape."""
    shape = np.shape(kappa_1pm)
    gain = steering_ratio / max_sw_angle_rad
    return _feedforward_batch(column(kappa_1pm), gain, float(wheelbase_m)).reshape(shape)[()]
