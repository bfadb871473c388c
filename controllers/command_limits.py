"""Steering command limits applied after Eq. 24: maximum angle and a speed-scheduled maximum rate.

Used unchanged by the lockstep simulation and the real-time loop: written once on one command's
floats (numba kernels), run per element for arrays.
"""

from __future__ import annotations

import numpy as np

from controllers.elementwise import columns, is_one_pose, kernel
from controllers.vehicle_params import VehicleParams


@kernel
def _rate_one(v_mps, full_rate_radps):
    return full_rate_radps * np.minimum(np.maximum(1.0 - 0.7 * (v_mps - 10.0) / 30.0, 0.3), 1.0)


@kernel
def _limit_one(cmd, prev, v_mps, d_max, full_rate_radps, dt_s):
    cmd = np.minimum(np.maximum(cmd, -d_max), d_max)
    step = _rate_one(v_mps, full_rate_radps) * dt_s
    return prev + np.minimum(np.maximum(cmd - prev, -step), step)


@kernel
def _rate_batch(v_mps, full_rate_radps):
    out = np.empty_like(v_mps)
    for k in range(v_mps.shape[0]):
        out[k] = _rate_one(v_mps[k], full_rate_radps)
    return out


@kernel
def _limit_batch(cmd, prev, v_mps, d_max, full_rate_radps, dt_s):
    out = np.empty_like(cmd)
    for k in range(cmd.shape[0]):
        out[k] = _limit_one(cmd[k], prev[k], v_mps[k], d_max, full_rate_radps, dt_s)
    return out


def max_rate_radps(params: VehicleParams, v_mps):
    """Speed-scheduled steering-wheel rate limit: full rate up to 10 m/s, falling linearly to 30 % at 40 m/s.

    The same steering-wheel rate gives a lateral jerk that grows with v^2; a schedule keeps it humane
    at speed (in the spirit of ISO 11270 / openpilot's angle-rate limits). Arrays or floats.
    """
    full = float(params.max_steering_wheel_rate_radps)
    if is_one_pose(v_mps):
        return _rate_one(float(v_mps), full)
    (v,), shape = columns(v_mps)
    return _rate_batch(v, full).reshape(shape)[()]


def limit_command(params: VehicleParams, sw_angle_cmd_rad, sw_angle_prev_rad, v_mps, dt_s: float):
    """Clip a steering-wheel angle command to +-delta_max and its change to the scheduled rate.

    Arrays (broadcast together), or plain floats (the 20 Hz loop) with the same kernel."""
    consts = float(params.max_steering_wheel_angle_rad), float(params.max_steering_wheel_rate_radps), float(dt_s)
    if is_one_pose(sw_angle_cmd_rad, sw_angle_prev_rad, v_mps):
        return _limit_one(float(sw_angle_cmd_rad), float(sw_angle_prev_rad), float(v_mps), *consts)
    (cmd, prev, v), shape = columns(sw_angle_cmd_rad, sw_angle_prev_rad, v_mps)
    return _limit_batch(cmd, prev, v, *consts).reshape(shape)[()]
