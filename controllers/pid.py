"""PID of §4.4: parallel form with filtered derivative (Eq. 19) on the preview-point lateral error.

Regulated error: e = y1r - y1 = -y1, y1 the lateral error at the preview point [m] (positive left,
Fig. 2). Output: the normalized feedback u_fb of Eq. 24, so K_p is per m, K_i per m s, K_d in s/m
and N_PID in 1/s. A vehicle left of the path (y1 > 0) gives e < 0 and u_fb < 0 (steer right).
Anti-windup: conditional integration (clamping, see controllers.filters.DiscretePID) against the
total command u_ff + u_fb leaving [-1, 1]. Table 3 has K_i = 0 everywhere, so it only matters for
tuned setups.
"""

from __future__ import annotations

import numpy as np

from controllers.filters import DiscretePID
from controllers.interface import Observation, Setup


class PIDController:
    """Batched PID (Eq. 19). Params: kp, ki, kd, n_pid."""

    def __init__(self, setup: Setup, n: int = 1, dt_s: float = 0.05) -> None:
        p = setup.params
        self.name = setup.name
        self.n = n
        self._pid = DiscretePID(
            float(p["kp"]), float(p.get("ki", 0.0)), float(p["kd"]), float(p["n_pid"]), dt_s, shape=n
        )
        self._e = np.zeros(n)
        self.diagnostics: dict[str, np.ndarray] = {}

    def reset(self) -> None:
        self._pid.reset()
        self.diagnostics = {}

    def step(self, obs: Observation) -> np.ndarray:
        e = np.negative(obs.e_y_preview_m, out=self._e)
        u = self._pid.step(e, u_offset=obs.u_ff)
        return np.minimum(np.maximum(u, -1.0), 1.0)
