"""Quantities the real car does not measure directly, estimated the same way in simulation and on CAN."""

from __future__ import annotations

from controllers.vehicle_params import VehicleParams


def lateral_speed_estimate(params: VehicleParams, v_x_mps, yaw_rate_radps):
    """Steady-state lateral speed at the CoG of the linear single-track for the measured yaw rate.

    v_y = r * (l_r - m l_f v_x^2 / (2 C_r L)) (Rajamani §3.2: sideslip of a steady turn); exact in
    steady cornering, a first-order estimate in transients. On arrays or on floats.
    """
    p = params
    v = v_x_mps
    return yaw_rate_radps * (
        p.cog_to_rear_m - p.mass_kg * p.cog_to_front_m * v * v / (2.0 * p.cornering_stiffness_rear_npr * p.wheelbase_m)
    )
