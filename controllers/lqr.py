"""LQR of §4.1 (Eqs. 8-11) with a speed-scheduled gain table.

State x = [e_y, de_y/dt, e_psi, de_psi/dt] (m, m/s, rad, rad/s): e_y is the lateral error at the
preview point (d_p = 0 in Table 3, i.e. the CoG), e_psi the heading error; both rates come from
the filtered derivative of Eq. 10 with C = N_LQR (not from the measured rates).
Model: Eq. 7 (corrected, see controllers.linear_model), ZOH at T_s, input = road-wheel angle [rad].
Cost: Eq. 8 with Q = diag(q1..q4) (Eq. 9), R = 1 per rad^2 of road-wheel angle.

A depends on v_x, so the discrete DARE is solved once per grid speed at construction
(scipy ``solve_discrete_are``, K = (B'XB + R)^-1 B'XA: what python-control's ``dlqr`` computes
without slycot, done directly so that the core install needs neither python-control nor the
matplotlib it pulls in), and K(v_x) is interpolated linearly per step: on the default 0.5 m/s
grid the interpolation error is below 1e-3 of each gain (worst, 5e-4, on k2 near 1.2 m/s; below
1e-4 for all gains above 5 m/s). Speeds outside the grid are clamped to it.

Output: the DARE gives delta_road = -K x [rad] (Eq. 11 with the sign of the minimiser). The
normalized feedback is u_fb = delta_road * R_S / delta_max (steering ratio R_S, delta_max the
maximum steering-wheel angle, Eq. 24), clipped to [-1, 1]. With the vehicle left of the path
(e_y > 0) the action is negative: steer right.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve, solve_discrete_are

from controllers.family_params import LQRParams
from controllers.filters import lqr_derivative
from controllers.interface import ControllerBase, Observation, Setup
from controllers.linear_model import discretize
from controllers.sampling import CONTROL_PERIOD_S
from controllers.vehicle_params import VehicleParams

DEFAULT_SPEED_GRID_MPS = np.arange(1.0, 40.0 + 1e-9, 0.5)


def gain_table(
    vehicle: VehicleParams, q: np.ndarray, dt_s: float, speeds_mps: np.ndarray = DEFAULT_SPEED_GRID_MPS
) -> np.ndarray:
    """K(v) of the infinite-horizon discrete LQR (R = 1) at each grid speed: shape (len(speeds), 4)."""
    model = discretize(vehicle, speeds_mps, dt_s)
    qm = np.diag(np.asarray(q, dtype=float))
    table = np.empty((len(speeds_mps), 4))
    r = np.eye(1)
    for i in range(len(speeds_mps)):
        a, b = model.a[i], model.b[i][:, None]
        x = solve_discrete_are(a, b, qm, r)
        table[i] = solve(b.T @ x @ b + r, b.T @ x @ a).ravel()
    return table


class LQRController(ControllerBase):
    """Batched LQR (§4.1), parameters controllers.family_params.LQRParams."""

    def __init__(
        self,
        setup: Setup,
        vehicle: VehicleParams,
        n: int = 1,
        dt_s: float = CONTROL_PERIOD_S,
        speed_grid_mps: np.ndarray = DEFAULT_SPEED_GRID_MPS,
    ) -> None:
        super().__init__(setup, n, dt_s)
        p = setup.params_of(LQRParams)
        self.q = np.array([p.q1, p.q2, p.q3, p.q4])
        grid = np.asarray(speed_grid_mps, dtype=float)
        steps = np.diff(grid)
        if grid.ndim != 1 or len(grid) < 2 or not np.allclose(steps, steps[0]) or steps[0] <= 0:
            raise ValueError("LQR speed grid must be uniform and increasing")
        self.speed_grid_mps = grid
        try:
            self.table = gain_table(vehicle, self.q, dt_s, grid)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ValueError(f"setup {setup.name!r}: no LQR gain for q={self.q.tolist()} ({exc})") from None
        self._dtable = np.vstack([np.diff(self.table, axis=0), np.zeros((1, 4))])
        self._v0, self._inv_dv, self._imax = grid[0], 1.0 / steps[0], len(grid) - 1
        self._out_scale = -vehicle.steering_ratio / vehicle.max_steering_wheel_angle_rad
        self._deriv = lqr_derivative(p.n_lqr, dt_s, shape=(2, n))
        self._x = np.zeros((4, n))  # rows: e_y, de_y/dt, e_psi, de_psi/dt
        self._errors = np.zeros((2, n))

    def reset(self) -> None:
        self._deriv.reset()
        self._x.fill(0.0)
        self.diagnostics = {}

    def gains(self, v_x_mps: np.ndarray) -> np.ndarray:
        """K(v_x) interpolated from the table: shape (N, 4)."""
        s = np.minimum(np.maximum((np.asarray(v_x_mps, dtype=float) - self._v0) * self._inv_dv, 0.0), self._imax)
        i = s.astype(np.intp)
        return self.table[i] + (s - i)[:, None] * self._dtable[i]

    def step(self, obs: Observation) -> np.ndarray:
        x, err = self._x, self._errors
        err[0] = obs.e_y_preview_m
        err[1] = obs.e_psi_rad
        rates = self._deriv.step(err)
        x[0::2] = err
        x[1::2] = rates
        k = self.gains(obs.v_x_mps)
        u = np.einsum("ni,in->n", k, x)
        u *= self._out_scale
        self.diagnostics = {"e_y_rate_est_mps": x[1].copy(), "e_psi_rate_est_radps": x[3].copy()}
        return np.minimum(np.maximum(u, -1.0, out=u), 1.0, out=u)
