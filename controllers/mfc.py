"""Model-free control (§4.2) and its speed-adaptive variant SAMFC (§4.3): second-order iPD.

Ultra-local model (Eq. 12, n = 2): y1'' = F + alpha u, with
- y1 = lateral error at the preview point P_p [m] (Fig. 2; d_p = d_p0 + v_x t_p), reference
  y1r = 0, so e = -y1 and e' = -y1' (Eq. 16);
- u = the normalized feedback u_fb of Eq. 24 (dimensionless), hence alpha in m/s^2 per unit of u,
  K_p in 1/s^2 and K_d in 1/s.
Derivatives: Eq. 15 with C = 1.5, once for y1' and applied twice for y1'' (§4.2).
F-hat (Eq. 14): F[k] = y1''[k] - alpha[k] u[k-1], u[k-1] being the feedback actually applied at the
previous sample: the observed previous command (Observation.u_applied_prev, after the loop's angle
and rate limits and whatever the loop sent instead) minus the previous feedforward
(controllers.filters.PreviousFeedback), so a saturated or substituted command does not wind up the
estimate.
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

from controllers.family_params import IPDParams, MFCParams, SAMFCParams
from controllers.filters import PreviousFeedback, RepeatedDerivative
from controllers.interface import ControllerBase, Observation, Setup
from controllers.sampling import CONTROL_PERIOD_S
from controllers.vehicle_params import VehicleParams


class MFCController(ControllerBase):
    """Batched second-order iPD (Eq. 16), parameters controllers.family_params.MFCParams."""

    def __init__(self, setup: Setup, vehicle: VehicleParams, n: int = 1, dt_s: float = CONTROL_PERIOD_S) -> None:
        super().__init__(setup, n, dt_s)
        p = self._init_params(setup)
        self.kp, self.kd = p.kp, p.kd
        self._deriv = RepeatedDerivative(2, p.c, dt_s, shape=n)
        self._u_prev = PreviousFeedback(n)
        self._alpha_arr = np.full(n, getattr(self, "alpha", np.nan))  # MFC's constant alpha, per vehicle

    def _init_params(self, setup: Setup) -> IPDParams:
        p = setup.params_of(MFCParams)
        self.alpha = p.alpha
        return p

    def alpha_at(self, v_x_mps: np.ndarray) -> np.ndarray:
        return self._alpha_arr

    def reset(self) -> None:
        self._deriv.reset()
        self._u_prev.reset()
        self.diagnostics = {}

    def step(self, obs: Observation) -> np.ndarray:
        y1 = obs.e_y_preview_m
        d1, d2 = self._deriv.step(y1)
        alpha = self.alpha_at(obs.v_x_mps)
        f_hat = d2 - alpha * self._u_prev.step(obs.u_applied_prev, obs.u_ff)  # Eq. 14
        # Eq. 16 / 18 with y1r = 0: e = -y1, e' = -y1'
        u = (-f_hat - self.kp * y1 - self.kd * d1) / alpha
        np.minimum(np.maximum(u, -1.0, out=u), 1.0, out=u)  # (np.clip is several times slower)
        self.diagnostics = {"mfc_f_hat": f_hat, "mfc_alpha": alpha}
        return u


class SAMFCController(MFCController):
    """SAMFC (Eqs. 17, 18), parameters controllers.family_params.SAMFCParams."""

    def _init_params(self, setup: Setup) -> IPDParams:
        p = setup.params_of(SAMFCParams)
        self.alpha0, self.vx0_mps, self.k_alpha = p.alpha0, p.vx0_mps, p.k_alpha
        return p

    def alpha_at(self, v_x_mps: np.ndarray) -> np.ndarray:
        """Eq. 17."""
        return self.alpha0 + self.k_alpha * np.maximum(np.asarray(v_x_mps) - self.vx0_mps, 0.0)
