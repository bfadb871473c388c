"""Issue #17 items 6 and 7 through the CAN simulator: a vehicle file whose steering limits exceed the
gate's hard bounds and a controller that saturates the rate limit every cycle, at real time (the
issue saw the gate block the stack's own command, "rate: 7.03 rad/s above 6.98", at ``--speedup 2``
because the limiter assumed 50 ms per cycle; jittered and sped-up timestamps are covered exactly
in tests/vehicle_io/test_safety_gate.py; here the real loop's jitter on a real clock: a faster clock shrinks
the 100 ms CAN timeouts below what a loaded machine keeps, as tests/latctl/test_fault_reactions.py says).

The vehicle (plausible for a TOML: 12 rad of wheel angle, 17 rad/s of rate) is wider than the hard
bounds of vehicle_io.safety_gate (480 deg, 500 deg/s, 30 % of it from 40 m/s). The stub's u_fb is
+1 for ``RAMP_STEPS`` steps (the command rides the rate limit up to the angle cap: 8.38 rad at
0.44 rad a cycle), -1 as long (back down), then +1 and -1 on alternate cycles (every cycle's command
moves by the full rate step). Expected, from the contract:
- the gate blocks nothing: the limiter steps on the same cycle timestamps with the same (capped)
  limits, so no rate-saturated command is judged over-rate (item 7);
- every STEER_CMD the EPS accepted is within the hard angle bound (the EPS reference, truth), and
  every command sent moved at most the hard rate times its cycle interval (item 6): the EPS's own
  limits come from the same wide vehicle file, so the gate is the only thing that bounds them.
"""

from __future__ import annotations

import numpy as np
import pytest

import latctl.stack as stack_mod
from controllers.interface import ControllerWrapper
from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.demo_runs import run_virtual_demo
from reference.trajectories import get_trajectory
from sim.steering_ecu import SteerMode
from vehicle_io.safety_gate import HARD_ANGLE_MARGIN_RAD, HARD_MAX_SW_ANGLE_RAD, HARD_MAX_SW_RATE_RADPS

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # real-time drives with injected faults

WIDE = default_vehicle().with_(max_steering_wheel_angle_rad=12.0, max_steering_wheel_rate_radps=17.0)
SPEEDUP = 1.0
T_MAX = 8.0
RAMP_STEPS = 22


class _BangBang(ControllerWrapper):
    """u_fb = +1 (RAMP_STEPS), -1 (RAMP_STEPS), then +1, -1, ... (one per step while engaged)."""

    def __init__(self, inner) -> None:
        super().__init__(inner)
        self.steps = 0

    @property
    def diagnostics(self):
        return {}

    def step(self, obs):
        u = self.inner.step(obs)
        self.steps += 1
        if self.steps <= 2 * RAMP_STEPS:
            return np.full_like(u, 1.0 if self.steps <= RAMP_STEPS else -1.0)
        return np.full_like(u, 1.0 if self.steps % 2 else -1.0)


@pytest.fixture(scope="module")
def drive():
    made: list[_BangBang] = []
    real = stack_mod.make_controller

    def make(*a, **k):
        made.append(_BangBang(real(*a, **k)))
        return made[-1]

    mp = pytest.MonkeyPatch()
    mp.setattr(stack_mod, "make_controller", make)
    try:
        demo = run_virtual_demo(get_trajectory("T1"), get_setup("pid-1"), WIDE, speedup=SPEEDUP, seed=2,
                                t_max_s=T_MAX)
    finally:
        mp.undo()
    return demo, made[0]


def test_the_gate_blocks_none_of_the_rate_saturated_commands(drive):
    demo, ctrl = drive
    res, gate = demo.result, demo.stack.loop.gate
    assert ctrl.steps > 50, "the stub hardly ran: the drive did not stay engaged"
    assert sum(gate.violations.values()) == 0, (gate.violations, gate.last_violation)
    assert not any("safety_gate" in d["reason"] for d in res.disengagements), res.disengagements
    eng = res.engaged
    steps = np.abs(np.diff(res.sw_angle_cmd_rad))[eng[1:] & eng[:-1]]
    dt = np.diff(res.t_s)[eng[1:] & eng[:-1]]
    v = res.v_mps[1:][eng[1:] & eng[:-1]]
    hard = HARD_MAX_SW_RATE_RADPS * np.clip(1.0 - 0.7 * (v - 10.0) / 30.0, 0.3, 1.0)
    capped = np.abs(res.sw_angle_cmd_rad[1:][eng[1:] & eng[:-1]]) >= gate.max_angle_rad - 1e-6
    assert capped.any(), "the ramp never reached the angle cap"
    assert np.mean(steps[~capped] >= 0.9 * hard[~capped] * dt[~capped]) > 0.8, "the command should ride the rate limit"
    assert np.all(steps <= hard * dt + HARD_ANGLE_MARGIN_RAD + 1e-9), "a command moved faster than the hard bound"


def test_the_eps_never_received_an_angle_beyond_the_hard_bound(drive):
    demo, _ = drive
    truth = demo.node.truth()
    active = truth.steer_mode == SteerMode.ACTIVE
    assert active.sum() > 100
    assert np.abs(truth.sw_ref_rad[active]).max() <= HARD_MAX_SW_ANGLE_RAD + HARD_ANGLE_MARGIN_RAD
    assert demo.stack.loop.gate.max_angle_rad <= HARD_MAX_SW_ANGLE_RAD < WIDE.max_steering_wheel_angle_rad
