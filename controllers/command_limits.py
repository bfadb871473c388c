"""Steering command limits applied after Eq. 24: maximum angle and a speed-scheduled maximum rate.

Used unchanged by the lockstep simulation and the real-time loop.
"""

from __future__ import annotations

import numpy as np

from controllers.elementwise import ARRAY_OPS, Ops, clip, ops_for
from controllers.vehicle_params import VehicleParams


def max_rate_radps(params: VehicleParams, v_mps, ops: Ops | None = None):
    """Speed-scheduled steering-wheel rate limit: full rate up to 10 m/s, falling linearly to 30 % at 40 m/s.

    The same steering-wheel rate gives a lateral jerk that grows with v^2; a schedule keeps it humane
    at speed (in the spirit of ISO 11270 / openpilot's angle-rate limits). Arrays or floats.
    """
    ops = ops or ops_for(v_mps)
    if ops is ARRAY_OPS:
        v_mps = np.asarray(v_mps, dtype=float)
    return params.max_steering_wheel_rate_radps * clip(1.0 - 0.7 * (v_mps - 10.0) / 30.0, 0.3, 1.0, ops)


def limit_command(params: VehicleParams, sw_angle_cmd_rad, sw_angle_prev_rad, v_mps, dt_s: float):
    """Clip a steering-wheel angle command to +-delta_max and its change to the scheduled rate.

    Arrays, or plain floats (the 20 Hz loop) with the same arithmetic."""
    ops = ops_for(sw_angle_cmd_rad, sw_angle_prev_rad, v_mps)
    if ops is ARRAY_OPS:
        sw_angle_cmd_rad = np.asarray(sw_angle_cmd_rad, dtype=float)
        sw_angle_prev_rad = np.asarray(sw_angle_prev_rad, dtype=float)
    d_max = params.max_steering_wheel_angle_rad
    cmd = clip(sw_angle_cmd_rad, -d_max, d_max, ops)
    step = max_rate_radps(params, v_mps, ops) * dt_s
    return sw_angle_prev_rad + clip(cmd - sw_angle_prev_rad, -step, step, ops)
