"""Authenticated STEER_CMD through the CAN simulator at real time (run_virtual_demo, pid-1 on T4,
both ends with the same key): a clean drive, and ``steer_hijack`` (a counter- and freshness-continuing
second sender without the key) from 4 s.

Bounds (from the contract and the rules, not from a run):
- every frame the EPS rejects is a foreign one: rejections by ``mac`` = the hijacker's frames (it
  hands each to the EPS), none by ``freshness`` (the virtual bus neither loses nor reorders frames, so
  each stack frame's FV is the last accepted + 1), and the stack's frames are all accepted in order
  (the EPS's last FV = frames accepted; at most the last cycle's frame is still in flight at the end);
- the foreign frames never reach the EPS's stream check (no conflict, no stream fault) or its
  receiver; the EPS is ACTIVE only on the stack's requests (every reference while active is an angle
  the stack sent, to the DBC's 0.001 rad step) and READY (wheel held) after the stack's ENABLE=0;
- the stack still sees the other sender (its monitor, independent of the MAC) and disengages within
  one 50 ms cycle plus ``SLACK_S`` of the first foreign frame (tests/latctl/test_fault_reactions_sender.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.demo_runs import run_virtual_demo
from reference.trajectories import get_trajectory
from sim.faults import parse_fault
from sim.steering_ecu import SteerMode

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # real-time drives with injected faults

P = default_vehicle()
KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
CYCLE_S, TICK_S, SLACK_S = 0.05, 0.01, 0.04
START_S, T_MAX = 4.0, 6.0
CLEAN_T_MAX = 4.0


def _run(t_max, faults=()):
    return run_virtual_demo(get_trajectory("T4"), get_setup("pid-1"), P, seed=5, t_max_s=t_max, faults=faults,
                            steer_key=KEY)


@pytest.fixture(scope="module")
def hijack():
    return _run(T_MAX, [parse_fault(f"steer_hijack:angle=3,rate=2@{START_S}s")])


def _sent(demo) -> int:
    return demo.stack.loop.steer_auth.next_fv - 1  # STEER_CMD frames the stack authenticated and sent


def test_a_clean_keyed_drive_has_no_rejection_and_steers():
    demo = _run(CLEAN_T_MAX)
    v, res = demo.node.eps.verifier, demo.result
    assert not demo.node.eps.auth_rejections
    assert _sent(demo) - 1 <= v.accepted <= _sent(demo) and v.last_fv == v.accepted
    assert res.engaged[res.t_s > 2.0].all() and not res.disengagements
    tr = demo.node.truth()
    assert np.all(tr.steer_mode[tr.t_s > 2.0] == SteerMode.ACTIVE)


def test_the_eps_rejects_every_foreign_frame_and_only_those(hijack):
    eps, sent = hijack.node.eps, hijack.node.faults.hijack_sent
    assert sent >= 100 and eps.auth_rejections == {"mac": sent}
    assert _sent(hijack) - 1 <= eps.verifier.accepted <= _sent(hijack) and eps.verifier.last_fv == eps.verifier.accepted
    assert eps.stream_conflicts == 0 and eps.stream_faults == 0


def test_the_eps_never_follows_the_hijacker(hijack):
    tr, res = hijack.node.truth(), hijack.result
    active = tr.steer_mode == SteerMode.ACTIVE
    sent = res.sw_angle_cmd_rad[res.engaged]
    ref = tr.sw_ref_rad[active & (tr.t_s >= START_S)]
    assert ref.size >= 1 and np.all(np.min(np.abs(ref[:, None] - sent[None, :]), axis=1) <= 0.0005 + 1e-9)
    t_dis = res.disengagements[0]["t_s"]
    after = tr.t_s >= t_dis + CYCLE_S + TICK_S + SLACK_S  # the stack's ENABLE=0 has reached the EPS
    assert after.sum() > 100 and np.all(tr.steer_mode[after] == SteerMode.READY)
    assert np.ptp(tr.sw_ref_rad[after]) == 0.0  # the wheel held where the stack left it


def test_the_stack_still_detects_the_other_sender_and_disengages(hijack):
    res = hijack.result
    assert res.engaged[(res.t_s > 2.0) & (res.t_s < START_S)].all()
    first = res.disengagements[0]
    assert START_S <= first["t_s"] <= START_S + CYCLE_S + SLACK_S and "foreign_sender" in first["reason"]
    assert not res.engaged[res.t_s >= first["t_s"]].any()
    tr = hijack.node.truth()
    assert np.abs(tr.e_y_m[tr.t_s <= first["t_s"]]).max() < 1.0
