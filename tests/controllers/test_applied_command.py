"""The previous applied command reaches the controllers (Observation.u_applied_prev): the MFC's
F-hat (Eq. 14) and the MPC's first move follow the observed command, not a copy of the limiter;
both loops fill it with what they really sent."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.command_limits import max_rate_radps
from controllers.interface import Observation
from controllers.registry import get_setup, make_controller
from controllers.vehicle_params import default_vehicle

VEH = default_vehicle()
TS = 0.05


def _obs(y1: float, u_ff: float, u_applied_prev: float, vx: float = 8.0) -> Observation:
    a = lambda x: np.array([float(x)])  # noqa: E731
    return Observation(
        e_y_cog_m=a(y1), e_y_preview_m=a(y1), e_psi_rad=a(0.01), e_y_rate_mps=a(0.1), e_psi_rate_radps=a(0.0),
        v_x_mps=a(vx), v_y_mps=a(0.0), yaw_rate_radps=a(0.0), kappa_1pm=a(0.0), kappa_preview_1pm=a(0.0),
        kappa_ahead_1pm=np.zeros((1, 32)), u_ff=a(u_ff), u_applied_prev=a(u_applied_prev), dt_s=TS,
    )  # fmt: skip


@pytest.mark.parametrize("name", ["mfc-2", "samfc-2"])
def test_the_mfc_state_follows_the_observed_command(name):
    """Two identical MFCs see the same errors; at step 3 one is told the loop sent another command
    (a gate substitution, delta = 0.2 of delta_max). Eq. 14/16 give u[k] = u_app[k-1] - u_ff[k-1]
    - (y1'' + K_d y1' + K_p y1) / alpha: its u_fb moves by exactly delta, its F-hat by -alpha delta,
    and from the next step on (both told the same command again) the two agree: nothing of the
    controller's own command is kept, there is no second limiter inside."""
    a, b = (make_controller(get_setup(name), VEH, 1) for _ in range(2))
    ys, uffs = [0.30, 0.31, 0.305, 0.29, 0.27, 0.26], [0.0, 0.01, 0.02, 0.02, 0.015, 0.0]
    applied, delta = 0.0, 0.2
    for k, (y, uff) in enumerate(zip(ys, uffs, strict=True)):
        told = applied + (delta if k == 3 else 0.0)
        ua, ub = a.step(_obs(y, uff, applied))[0], b.step(_obs(y, uff, told))[0]
        if k == 3:
            alpha = a.diagnostics["mfc_alpha"][0]
            assert ub - ua == pytest.approx(delta, abs=1e-12)
            assert b.diagnostics["mfc_f_hat"][0] - a.diagnostics["mfc_f_hat"][0] == pytest.approx(-alpha * delta,
                                                                                                rel=1e-9)
        else:
            assert ua == ub
        applied = float(np.clip(uff + ua, -1, 1))  # a loop without a binding rate limit


def test_the_mpc_first_move_starts_from_the_observed_command():
    """After a step that planned a total near u_ff + u0, the loop reports another command (the gate
    sent the measured wheel, 0.5 of delta_max): the next total lies within one sample's rate of the
    observed command (the rate bound of the first move, controllers.mpc), here at the bound since
    the plan wants to go back; told its own total instead, it moves freely."""
    ctl, ref = (make_controller(get_setup("nlmpc-1"), VEH, 1) for _ in range(2))
    first = _obs(0.4, 0.05, 0.0)
    u0 = ctl.step(first)[0]
    assert ref.step(first)[0] == u0
    own_total = 0.05 + u0
    r = float(max_rate_radps(VEH, 8.0)) * TS / VEH.max_steering_wheel_angle_rad
    nxt = _obs(0.39, 0.05, 0.5)
    total = 0.05 + ctl.step(nxt)[0]
    assert abs(total - 0.5) <= r * (1 + 1e-12)
    # the rate bound is active (it wants to go back), to OSQP's accuracy (eps 1e-5; 1e-4 is 0.25 % of r)
    assert total == pytest.approx(0.5 - r, abs=1e-4)
    free = 0.05 + ref.step(dataclasses.replace(nxt, u_applied_prev=np.array([own_total])))[0]
    assert abs(free - own_total) <= r * (1 + 1e-12) and abs(free - total) > 0.5 * r


def test_the_lockstep_reports_its_previous_limited_command():
    """sim.closed_loop fills u_applied_prev with the previous step's limited command / delta_max
    (its recorded sw_angle_ref_rad), zero (a centred wheel) at the start."""
    from reference.trajectories import get_trajectory
    from sim.closed_loop import Group, simulate_groups
    from sim.vehicle import VehicleVariants

    seen = []
    ctl = make_controller(get_setup("mfc-1"), VEH, 2)
    inner_step = ctl.step

    def spy(obs):
        seen.append(obs.u_applied_prev.copy())
        return inner_step(obs)

    ctl.step = spy
    res = simulate_groups(get_trajectory("T4"), [Group(get_setup("mfc-1"), VehicleVariants.nominal(VEH, 2), ctl)],
                          vehicle=VEH, t_max_s=20.0)
    seen = np.array(seen)
    assert np.all(seen[0] == 0.0)
    np.testing.assert_array_equal(seen[1:], res.sw_angle_ref_rad[: len(seen) - 1] / VEH.max_steering_wheel_angle_rad)
    assert np.abs(seen).max() > 0.01  # T4 turns within 20 s: the check saw real commands


@pytest.mark.slow  # a 3 s real-time drive
def test_the_car_loop_reports_what_it_sent_from_the_engagement_on():
    """The CAN loop (one-process demo in virtual time, noisy sensors, so the engagement cycle and the
    wheel's noise there are deterministic): each step's u_applied_prev is the previous
    cycle's STEER_CMD angle / delta_max. At the engagement the previous cycle was disengaged and
    sent the measured wheel (nonzero with sensor noise): the controller sees it. MFC-1 (K_p = 0,
    filters primed: y1' = y1'' = 0 at the first sample, no feedback applied yet) asks for u_fb = 0
    there (Eqs. 14, 16), and the next step is told what the loop sent instead of u_ff + u_fb: the
    command slewed from the wheel (controllers.filters.PreviousFeedback)."""
    from latctl.virtual_time import run_virtual_time
    from reference.trajectories import get_trajectory

    seen: list[tuple[float, float]] = []

    def on_stack(loop):
        inner_step = loop.ctrl.step

        def spy(obs):
            seen.append((loop.clock.now(), float(obs.u_applied_prev[0])))
            return inner_step(obs)

        loop.ctrl.step = spy

    res = run_virtual_time(get_trajectory("T1"), get_setup("mfc-1"), VEH, seed=2, t_max_s=3.0,
                           on_loop=on_stack).drive
    eng = np.flatnonzero(res.engaged)
    assert len(eng) > 10 and len(seen) == len(eng)
    d_max = VEH.max_steering_wheel_angle_rad
    got = np.array([u for _, u in seen])
    np.testing.assert_array_equal(got, res.sw_angle_cmd_rad[eng - 1] / d_max)
    first = eng[0]
    assert not res.engaged[first - 1]
    assert res.sw_angle_cmd_rad[first - 1] == res.sw_angle_meas_rad[first - 1] != 0.0  # it followed the wheel
    assert got[0] == res.sw_angle_meas_rad[first - 1] / d_max and res.u_fb[first] == 0.0
    assert got[1] == res.sw_angle_cmd_rad[first] / d_max
