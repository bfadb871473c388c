"""Specified reactions of the real-time stack to faults injected by the simulator node, over the
virtual CAN bus and the GNSS pty, at real time (speedup 1: a faster clock shrinks the 100 ms CAN
timeouts below what this loaded machine keeps).

Bounds (from the contract and the loop, not from a run):
- a stale input disengages within its detection time + one 50 ms loop cycle: a 10 ms message
  times out 100 ms (10 cycles) after its last accepted frame; three rejected frames in the
  receiver's 10-frame window (30 ms of a 10 ms message) make it invalid; RTK float is seen with the
  next GGA (50 ms); dead reckoning ends 1 s after the last fused fix's measurement time.
  ``SLACK_S`` adds the node's 10 ms tick and 30 ms of thread latency on a loaded machine;
- after a disengagement the stack's command follows the measured wheel exactly and the EPS holds
  the wheel where it was: the wheel's travel after the EPS left ACTIVE is bounded by its rate at
  that moment times the PD's lag (K_lld/K_llp = 0.28 s) plus a margin;
- a GNSS outage up to 1 s is bridged: no disengagement, and the true lateral error changes over
  the outage by at most ``BRIDGE_EY_M`` more than over the same stretch of a drive without it
  (1 s of dead reckoning at < 10 m/s: 0.5 % odometry scale and 1 mrad heading give < 3 cm);
- every fault the node injects and every reaction of the stack is in the drive log.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.demo_runs import run_virtual_demo
from latctl.soak import misses_from_jitter
from reference.trajectories import get_trajectory
from sim.driver_input import ButtonPress
from sim.faults import UNKNOWN_ID, parse_fault
from sim.steering_ecu import SteerMode
from tests.support.steer_checks import assert_wheel_ramps_out_bounded
from vehicle_io.can_store import UNKNOWN_MESSAGE
from vehicle_io.mcap_read import DriveLog

pytestmark = [pytest.mark.slow, pytest.mark.realtime]  # real-time drives with injected faults

P = default_vehicle()
"""The default (realistic) plant. Its EPS hold once drifted here after a release (a chatter of the
torque-limited PD in 1 ms parts, fixed: sim.vehicle.PARTS_PER_FAST_TIME_CONSTANT); the hold itself
is checked in tests/sim/test_eps_release.py."""
SETUP = get_setup("pid-1")
CYCLE_S = 0.05
SLACK_S = 0.04
BRIDGE_EY_M = 0.05

# (fault, time it starts, expected reason fragment, detection time after the start) of drive F.
OUTAGE_AT, OUTAGE_S = 4.0, 0.8
DISENGAGING = [
    ("can_corrupt:msg=STEER_STATUS@5.5s+0.3s", 5.5, "STEER_STATUS errors", 0.03),
    ("can_counter_skip:msg=IMU@7.5s+0.3s", 7.5, "IMU errors", 0.03),
    ("can_loss:msg=IMU@9.5s+0.5s", 9.5, "IMU timeout", 0.1),
    ("rtk_degraded:quality=float@11.5s+0.5s", 11.5, "fix_quality", 0.05),
    ("gnss_outage@13.5s+2s", 13.5, "gnss_timeout", 1.0),
]
F_FAULTS = [f"gnss_outage@{OUTAGE_AT}s+{OUTAGE_S}s"] + [d[0] for d in DISENGAGING]
F_T_MAX = 16.0
# Nothing re-engages by itself (vehicle_io.engage): the driver presses engage after each fault, once the
# inputs are valid again (the CAN store's 0.2 s recovery after the frames are good again, the next RTK
# fixed GGA) and early enough for the 0.3 s settle time to end before the next fault's 0.6 s window.
F_PRESSES = [ButtonPress("engage", t) for t in (6.3, 8.3, 10.4, 12.2)]


@pytest.fixture(scope="module")
def drive_f(tmp_path_factory):
    log = tmp_path_factory.mktemp("reactions") / "f.mcap"
    demo = run_virtual_demo(get_trajectory("T4"), SETUP, P, seed=5, t_max_s=F_T_MAX, log_path=log,
                            faults=[parse_fault(f) for f in F_FAULTS], presses=F_PRESSES)
    return demo, log


@pytest.fixture(scope="module")
def baseline():
    return run_virtual_demo(get_trajectory("T4"), SETUP, P, seed=5, t_max_s=OUTAGE_AT + OUTAGE_S + 0.8)


def _disengagements(res, t0, t1):
    return [tr for tr in res.transitions if tr.to_state == "disengaged" and t0 - 1e-9 <= tr.t_s < t1]


def test_engaged_before_the_first_fault(drive_f):
    res = drive_f[0].result
    assert res.engaged[(res.t_s > 2.0) & (res.t_s < OUTAGE_AT)].all()


@pytest.mark.parametrize("fault, start, reason, detect_s", DISENGAGING, ids=[d[0].split("@")[0] for d in DISENGAGING])
def test_a_stale_or_invalid_input_disengages_within_detection_plus_one_cycle(drive_f, fault, start, reason, detect_s):
    res = drive_f[0].result
    assert res.engaged[(res.t_s > start - 0.6) & (res.t_s < start)].all(), "engaged when the fault starts"
    dis = _disengagements(res, start, start + 1.5)
    assert dis, res.transitions
    first = dis[0]
    assert reason in first.reason, first.reason
    # The first cycle past the detection time disengages (cycles a loaded machine skipped aside).
    late = res.t_s[res.t_s >= start + detect_s - 1e-9]
    bound = late[0] + CYCLE_S + SLACK_S if len(late) else math.inf
    lower = start + (0.8 if reason == "gnss_timeout" else 0.0)  # the last fix was measured a latency earlier
    assert lower <= first.t_s <= max(start + detect_s + CYCLE_S + SLACK_S, bound), (first.t_s, start)


def test_after_disengaging_the_command_follows_the_wheel_and_the_eps_holds_it(drive_f):
    demo, _ = drive_f
    res, truth = demo.result, demo.node.truth()
    off = ~res.engaged & (res.t_s > 2.0)
    assert off.any()
    assert np.array_equal(res.sw_angle_cmd_rad[off], res.sw_angle_meas_rad[off])
    assert_wheel_ramps_out_bounded(truth, len(DISENGAGING))
    active = truth.steer_mode == SteerMode.ACTIVE
    for i in np.flatnonzero(active[:-1] & ~active[1:]) + 1:
        after = (truth.t_s >= truth.t_s[i]) & (truth.t_s < truth.t_s[i] + 1.0) & ~active
        assert np.all(truth.sw_ref_rad[after] == truth.sw_ref_rad[i])  # held, not re-read


def test_bad_checksums_and_counters_are_rejected_never_used(drive_f):
    demo, _ = drive_f
    stack_rej = demo.stack.store.rejected_counts()
    frames = demo.node.faults.frames
    assert stack_rej["STEER_STATUS"]["checksum"] == frames[("can_corrupt", "STEER_STATUS")] == 30
    assert stack_rej["IMU"]["counter_skip"] == frames[("can_counter_skip", "IMU")] == 30
    assert stack_rej.get("IMU", {}).get("checksum", 0) == 0
    assert set(stack_rej) <= {"STEER_STATUS", "IMU"}


def test_a_gnss_outage_under_one_second_is_bridged(drive_f, baseline):
    demo = drive_f[0]
    res, truth = demo.result, demo.node.truth()
    assert _disengagements(res, OUTAGE_AT, OUTAGE_AT + OUTAGE_S + 0.3) == []
    pose_ok = res.pose_valid[(res.t_s >= OUTAGE_AT) & (res.t_s < OUTAGE_AT + OUTAGE_S + 0.3)]
    assert pose_ok.all()

    def growth(tr):
        w = (tr.t_s >= OUTAGE_AT) & (tr.t_s <= OUTAGE_AT + OUTAGE_S + 0.3)
        e = tr.e_y_m[w]
        return float(np.max(np.abs(e - e[0])))

    with_outage, without = growth(truth), growth(baseline.node.truth())
    v = truth.v_mps[(truth.t_s >= OUTAGE_AT) & (truth.t_s <= OUTAGE_AT + OUTAGE_S)]
    assert v.min() > 3.0, "the outage must happen while driving"
    assert with_outage <= without + BRIDGE_EY_M, (with_outage, without)


def test_every_fault_and_every_reaction_is_in_the_drive_log(drive_f):
    demo, path = drive_f
    log = DriveLog(path)
    assert log.complete
    _, _, events = log.messages("/events")
    faults = [(e["t_s"], e["phase"], e["fault"]) for e in events if e["kind"] == "sim_fault"]
    assert faults == [(e.t_s, e.phase, e.kind) for e in demo.node.fault_events]
    assert len(faults) == 2 * len(F_FAULTS)
    _, _, engage = log.messages("/control/engage")
    assert [(r["t_s"], r["to"], r["reason"]) for r in engage] == [
        (tr.t_s, tr.to_state, tr.reason) for tr in demo.result.transitions]
    for _, start, reason, detect in DISENGAGING:
        assert any(r["to"] == "disengaged" and reason in r["reason"] and start <= r["t_s"] <= start + detect + 0.2
                   for r in engage), (start, reason)
    cyc = log.columns("/control/cycle", ["t_s"])["t_s"]
    assert len(cyc) == len(demo.result.t_s)


def test_garbage_at_high_rate_on_the_bus_and_the_serial_line_raises_nothing():
    faults = ["can_garbage:rate=2000@0.5s+4s", "can_garbage:rate=200,ids=dbc@1s+3s",
              "nmea_garbage:bytes=120@1s+3s", "nmea_checksum:p=30@1s+3s"]
    t_max = 5.0
    demo = run_virtual_demo(get_trajectory("T1"), SETUP, P, seed=6, t_max_s=t_max,
                            faults=[parse_fault(f) for f in faults])
    res, stack, node = demo.result, demo.stack, demo.node
    assert res.t_s[-1] >= t_max - 2 * CYCLE_S, "the loop ran to its end"
    assert stack.store.callback_errors == 0 and stack.gnss.error is None
    # Garbage is sent on published ticks only (a node behind the clock skips its I/O).
    assert 0.8 * (2000 * 4 + 200 * 3) <= node.faults.garbage_sent <= 2000 * 4 + 200 * 3
    rejected = stack.store.rejected_counts()
    assert rejected[UNKNOWN_MESSAGE] == {"unknown_id": node.faults.frames[("can_garbage", UNKNOWN_ID)]}
    assert stack.gnss.stats.bad_checksum > 0


def _spinners(n: int, seconds: float) -> list[subprocess.Popen]:
    code = f"import time\nt = time.monotonic() + {seconds}\nwhile time.monotonic() < t:\n    pass\n"
    return [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]


def test_under_a_cpu_stress_neighbour_misses_are_counted_and_logged(tmp_path):
    t_max = 6.0
    spin = _spinners(2, t_max + 8.0)
    try:
        demo = run_virtual_demo(get_trajectory("T1"), SETUP, P, seed=7, t_max_s=t_max, log_path=tmp_path / "s.mcap")
    finally:
        for p in spin:
            p.kill()
            p.wait(5)
    res = demo.result
    cyc = DriveLog(tmp_path / "s.mcap").columns("/control/cycle", ["t_s", "jitter_ms", "compute_ms", "cycle_ms"])
    assert len(cyc["t_s"]) == len(res.t_s)
    assert misses_from_jitter(cyc["jitter_ms"], CYCLE_S) == res.deadline_misses
    # compute ends when the frames are encoded, the cycle when they are sent: never before
    np.testing.assert_array_equal(cyc["cycle_ms"], res.cycle_ms)
    assert np.all(res.compute_ms > 0.0) and np.all(res.cycle_ms >= res.compute_ms)
    print(f"stress: {res.deadline_misses} deadline misses in {len(res.t_s)} cycles, "
          f"jitter p99 {np.percentile(cyc['jitter_ms'], 99):.1f} ms")
