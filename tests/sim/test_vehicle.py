"""The simulated vehicle against the linear single-track and physical invariants."""

import numpy as np
import pytest

from controllers.vehicle_params import GRAVITY_MPS2, default_vehicle
from sim.vehicle import DEFAULT_SUBSTEP_S, BatchVehicle, VehicleState, VehicleVariants, pacejka_lateral

P = default_vehicle().ideal()  # the paper's model of Eqs. 1-6 (the plant's effects: test_plant_effects.py)


def _car(n=1, v0=0.0, variants=None, substep_s=DEFAULT_SUBSTEP_S):
    car = BatchVehicle(P, variants if variants is not None else n, substep_s)
    st = VehicleState.zeros(car.n)
    st.v_x_mps[:] = v0
    car.reset(st)
    return car


def _hold_speed(car, sw_ref, v_target, seconds, dt=0.05):
    for _ in range(round(seconds / dt)):
        a_req = 1.0 * (v_target - car.state.v_x_mps)
        car.step(sw_ref, a_req, dt)
    return car.state


def test_steady_turn_matches_linear_understeer_gradient():
    v, road = 15.0, 0.01
    st = _hold_speed(_car(v0=v), road * P.steering_ratio, v, 30.0)
    # Linear bicycle: delta = L/R + K_us*a_y, K_us = m/L*(l_r/(2C_f) - l_f/(2C_r)), r = v/R.
    m, lf, lr, wb = P.mass_kg, P.cog_to_front_m, P.cog_to_rear_m, P.wheelbase_m
    k_us = m / wb * (lr / (2 * P.cornering_stiffness_front_npr) - lf / (2 * P.cornering_stiffness_rear_npr))
    vs = st.v_x_mps[0]
    r_lin = vs * road / (wb + k_us * vs * vs)
    assert st.yaw_rate_radps[0] == pytest.approx(r_lin, rel=0.05)
    assert abs(st.v_x_mps[0] - v) < 0.2


@pytest.mark.parametrize("mu", [0.5, 0.8, 1.17])
def test_tyre_force_saturates_at_mu_fz(mu):
    fz = 4000.0
    a4 = P.tyre_load_factor_n()[0]
    slip = np.linspace(0.0, 0.6, 20001)
    f = pacejka_lateral(slip, fz, mu, P.peak_cornering_stiffness_npr, a4, P.shape_c, P.curvature_e)
    assert f.max() == pytest.approx(mu * fz, rel=1e-4)
    assert np.all(np.abs(f) <= mu * fz * (1 + 1e-12))


def test_small_slip_stiffness_equals_table1_at_static_load():
    for fz0, a4, c in zip(P.static_tyre_load_n(), P.tyre_load_factor_n(),
                          (P.cornering_stiffness_front_npr, P.cornering_stiffness_rear_npr), strict=True):
        eps = 1e-6
        f = pacejka_lateral(np.array([eps]), fz0, 1.0, P.peak_cornering_stiffness_npr, a4, P.shape_c, P.curvature_e)
        assert f[0] / eps == pytest.approx(c, rel=1e-6)


def test_left_right_symmetric_and_zero_steer_straight():
    car = _car(n=3, v0=20.0)
    for _ in range(100):
        car.step(np.array([0.3, -0.3, 0.0]), 0.0, 0.05)
    s = car.state
    assert s.y_m[0] == pytest.approx(-s.y_m[1], rel=1e-12, abs=1e-12)
    assert s.yaw_rate_radps[0] == pytest.approx(-s.yaw_rate_radps[1], rel=1e-12)
    assert s.x_m[0] == pytest.approx(s.x_m[1], rel=1e-12)
    assert s.y_m[2] == 0.0 and s.psi_rad[2] == 0.0 and s.yaw_rate_radps[2] == 0.0


def test_standstill_start_and_stop_finite():
    car = _car(v0=0.0)
    for k in range(600):  # 10 s accelerate with steer, 20 s brake hard
        a = 2.0 if k < 200 else -6.0
        car.step(1.0, a, 0.05)
        assert np.all(np.isfinite(car.state.as_array()))
        assert car.state.v_x_mps[0] >= 0.0
    assert car.state.v_x_mps[0] == 0.0
    assert abs(car.state.yaw_rate_radps[0]) < 1e-6


def test_high_speed_steer_step_bounded():
    car = _car(v0=120 / 3.6)
    rates = []
    for _ in range(200):
        car.step(0.05, 0.3, 0.05)
        rates.append(car.state.yaw_rate_radps[0])
    rates = np.array(rates)
    assert np.all(np.isfinite(rates))
    assert np.abs(rates).max() < 0.1
    assert np.ptp(rates[-40:]) < 1e-3  # settled


def test_steering_tracks_reference_and_respects_limits():
    car = _car(v0=10.0)
    car.step(100.0, 0.0, 0.05)  # far beyond the end stop
    assert np.abs(car.state.sw_rate_radps).max() <= P.max_steering_wheel_rate_radps + 1e-12
    for _ in range(100):
        car.step(100.0, 0.0, 0.05)
    # The reference is clipped to the end stop; the PD holds it there against the aligning torque.
    assert P.max_steering_wheel_angle_rad - 0.02 < car.state.sw_angle_rad[0] <= P.max_steering_wheel_angle_rad
    car = _car(v0=10.0)
    for _ in range(60):
        car.step(0.5, 0.0, 0.05)
    # Steady state of Eq. 6 + PD: K_llp*(ref - delta) = T_sa, a few mrad at this load.
    assert car.state.sw_angle_rad[0] == pytest.approx(0.5, abs=0.01)


def test_batched_equals_single_runs():
    """One compiled kernel per vehicle (sim.vehicle_kernels): a vehicle in a batch of four equals it
    alone bit for bit."""
    var = VehicleVariants(np.array([1200.0, 1372.0, 1550.0, 1400.0]), np.array([1800.0, 1990.0, 2200.0, 2100.0]),
                          np.array([0.5, 1.0, 1.17, 0.7]), np.array([60000.0, 80157.0, 95000.0, 70000.0]))
    rng = np.random.default_rng(1)
    refs = rng.normal(0, 1.0, (120, 4))
    acc = rng.normal(0, 1.0, (120, 4))
    batch = _car(variants=var, v0=12.0)
    for k in range(120):
        batch.step(refs[k], acc[k], 0.05)
    for i in range(4):
        single = _car(variants=var.take([i]), v0=12.0)
        for k in range(120):
            single.step(refs[k, i:i + 1], acc[k, i:i + 1], 0.05)
        np.testing.assert_array_equal(single.state.as_array()[:, 0], batch.state.as_array()[:, i])


@pytest.mark.slow
def test_substep_converges_to_fine_reference():
    """The default substep agrees with a 1 ms run of a slalom to millimetres laterally."""
    out = []
    for h in (DEFAULT_SUBSTEP_S, 0.001):
        car = _car(v0=8.0, substep_s=h)
        for k in range(200):
            car.step(2.0 * np.sin(2 * np.pi * 0.5 * k * 0.05), 1.0 * (15.0 - car.state.v_x_mps), 0.05)
        out.append(car.state)
    assert abs(out[0].x_m[0] - out[1].x_m[0]) < 0.03
    assert abs(out[0].y_m[0] - out[1].y_m[0]) < 0.005
    assert abs(out[0].psi_rad[0] - out[1].psi_rad[0]) < 3e-3


def test_load_transfer_under_braking():
    car = _car(v0=20.0)
    for _ in range(20):
        car.step(0.0, -5.0, 0.05)
    f = car.last_forces
    static_front = P.mass_kg * GRAVITY_MPS2 * P.cog_to_rear_m / P.wheelbase_m
    assert f.fz_front_n[0] > static_front * 1.1
    assert f.fz_front_n[0] + f.fz_rear_n[0] == pytest.approx(P.mass_kg * GRAVITY_MPS2)


def _frictionless_car():
    """mu = 0: no tyre forces, hence no aligning torque; the steering is Eq. 6 + PD alone."""
    nom = VehicleVariants.nominal(P, 1)
    return _car(variants=VehicleVariants(nom.mass_kg, nom.yaw_inertia_kgm2, np.zeros(1),
                                         nom.peak_cornering_stiffness_npr))


def test_steering_pd_on_the_error_matches_python_control():
    import control

    j, b, kp, kd = P.column_inertia_kgm2, P.column_damping_nmspr, P.pd_kp_nm_per_rad, P.pd_kd_nms_per_rad
    plant = control.ss([[0, 1], [-kp / j, -(kd + b) / j]], [[0, 0], [kp / j, kd / j]], [[1, 0]], [[0, 0]])
    h, period = DEFAULT_SUBSTEP_S, 0.05
    per = round(period / h)
    refs = 0.1 * np.sin(2 * np.pi * 0.7 * np.arange(40) * period)  # well below the rate limit
    rates = np.diff(refs, prepend=0.0) / period
    u = np.hstack([np.vstack([np.repeat(refs, per), np.repeat(rates, per)]), np.zeros((2, 1))])
    # outputs[k] is the angle at k*h, before input k: the angle after each 50 ms step is at (i+1)*per
    expected = np.ravel(control.forced_response(control.c2d(plant, h, "zoh"), U=u).outputs)[per::per]
    car = _frictionless_car()
    got = []
    for r, w in zip(refs, rates, strict=True):
        car.step(r, 0.0, period, w)
        got.append(car.state.sw_angle_rad[0])
    np.testing.assert_allclose(got, expected, atol=1e-9)


def test_steering_reaches_a_sampled_reference_within_one_period():
    # The PD differentiates its error: on a ramp of 50 ms steps the wheel stays within half a step
    # of the latest reference (it runs slightly ahead: the P term sees the whole step at once),
    # while a derivative on the measurement alone lags by K_lld / K_llp = 0.28 s = 5.6 steps.
    step = 0.02
    refs = step * np.arange(1, 41)  # 0.4 rad/s
    lags = {}
    for with_rate in (True, False):
        car = _frictionless_car()
        prev, lag = 0.0, []
        for r in refs:
            car.step(r, 0.0, 0.05, (r - prev) / 0.05 if with_rate else 0.0)
            prev = r
            lag.append((r - car.state.sw_angle_rad[0]) / step)
        lags[with_rate] = np.array(lag)
    assert np.abs(lags[True]).max() < 0.5
    assert lags[False][-1] > 5.0
