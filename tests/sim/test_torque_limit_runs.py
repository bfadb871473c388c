"""The torque-limited steering substep (sim.vehicle_kernels.steer_substep) against an independent
per-part integration, and the bank's sine against the bank angle.

The reference below rebuilds Eq. 6 with the PD of §5.1.1 from the vehicle's parameters and steps a
torque-limited substep part by part with scipy's expm for each part: the linear PD's ZOH where the
PD's torque is within the limit at the part's start, else the open-loop column with the limited
torque held (sim.vehicle.PARTS_PER_FAST_TIME_CONSTANT). The kernel takes runs of the PD's parts in
one step (sim.vehicle.PD_RUN_PARTS); the results must agree to rounding (1e-9 relative), since
after leaving the limit the overdamped PD's torque relaxes monotonically on its slow pole.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from controllers.vehicle_params import default_vehicle
from sim import vehicle_kernels as vk
from sim.vehicle import PD_RUN_PARTS, BatchVehicle, VehicleState, VehicleVariants


def _reference_substep(params, substep_s: float, parts: int, torque_max: float, sw: float, sw_rate: float,
                       ref: float, ref_rate: float, t_sa: float) -> tuple[float, float]:
    j, kp, kd, b = params.column_inertia_kgm2, params.pd_kp_nm_per_rad, params.pd_kd_nms_per_rad, \
        params.column_damping_nmspr
    tau = substep_s / parts
    pd = np.zeros((5, 5))  # state [delta, rate], inputs [delta_ref, delta_ref', T_sa]
    pd[0, 1] = 1.0
    pd[1, :] = [-kp / j, -(kd + b) / j, kp / j, kd / j, -1.0 / j]
    open_loop = np.zeros((3, 3))  # state [delta, rate], input T_c - T_sa
    open_loop[0, 1], open_loop[1, 1], open_loop[1, 2] = 1.0, -b / j, 1.0 / j
    e_pd, e_open = expm(pd * tau), expm(open_loop * tau)
    x = np.array([sw, sw_rate])
    for _ in range(parts):
        torque = kp * (ref - x[0]) + kd * (ref_rate - x[1])
        if abs(torque) <= torque_max:
            x = e_pd[:2] @ np.array([x[0], x[1], ref, ref_rate, t_sa])
        else:
            x = e_open[:2] @ np.array([x[0], x[1], math.copysign(torque_max, torque) - t_sa])
    return float(x[0]), float(x[1])


@pytest.fixture(scope="module")
def realistic_vehicle() -> BatchVehicle:
    p = default_vehicle()
    vehicle = BatchVehicle(p, VehicleVariants.nominal(p, 1))
    vehicle.reset(VehicleState.zeros(1))
    return vehicle


def test_a_torque_limited_substep_equals_the_part_by_part_reference(realistic_vehicle) -> None:
    v = realistic_vehicle
    p = v._params_array()  # noqa: SLF001 - the kernel's own inputs
    params = default_vehicle()
    assert p[vk.N_RUN] == PD_RUN_PARTS > 1 and p[vk.N_MICRO] > 2 * PD_RUN_PARTS
    rng = np.random.default_rng(7)
    saturated = 0
    for _ in range(60):
        sw, sw_rate = rng.uniform(-0.5, 0.5), rng.uniform(-2.0, 2.0)
        ref, ref_rate, t_sa = sw + rng.uniform(-0.3, 0.3), rng.uniform(-1.0, 1.0), rng.uniform(-3.0, 3.0)
        saturated += abs(p[vk.PD_KP] * (ref - sw) + p[vk.PD_KD] * (ref_rate - sw_rate)) > p[vk.TORQUE_MAX]
        got = vk.steer_substep(sw, sw_rate, ref, ref_rate, t_sa, v._steer_phi, v._steer_gamma, v._sat, p)  # noqa: SLF001
        want = _reference_substep(params, v.substep_s, int(p[vk.N_MICRO]), p[vk.TORQUE_MAX], sw, sw_rate, ref,
                                  ref_rate, t_sa)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert saturated > 40  # the draws exercise the torque-limited path, not only the plain ZOH


def test_runs_of_parts_change_the_substep_only_by_rounding(realistic_vehicle) -> None:
    """The same substeps with runs switched off (N_RUN = 1: every part its own step)."""
    v = realistic_vehicle
    p = v._params_array().copy()  # noqa: SLF001
    single = p.copy()
    single[vk.N_RUN] = 1.0
    rng = np.random.default_rng(8)
    for _ in range(200):
        args = (rng.uniform(-0.5, 0.5), rng.uniform(-2.0, 2.0), rng.uniform(-0.6, 0.6), rng.uniform(-1.0, 1.0),
                rng.uniform(-3.0, 3.0))
        runs = vk.steer_substep(*args, v._steer_phi, v._steer_gamma, v._sat, p)  # noqa: SLF001
        parts = vk.steer_substep(*args, v._steer_phi, v._steer_gamma, v._sat, single)  # noqa: SLF001
        np.testing.assert_allclose(runs, parts, rtol=1e-11, atol=1e-14)


def test_the_bank_sine_is_the_sine_of_the_bank_angle() -> None:
    for cross, cap in ((0.025, 0.08), (-0.03, 0.05), (0.0, 0.12)):
        for superelevation in np.linspace(-0.2, 0.2, 81):
            assert vk.bank_sine(cross, cap, superelevation) == pytest.approx(
                math.sin(vk.bank_angle(cross, cap, superelevation)), rel=1e-15, abs=1e-17)
