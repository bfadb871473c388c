"""Engagement on request only, and a controller's non-finite output, through the CAN simulator
(latctl.stack.run_virtual_demo at real time, as tests/latctl/test_fault_reactions.py), ``--engage button``.

One drive of T3 with pid-1; the simulated driver presses DRIVER_INPUT buttons (sim.driver_input):
engage at 1.5 s, takes the wheel (override) 3-4 s and presses engage during it (refused), engage at
5.5 s, the controller returns NaN 7.0-7.5 s, engage at 8.5 s, cancel at 10 s.

Bounds (from the contract, not from a run):
- a press reaches the stack with the first DRIVER_INPUT frame that has the button down (50 ms
  cycle), the loop takes the request in its next cycle (50 ms); the checks have passed for longer
  than the 0.3 s settle time by then, so the engagement follows within ``PRESS_LATENCY_S`` = one
  DRIVER_INPUT cycle + one loop cycle + ``SLACK_S`` (node tick and thread latency, as in
  tests/latctl/test_fault_reactions.py);
- the override disengages within one cycle + one STEER_STATUS period (tests/latctl/test_realtime.py);
  the NaN output in the cycle that computes it (+ slack for the 10 ms steps of the stub's clock);
- after each disengagement the stack stays disengaged until the next press: never re-engaged by
  itself; while disengaged every STEER_CMD has ENABLE=0 and follows the measured wheel.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import latctl.stack as stack_mod
from controllers.interface import ControllerWrapper
from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.demo_runs import run_virtual_demo
from reference.trajectories import get_trajectory
from sim.driver_input import ButtonPress
from sim.steering_ecu import SteerMode
from vehicle_io.mcap_read import DriveLog

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # real-time drives with injected faults

P = default_vehicle()
CYCLE_S = 0.05
SLACK_S = 0.04
PRESS_LATENCY_S = 0.05 + CYCLE_S + SLACK_S
ENGAGE_AT = (1.5, 5.5, 8.5)
OVERRIDE = (3.0, 1.0)
PRESS_DURING_OVERRIDE = 3.5
NAN_WINDOW = (7.0, 7.5)
CANCEL_AT = 10.0
T_MAX = 11.0


class _NanAfter(ControllerWrapper):
    """The real controller, but u_fb = NaN while the node clock is in ``NAN_WINDOW``."""

    def __init__(self, inner, clock_box: dict) -> None:
        super().__init__(inner)
        self.clock_box, self.nan_steps = clock_box, 0

    def step(self, obs):
        u = self.inner.step(obs)
        t = self.clock_box["clock"].now()
        if NAN_WINDOW[0] <= t < NAN_WINDOW[1]:
            self.nan_steps += 1
            return np.full_like(u, math.nan)
        return u


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    log = tmp_path_factory.mktemp("engage") / "e.mcap"
    box: dict = {}
    real = stack_mod.make_controller
    made: list[_NanAfter] = []

    def make(*a, **k):
        made.append(_NanAfter(real(*a, **k), box))
        return made[-1]

    def prepare(node, bus, port):
        box["clock"] = node.clock
        node.trigger_driver_override(*OVERRIDE)

    presses = [ButtonPress("engage", t) for t in (*ENGAGE_AT, PRESS_DURING_OVERRIDE)]
    presses.append(ButtonPress("cancel", CANCEL_AT))
    mp = pytest.MonkeyPatch()
    mp.setattr(stack_mod, "make_controller", make)
    try:
        demo = run_virtual_demo(get_trajectory("T3"), get_setup("pid-1"), P, seed=3, t_max_s=T_MAX, log_path=log,
                                engage="button", presses=presses, prepare=prepare)
    finally:
        mp.undo()
    return demo, log, made[0]


def _transitions(res, to: str) -> list:
    return [tr for tr in res.transitions if tr.to_state == to]


def test_the_loop_survived_the_nan_output_and_ran_to_its_end(drive):
    demo, _, ctrl = drive
    res = demo.result
    assert ctrl.nan_steps >= 1, "the stub never returned NaN while engaged"
    assert res.t_s[-1] >= T_MAX - 2 * CYCLE_S
    assert demo.node.error is None and demo.stack.store.callback_errors == 0


def test_engages_only_after_each_press(drive):
    res = drive[0].result
    on = _transitions(res, "engaged")
    assert len(on) == len(ENGAGE_AT), res.transitions
    for tr, press in zip(on, ENGAGE_AT, strict=True):
        assert press <= tr.t_s <= press + PRESS_LATENCY_S, (tr.t_s, press)
        assert tr.reason.startswith("button request")
    assert not res.engaged[res.t_s < ENGAGE_AT[0]].any(), "engaged before the first request"


def test_after_each_disengagement_it_stays_disengaged_until_the_next_press(drive):
    res = drive[0].result
    off = _transitions(res, "disengaged")
    reasons = [tr.reason for tr in off]
    assert len(off) == 3, reasons
    assert "driver_override" in reasons[0] and OVERRIDE[0] <= off[0].t_s <= OVERRIDE[0] + CYCLE_S + 0.03
    assert reasons[1].startswith("controller_output: u_fb nan"), reasons[1]
    assert NAN_WINDOW[0] <= off[1].t_s <= NAN_WINDOW[0] + CYCLE_S + SLACK_S
    assert reasons[2] == "cancelled by the driver (button)"
    assert CANCEL_AT <= off[2].t_s <= CANCEL_AT + PRESS_LATENCY_S
    # the override ended at 4.0 s and the NaN at 7.5 s: still disengaged until the presses at 5.5 / 8.5 s
    for t_off, t_next in ((off[0].t_s, ENGAGE_AT[1]), (off[1].t_s, ENGAGE_AT[2]), (off[2].t_s, T_MAX)):
        window = (res.t_s > t_off) & (res.t_s < t_next)
        assert window.any() and not res.engaged[window].any(), (t_off, t_next)


def test_the_press_during_the_override_is_refused_and_logged(drive):
    res = drive[0].result
    refused = [e for e in res.engage_events if e["kind"] == "engage_refused"]
    assert len(refused) == 1, res.engage_events
    assert PRESS_DURING_OVERRIDE <= refused[0]["t_s"] <= PRESS_DURING_OVERRIDE + PRESS_LATENCY_S
    assert "driver_override" in refused[0]["message"]


def test_disengaged_frames_follow_the_wheel_and_the_eps_leaves_active(drive):
    demo = drive[0]
    res, truth = demo.result, demo.node.truth()
    off = ~res.engaged
    assert np.array_equal(res.sw_angle_cmd_rad[off], res.sw_angle_meas_rad[off])
    # The EPS is not ACTIVE from a cycle after the NaN disengagement until the next press.
    t_nan = _transitions(res, "disengaged")[1].t_s
    w = (truth.t_s > t_nan + CYCLE_S + 0.02) & (truth.t_s < ENGAGE_AT[2])
    assert w.any() and not np.any(truth.steer_mode[w] == SteerMode.ACTIVE)


def test_the_log_has_the_requests_the_refusal_and_every_transition(drive):
    demo, path, _ = drive
    log = DriveLog(path)
    assert log.complete
    _, _, engage = log.messages("/control/engage")
    assert [(r["t_s"], r["to"], r["reason"]) for r in engage] == [
        (tr.t_s, tr.to_state, tr.reason) for tr in demo.result.transitions]
    _, _, events = log.messages("/events")
    kinds = [e["kind"] for e in events]
    assert kinds.count("engage_request") == len(ENGAGE_AT)
    assert kinds.count("engage_refused") == 1 and kinds.count("engage_cancel") == 1
