"""Steering command limits applied after Eq. 24: maximum angle and a speed-scheduled maximum rate.

Used unchanged by the lockstep simulation and the real-time loop.
"""

from __future__ import annotations

import numpy as np

from controllers.vehicle_params import VehicleParams


def max_rate_radps(params: VehicleParams, v_mps) -> np.ndarray:
    """Speed-scheduled steering-wheel rate limit: full rate up to 10 m/s, falling linearly to 30 % at 40 m/s.

    The same steering-wheel rate gives a lateral jerk that grows with v^2; a schedule keeps it humane
    at speed (in the spirit of ISO 11270 / openpilot's angle-rate limits).
    """
    scale = np.clip(1.0 - 0.7 * (np.asarray(v_mps, dtype=float) - 10.0) / 30.0, 0.3, 1.0)
    return params.max_steering_wheel_rate_radps * scale


def limit_command(params: VehicleParams, sw_angle_cmd_rad, sw_angle_prev_rad, v_mps, dt_s: float) -> np.ndarray:
    """Clip a steering-wheel angle command to +-delta_max and its change to the scheduled rate."""
    cmd = np.clip(np.asarray(sw_angle_cmd_rad, dtype=float), -params.max_steering_wheel_angle_rad,
                  params.max_steering_wheel_angle_rad)
    step = max_rate_radps(params, v_mps) * dt_s
    return np.asarray(sw_angle_prev_rad) + np.clip(cmd - np.asarray(sw_angle_prev_rad), -step, step)
