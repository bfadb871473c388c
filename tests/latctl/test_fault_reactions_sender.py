"""The stack's reaction to a second sender of STEER_CMD (``steer_hijack``, issue #17 item 3), through
the CAN simulator at real time (the demo helper of tests/latctl/test_fault_reactions.py; pid-1 on T4).

Bounds (from the contract and the rules, not from a run), after the first foreign frame (the fault's
start, on the node's 10 ms tick):
- the stack: a foreign frame reaches its receive thread at once (virtual bus); the loop reads the
  monitor at its next cycle: disengaged within one 50 ms cycle plus ``SLACK_S`` (the node's tick and
  thread latency on a loaded machine), with ``foreign_sender`` naming STEER_CMD in the reason, and
  latched: never engaged again;
- the EPS: the stack's next frame after a foreign one is a stream conflict (sim.steering_ecu), so it
  obeys the other sender for at most one stack cycle plus a node tick, and is never ACTIVE after it:
  not under the other sender once the stack sends ENABLE=0; the wheel reference moves at most the
  hijacker's rate times that;
- the true lateral error stays below 1 m until the disengagement (at ~11 m/s on T4 from 4 s and with
  the wheel moved by at most 0.12 rad, the car cannot have left the lane in 0.1 s);
- the drive log has the ``foreign_sender`` event and the disengagement.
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
from vehicle_io.mcap_read import DriveLog

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # real-time drives with injected faults

P = default_vehicle()
CYCLE_S = 0.05
TICK_S = 0.01
SLACK_S = 0.04
START_S, RATE_RADPS = 4.0, 2.0
T_MAX = 6.0


@pytest.fixture(scope="module")
def hijack(tmp_path_factory):
    log = tmp_path_factory.mktemp("hijack") / "h.mcap"
    demo = run_virtual_demo(get_trajectory("T4"), get_setup("pid-1"), P, seed=5, t_max_s=T_MAX, log_path=log,
                            faults=[parse_fault(f"steer_hijack:angle=3,rate={RATE_RADPS}@{START_S}s")])
    return demo, log


def _disengagements(res):
    return [tr for tr in res.transitions if tr.to_state == "disengaged"]


def test_the_stack_disengages_at_the_first_foreign_frame_names_it_and_stays_disengaged(hijack):
    demo, _ = hijack
    res = demo.result
    assert res.engaged[(res.t_s > 2.0) & (res.t_s < START_S)].all(), "engaged before the second sender"
    dis = _disengagements(res)
    assert dis, res.transitions
    first = dis[0]
    assert START_S <= first.t_s <= START_S + CYCLE_S + SLACK_S, first
    assert "foreign_sender" in first.reason and "STEER_CMD" in first.reason and "another sender" in first.reason
    # Latched: no engagement after it, although the EPS's fault and everything else could clear.
    assert not [tr for tr in res.transitions if tr.to_state == "engaged" and tr.t_s > first.t_s]
    assert not res.engaged[res.t_s >= first.t_s].any()
    assert res.t_s[-1] >= T_MAX - 2 * CYCLE_S, "the loop kept running"
    # It saw the other sender's frames (the node published nearly all of them; none is the stack's).
    seen = demo.stack.loop.foreign.counts()
    assert seen["ACCEL_CMD"] == 0 and seen["STEER_CMD"] >= 0.9 * demo.node.faults.hijack_sent > 0


def test_the_eps_is_not_active_under_the_foreign_sender(hijack):
    demo, _ = hijack
    tr = demo.node.truth()
    after = tr.t_s >= START_S + CYCLE_S + TICK_S + SLACK_S
    assert after.any() and not np.any(tr.steer_mode[after] == SteerMode.ACTIVE)
    assert demo.node.eps.stream_faults >= 1
    ref0 = tr.sw_ref_rad[tr.t_s < START_S][-1]
    moved = np.abs(tr.sw_ref_rad[tr.t_s >= START_S] - ref0)
    assert moved.max() <= RATE_RADPS * (CYCLE_S + TICK_S + SLACK_S) + 1e-9


def test_the_true_lateral_error_stays_below_1m_until_the_disengagement(hijack):
    demo, _ = hijack
    tr = demo.node.truth()
    t_dis = _disengagements(demo.result)[0].t_s
    until = tr.t_s <= t_dis
    assert until.any() and np.abs(tr.e_y_m[until]).max() < 1.0


def test_the_log_has_the_foreign_sender_event_and_the_disengagement(hijack):
    demo, path = hijack
    log = DriveLog(path)
    _, _, events = log.messages("/events")
    foreign = [e for e in events if e["kind"] == "foreign_sender"]
    assert len(foreign) == 1 and foreign[0]["severity"] == "fault" and "STEER_CMD" in foreign[0]["message"]
    t_dis = _disengagements(demo.result)[0].t_s
    assert foreign[0]["t_s"] == pytest.approx(t_dis)
    assert any(e["kind"] == "sim_fault" and e["fault"] == "steer_hijack" and e["phase"] == "start" for e in events)
    _, _, engage = log.messages("/control/engage")
    assert any(r["to"] == "disengaged" and "foreign_sender" in r["reason"] for r in engage)
