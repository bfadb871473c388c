"""Longitudinal speed controller that tracks a planned speed profile through an acceleration request.

The paper's longitudinal loop is decoupled from the lateral one (§6.1); this PI with the profile's
acceleration as feedforward is only there to make the vehicle follow the planned speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SpeedController:
    """a_req = a_ff + k_p (v_ref - v) + k_i * integral(v_ref - v), integrator clamped (batched)."""

    n: int = 1
    kp_1ps: float = 0.8
    ki_1ps2: float = 0.15
    integral_limit_mps2: float = 1.0

    def __post_init__(self) -> None:
        self.integral = np.zeros(self.n)

    def reset(self) -> None:
        self.integral[:] = 0.0

    def step(self, v_ref_mps, a_ff_mps2, v_mps, dt_s: float) -> np.ndarray:
        err = np.asarray(v_ref_mps) - np.asarray(v_mps)
        self.integral = np.clip(self.integral + self.ki_1ps2 * err * dt_s,
                                -self.integral_limit_mps2, self.integral_limit_mps2)
        # Held at standstill but asked to move: a negative integral (left from braking) must not keep
        # the car parked.
        parked = (np.asarray(v_mps) < 0.3) & (np.asarray(v_ref_mps) > 0.0)
        self.integral = np.where(parked, np.maximum(self.integral, 0.0), self.integral)
        return np.asarray(a_ff_mps2) + self.kp_1ps * err + self.integral
