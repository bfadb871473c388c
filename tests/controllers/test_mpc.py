"""LTV MPC (§4.5): OSQP plans against an independent solve of the same problem, written out here."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.optimize
import scipy.signal

from controllers.command_limits import max_rate_radps
from controllers.interface import Observation, Setup
from controllers.linear_model import continuous_matrices
from controllers.mpc import OSQP_SOLVED, MPCController
from controllers.vehicle_params import default_vehicle
from tests.support.observation import observation

VEH = default_vehicle()
TS = 0.05
K_AHEAD = 32
TIGHT = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "check_termination": 1}


def _ff(kappa):
    return np.clip(VEH.steering_ratio / VEH.max_steering_wheel_angle_rad * np.arctan(VEH.wheelbase_m * kappa), -1, 1)


def _random_obs(rng: np.random.Generator, n: int = 1, scale: float = 1.0, u_applied_prev=0.0) -> Observation:
    f = lambda lo, hi: rng.uniform(lo, hi, n)  # noqa: E731
    # a smooth curvature profile ahead: two clothoid pieces
    k0, k1, k2 = rng.uniform(-0.03, 0.03, (3, n))
    t = np.linspace(0.0, 1.0, K_AHEAD)[None, :]
    ka = np.where(t < 0.5, k0[:, None] + (k1 - k0)[:, None] * 2 * t, k1[:, None] + (k2 - k1)[:, None] * (2 * t - 1))
    return observation(
        n, e_y_cog_m=scale * f(-1, 1), e_y_preview_m=f(-9, 9), e_psi_rad=scale * f(-0.05, 0.05),
        e_y_rate_mps=scale * f(-0.5, 0.5), e_psi_rate_radps=scale * f(-0.05, 0.05), v_x_mps=f(3, 30),
        v_y_mps=f(-9, 9), yaw_rate_radps=f(-9, 9), kappa_1pm=ka[:, 0], kappa_preview_1pm=ka[:, 0],
        kappa_ahead_1pm=ka, u_ff=_ff(ka[:, 0]), u_applied_prev=np.full(n, u_applied_prev), dt_s=TS,
    )  # fmt: skip


def _reference_plan(ctl: MPCController, obs: Observation, u_prev: float, total_prev: float) -> np.ndarray:
    """The problem of controllers/mpc.py's docstring, simulated step by step and solved by SLSQP."""
    hp, hc, w = ctl.hp, ctl.hc, ctl.w_du
    v_obs = float(obs.v_x_mps[0])
    v = max(v_obs, 1.0)
    a, b, e = continuous_matrices(VEH, v)
    sysc = (a[0], np.column_stack([b[0], e[0]]), np.eye(4), np.zeros((4, 2)))
    ad, bde, *_ = scipy.signal.cont2discrete(sysc, TS, method="zoh")
    bd, ed = bde[:, 0] * VEH.max_steering_wheel_angle_rad / VEH.steering_ratio, bde[:, 1]
    d_p = ctl.preview.d_p0_m + v_obs * ctl.preview.t_p_s
    ka = obs.kappa_ahead_1pm[0]
    idx = np.arange(K_AHEAD)
    u_ff = np.array([float(obs.u_ff[0])] + [_ff(np.interp(i + d_p / (v * TS), idx, ka)) for i in range(1, hp)])
    x0 = np.array([obs.e_y_cog_m[0], obs.e_y_rate_mps[0], obs.e_psi_rad[0], obs.e_psi_rate_radps[0]])
    r = float(max_rate_radps(VEH, v_obs)) * TS / VEH.max_steering_wheel_angle_rad

    def u_fb(z):
        return np.array([z[min(i, hc - 1)] for i in range(hp)])

    def cost(z):
        x, j, u = x0.copy(), 0.0, u_fb(z)
        for i in range(hp):
            x = ad @ x + bd * (u_ff[i] + u[i]) + ed * ka[i] + np.array([0, 0, 0, -v]) * (ka[i + 1] - ka[i])
            j += (x[0] + d_p * x[2]) ** 2
        prev = np.concatenate([[u_prev], z[:-1]])
        return j + w * np.sum((z - prev) ** 2)

    def ineq(z):
        tot = u_ff[:hc] + z
        tot_prev = np.concatenate([[total_prev], tot[:-1]])
        return np.concatenate([1 - tot, 1 + tot, 1 - z, 1 + z, r - (tot - tot_prev), r + (tot - tot_prev)])

    best = None
    for z0 in (np.zeros(hc), np.full(hc, -total_prev)):
        res = scipy.optimize.minimize(
            cost, z0, method="SLSQP", constraints=[{"type": "ineq", "fun": ineq}],
            options={"ftol": 1e-15, "maxiter": 1000},
        )  # fmt: skip
        if best is None or res.fun < best.fun:
            best = res
    assert np.all(ineq(best.x) > -1e-9)
    return best.x


@pytest.mark.parametrize(
    "hp,hc,w,d_p0,t_p", [(11, 3, 15.0, 0.0, 0.0), (13, 4, 26.08, 0.234, 0.2), (21, 3, 43.11, 0.078, 0.4)]
)
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("shortcut", [True, False])
def test_plan_matches_independent_solve(hp: int, hc: int, w: float, d_p0: float, t_p: float, seed: int,
                                        shortcut: bool) -> None:
    rng = np.random.default_rng(seed)
    setup = Setup("nlmpc-t", "nlmpc", {"hp": hp, "hc": hc, "w_du": w}, d_p0, t_p)
    ctl = MPCController(setup, VEH, n=1, dt_s=TS, osqp_settings=TIGHT, shortcut=shortcut)
    u_prev = total_prev = 0.0  # after a reset: no feedback applied yet, a centred wheel
    for _ in range(2):  # the second step starts from a nonzero previous move and command
        obs = _random_obs(rng, scale=0.3, u_applied_prev=total_prev)
        ref = _reference_plan(ctl, obs, u_prev, total_prev)
        u = ctl.step(obs)
        assert ctl.diagnostics["mpc_status"][0] == OSQP_SOLVED
        np.testing.assert_allclose(ctl.plan[0], ref, atol=1e-4)
        u_prev, total_prev = float(u[0]), float(obs.u_ff[0] + u[0])


def test_unconstrained_plan_is_the_least_squares_solution() -> None:
    # tiny errors: no bound is active, so the plan is the minimiser of the quadratic cost (KKT = normal eqs.)
    rng = np.random.default_rng(7)
    setup = Setup("nlmpc-t", "nlmpc", {"hp": 13, "hc": 4, "w_du": 26.08}, 0.234, 0.0)
    ctl = MPCController(setup, VEH, n=1, dt_s=TS, osqp_settings=TIGHT)
    obs = _random_obs(rng, scale=0.002)
    obs = dataclasses.replace(obs, kappa_ahead_1pm=np.zeros((1, K_AHEAD)), u_ff=np.zeros(1))
    ctl.step(obs)
    qp = ctl.last_qp
    d = np.eye(4) - np.eye(4, k=-1)
    az = np.concatenate([ctl.plan[0], d @ ctl.plan[0]])
    assert np.all((qp.lower[0] + 1e-6 < az) & (az < qp.upper[0] - 1e-6))  # no bound active
    # the cost is J(z) = |y_free + Gamma z|^2 + w |D z|^2 (u_prev = 0): solve it by lstsq
    m = np.vstack([qp.gamma[0], np.sqrt(26.08) * d])
    rhs = -np.concatenate([qp.y_free[0], np.zeros(4)])
    z_ls = np.linalg.lstsq(m, rhs, rcond=None)[0]
    np.testing.assert_allclose(ctl.plan[0], z_ls, atol=1e-6)
    np.testing.assert_allclose(ctl.plan[0], _reference_plan(ctl, obs, 0.0, 0.0), atol=1e-4)


def _check_constraints(obs: Observation, u: np.ndarray, total_prev: np.ndarray) -> np.ndarray:
    total = obs.u_ff + u
    r = max_rate_radps(VEH, obs.v_x_mps) * TS / VEH.max_steering_wheel_angle_rad
    assert np.all(np.abs(u) <= 1.0 + 1e-12)
    assert np.all(np.abs(total) <= 1.0 + 1e-12)
    assert np.all(np.abs(total - total_prev) <= r + 1e-12)
    return total


@pytest.mark.parametrize("max_iter", [200, 1])
def test_constraints_hold_in_closed_sequences_and_with_fallback(max_iter: int) -> None:
    rng = np.random.default_rng(11)
    setup = Setup("nlmpc-t", "nlmpc", {"hp": 21, "hc": 3, "w_du": 43.11}, 0.078, 0.0)
    ctl = MPCController(setup, VEH, n=4, dt_s=TS, osqp_settings={"max_iter": max_iter})
    total_prev = np.zeros(4)
    fallbacks = osqp_calls = 0
    for _ in range(60):
        obs = _random_obs(rng, n=4, scale=3.0)  # large errors: the bounds bind
        obs = Observation(**{**obs.__dict__, "u_applied_prev": total_prev})
        u = ctl.step(obs)
        total_prev = _check_constraints(obs, u, total_prev)
        fallbacks += int(ctl.diagnostics["mpc_fallback"].sum())
        osqp_calls += int((~ctl.diagnostics["mpc_shortcut"]).sum())
        assert np.all((ctl.diagnostics["mpc_status"] != OSQP_SOLVED) == ctl.diagnostics["mpc_fallback"])
    assert osqp_calls > 120  # the bounds bind in most steps
    if max_iter == 1:
        assert fallbacks == osqp_calls


def test_fallback_applies_the_shifted_previous_plan() -> None:
    rng = np.random.default_rng(5)
    setup = Setup("nlmpc-t", "nlmpc", {"hp": 13, "hc": 4, "w_du": 26.08}, 0.0, 0.0)
    ctl = MPCController(setup, VEH, n=1, dt_s=TS, shortcut=False)  # the fallback is OSQP's
    obs = _random_obs(rng, scale=0.2)
    obs = dataclasses.replace(obs, v_x_mps=np.array([8.0]))
    ctl.step(obs)
    assert not ctl.diagnostics["mpc_fallback"][0]
    plan = ctl.plan[0].copy()
    for s in ctl._solvers:
        s.update_settings(max_iter=1)
    # same operating point, feedforward consistent with the previous move so the shifted move is feasible
    obs2 = Observation(**{**obs.__dict__, "u_applied_prev": obs.u_ff + plan[0]})
    u = ctl.step(obs2)
    assert ctl.diagnostics["mpc_fallback"][0]
    assert ctl.diagnostics["mpc_status"][0] != OSQP_SOLVED
    assert ctl.diagnostics["mpc_iterations"][0] == 1
    np.testing.assert_allclose(ctl.plan[0], np.concatenate([plan[1:], plan[-1:]]), atol=1e-15)
    assert u[0] == pytest.approx(plan[1], abs=1e-15)


def test_sign_left_of_path_steers_right() -> None:
    setup = Setup("nlmpc-t", "nlmpc", {"hp": 11, "hc": 3, "w_du": 15.0}, 0.0, 0.0)
    ctl = MPCController(setup, VEH, n=1, dt_s=TS)
    z = np.zeros(1)
    obs = Observation(
        e_y_cog_m=np.array([0.5]), e_y_preview_m=np.array([0.5]), e_psi_rad=z, e_y_rate_mps=z, e_psi_rate_radps=z,
        v_x_mps=np.array([10.0]), v_y_mps=z, yaw_rate_radps=z, kappa_1pm=z, kappa_preview_1pm=z,
        kappa_ahead_1pm=np.zeros((1, K_AHEAD)), u_ff=z, u_applied_prev=z, dt_s=TS,
    )  # fmt: skip
    assert ctl.step(obs)[0] < 0.0


def test_bad_horizons_are_rejected() -> None:
    with pytest.raises(ValueError, match=r"hc must be a whole number in 1..hp = 3 \(got 4\)"):
        MPCController(Setup("x", "nlmpc", {"hp": 3, "hc": 4, "w_du": 1.0}), VEH)


def test_batch_equals_single_vehicle_controllers() -> None:
    rng = np.random.default_rng(21)
    setup = Setup("nlmpc-t", "nlmpc", {"hp": 13, "hc": 4, "w_du": 26.08}, 0.234, 0.3)
    batch = MPCController(setup, VEH, n=3, dt_s=TS)
    singles = [MPCController(setup, VEH, n=1, dt_s=TS) for _ in range(3)]
    for _ in range(5):
        obs = _random_obs(rng, n=3, scale=0.5)
        u = batch.step(obs)
        for i, ctl in enumerate(singles):
            one = obs.take(slice(i, i + 1))
            np.testing.assert_allclose(ctl.step(one), u[i : i + 1], rtol=0, atol=1e-12)
            np.testing.assert_array_equal(ctl.diagnostics["mpc_iterations"], batch.diagnostics["mpc_iterations"][i])


def test_curvature_lookahead_interpolates_and_clamps_like_np_interp() -> None:
    rng = np.random.default_rng(2)
    setup = Setup("nlmpc-t", "nlmpc", {"hp": 21, "hc": 3, "w_du": 1.0}, 0.0, 0.0)
    ctl = MPCController(setup, VEH, n=3, dt_s=TS)
    ka = rng.normal(size=(3, 8))
    shift = np.array([0.0, 2.5, 6.7])  # the last runs past the 8 samples: held at the end
    got = ctl._ahead(ka, shift.copy(), 5)
    for i in range(3):
        np.testing.assert_allclose(got[i], np.interp(shift[i] + np.arange(5), np.arange(8), ka[i]), rtol=1e-14)


def test_discrete_model_table_matches_expm():
    """The per-step ZOH model is read from a speed table; it must equal scipy's expm of Eq. 7."""
    import scipy.linalg

    from controllers.registry import get_setup, make_controller

    c = make_controller(get_setup("nlmpc-3"), VEH, 1, 0.05)
    v = np.random.default_rng(3).uniform(1.0, 50.0, 200)
    g0, g_inv_v, g_v2 = c._gen_terms
    ref = scipy.linalg.expm(g0 + g_inv_v / v[:, None, None] + g_v2 * (v * v)[:, None, None])
    np.testing.assert_allclose(c.discrete_model(v), ref, rtol=0, atol=1e-6 * np.abs(ref).max())


@pytest.mark.parametrize("hp,hc", [(21, 3), (13, 4), (5, 1), (6, 6)])
def test_condensed_prediction_equals_step_by_step_simulation(hp: int, hc: int) -> None:
    """y_free and Gamma of the condensed QP against the model of the docstring stepped explicitly
    (free response, then one response per move z_j), with the controller's own ZOH matrices."""
    rng = np.random.default_rng(hp * 10 + hc)
    n = 4
    setup = Setup("nlmpc-t", "nlmpc", {"hp": hp, "hc": hc, "w_du": 3.0}, 0.1, 0.2)
    ctl = MPCController(setup, VEH, n=n, dt_s=TS)
    obs = _random_obs(rng, n=n, scale=0.5)
    qp = ctl.build_qp(obs)
    v = np.maximum(obs.v_x_mps, 1.0)
    phi = ctl.discrete_model(v)
    scale = VEH.max_steering_wheel_angle_rad / VEH.steering_ratio
    d_p = setup.preview_m(obs.v_x_mps)
    for k in range(n):
        ad, bd, ed = phi[k, :4, :4], phi[k, :4, 4] * scale, phi[k, :4, 5]
        ka = obs.kappa_ahead_1pm[k]
        u_ff = np.array([obs.u_ff[k]] + [_ff(np.interp(i + d_p[k] / (v[k] * TS), np.arange(K_AHEAD), ka))
                                         for i in range(1, hp)])
        x0 = np.array([obs.e_y_cog_m[k], obs.e_y_rate_mps[k], obs.e_psi_rad[k], obs.e_psi_rate_radps[k]])

        def outputs(z, ad=ad, bd=bd, ed=ed, ka=ka, u_ff=u_ff, x0=x0, k=k):
            x, y = x0.copy(), []
            for i in range(hp):
                g = np.array([0.0, 0.0, 0.0, -v[k]]) * (ka[i + 1] - ka[i])
                x = ad @ x + bd * (u_ff[i] + z[min(i, hc - 1)]) + ed * ka[i] + g
                y.append(x[0] + d_p[k] * x[2])
            return np.array(y)

        free = outputs(np.zeros(hc))
        np.testing.assert_allclose(qp.y_free[k], free, rtol=1e-10, atol=1e-12)
        for j in range(hc):
            col = outputs(np.eye(hc)[j]) - free
            np.testing.assert_allclose(qp.gamma[k][:, j], col, rtol=1e-9, atol=1e-12)
