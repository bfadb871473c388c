"""From a localized pose to the controllers' Observation (shared by the lockstep simulation and the
real-time loop, so both feed the controllers exactly the same quantities)."""

from __future__ import annotations

import numpy as np

from controllers.elementwise import ARRAY_OPS, FLOAT_OPS, Ops, first_float
from controllers.geometry import FAST_WINDOW_M, Path, TrackingErrors, feedforward, tracking_errors_point
from controllers.interface import Observation
from controllers.sampling import AHEAD_SAMPLES
from controllers.state_estimate import lateral_speed_estimate
from controllers.vehicle_params import VehicleParams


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
    Poses are (N,) arrays; one pose may come as floats or (1,) arrays and is computed on floats
    (the same formulas, controllers.elementwise); the Observation holds arrays either way.
    """
    if type(x_m) is float or np.shape(x_m) == (1,):  # one pose (the 20 Hz loop): the same formulas on floats
        x, y, psi, v, r, d_p = (first_float(a) for a in (x_m, y_m, psi_rad, v_mps, yaw_rate_radps, preview_m))
        v, g = max(v, 0.0), None if s_guess is None else first_float(s_guess)
        errs, rates = _observe_point(path, params, x, y, psi, v, r, d_p, g, fast_window_m, FLOAT_OPS)
        err = TrackingErrors(*(np.array([e]) for e in errs))
        e_y_rate, e_psi_rate, vy, u_ff = (np.array([q]) for q in rates)
        v, r = np.array([v]), np.array([r])
    else:
        x = np.asarray(x_m, dtype=float)
        v = np.maximum(np.asarray(v_mps, dtype=float), 0.0)
        r = np.asarray(yaw_rate_radps, dtype=float)
        preview = np.broadcast_to(np.asarray(preview_m, dtype=float), x.shape)
        errs, (e_y_rate, e_psi_rate, vy, u_ff) = _observe_point(
            path, params, x, np.asarray(y_m, dtype=float), np.asarray(psi_rad, dtype=float), v, r, preview, s_guess,
            fast_window_m, ARRAY_OPS)
        err = TrackingErrors(*errs)
    if ahead_samples == 1:  # the curvature at s itself: the projection's
        ahead = err.kappa_1pm[:, None]
    else:
        ahead = path.curvature_at(err.s_m[:, None] + (v * dt_s)[:, None] * np.arange(ahead_samples)[None, :])
    obs = Observation(
        e_y_cog_m=err.e_y_cog_m, e_y_preview_m=err.e_y_preview_m, e_psi_rad=err.e_psi_rad,
        e_y_rate_mps=e_y_rate, e_psi_rate_radps=e_psi_rate, v_x_mps=v, v_y_mps=vy,
        yaw_rate_radps=r, kappa_1pm=err.kappa_1pm, kappa_preview_1pm=err.kappa_preview_1pm,
        kappa_ahead_1pm=ahead, u_ff=u_ff,
        u_applied_prev=np.full(np.shape(v), u_applied_prev, dtype=float), dt_s=dt_s)
    return obs, err


def _observe_point(path: Path, params: VehicleParams, x, y, psi, v, r, preview, s_guess, fast_window_m, ops: Ops):
    """The errors (TrackingErrors' field order) and (e_y rate, e_psi rate, v_y, u_ff): arrays or floats."""
    errs = tracking_errors_point(path, x, y, psi, preview, s_guess, fast_window_m=fast_window_m, ops=ops)
    _, e_y, e_psi, kappa, _, _, kappa_preview, _ = errs
    u_ff = feedforward(kappa_preview, params.wheelbase_m, params.steering_ratio, params.max_steering_wheel_angle_rad,
                       ops)
    vy = lateral_speed_estimate(params, v, r)
    c, s = ops.cos(e_psi), ops.sin(e_psi)
    s_dot = (v * c - vy * s) / ops.maximum(1.0 - kappa * e_y, 0.1)
    return errs, (vy * c + v * s, r - kappa * s_dot, vy, u_ff)
