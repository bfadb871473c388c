"""Path-tracking geometry (Fig. 2): projection of poses onto a path, errors, curvature, feedforward.

A path is sampled (s, x, y, psi, kappa). Between two samples it is taken to be the clothoid whose
curvature varies linearly from kappa_i to kappa_{i+1}: exact for paths built from straights, arcs
and clothoids (the benchmark trajectories), and second-order accurate for any recorded path. The
projection is continuous: a pose is projected with Newton's method on the local clothoid, after a
nearest-sample search restricted to a window around the previous projection, so closed circuits
and paths that pass near themselves are handled. Everything is batched over N poses; one pose
(the 20 Hz loop) runs the same Newton kernel on plain floats (controllers.elementwise) and a
list-based search with the batch's windows, tested equal to the batch.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controllers.elementwise import ARRAY_OPS, FLOAT_OPS, Ops, clip, first_float, wrap

# 5-point Gauss-Legendre on [0, 1]: integrates the clothoid's cos/sin to ~1e-12 over a 1 m step.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)
_GL_NODES = tuple(zip((0.5 * (_GL_X + 1.0)).tolist(), (0.5 * _GL_W).tolist(), strict=True))
FAST_WINDOW_M = 2.5
"""Narrow first search of the projection [m]: covers a 20 Hz step at 50 m/s (see Path.nearest_sample)."""


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap to [-pi, pi)."""
    return wrap(np.asarray(a))


def _clothoid_point(x0, y0, psi0, k0, sigma, dk, ops: Ops = ARRAY_OPS):
    """Point, heading and curvature at offset sigma on the clothoid through (x0, y0) with heading psi0,
    curvature k0 and curvature slope dk (5-point Gauss-Legendre on cos/sin of the heading)."""
    cx = cy = 0.0
    for node, weight in _GL_NODES:
        tau = sigma * node
        ang = psi0 + tau * (k0 + 0.5 * dk * tau)
        cx = cx + weight * ops.cos(ang)
        cy = cy + weight * ops.sin(ang)
    return x0 + sigma * cx, y0 + sigma * cy, psi0 + sigma * (k0 + 0.5 * dk * sigma), k0 + dk * sigma


def _foot_point(x, y, x0, y0, psi0, k0, dk_fwd, dk_bwd, lo, hi, iterations: int, ops: Ops):
    """Newton's method for the foot point of (x, y) on the clothoids around one anchor sample.

    Starts at the anchor (sigma = 0) and keeps sigma in [lo, hi] (the two segments around it).
    Returns (sigma, e_y, psi, kappa) at the foot point; floats or arrays alike (``ops``).
    """
    sigma = 0.0
    px, py, psi, kappa = x0, y0, psi0, k0  # sigma = 0: the clothoid point is the sample itself
    for it in range(iterations):
        if it:
            px, py, psi, kappa = _clothoid_point(x0, y0, psi0, k0, sigma, ops.where(sigma >= 0.0, dk_fwd, dk_bwd),
                                                 ops)
        dx, dy = x - px, y - py
        c, s = ops.cos(psi), ops.sin(psi)
        f = dx * c + dy * s  # along-track residual; its sigma-derivative is -fp below
        fp = 1.0 + (dx * s - dy * c) * kappa
        step = f / ops.where(abs(fp) > 1e-9, fp, 1.0)
        sigma = clip(sigma + step, lo, hi, ops)
    px, py, psi, kappa = _clothoid_point(x0, y0, psi0, k0, sigma, ops.where(sigma >= 0.0, dk_fwd, dk_bwd), ops)
    e_y = -(x - px) * ops.sin(psi) + (y - py) * ops.cos(psi)
    return sigma, e_y, psi, kappa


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
    # derived in __post_init__: segment lengths, curvature slopes, unwrapped heading, _anchor_table
    _ds: np.ndarray = field(init=False, repr=False, compare=False)
    _dkappa: np.ndarray = field(init=False, repr=False, compare=False)
    _psi_u: np.ndarray = field(init=False, repr=False, compare=False)
    _anchors: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(self.s_m)
        if n < 2 or any(len(a) != n for a in (self.x_m, self.y_m, self.psi_rad, self.kappa_1pm)):
            raise ValueError("path: s, x, y, psi, kappa must have one common length >= 2")
        if not np.all(np.isfinite(np.stack([self.s_m, self.x_m, self.y_m, self.psi_rad, self.kappa_1pm]))):
            raise ValueError("path: non-finite values")
        if np.any(np.diff(self.s_m) <= 0.0):
            raise ValueError("path: s must be strictly increasing")
        object.__setattr__(self, "_ds", np.diff(self.s_m))
        dk = np.diff(self.kappa_1pm) / np.diff(self.s_m)
        object.__setattr__(self, "_dkappa", dk)
        # Unwrapped heading so interpolation never jumps by 2 pi.
        object.__setattr__(self, "_psi_u", np.unwrap(self.psi_rad))
        object.__setattr__(self, "_anchors", self._anchor_table())

    def _anchor_table(self) -> np.ndarray:
        """Per sample i, what a projection anchored there needs, (n, 9): x, y, psi (unwrapped), kappa,
        curvature slope forward and backward, the sigma bounds lo, hi (1.5 segments back and
        forward; 0 past an open path's ends) and s. One gather per projection instead of nine."""
        ds, dk = self._ds, self._dkappa
        if self.closed:  # sample n-1 duplicates sample 0
            dk_fwd, dk_bwd = np.append(dk, dk[0]), np.insert(dk, 0, dk[-1])
            ds_fwd, ds_bwd = np.append(ds, ds[0]), np.insert(ds, 0, ds[-1])
            lo, hi = -1.5 * ds_bwd, 1.5 * ds_fwd
        else:
            dk_fwd, dk_bwd = np.append(dk, dk[-1]), np.insert(dk, 0, dk[0])
            lo, hi = -1.5 * np.insert(ds, 0, 0.0), 1.5 * np.append(ds, 0.0)
        return np.column_stack([self.x_m, self.y_m, self._psi_u, self.kappa_1pm, dk_fwd, dk_bwd, lo, hi, self.s_m])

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

    def _segment(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment index i and local offset sigma in [0, ds_i] for arc lengths s."""
        s = np.asarray(s, dtype=float)
        if self.closed:
            s = self.s_m[0] + np.mod(s - self.s_m[0], self.length_m)
        else:
            s = np.minimum(np.maximum(s, self.s_m[0]), self.s_m[-1])
        i = np.searchsorted(self.s_m, s, side="right")
        i -= 1
        np.minimum(i, self.n_samples - 2, out=i)  # s >= s_m[0]: i >= 0 already
        return i, s - self.s_m[i]

    def _local(self, i: np.ndarray, sigma: np.ndarray, dk: np.ndarray):
        """Point, heading and curvature on the clothoid anchored at sample i, at offset sigma."""
        return _clothoid_point(self.x_m[i], self.y_m[i], self._psi_u[i], self.kappa_1pm[i], sigma, dk)

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, psi, kappa) at arc lengths s (psi wrapped)."""
        i, sigma = self._segment(s)
        x, y, psi, kappa = self._local(i, sigma, self._dkappa[i])
        return x, y, wrap_angle(psi), kappa

    def curvature_at(self, s: np.ndarray) -> np.ndarray:
        i, sigma = self._segment(s)
        sigma *= self._dkappa[i]
        sigma += self.kappa_1pm[i]
        return sigma

    # -- projection -----------------------------------------------------------------------------

    def _offsets(self, window_m: float) -> np.ndarray:
        """Sample offsets of a search window, (1, 2w+1), cached: the 20 Hz loop asks every cycle."""
        cache = self.__dict__.setdefault("_offsets_cache", {})
        offs = cache.get(window_m)
        if offs is None:
            w = max(1, int(np.ceil(window_m / self.mean_spacing_m)))
            offs = cache[window_m] = np.arange(-w, w + 1)[None, :]
        return offs

    def _window_argmin(self, x: np.ndarray, y: np.ndarray, i0: np.ndarray, offs: np.ndarray):
        """Nearest sample among i0 + offs (per row) and its column in the window."""
        n = self.n_samples
        idx = i0[:, None] + offs
        # A closed path's last sample duplicates the first: wrap over n - 1 distinct samples.
        idx = np.mod(idx, n - 1) if self.closed else np.minimum(np.maximum(idx, 0), n - 1)
        d2 = (self.x_m[idx] - x[:, None]) ** 2 + (self.y_m[idx] - y[:, None]) ** 2
        col = np.argmin(d2, axis=1)
        return idx[np.arange(len(x)), col], col

    def nearest_sample(
        self,
        x: np.ndarray,
        y: np.ndarray,
        s_guess: np.ndarray | None,
        window_m: float,
        fast_window_m: float | None = FAST_WINDOW_M,
    ):
        """Index of the nearest sample, searched within +-window_m of s_guess (whole path if None).

        The search looks within +-fast_window_m first and widens to +-window_m for the points whose
        nearest sample there lies on the narrow window's edge: the narrow window holds the wide
        one's minimum whenever the squared distance to the samples is unimodal over the wide window
        (a point within a few metres of a path whose radius is tens of metres, tests/test_geometry.py),
        which gives the wide search's index at a fraction of its cost.
        """
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        if s_guess is None:
            d2 = (self.x_m[None, :] - x[:, None]) ** 2 + (self.y_m[None, :] - y[:, None]) ** 2
            return np.argmin(d2, axis=1)
        if len(x) == 1:
            return np.array([self._nearest_one(float(x[0]), float(y[0]), first_float(s_guess), window_m,
                                               fast_window_m)])
        i0, _ = self._segment(np.atleast_1d(s_guess))
        wide = self._offsets(window_m)
        if fast_window_m is None or fast_window_m >= window_m:
            return self._window_argmin(x, y, i0, wide)[0]
        narrow = self._offsets(fast_window_m)
        best, col = self._window_argmin(x, y, i0, narrow)
        edge = (col == 0) | (col == narrow.shape[1] - 1)
        if edge.any():
            best[edge] = self._window_argmin(x[edge], y[edge], i0[edge], wide)[0]
        return best

    def _nearest_one(self, x: float, y: float, s_guess: float, window_m: float, fast_window_m: float | None) -> int:
        """nearest_sample for one point on plain floats: the same windows, the same first-minimum
        index (tests/test_geometry.py), without numpy's per-call cost on one-element arrays."""
        sl, xl, yl = self._sample_lists()
        n, s_first = len(sl), sl[0]
        s = s_first + (s_guess - s_first) % (sl[-1] - s_first) if self.closed else min(max(s_guess, s_first), sl[-1])
        i0 = min(bisect.bisect_right(sl, s) - 1, n - 2)

        def argmin(w: int) -> tuple[int, int]:
            idx: Sequence[int]
            if 0 <= i0 - w and i0 + w < n - 1:
                idx = range(i0 - w, i0 + w + 1)
                d2 = [(a - x) * (a - x) + (b - y) * (b - y) for a, b in zip(xl[i0 - w : i0 + w + 1],
                                                                        yl[i0 - w : i0 + w + 1], strict=True)]
            else:  # past an end: wrap a closed path over its n - 1 distinct samples, clip an open one
                idx = [k % (n - 1) if self.closed else min(max(k, 0), n - 1) for k in range(i0 - w, i0 + w + 1)]
                d2 = [(xl[k] - x) * (xl[k] - x) + (yl[k] - y) * (yl[k] - y) for k in idx]
            col = d2.index(min(d2))  # the first minimum, as np.argmin
            return idx[col], col

        w_wide = self._offsets(window_m).shape[1] // 2
        if fast_window_m is None or fast_window_m >= window_m:
            return argmin(w_wide)[0]
        w_narrow = self._offsets(fast_window_m).shape[1] // 2
        best, col = argmin(w_narrow)
        return argmin(w_wide)[0] if col in (0, 2 * w_narrow) else best

    def _sample_lists(self) -> tuple[list[float], list[float], list[float]]:
        """s, x, y as Python lists (cached) for the one-point search."""
        lists = self.__dict__.get("_lists")
        if lists is None:
            lists = self.__dict__["_lists"] = (self.s_m.tolist(), self.x_m.tolist(), self.y_m.tolist())
        return lists

    def project(
        self,
        x: np.ndarray,
        y: np.ndarray,
        s_guess: np.ndarray | None = None,
        window_m: float = 10.0,
        newton_iterations: int = 2,
        fast_window_m: float | None = FAST_WINDOW_M,
    ) -> Projection:
        """Continuous orthogonal projection of points (x, y) onto the path (batched).

        Newton starts at the nearest sample (sigma = 0, at most half a spacing from the foot point)
        and converges quadratically: two iterations leave < 1e-9 m in s and < 1e-12 m in e_y for
        points within 3.5 m of the benchmark paths (radii >= 28 m; tests/test_geometry.py), a third
        changes IAE/MLE of a closed-loop run by ~1e-12 relative and costs a quarter of the call.
        """
        x = np.atleast_1d(np.asarray(x, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        if len(x) == 1:
            g = None if s_guess is None else first_float(s_guess)
            one = self.project_point(float(x[0]), float(y[0]), g, window_m, newton_iterations, fast_window_m, FLOAT_OPS)
            return Projection(*(np.array([v]) for v in one))
        return Projection(*self.project_point(x, y, s_guess, window_m, newton_iterations, fast_window_m, ARRAY_OPS))

    def project_point(self, x, y, s_guess, window_m: float = 10.0, newton_iterations: int = 2,
                      fast_window_m: float | None = FAST_WINDOW_M, ops: Ops = ARRAY_OPS):
        """``project`` as a tuple (s, e_y, psi_path, kappa), on (N,) arrays or, with FLOAT_OPS, on floats."""
        if ops is FLOAT_OPS:
            if s_guess is None:
                i = int(self.nearest_sample(np.array([x]), np.array([y]), None, window_m)[0])
            else:
                i = self._nearest_one(x, y, s_guess, window_m, fast_window_m)
            x0, y0, psi0, k0, dk_f, dk_b, lo, hi, s0 = self._anchors[i].tolist()
        else:
            i = self.nearest_sample(x, y, s_guess, window_m, fast_window_m)
            x0, y0, psi0, k0, dk_f, dk_b, lo, hi, s0 = self._anchors[i].T
        sigma, e_y, psi, kappa = _foot_point(x, y, x0, y0, psi0, k0, dk_f, dk_b, lo, hi, newton_iterations, ops)
        s_proj = s0 + sigma
        if self.closed:
            s_first = float(self.s_m[0])
            s_proj = s_first + (s_proj - s_first) % self.length_m
        return s_proj, e_y, wrap(psi), kappa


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
    x_m: np.ndarray,
    y_m: np.ndarray,
    psi_rad: np.ndarray,
    preview_m: np.ndarray,
    s_guess: np.ndarray | None = None,
    window_m: float = 10.0,
    fast_window_m: float | None = FAST_WINDOW_M,
) -> TrackingErrors:
    """Lateral error at the CoG and at the preview point P_p = CoG + d_p*(cos psi, sin psi) (Fig. 2).

    d_p = d_p0 + v_x*t_p (§5.1.1) is passed in as ``preview_m``. Heading error is taken at the CoG
    projection. ``fast_window_m``: the projections' narrow first search (Path.nearest_sample); a
    caller whose guess is good to a few centimetres (predicted) may narrow it.
    """
    x_m = np.atleast_1d(np.asarray(x_m, dtype=float))
    y_m = np.atleast_1d(np.asarray(y_m, dtype=float))
    psi_rad = np.atleast_1d(np.asarray(psi_rad, dtype=float))
    preview_m = np.broadcast_to(np.asarray(preview_m, dtype=float), x_m.shape)
    if len(x_m) == 1:
        g = None if s_guess is None else first_float(s_guess)
        one = tracking_errors_point(path, float(x_m[0]), float(y_m[0]), float(psi_rad[0]), float(preview_m[0]), g,
                                    window_m, fast_window_m, FLOAT_OPS)
        return TrackingErrors(*(np.array([v]) for v in one))
    return TrackingErrors(*tracking_errors_point(path, x_m, y_m, psi_rad, preview_m, s_guess, window_m, fast_window_m))


def tracking_errors_point(path: Path, x_m, y_m, psi_rad, preview_m, s_guess, window_m: float = 10.0,
                          fast_window_m: float | None = FAST_WINDOW_M, ops: Ops = ARRAY_OPS) -> tuple:
    """``tracking_errors`` as a tuple in TrackingErrors' field order, on arrays or, with FLOAT_OPS, floats."""
    s, e_y, psi_path, kappa = path.project_point(x_m, y_m, s_guess, window_m, fast_window_m=fast_window_m, ops=ops)
    xp = x_m + preview_m * ops.cos(psi_rad)
    yp = y_m + preview_m * ops.sin(psi_rad)
    s_p, e_y_p, _, kappa_p = path.project_point(xp, yp, s + preview_m, window_m, fast_window_m=fast_window_m,
                                                ops=ops)
    return s, e_y, wrap(psi_rad - psi_path), kappa, s_p, e_y_p, kappa_p, preview_m


def feedforward(kappa_1pm, wheelbase_m: float, steering_ratio: float, max_sw_angle_rad: float,
                ops: Ops = ARRAY_OPS):
    """u_ff = R_S/delta_max * atan(L*kappa) (Eq. 25), clipped to [-1, 1]; arrays, or floats with FLOAT_OPS."""
    if ops is ARRAY_OPS:
        kappa_1pm = np.asarray(kappa_1pm)
    return clip(steering_ratio / max_sw_angle_rad * ops.atan(wheelbase_m * kappa_1pm), -1.0, 1.0, ops)
