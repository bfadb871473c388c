"""From a localized pose to the controllers' Observation (shared by the lockstep simulation and the
real-time loop, so both feed the controllers exactly the same quantities)."""

from __future__ import annotations

import numpy as np

from controllers.geometry import FAST_WINDOW_M, Path, TrackingErrors, feedforward, tracking_errors
from controllers.interface import Observation
from controllers.state_estimate import lateral_speed_estimate
from controllers.vehicle_params import VehicleParams

AHEAD_SAMPLES = 32
"""Curvature samples ahead in an Observation (>= the longest MPC horizon of Table 3, 21)."""


def observe(
    path: Path,
    params: VehicleParams,
    x_m: np.ndarray,
    y_m: np.ndarray,
    psi_rad: np.ndarray,
    v_mps: np.ndarray,
    yaw_rate_radps: np.ndarray,
    preview_m: np.ndarray,
    s_guess: np.ndarray | None,
    dt_s: float,
    ahead_samples: int = AHEAD_SAMPLES,
    fast_window_m: float | None = FAST_WINDOW_M,
) -> tuple[Observation, TrackingErrors]:
    """Errors at the CoG and the preview point (Fig. 2), the feedforward of Eq. 25 at the preview
    point's curvature, the measured error rates, and the curvature along the path ahead.

    e_y_rate = v_y cos(e_psi) + v_x sin(e_psi), e_psi_rate = r - kappa * s_dot with
    s_dot = (v_x cos e_psi - v_y sin e_psi) / (1 - kappa e_y): the Frenet kinematics of the CoG,
    v_y from ``lateral_speed_estimate`` (the car measures no lateral speed). ``ahead_samples`` is
    the length of the curvature profile (a caller whose controllers do not read it may ask for 1);
    ``fast_window_m`` the projections' narrow first search (controllers.geometry.tracking_errors).
    """
    v = np.maximum(np.asarray(v_mps, dtype=float), 0.0)
    r = np.asarray(yaw_rate_radps, dtype=float)
    err = tracking_errors(path, x_m, y_m, psi_rad, preview_m, s_guess=s_guess, fast_window_m=fast_window_m)
    u_ff = feedforward(err.kappa_preview_1pm, params.wheelbase_m, params.steering_ratio,
                       params.max_steering_wheel_angle_rad)
    vy = lateral_speed_estimate(params, v, r)
    c, s = np.cos(err.e_psi_rad), np.sin(err.e_psi_rad)
    s_dot = (v * c - vy * s) / np.maximum(1.0 - err.kappa_1pm * err.e_y_cog_m, 0.1)
    ahead = path.curvature_at(err.s_m[:, None] + (v * dt_s)[:, None] * np.arange(ahead_samples)[None, :])
    obs = Observation(
        e_y_cog_m=err.e_y_cog_m, e_y_preview_m=err.e_y_preview_m, e_psi_rad=err.e_psi_rad,
        e_y_rate_mps=vy * c + v * s, e_psi_rate_radps=r - err.kappa_1pm * s_dot, v_x_mps=v, v_y_mps=vy,
        yaw_rate_radps=r, kappa_1pm=err.kappa_1pm, kappa_preview_1pm=err.kappa_preview_1pm,
        kappa_ahead_1pm=ahead, u_ff=u_ff, dt_s=dt_s)
    return obs, err
