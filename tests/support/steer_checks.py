"""Checks on the simulated steering shared by the fault-reaction tests (tests.support.steer_checks)."""

from __future__ import annotations

import numpy as np

from controllers.vehicle_params import default_vehicle
from sim.steering_ecu import SteerMode

_P = default_vehicle()
HOLD_LAG_S = _P.pd_kd_nms_per_deg / _P.pd_kp_nm_per_deg
"""Time constant of the EPS holding the wheel after it leaves ACTIVE (the PD, reference fixed)."""


def assert_wheel_ramps_out_bounded(truth, min_releases: int) -> None:
    """After every release (ACTIVE -> not), over 1 s: the wheel travels at most its release rate
    times the hold lag (x 1.5) + 0.02 rad, and never turns faster than at the release (+ 0.1 rad/s)."""
    active = truth.steer_mode == SteerMode.ACTIVE
    releases = np.flatnonzero(active[:-1] & ~active[1:]) + 1
    assert len(releases) >= min_releases
    rate = np.gradient(truth.sw_angle_rad, truth.t_s)
    for i in releases:
        t0 = truth.t_s[i]
        after = (truth.t_s >= t0) & (truth.t_s < t0 + 1.0) & ~active
        r0 = abs(rate[i])
        travel = np.abs(truth.sw_angle_rad[after] - truth.sw_angle_rad[i])
        assert travel.max() <= r0 * HOLD_LAG_S * 1.5 + 0.02, (t0, r0, travel.max())
        assert np.abs(rate[after]).max() <= r0 + 0.1, (t0, r0)
