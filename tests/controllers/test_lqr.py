"""LQR gains against an independent DARE solve; interpolation, state estimation and output scaling."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from controllers.interface import Observation, Setup
from controllers.linear_model import continuous_matrices
from controllers.lqr import LQRController
from controllers.vehicle_params import default_vehicle

VEH = default_vehicle()
TS = 0.05
PARAMS = {"q1": 0.002, "q2": 0.0002, "q3": 0.001, "q4": 0.0002, "n_lqr": 6.158}
SETUP = Setup(name="lqr-test", kind="lqr", params=PARAMS)


def _reference_gain(vx: float, q: list[float]) -> np.ndarray:
    a, b, _ = continuous_matrices(VEH, vx)
    ad, bd, *_ = scipy.signal.cont2discrete(
        (a[0], b[0][:, None], np.eye(4), np.zeros((4, 1))), TS, method="zoh"
    )
    qm, r = np.diag(q), np.eye(1)
    p = scipy.linalg.solve_discrete_are(ad, bd, qm, r)
    return np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad).ravel()


def _obs(n: int, e_y: float, e_psi: float, vx: float) -> Observation:
    full = lambda x: np.full(n, float(x))  # noqa: E731
    return Observation(
        e_y_cog_m=full(e_y), e_y_preview_m=full(e_y), e_psi_rad=full(e_psi), e_y_rate_mps=full(99.0),
        e_psi_rate_radps=full(99.0), v_x_mps=full(vx), v_y_mps=full(0.0), yaw_rate_radps=full(0.0),
        kappa_1pm=full(0.0), kappa_preview_1pm=full(0.0), kappa_ahead_1pm=np.zeros((n, 5)), u_ff=full(0.0),
        u_applied_prev=full(0.0), dt_s=TS,
    )  # fmt: skip


@pytest.mark.parametrize("vx", [1.0, 5.5, 12.0, 20.0, 33.5, 40.0])
@pytest.mark.parametrize("setup_q", [[0.002, 0.0002, 0.001, 0.0002], [0.001, 0.0002, 0.001, 0.0001]])
def test_grid_gains_equal_scipy_dare(vx: float, setup_q: list[float]) -> None:
    params = dict(PARAMS, q1=setup_q[0], q2=setup_q[1], q3=setup_q[2], q4=setup_q[3])
    ctl = LQRController(Setup("t", "lqr", params), VEH, n=1, dt_s=TS)
    i = int(np.flatnonzero(np.isclose(ctl.speed_grid_mps, vx))[0])
    np.testing.assert_allclose(ctl.table[i], _reference_gain(vx, setup_q), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ctl.gains(np.array([vx]))[0], ctl.table[i], rtol=1e-12)


def test_gain_interpolation_between_grid_points() -> None:
    ctl = LQRController(SETUP, VEH, n=4, dt_s=TS)
    v = np.array([1.25, 7.25, 18.1, 29.9])
    k = ctl.gains(v)
    q = [PARAMS[f"q{j}"] for j in range(1, 5)]
    for vi, ki in zip(v, k, strict=True):
        lo = np.searchsorted(ctl.speed_grid_mps, vi) - 1
        v_lo, v_hi = ctl.speed_grid_mps[lo], ctl.speed_grid_mps[lo + 1]
        w = (vi - v_lo) / (v_hi - v_lo)
        np.testing.assert_allclose(ki, (1 - w) * ctl.table[lo] + w * ctl.table[lo + 1], rtol=1e-12)
        exact = _reference_gain(vi, q)
        assert np.max(np.abs(ki - exact) / np.abs(exact)) < 1e-3
    # outside the grid the gains are clamped, never extrapolated
    np.testing.assert_allclose(ctl.gains(np.array([0.2, 55.0])), ctl.table[[0, -1]], rtol=1e-12)


def test_step_uses_filtered_derivatives_and_scales_to_normalized_action() -> None:
    ctl = LQRController(SETUP, VEH, n=2, dt_s=TS)
    vx = 12.0
    k = _reference_gain(vx, [PARAMS[f"q{j}"] for j in range(1, 5)])
    scale = VEH.steering_ratio / VEH.max_steering_wheel_angle_rad
    n_f = PARAMS["n_lqr"]
    seq = [(0.5, 0.02), (0.45, 0.018), (0.38, 0.011)]
    dy = dpsi = 0.0
    prev = seq[0]
    for e_y, e_psi in seq:
        # Eq. 10, C = N: y[k] = (x[k]-x[k-1])/(N T_s) + (N-1)/N y[k-1]; primed on the first sample
        dy = (e_y - prev[0]) / (n_f * TS) + (n_f - 1) / n_f * dy
        dpsi = (e_psi - prev[1]) / (n_f * TS) + (n_f - 1) / n_f * dpsi
        prev = (e_y, e_psi)
        u = ctl.step(_obs(2, e_y, e_psi, vx))
        expected = -(k[0] * e_y + k[1] * dy + k[2] * e_psi + k[3] * dpsi) * scale
        np.testing.assert_allclose(u, expected, rtol=1e-7)  # 1e-7: grid point 12.0 is exact, DARE tol
    assert np.all(u < 0.0)  # left of the path -> steer right


def test_output_is_clipped() -> None:
    ctl = LQRController(SETUP, VEH, n=1, dt_s=TS)
    assert ctl.step(_obs(1, 200.0, 0.0, 10.0))[0] == -1.0


def test_closed_loop_model_is_stable_over_the_grid() -> None:
    ctl = LQRController(SETUP, VEH, n=1, dt_s=TS)
    for v, k in zip(ctl.speed_grid_mps, ctl.table, strict=True):
        a, b, _ = continuous_matrices(VEH, v)
        ad, bd, *_ = scipy.signal.cont2discrete((a[0], b[0][:, None], np.eye(4), np.zeros((4, 1))), TS)
        assert np.max(np.abs(np.linalg.eigvals(ad - bd @ k[None, :]))) < 1.0


def test_gains_equal_python_control_dlqr() -> None:
    """The DARE solved with scipy directly (the core install has no python-control) gives the gains
    python-control's ``dlqr`` gave before (it is a test reference now, in the dev extra)."""
    control = pytest.importorskip("control")
    from controllers.linear_model import discretize
    from controllers.lqr import DEFAULT_SPEED_GRID_MPS, gain_table

    q = np.array([PARAMS[k] for k in ("q1", "q2", "q3", "q4")])
    model = discretize(VEH, DEFAULT_SPEED_GRID_MPS, TS)
    ref = [np.asarray(control.dlqr(model.a[i], model.b[i][:, None], np.diag(q), np.eye(1))[0]).ravel()
           for i in range(len(DEFAULT_SPEED_GRID_MPS))]
    np.testing.assert_allclose(gain_table(VEH, q, TS), np.array(ref), rtol=1e-9, atol=1e-12)


def test_the_doubling_dare_equals_scipys_on_random_systems() -> None:
    """dare_doubling against scipy's solve_discrete_are (QZ): 200 random stabilizable systems of
    the LQR's size, unstable ones among them, in one batch; the residual of the Riccati equation
    itself is checked too (an independent test of both)."""
    from controllers.lqr import dare_doubling

    rng = np.random.default_rng(7)
    a = rng.normal(size=(200, 4, 4)) * 0.6
    b = rng.normal(size=(200, 4, 1))
    q, r = np.diag([2e-3, 2e-4, 1e-3, 2e-4]) + 1e-6 * np.eye(4), np.eye(1)
    assert np.any(np.max(np.abs(np.linalg.eigvals(a)), axis=1) > 1.0)
    x = dare_doubling(a, b, q, r)
    for i in range(200):
        ref = scipy.linalg.solve_discrete_are(a[i], b[i], q, r)
        np.testing.assert_allclose(x[i], ref, rtol=1e-8, atol=1e-10 * np.max(np.abs(ref)))
        ai, bi, xi = a[i], b[i], x[i]
        res = ai.T @ xi @ ai - ai.T @ xi @ bi @ np.linalg.solve(r + bi.T @ xi @ bi, bi.T @ xi @ ai) + q - xi
        assert np.max(np.abs(res)) <= 1e-9 * max(1.0, np.max(np.abs(xi)))


def test_a_system_the_doubling_cannot_solve_goes_to_scipy() -> None:
    """An unstabilizable system (an unstable mode B cannot reach): the doubling does not converge and
    scipy's solver says why."""
    from controllers.lqr import dare_doubling

    a = np.diag([1.5, 0.5, 0.5, 0.5])[None]
    b = np.array([[0.0], [1.0], [0.0], [0.0]])[None]
    with pytest.raises((np.linalg.LinAlgError, ValueError)):
        dare_doubling(a, b, np.eye(4), np.eye(1))
