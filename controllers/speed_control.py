"""Longitudinal speed controller that tracks a planned speed profile through an acceleration request.

The paper's longitudinal loop is decoupled from the lateral one (§6.1); this PI with the profile's
acceleration as feedforward is only there to make the vehicle follow the planned speed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.elementwise import column, columns, is_one_pose, kernel


@kernel
def _speed_one(v_ref, a_ff, v, integral, kp, ki, integral_limit, dt_s):
    """(a_req, integral) of SpeedController.step for one vehicle."""
    err = v_ref - v
    integral = np.minimum(np.maximum(integral + ki * err * dt_s, -integral_limit), integral_limit)
    # Held at standstill but asked to move: a negative integral (left from braking) must not keep
    # the car parked.
    if v < 0.3 and v_ref > 0.0:
        integral = np.maximum(integral, 0.0)
    return a_ff + kp * err + integral, integral


@kernel
def _speed_batch(v_ref, a_ff, v, integral, kp, ki, integral_limit, dt_s):
    a_req, new_integral = np.empty_like(v), np.empty_like(v)
    for k in range(v.shape[0]):
        a_req[k], new_integral[k] = _speed_one(v_ref[k], a_ff[k], v[k], integral[k], kp, ki, integral_limit, dt_s)
    return a_req, new_integral


@kernel
def _look_ahead(s, v, s_m, closed):
    """Where SpeedPlan.reference reads the profile: 1 m + 0.5 s ahead (modulo a closed lap)."""
    s_look = s + 1.0 + 0.5 * v
    if closed:
        s_first = s_m[0]
        s_look = s_first + (s_look - s_first) % (s_m[s_m.shape[0] - 1] - s_first)
    return s_look


@kernel
def _reference_from_profile(s, v, v_plan, a_plan, s_stop):
    """(v_ref, a_ff) from the profile's speed and acceleration at the look-ahead point."""
    v_ref = np.maximum(v_plan, 1.0) if s < s_stop else 0.0
    return v_ref, 0.0 if a_plan < 0.0 and v <= v_ref else a_plan


@kernel
def _reference_one(s, v, s_m, speed_mps, accel_mps2, s_stop, closed):
    s_look = _look_ahead(s, v, s_m, closed)
    return _reference_from_profile(s, v, np.interp(s_look, s_m, speed_mps), np.interp(s_look, s_m, accel_mps2),
                                   s_stop)


@kernel
def _reference_batch(s, v, s_m, speed_mps, accel_mps2, s_stop, closed):
    s_look = np.empty_like(s)
    for k in range(s.shape[0]):
        s_look[k] = _look_ahead(s[k], v[k], s_m, closed)
    # One np.interp of the array: numba's per-element np.interp allocates, 15 times the cost.
    v_plan, a_plan = np.interp(s_look, s_m, speed_mps), np.interp(s_look, s_m, accel_mps2)
    v_ref, a_ff = np.empty_like(s), np.empty_like(s)
    for k in range(s.shape[0]):
        v_ref[k], a_ff[k] = _reference_from_profile(s[k], v[k], v_plan[k], a_plan[k], s_stop)
    return v_ref, a_ff


@kernel
def _track_one(s, v, s_m, speed_mps, accel_mps2, s_stop, closed, integral, kp, ki, integral_limit, dt_s):
    """SpeedPlan.reference then SpeedController.step for one vehicle, in one call: (a_req, integral)."""
    v_ref, a_ff = _reference_one(s, v, s_m, speed_mps, accel_mps2, s_stop, closed)
    return _speed_one(v_ref, a_ff, v, integral, kp, ki, integral_limit, dt_s)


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

    def track(self, plan: SpeedPlan, s_m, v_mps, dt_s: float):
        """``step`` on ``plan.reference(s_m, v_mps)``: the acceleration request at arc lengths s and
        speeds v ((n,) arrays, or floats for n = 1: then one compiled call)."""
        if is_one_pose(s_m, v_mps):
            a_req, self.integral[0] = _track_one(float(s_m), float(v_mps), *plan.profile(), float(self.integral[0]),
                                                 *self._gains(dt_s))
            return a_req
        v_ref, a_ff = plan.reference(s_m, v_mps)
        return self.step(v_ref, a_ff, v_mps, dt_s)

    def _gains(self, dt_s: float) -> tuple[float, float, float, float]:
        return float(self.kp_1ps), float(self.ki_1ps2), float(self.integral_limit_mps2), float(dt_s)

    def step(self, v_ref_mps, a_ff_mps2, v_mps, dt_s: float):
        """The acceleration request: (n,) arrays, or floats for a controller of n = 1."""
        gains = self._gains(dt_s)
        if is_one_pose(v_ref_mps, a_ff_mps2, v_mps):
            a_req, self.integral[0] = _speed_one(float(v_ref_mps), float(a_ff_mps2), float(v_mps),
                                                 float(self.integral[0]), *gains)
            return a_req
        (v_ref, a_ff, v), shape = columns(v_ref_mps, a_ff_mps2, v_mps)
        a_req, self.integral = _speed_batch(v_ref, a_ff, v, column(self.integral, len(v)), *gains)
        return a_req.reshape(shape)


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
    # Derived in __post_init__ (not arguments, not compared, not shown):
    _accel: np.ndarray = field(init=False, repr=False, compare=False)  # the profile's d(v^2/2)/ds [m/s^2]

    def __post_init__(self) -> None:
        for name in ("s_m", "speed_mps"):  # the kernels' one array form
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.float64))
        object.__setattr__(self, "closed", bool(self.closed))
        object.__setattr__(self, "_accel", np.gradient(0.5 * self.speed_mps * self.speed_mps, self.s_m))
        if self.closed:
            object.__setattr__(self, "end_tolerance_m", -np.inf)

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1] - self.s_m[0])

    def profile(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, bool]:
        """What the reference kernels read: s, speed, acceleration, the arc length the car stops
        from (never on a closed lap), closed."""
        s_stop = float(self.s_m[-1]) - self.end_tolerance_m
        return self.s_m, self.speed_mps, self._accel, s_stop, self.closed

    def reference(self, s_m: np.ndarray | float,
                  v_mps: np.ndarray | float) -> tuple[np.ndarray | float, np.ndarray | float]:
        """(v_ref, a_ff) at arc lengths s for speeds v (arrays, or floats).

        The profile is read a little ahead (1 m + 0.5 s) so the car leaves standstill, with a 1 m/s
        creep floor until the end; braking feedforward only while faster than the reference, or the
        plan's deceleration into the final stop would park the car short of the end.
        """
        consts = self.profile()
        if is_one_pose(s_m, v_mps):
            return _reference_one(float(s_m), float(v_mps), *consts)
        (s, v), shape = columns(s_m, v_mps)
        v_ref, a_ff = _reference_batch(s, v, *consts)
        return v_ref.reshape(shape), a_ff.reshape(shape)
