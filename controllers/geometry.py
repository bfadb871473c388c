"""Path-tracking geometry (Fig. 2): projection of poses onto a path, errors, curvature, feedforward.

A path is sampled (s, x, y, psi, kappa). Between two samples it is taken to be the clothoid whose
curvature varies linearly from kappa_i to kappa_{i+1}: exact for paths built from straights, arcs
and clothoids (the benchmark trajectories), and second-order accurate for any recorded path. The
projection is continuous: a pose is projected with Newton's method on the local clothoid, after a
nearest-sample search restricted to a window around the previous projection, so closed circuits
and paths that pass near themselves are handled. Everything is batched over N poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# 5-point Gauss-Legendre on [0, 1]: integrates the clothoid's cos/sin to ~1e-12 over a 1 m step.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W
FAST_WINDOW_M = 2.5
"""Narrow first search of the projection [m]: covers a 20 Hz step at 50 m/s (see Path.nearest_sample)."""


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def _clothoid_point(x0, y0, psi0, k0, sigma, dk):
    """Point, heading and curvature at offset sigma on the clothoid through (x0, y0) with heading psi0,
    curvature k0 and curvature slope dk (5-point Gauss-Legendre on cos/sin of the heading)."""
    tau = sigma[..., None] * _GL_X  # quadrature nodes on [0, sigma]
    ang = psi0[..., None] + k0[..., None] * tau + 0.5 * dk[..., None] * tau * tau
    x = x0 + sigma * (np.cos(ang) @ _GL_W)
    y = y0 + sigma * (np.sin(ang) @ _GL_W)
    psi = psi0 + k0 * sigma + 0.5 * dk * sigma * sigma
    kappa = k0 + dk * sigma
    return x, y, psi, kappa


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
        i = self.nearest_sample(x, y, s_guess, window_m, fast_window_m)
        n = self.n_samples
        # Curvature slope for sigma >= 0 (forward segment) and sigma < 0 (backward segment).
        last = n - 2
        dk_fwd = self._dkappa[np.minimum(i, last)]
        if self.closed:
            dk_bwd = self._dkappa[np.where(i == 0, last, i - 1)]
        else:
            dk_bwd = self._dkappa[np.maximum(i - 1, 0)]
        ds_fwd = np.where(i <= last, self._ds[np.minimum(i, last)], 0.0)
        ds_bwd = np.where(i >= 1, self._ds[np.maximum(i - 1, 0)], 0.0)
        if self.closed:
            ds_fwd = np.where(i == n - 1, self._ds[0], ds_fwd)
            ds_bwd = np.where(i == 0, self._ds[last], ds_bwd)
        sigma = np.zeros_like(x)
        lo, hi = -1.5 * np.maximum(ds_bwd, 1e-9), 1.5 * np.maximum(ds_fwd, 1e-9)
        anchor = self.x_m[i], self.y_m[i], self._psi_u[i], self.kappa_1pm[i]
        for it in range(newton_iterations):
            if it == 0:  # sigma = 0: the clothoid point is the sample itself (what _clothoid_point gives)
                px, py, psi, kappa = anchor
            else:
                px, py, psi, kappa = _clothoid_point(*anchor, sigma, np.where(sigma >= 0.0, dk_fwd, dk_bwd))
            dx, dy = x - px, y - py
            c, s = np.cos(psi), np.sin(psi)
            f = dx * c + dy * s  # along-track residual
            fp = -1.0 + (-dx * s + dy * c) * kappa
            step = f / np.where(np.abs(fp) > 1e-9, -fp, 1.0)
            # Stay on the two segments around the anchor (a larger move means a wrong anchor).
            sigma = np.minimum(np.maximum(sigma + step, lo), hi)
            if not self.closed:
                sigma = np.where(i == 0, np.maximum(sigma, 0.0), sigma)
                sigma = np.where(i == n - 1, np.minimum(sigma, 0.0), sigma)
        px, py, psi, kappa = _clothoid_point(*anchor, sigma, np.where(sigma >= 0.0, dk_fwd, dk_bwd))
        e_y = -(x - px) * np.sin(psi) + (y - py) * np.cos(psi)
        s_proj = self.s_m[i] + sigma
        if self.closed:
            s_proj = self.s_m[0] + np.mod(s_proj - self.s_m[0], self.length_m)
        return Projection(s_m=s_proj, e_y_m=e_y, psi_path_rad=wrap_angle(psi), kappa_1pm=kappa)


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
    cog = path.project(x_m, y_m, s_guess, window_m, fast_window_m=fast_window_m)
    xp = x_m + preview_m * np.cos(psi_rad)
    yp = y_m + preview_m * np.sin(psi_rad)
    pre = path.project(xp, yp, cog.s_m + preview_m, window_m, fast_window_m=fast_window_m)
    return TrackingErrors(
        s_m=cog.s_m,
        e_y_cog_m=cog.e_y_m,
        e_psi_rad=wrap_angle(psi_rad - cog.psi_path_rad),
        kappa_1pm=cog.kappa_1pm,
        s_preview_m=pre.s_m,
        e_y_preview_m=pre.e_y_m,
        kappa_preview_1pm=pre.kappa_1pm,
        preview_m=np.asarray(preview_m),
    )


def feedforward(kappa_1pm: np.ndarray, wheelbase_m: float, steering_ratio: float, max_sw_angle_rad: float):
    """u_ff = R_S/delta_max * atan(L*kappa) (Eq. 25), clipped to [-1, 1]."""
    return np.clip(steering_ratio / max_sw_angle_rad * np.arctan(wheelbase_m * np.asarray(kappa_1pm)), -1, 1)
