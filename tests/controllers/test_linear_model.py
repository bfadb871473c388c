"""Eq. 7 against independent references: the nonlinear single-track model and steady cornering."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from controllers.linear_model import continuous_matrices, discretize, steady_state_cornering
from controllers.vehicle_params import default_vehicle

VEH = default_vehicle()


def _single_track_error_dynamics(x: np.ndarray, delta: float, kappa: float, vx: float) -> np.ndarray:
    """Eqs. 1, 2, 4, 5 (F_x = 0, constant v_x) in path-error coordinates, written from scratch.

    x = [e_y, de_y/dt, e_psi, de_psi/dt] with de_y/dt = v_y cos e_psi + v_x sin e_psi and
    de_psi/dt = r - kappa*s_dot. The term -kappa * d(s_dot)/dt of d2e_psi/dt2 is a product of
    kappa and a quantity that vanishes at the origin, so it has no first-order effect and is omitted.
    """
    e_y, e_y_d, e_psi, e_psi_d = x
    m, iz = VEH.mass_kg, VEH.yaw_inertia_kgm2
    cf, cr = VEH.cornering_stiffness_front_npr, VEH.cornering_stiffness_rear_npr
    lf, lr = VEH.cog_to_front_m, VEH.cog_to_rear_m
    vy = (e_y_d - vx * np.sin(e_psi)) / np.cos(e_psi)
    s_dot = (vx * np.cos(e_psi) - vy * np.sin(e_psi)) / (1.0 - kappa * e_y)
    r = e_psi_d + kappa * s_dot
    fyf = 2 * cf * (delta - np.arctan((vy + r * lf) / vx))
    fyr = -2 * cr * np.arctan((vy - r * lr) / vx)
    vy_d = (fyf * np.cos(delta) + fyr) / m - vx * r
    r_d = (lf * fyf * np.cos(delta) - lr * fyr) / iz
    e_y_dd = vy_d * np.cos(e_psi) - vy * np.sin(e_psi) * e_psi_d + vx * np.cos(e_psi) * e_psi_d
    return np.array([e_y_d, e_y_dd, e_psi_d, r_d])


@pytest.mark.parametrize("vx", [2.0, 8.0, 19.7, 33.3])
def test_eq7_equals_linearised_single_track(vx: float) -> None:
    h = 1e-6
    f = _single_track_error_dynamics
    a_num = np.zeros((4, 4))
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = h
        a_num[:, j] = (f(dx, 0.0, 0.0, vx) - f(-dx, 0.0, 0.0, vx)) / (2 * h)
    z = np.zeros(4)
    b_num = (f(z, h, 0.0, vx) - f(z, -h, 0.0, vx)) / (2 * h)
    e_num = (f(z, 0.0, h, vx) - f(z, 0.0, -h, vx)) / (2 * h)
    a, b, e = continuous_matrices(VEH, vx)
    scale = np.abs(a_num).max()
    np.testing.assert_allclose(a[0], a_num, rtol=1e-6, atol=1e-6 * scale)
    np.testing.assert_allclose(b[0], b_num, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(e[0], e_num, rtol=1e-6, atol=1e-6 * np.abs(e_num).max())


def test_row2_col3_has_no_speed_division() -> None:
    # The printed (2Cf+2Cr)/(m v_x) would scale with 1/v_x; the right entry is speed independent.
    a, _, _ = continuous_matrices(VEH, np.array([5.0, 25.0]))
    expected = 2 * (VEH.cornering_stiffness_front_npr + VEH.cornering_stiffness_rear_npr) / VEH.mass_kg
    np.testing.assert_allclose(a[:, 1, 2], expected, rtol=1e-14)
    lf_cf = VEH.cog_to_front_m * VEH.cornering_stiffness_front_npr
    lr_cr = VEH.cog_to_rear_m * VEH.cornering_stiffness_rear_npr
    np.testing.assert_allclose(a[:, 3, 2], 2 * (lf_cf - lr_cr) / VEH.yaw_inertia_kgm2, rtol=1e-14)


@pytest.mark.parametrize("vx,kappa", [(5.0, 0.02), (15.0, -0.01), (30.0, 0.004)])
def test_steady_cornering_matches_understeer_gradient(vx: float, kappa: float) -> None:
    # Rajamani eqs. 3.12-3.13: delta_ss = L k + K_v v^2 k, e_psi_ss = -l_r k + l_f m v^2 k / (2 C_r L).
    m, L = VEH.mass_kg, VEH.wheelbase_m
    cf, cr = VEH.cornering_stiffness_front_npr, VEH.cornering_stiffness_rear_npr
    lf, lr = VEH.cog_to_front_m, VEH.cog_to_rear_m
    k_v = m * lr / (2 * cf * L) - m * lf / (2 * cr * L)
    delta, e_psi = steady_state_cornering(VEH, vx, kappa)
    assert delta == pytest.approx(L * kappa + k_v * vx**2 * kappa, rel=1e-12)
    assert e_psi == pytest.approx(-lr * kappa + lf * m * vx**2 * kappa / (2 * cr * L), rel=1e-12)


def test_zoh_matches_scipy_cont2discrete() -> None:
    speeds = np.array([1.0, 7.5, 22.0, 40.0])
    a, b, e = continuous_matrices(VEH, speeds)
    d = discretize(VEH, speeds, 0.05)
    for i in range(len(speeds)):
        bd_in = np.column_stack([b[i], e[i]])
        sys_c = (a[i], bd_in, np.eye(4), np.zeros((4, 2)))
        ad, bd, *_ = scipy.signal.cont2discrete(sys_c, 0.05, method="zoh")
        np.testing.assert_allclose(d.a[i], ad, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(d.b[i], bd[:, 0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(d.e[i], bd[:, 1], rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(d.jump[:, 3], -speeds)


def test_nonpositive_speed_is_rejected() -> None:
    with pytest.raises(ValueError, match="v_x > 0"):
        continuous_matrices(VEH, 0.0)
