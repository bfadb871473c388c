"""Model-free control (§4.2) and its speed-adaptive variant SAMFC (§4.3): second-order iPD.

Ultra-local model (Eq. 12, n = 2): y1'' = F + alpha u, with
- y1 = lateral error at the preview point P_p [m] (Fig. 2; d_p = d_p0 + v_x t_p), reference
  y1r = 0, so e = -y1 and e' = -y1' (Eq. 16);
- u = the normalized feedback u_fb of Eq. 24 (dimensionless), hence alpha in m/s^2 per unit of u,
  K_p in 1/s^2 and K_d in 1/s.
Derivatives: Eq. 15 with C = 1.5, once for y1' and applied twice for y1'' (§4.2).
F-hat (Eq. 14): F[k] = y1''[k] - alpha[k] u[k-1], u[k-1] being the feedback actually applied at the
previous sample: the returned u_fb after the shared angle and rate limits (controllers.filters.
AppliedCommand), so a saturated steering wheel does not wind up the estimate.
Control (Eqs. 16, 18): u[k] = (-F[k] + K_p e[k] + K_d e'[k]) / alpha[k], clipped to [-1, 1].
Substituting F gives u[k] = u[k-1] - (y1'' + K_d y1' + K_p y1)/alpha: an incremental law whose
closed loop (with the ultra-local model exact) is y1'' + K_d y1' + K_p y1 = 0. With K_p = 0
(MFC-1..3, SAMFC-1) that leaves y1' -> 0 and a constant offset: the equation, not a bug.

SAMFC: alpha[k] of Eq. 17, alpha0 below v_x0 and alpha0 + K_alpha (v_x - v_x0) above; the same
alpha[k] is used in Eq. 14 and Eq. 18 (the paper writes one alpha per instant), so a speed
change rescales the increment, never the previous action. v_x0 is read in m/s, K_alpha in
(m/s^2 per unit u) per m/s.
"""

from __future__ import annotations

import numpy as np

from controllers.filters import AppliedCommand, RepeatedDerivative
from controllers.interface import Observation, Setup
from controllers.vehicle_params import VehicleParams

MFC_FILTER_C = 1.5
"""C of Eq. 15, fixed by design in §4.2."""


class MFCController:
    """Batched second-order iPD (Eq. 16). Params: kp [1/s^2], kd [1/s], alpha [m/s^2]."""

    def __init__(self, setup: Setup, vehicle: VehicleParams, n: int = 1, dt_s: float = 0.05) -> None:
        p = setup.params
        self.name = setup.name
        self.n = n
        self.kp = float(p["kp"])
        self.kd = float(p["kd"])
        self._init_alpha(setup)
        self._deriv = RepeatedDerivative(2, float(p.get("c", MFC_FILTER_C)), dt_s, shape=n)
        self._applied = AppliedCommand(vehicle, dt_s, shape=n)
        self._u_prev = np.zeros(n)
        self._alpha_arr = np.full(n, getattr(self, "alpha", np.nan))
        self.diagnostics: dict[str, np.ndarray] = {}

    def _init_alpha(self, setup: Setup) -> None:
        self.alpha = float(setup.params["alpha"])
        if not self.alpha > 0.0:
            raise ValueError(f"setup {setup.name!r}: alpha must be > 0")

    def alpha_at(self, v_x_mps: np.ndarray) -> np.ndarray | float:
        return self.alpha

    def reset(self) -> None:
        self._deriv.reset()
        self._applied.reset()
        self._u_prev.fill(0.0)
        self.diagnostics = {}

    def step(self, obs: Observation) -> np.ndarray:
        y1 = obs.e_y_preview_m
        d1, d2 = self._deriv.step(y1)
        alpha = self.alpha_at(obs.v_x_mps)
        f_hat = d2 - alpha * self._u_prev  # Eq. 14
        # Eq. 16 / 18 with y1r = 0: e = -y1, e' = -y1'
        u = (-f_hat - self.kp * y1 - self.kd * d1) / alpha
        np.minimum(np.maximum(u, -1.0, out=u), 1.0, out=u)  # (np.clip is several times slower)
        u_ff = obs.u_ff
        np.subtract(self._applied.apply(u_ff, u, obs.v_x_mps), u_ff, out=self._u_prev)
        self.diagnostics = {"mfc_f_hat": f_hat, "mfc_alpha": np.asarray(alpha) if np.ndim(alpha) else self._alpha_arr}
        return u


class SAMFCController(MFCController):
    """SAMFC (Eqs. 17, 18). Params: kp, kd, alpha0 [m/s^2], vx0_mps [m/s], k_alpha [m/s^2 per m/s]."""

    def _init_alpha(self, setup: Setup) -> None:
        p = setup.params
        self.alpha0 = float(p["alpha0"])
        self.vx0_mps = float(p["vx0_mps"])
        self.k_alpha = float(p["k_alpha"])
        if not self.alpha0 > 0.0 or self.k_alpha < 0.0:
            raise ValueError(f"setup {setup.name!r}: needs alpha0 > 0 and k_alpha >= 0")

    def alpha_at(self, v_x_mps: np.ndarray) -> np.ndarray:
        """Eq. 17."""
        return self.alpha0 + self.k_alpha * np.maximum(np.asarray(v_x_mps) - self.vx0_mps, 0.0)
