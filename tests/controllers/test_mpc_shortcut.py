"""The MPC's exact shortcut (controllers.mpc: the unconstrained minimiser, where it is feasible, is
the QP's optimum) against independent solves of the same QP: OSQP at tight tolerance with
polishing, and scipy's Cholesky solve / SLSQP; on random problems and on the problems a closed-loop
run of NLMPC-3 on T5 really poses."""

from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp

from controllers.interface import ControllerWrapper, Observation, Setup
from controllers.mpc import OSQP_SOLVED, MPCController
from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from tests.support.observation import observation

VEH = default_vehicle()
TS = 0.05
K_AHEAD = 32
TIGHT = {"eps_abs": 1e-11, "eps_rel": 1e-11, "max_iter": 200000, "check_termination": 1, "polishing": True}


def _random_obs(rng: np.random.Generator, n: int, scale: float) -> Observation:
    f = lambda lo, hi: rng.uniform(lo, hi, n)  # noqa: E731
    ka = np.cumsum(rng.normal(0.0, 0.002, (n, K_AHEAD)), axis=1) + rng.uniform(-0.02, 0.02, (n, 1))
    u_ff = np.clip(VEH.steering_ratio / VEH.max_steering_wheel_angle_rad * np.arctan(VEH.wheelbase_m * ka[:, 0]), -1, 1)
    return observation(
        n, e_y_cog_m=scale * f(-1, 1), e_y_preview_m=f(-1, 1), e_psi_rad=scale * f(-0.05, 0.05),
        e_y_rate_mps=scale * f(-0.5, 0.5), e_psi_rate_radps=scale * f(-0.05, 0.05), v_x_mps=f(2, 30),
        v_y_mps=f(-1, 1), yaw_rate_radps=f(-1, 1), kappa_1pm=ka[:, 0], kappa_preview_1pm=ka[:, 0],
        kappa_ahead_1pm=ka, u_ff=u_ff, u_applied_prev=u_ff + f(-0.05, 0.05), dt_s=TS,
    )  # fmt: skip


def _osqp_solve(p: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """One QP, min 0.5 z'Pz + q'z, l <= [I; D] z <= u, solved from scratch at tight tolerance."""
    hc = len(q)
    a = sp.csc_matrix(np.vstack([np.eye(hc), np.eye(hc) - np.eye(hc, k=-1)]))
    s = osqp.OSQP()
    s.setup(sp.csc_matrix(np.triu(p)), q, a, lower, upper, verbose=False, **TIGHT)
    res = s.solve(raise_error=False)
    assert res.info.status_val == OSQP_SOLVED
    return res.x


def _slsqp_solve(p, q, lower, upper, x0) -> np.ndarray:
    hc = len(q)
    a = np.vstack([np.eye(hc), np.eye(hc) - np.eye(hc, k=-1)])
    res = scipy.optimize.minimize(lambda z: 0.5 * z @ p @ z + q @ z, x0, jac=lambda z: p @ z + q, method="SLSQP",
                                  constraints=[{"type": "ineq", "fun": lambda z: np.concatenate([a @ z - lower,
                                                                                                  upper - a @ z]),
                                                "jac": lambda z: np.vstack([a, -a])}],
                                  options={"ftol": 1e-15, "maxiter": 500})
    return res.x


def _check_step(ctl: MPCController, atol: float) -> tuple[int, int]:
    """The plan of the last step against independent solves of its QP; (shortcut, total) counts."""
    qp, short = ctl.last_qp, ctl.diagnostics["mpc_shortcut"]
    for i in range(ctl.n):
        ref = _osqp_solve(qp.p[i], qp.q[i], qp.lower[i], qp.upper[i])
        if short[i]:
            # an exact optimum: equal to the tight OSQP solve, to Cholesky, and strictly the plan applied
            np.testing.assert_allclose(ctl.plan[i], ref, rtol=0, atol=atol)
            np.testing.assert_allclose(ctl.plan[i], scipy.linalg.cho_solve(scipy.linalg.cho_factor(qp.p[i]), -qp.q[i]),
                                       rtol=0, atol=1e-10)
        else:
            # sent to OSQP: the unconstrained minimiser really violates a constraint
            z = scipy.linalg.solve(qp.p[i], -qp.q[i], assume_a="pos")
            az = np.concatenate([z, np.diff(z, prepend=0.0)])
            assert np.any((az < qp.lower[i]) | (az > qp.upper[i]))
            assert np.any(np.abs(np.concatenate([ref, np.diff(ref, prepend=0.0)]) - np.r_[qp.lower[i], qp.upper[i]]
                                 .reshape(2, -1)).min(axis=0) < 1e-7)  # some bound is active at the optimum
    return int(short.sum()), ctl.n


@pytest.mark.parametrize("scale", [0.01, 0.3, 3.0])
def test_shortcut_equals_independent_solves_on_random_problems(scale: float) -> None:
    rng = np.random.default_rng(int(scale * 100))
    setup = Setup("nlmpc-t", "nlmpc", {"hp": 21, "hc": 3, "w_du": 1858.4721}, 0.078, 0.175)
    ctl = MPCController(setup, VEH, n=40, dt_s=TS, osqp_settings=TIGHT)
    short = total = 0
    for _ in range(3):
        ctl.step(_random_obs(rng, 40, scale))
        a, b = _check_step(ctl, atol=1e-8)
        short, total = short + a, total + b
    if scale == 0.01:
        assert short > 0
    if scale == 3.0:
        assert short < total


def test_shortcut_plan_equals_slsqp_and_osqp_only_controller() -> None:
    """Same observations to a shortcut controller and an OSQP-only one (tight): equal plans, and a
    third, independent solver (SLSQP) agrees on every QP."""
    rng = np.random.default_rng(4)
    setup = Setup("nlmpc-t", "nlmpc", {"hp": 13, "hc": 4, "w_du": 680.1664}, 0.234, 0.175)
    fast = MPCController(setup, VEH, n=30, dt_s=TS, osqp_settings=TIGHT)
    slow = MPCController(setup, VEH, n=30, dt_s=TS, osqp_settings=TIGHT, shortcut=False)
    for scale in (0.05, 0.5, 2.0):
        obs = _random_obs(rng, 30, scale)
        np.testing.assert_allclose(fast.step(obs), slow.step(obs), rtol=0, atol=1e-7)
        np.testing.assert_allclose(fast.plan, slow.plan, rtol=0, atol=1e-7)
        qp = fast.last_qp
        for i in range(30):
            ref = _slsqp_solve(qp.p[i], qp.q[i], qp.lower[i], qp.upper[i], fast.plan[i])
            np.testing.assert_allclose(fast.plan[i], ref, rtol=0, atol=1e-6)
    assert not slow.diagnostics["mpc_shortcut"].any()


class _Checked(ControllerWrapper):
    """A controller proxy that checks every step of the wrapped MPC against independent solves."""

    def __init__(self, inner: MPCController) -> None:
        super().__init__(inner)
        self.inner: MPCController = inner
        self.short = self.total = 0

    def step(self, obs: Observation) -> np.ndarray:
        u = self.inner.step(obs)
        a, b = _check_step(self.inner, atol=1e-7)
        self.short, self.total = self.short + a, self.total + b
        return u


@pytest.mark.parametrize("w_du", [1858.4721, 300.0])
def test_shortcut_on_closed_loop_problems(w_du: float) -> None:
    """NLMPC-3 (Table 3's rate weight) and a far more aggressive weight that makes the bounds bind."""
    import dataclasses

    from reference.trajectories import get_trajectory
    from sim.closed_loop import Group, simulate_groups
    from sim.variants import sample_variants

    base = get_setup("nlmpc-3")
    setup = dataclasses.replace(base, params={**base.params, "w_du": w_du})
    ctl = _Checked(MPCController(setup, VEH, n=6, dt_s=TS))
    res = simulate_groups(get_trajectory("T5"), [Group(setup, sample_variants(6, 3), ctl)], t_max_s=12.0,
                          initial_offset_m=1.5, record=False)
    assert res.max_abs_e_y_m.max() > 1.4
    assert ctl.short > 0
    if w_du < 1000.0:
        assert ctl.short < ctl.total
    assert ctl.inner.shortcut_fraction == pytest.approx(ctl.short / ctl.total)
    print(f"shortcut fraction, w_du {w_du}, T5 with a 1.5 m offset, 12 s: {ctl.short / ctl.total:.3f}")
