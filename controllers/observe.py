"""From a localized pose to the controllers' Observation (shared by the lockstep simulation and the
real-time loop, so both feed the controllers exactly the same quantities)."""

from __future__ import annotations

import numpy as np

from controllers.command_limits import limit_command
from controllers.elementwise import column
from controllers.geometry import FAST_WINDOW_M, Path, TrackingErrors, observation_terms
from controllers.interface import Observation
from controllers.sampling import AHEAD_SAMPLES
from controllers.speed_control import SpeedController, SpeedPlan
from controllers.state_estimate import lateral_speed_estimate
from controllers.vehicle_params import VehicleParams, default_vehicle


def observe(
    path: Path,
    params: VehicleParams,
    x_m: np.ndarray | float,
    y_m: np.ndarray | float,
    psi_rad: np.ndarray | float,
    v_mps: np.ndarray | float,
    yaw_rate_radps: np.ndarray | float,
    preview_m: np.ndarray | float,
    s_guess: np.ndarray | float | None,
    dt_s: float,
    ahead_samples: int = AHEAD_SAMPLES,
    fast_window_m: float | None = FAST_WINDOW_M,
    *,
    u_applied_prev: np.ndarray | float,
) -> tuple[Observation, TrackingErrors]:
    """Errors at the CoG and the preview point (Fig. 2), the feedforward of Eq. 25 at the preview
    point's curvature, the measured error rates, and the curvature along the path ahead.

    e_y_rate = v_y cos(e_psi) + v_x sin(e_psi), e_psi_rate = r - kappa * s_dot with
    s_dot = (v_x cos e_psi - v_y sin e_psi) / (1 - kappa e_y): the Frenet kinematics of the CoG,
    v_y from ``lateral_speed_estimate`` (the car measures no lateral speed). ``ahead_samples`` is
    the length of the curvature profile (the controllers' Controller.profile_samples);
    ``u_applied_prev`` the previous cycle's applied total command / delta_max (a float or (N,) array);
    ``fast_window_m`` the projections' narrow first search (controllers.geometry.tracking_errors).
    Poses are (N,) arrays or one pose's floats (the 20 Hz loop); the Observation holds (N,) arrays
    either way, computed by the same kernels (controllers.elementwise).
    """
    x = column(x_m)
    n = len(x)
    v = np.maximum(column(v_mps, n), 0.0)
    r = column(yaw_rate_radps, n)
    if n == 1:  # one pose: the same formula on floats (a numpy call on a (1,) array costs ~20 times its arithmetic)
        vy = np.array([lateral_speed_estimate(params, float(v[0]), float(r[0]))])
    else:
        vy = lateral_speed_estimate(params, v, r)
    # One kernel call: the projections, u_ff, the rates and the curvature ahead (controllers.geometry).
    rows, ahead = observation_terms(path, x, column(y_m, n), column(psi_rad, n), v, vy, r, column(preview_m, n),
                                    s_guess, fast_window_m, params.steering_ratio / params.max_steering_wheel_angle_rad,
                                    params.wheelbase_m, dt_s, ahead_samples)
    err = TrackingErrors(*rows[:8])
    obs = Observation(
        e_y_cog_m=err.e_y_cog_m, e_y_preview_m=err.e_y_preview_m, e_psi_rad=err.e_psi_rad,
        e_y_rate_mps=rows[10], e_psi_rate_radps=rows[11], v_x_mps=v, v_y_mps=vy,
        yaw_rate_radps=r, kappa_1pm=err.kappa_1pm, kappa_preview_1pm=err.kappa_preview_1pm,
        kappa_ahead_1pm=err.kappa_1pm[:, None] if ahead_samples == 1 else ahead,  # samples 1: the projection's
        u_ff=rows[8], u_applied_prev=np.full(n, u_applied_prev, dtype=float), dt_s=dt_s)
    return obs, err


def warm_up() -> None:
    """Compile (or load from numba's disk cache) every kernel a cycle of the 20 Hz loop runs, with the
    loop's argument types: their first call costs ~0.5 s cached and seconds uncached, which must not
    fall into the first cycle. Called by vehicle_io.loop.ControlLoop before its first cycle; every
    later call of any batch size reuses these compilations (controllers.elementwise.column)."""
    s = np.linspace(0.0, 10.0, 11)
    path = Path(s, s, np.zeros_like(s), np.zeros_like(s), np.zeros_like(s))
    for ahead in (1, AHEAD_SAMPLES):
        observe(path, default_vehicle(), 1.0, 0.5, 0.0, 5.0, 0.0, 2.0, 1.0, 0.05, ahead, u_applied_prev=0.0)
        observe(path, default_vehicle(), 1.0, 0.5, 0.0, 5.0, 0.0, 2.0, None, 0.05, ahead, u_applied_prev=0.0)
    limit_command(default_vehicle(), 0.1, 0.0, 5.0, 0.05)
    SpeedController(1).step(5.0, 0.0, 4.0, 0.05)
    SpeedController(1).track(SpeedPlan(s, np.full_like(s, 5.0)), 1.0, 5.0, 0.05)
    SpeedPlan(s, np.full_like(s, 5.0)).reference(1.0, 5.0)
