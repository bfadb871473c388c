"""Reactions to the faults of issue #8 that only vehicle_io.monitors detects, injected by the simulator
node over CAN: the faulted drive in virtual time (latctl.virtual_time: the same stack, node, frames and
log as the demo, deterministic; under real time the drive's course after each re-engage varied with
the thread timing), the clean drive in real time (no monitor may flag real-time arrival jitter).

Bounds (from the monitors' thresholds, not from a run), after the fault starts:
- frozen yaw rate: 9 fresh samples unchanged (0.45 s) after the first frozen one, which the loop
  reads within a cycle: 0.5 s;
- powertrain fault: the next POWERTRAIN_STATUS (20 ms);
- IMU frames released every 80 ms: three late gaps (> 50 ms) in the last 30 frames, i.e. at most
  three batch periods plus the first partial one: 0.32 s;
- steering-wheel angle clipped at 0.02 rad (T4 from 11 s, before the curve that needs ~0.2-0.3 rad): once the
  command has stayed at |cmd| >= 0.2 rad, the error (>= 0.18 rad) exceeds the limit (0.05 rad + the
  command's last step, <= 0.105 rad at the rate limit above 30 m/s), so from the first cycle of such a
  stretch: the 0.25 s persistence plus one cycle (the monitor compares the previous command);
each plus one 50 ms loop cycle and ``SLACK_S`` (the node's 10 ms tick: a fault starts on the tick
grid, the loop reads what the last tick sent). A clean drive must not be flagged by any monitor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.virtual_time import run_virtual_time
from reference.trajectories import get_trajectory
from sim.driver_input import ButtonPress
from sim.faults import parse_fault
from sim.sim_node import TruthSeries
from tests.support.steer_checks import assert_wheel_ramps_out_bounded
from vehicle_io.loop import DriveResult
from vehicle_io.mcap_read import DriveLog

pytestmark = pytest.mark.slow  # a 16 s drive in virtual time, the shared real-time drive of T3 (tests/conftest.py)

P = default_vehicle()
"""The default (realistic) plant, sensor effects included. On the torque-limited EPS before 6a29341
(its PD chattering in 1 ms parts) the re-engagement at 7.75 s on T4 tripped actuator_follow at 8.2 s
(|cmd - meas| 0.122 rad > 0.119 rad for 0.25 s); with the fix it follows (8/8 here)."""
CYCLE_S = 0.05
SLACK_S = 0.011

# (fault, start, failure key in the reason, detection time after the start) on T4, pid-1.
# The follow fault's detection starts when the command first stays above FOLLOW_CMD_RAD (None below).
MONITORED = [
    ("freeze:signal=IMU.YAW_RATE_RADPS@4s+1.5s", 4.0, "frozen: IMU.YAW_RATE_RADPS", 0.5),
    ("actuator_fault:ecu=powertrain@6.5s+1s", 6.5, "powertrain: fault", 0.02),
    ("can_batch:msg=IMU,ms=80@8.5s+1.5s", 8.5, "can_timing: IMU", 0.32),
    # Last: disengaged in T4's fast curve, the driverless car leaves the path (no engage press after it).
    ("actuator_saturation:angle=0.02@11s", 11.0, "actuator_follow", None),
]
FOLLOW_CMD_RAD, FOLLOW_PERSIST_S = 0.2, 0.25
T_MAX = 16.0
# Nothing re-engages by itself (vehicle_io.engage): the driver presses engage after each fault once the
# monitors are clear again (frozen: fresh samples; powertrain: the next status; arrival: the late gaps
# out of the 30-frame window), early enough for the 0.3 s settle time to end before the next 0.4 s window.
PRESSES = [ButtonPress("engage", t) for t in (5.75, 7.75, 10.3)]
ENGAGED_BEFORE_S = 0.25
"""The car must be engaged this long before each fault starts. The last press (10.3 s, once the IMU's
late gaps are out of the arrival window) engages after the 0.3 s settle time and one cycle: by
10.65 s, 0.35 s before the saturation fault."""


@dataclass
class Drive:
    result: DriveResult
    truth: TruthSeries


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    log = tmp_path_factory.mktemp("monitors") / "m.mcap"
    run = run_virtual_time(get_trajectory("T4"), get_setup("pid-1"), P, seed=5, t_max_s=T_MAX, log_path=log,
                           faults=[parse_fault(f) for f in (m[0] for m in MONITORED)], presses=PRESSES)
    return Drive(run.drive, run.truth), log


def _detect_s(res, start, detect_s):
    """Detection time after the start; for the follow fault from the first cycle of a stretch at
    |cmd| >= FOLLOW_CMD_RAD lasting the persistence time, looked for up to the first disengagement
    after the start (a larger error trips the monitor earlier: then that disengagement is within
    the bound, which the stretch condition only bounds from above)."""
    if detect_s is not None:
        return detect_s
    off = [tr.t_s for tr in res.transitions if tr.to_state == "disengaged" and tr.t_s >= start]
    k = np.flatnonzero((res.t_s >= start) & (res.t_s <= (off[0] if off else np.inf)))
    n = round(FOLLOW_PERSIST_S / CYCLE_S) + 1
    big = np.abs(res.sw_angle_cmd_rad[k]) >= FOLLOW_CMD_RAD
    first = next((i for i in range(len(k) - n) if big[i:i + n].all()), None)
    if first is None:
        assert off, "neither a stretch at the limit nor a disengagement"
        return off[0] - start
    return float(res.t_s[k[first]] - start) + FOLLOW_PERSIST_S + CYCLE_S


def _dis(res, t0, t1):
    return [tr for tr in res.transitions if tr.to_state == "disengaged" and t0 - 1e-9 <= tr.t_s < t1]


def test_the_drive_ran_to_its_end_without_an_error(drive):
    demo, _ = drive
    res = demo.result
    assert res.t_s[-1] >= T_MAX - 2 * CYCLE_S  # a node or loop error would have raised
    assert res.engaged[(res.t_s > 2.0) & (res.t_s < MONITORED[0][1])].all(), "engaged, unflagged, before the faults"
    # Every disengagement is one of the injected faults' (no false alarm between them); the last fault
    # lasts to the end and nothing re-engages after it.
    for tr in _dis(res, 0.0, T_MAX + 1):
        assert any(key in tr.reason and start <= tr.t_s <= (
            start + _detect_s(res, start, detect) + CYCLE_S + SLACK_S if "+" in fault else T_MAX + 1)
            for fault, start, key, detect in MONITORED), tr


@pytest.mark.parametrize("fault, start, key, detect_s", MONITORED, ids=[m[0].split("@")[0] for m in MONITORED])
def test_each_fault_disengages_within_its_detection_time_plus_one_cycle(drive, fault, start, key, detect_s):
    res = drive[0].result
    assert res.engaged[(res.t_s > start - ENGAGED_BEFORE_S) & (res.t_s < start)].all(), "engaged when the fault starts"
    # The saturation lasts to the end: where the car is on the path when it starts (after the re-engage's
    # recovery, which varies with the thread timing) decides when the command first needs the wheel.
    dis = _dis(res, start, start + 1.5 if "+" in fault else T_MAX + 1)
    assert dis, res.transitions
    assert key in dis[0].reason, dis[0].reason
    detect_s = _detect_s(res, start, detect_s)
    late = res.t_s[res.t_s >= start + detect_s - 1e-9]
    bound = late[0] + CYCLE_S + SLACK_S  # the first cycle past the detection time (skipped cycles aside)
    assert start <= dis[0].t_s <= max(start + detect_s + CYCLE_S + SLACK_S, bound), (dis[0].t_s, start)


def test_the_reasons_are_in_the_drive_log(drive):
    demo, path = drive
    log = DriveLog(path)
    assert log.complete
    _, _, engage = log.messages("/control/engage")
    for _, start, key, detect in MONITORED:
        detect = _detect_s(demo.result, start, detect)
        assert any(r["to"] == "disengaged" and key in r["reason"] and start <= r["t_s"] <= start + detect + 0.2
                   for r in engage), (start, key)
    _, _, events = log.messages("/events")
    kinds = {e["fault"] for e in events if e["kind"] == "sim_fault"}
    assert kinds == {m[0].split(":")[0] for m in MONITORED}


def test_after_each_disengagement_the_wheel_ramps_out_bounded(drive):
    assert_wheel_ramps_out_bounded(drive[0].truth, len(MONITORED))


@pytest.mark.realtime
def test_a_clean_drive_is_not_flagged(realtime_t3):
    # lqr-1 on the whole of T3 in real time (tests/conftest.py): the fastest steering of the clean demos
    # (command rate up to 2.5 rad/s in lockstep).
    demo = realtime_t3.demo
    res = demo.result
    assert res.disengagements == [], res.disengagements
    on = np.flatnonzero(res.engaged)
    assert len(on) and res.t_s[on[0]] - res.t_s[0] < 1.0 and res.engaged[on[0]:].all()
    gaps = demo.stack.loop.arrival.max_gaps_s()
    print("clean T3 lqr-1: longest arrival gaps [ms]", {k: round(v * 1e3, 1) for k, v in gaps.items()})
