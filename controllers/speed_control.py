"""Longitudinal speed controller that tracks a planned speed profile through an acceleration request.

The paper's longitudinal loop is decoupled from the lateral one (§6.1); this PI with the profile's
acceleration as feedforward is only there to make the vehicle follow the planned speed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.elementwise import FLOAT_OPS, clip, ops_for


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

    def step(self, v_ref_mps, a_ff_mps2, v_mps, dt_s: float):
        """The acceleration request: (n,) arrays, or floats for a controller of n = 1."""
        ops = ops_for(v_ref_mps, a_ff_mps2, v_mps)
        integral: float | np.ndarray
        if ops is FLOAT_OPS:
            integral = float(self.integral[0])
        else:
            v_ref_mps, a_ff_mps2, v_mps = np.asarray(v_ref_mps), np.asarray(a_ff_mps2), np.asarray(v_mps)
            integral = self.integral
        err = v_ref_mps - v_mps
        lim = self.integral_limit_mps2
        integral = clip(integral + self.ki_1ps2 * err * dt_s, -lim, lim, ops)
        # Held at standstill but asked to move: a negative integral (left from braking) must not keep
        # the car parked.
        parked = (v_mps < 0.3) & (v_ref_mps > 0.0)
        integral = ops.where(parked, ops.maximum(integral, 0.0), integral)
        if ops is FLOAT_OPS:
            self.integral[0] = integral
        else:
            self.integral = np.asarray(integral)  # already an array: the annotation's union narrowed
        return a_ff_mps2 + self.kp_1ps * err + integral


@dataclass(frozen=True)
class SpeedPlan:
    """A planned speed profile along a path's arc length, and the reference the speed loop tracks."""

    s_m: np.ndarray
    speed_mps: np.ndarray
    end_tolerance_m: float = 1.0
    """Within this distance of the path's end the car is told to stop (open paths)."""
    closed: bool = False
    """A circuit driven lap after lap: the (periodic) profile is read modulo the lap length, the car
    never stops, and ``end_tolerance_m`` becomes -inf so no end-of-path check fires."""
    _accel: np.ndarray = field(init=False, repr=False, compare=False)  # d(v^2/2)/ds, set in __post_init__

    def __post_init__(self) -> None:
        object.__setattr__(self, "_accel", np.gradient(0.5 * self.speed_mps * self.speed_mps, self.s_m))
        if self.closed:
            object.__setattr__(self, "end_tolerance_m", -np.inf)

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1] - self.s_m[0])

    def reference(self, s_m: np.ndarray | float, v_mps: np.ndarray | float
                  ) -> tuple[np.ndarray | float, np.ndarray | float]:
        """(v_ref, a_ff) at arc lengths s for speeds v (arrays, or floats).

        The profile is read a little ahead (1 m + 0.5 s) so the car leaves standstill, with a 1 m/s
        creep floor until the end; braking feedforward only while faster than the reference, or the
        plan's deceleration into the final stop would park the car short of the end.
        """
        ops = ops_for(s_m, v_mps)
        s_look = s_m + 1.0 + 0.5 * v_mps
        if self.closed:
            s_first = float(self.s_m[0])
            s_look = s_first + (s_look - s_first) % self.length_m
        v_ref: float | np.ndarray = np.interp(s_look, self.s_m, self.speed_mps)
        a_ff: float | np.ndarray = np.interp(s_look, self.s_m, self._accel)
        if ops is FLOAT_OPS:
            v_ref, a_ff = float(v_ref), float(a_ff)
        v_ref = ops.where(s_m < float(self.s_m[-1]) - self.end_tolerance_m, ops.maximum(v_ref, 1.0), 0.0)
        a_ff = ops.where((a_ff < 0.0) & (v_mps <= v_ref), 0.0, a_ff)
        return v_ref, a_ff
