"""Reactions of the real-time stack to a faulty GNSS receiver (issue #17 items 1-2), through the CAN
simulator and the GNSS pty at real time: one short drive per fault on T4 and on T1 (pid-1), the
fault from FAULT_AT_S (engaged since ~1.3 s, on the straight heading East: north is the car's left).

Bounds come from the detection rules of vehicle_io/localization.py and the loop, not from a run
(T_GNSS = 50 ms: the node's receiver at 20 Hz; the loop at 20 Hz):
- gnss_stuck: the last fresh epoch is written before the start; its copies follow every T_GNSS
  and the one at >= 0.12 s (the third) makes the pose invalid: <= start + 3 T_GNSS;
- gnss_jump: every fix from the first epoch after the start (< start + T_GNSS) is outside the gate
  and the fifth consecutive one makes the pose invalid while engaged: < start + 5 T_GNSS;
- gnss_time_back: the first epoch after the start is backwards: < start + T_GNSS;
each + one loop cycle (the loop reads the latest solution once a cycle) + SLACK_S (the node's
10 ms tick and thread latency on a loaded machine) + one T_GNSS per epoch the loop never saw (two
epochs inside one cycle: node epochs written - fixes the stack received, over the drive).
The true lateral error (the node's truth) stays below 1 m until the disengagement, and after the
first release the wheel ramps out as the EPS's hold allows (tests/support/steer_checks.py). Nothing is
asserted after the disengagement (whether the stack re-engages is the engage machine's business).
"""

from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.demo_runs import run_virtual_demo
from reference.trajectories import get_trajectory
from sim.faults import parse_fault
from sim.steering_ecu import SteerMode
from tests.support.steer_checks import assert_wheel_ramps_out_bounded

# one real-time drive per GNSS fault case (module fixture per case)
pytestmark = [pytest.mark.slow, pytest.mark.realtime]

P = default_vehicle()
"""The default (realistic) plant. The post-release wheel check failed here in 3 of 24 real-time cases
(travel 0.06-0.08 rad) until the torque-limited PD's chatter was fixed (sim.vehicle.PARTS_PER_FAST_TIME_CONSTANT,
tests/sim/test_eps_release.py)."""
SETUP = get_setup("pid-1")
CYCLE_S = 0.05
T_GNSS_S = 0.05
SLACK_S = 0.04
NODE_TICK_S = 0.01
FAULT_AT_S = 3.0
T_MAX_S = 4.6
MAX_TRUE_EY_M = 1.0

# fault, reason of the pose, detection after the start: (earliest, latest) in GNSS periods
SCENARIOS = {
    "stuck": (f"gnss_stuck@{FAULT_AT_S}s", "gnss_stuck", (1, 3)),
    "jump_1.5": (f"gnss_jump:m=1.5@{FAULT_AT_S}s", "gnss_inconsistent", (4, 5)),
    "jump_0.9": (f"gnss_jump:m=0.9@{FAULT_AT_S}s", "gnss_inconsistent", (4, 5)),
    "time_back": (f"gnss_time_back:s=5@{FAULT_AT_S}s", "gnss_time_back", (0, 1)),
}
CASES = [(traj, name) for traj in ("T4", "T1") for name in SCENARIOS]


@pytest.fixture(scope="module", params=CASES, ids=[f"{t}-{n}" for t, n in CASES])
def drive(request):
    traj, name = request.param
    fault, reason, periods = SCENARIOS[name]
    demo = run_virtual_demo(get_trajectory(traj), SETUP, P, seed=11, t_max_s=T_MAX_S, faults=[parse_fault(fault)])
    return SimpleNamespace(demo=demo, name=name, reason=reason, periods=periods, fault=fault)


def _first_disengagement(res):
    dis = [tr for tr in res.transitions if tr.to_state == "disengaged" and tr.t_s >= FAULT_AT_S - CYCLE_S]
    assert dis, res.transitions
    return dis[0]


def test_engaged_when_the_fault_starts(drive):
    res = drive.demo.result
    assert res.engaged[(res.t_s > FAULT_AT_S - 1.0) & (res.t_s < FAULT_AT_S)].all(), res.transitions


def test_disengages_with_its_reason_within_the_detection_time_plus_one_cycle(drive):
    demo = drive.demo
    first = _first_disengagement(demo.result)
    assert f"pose: {drive.reason}" in first.reason, first.reason
    unseen = max(demo.node.gnss_epochs - demo.stack.loop.loc.stats.fixes_received, 0)
    lo, hi = drive.periods
    latest = FAULT_AT_S + (hi + unseen) * T_GNSS_S + CYCLE_S + SLACK_S
    earliest = FAULT_AT_S + lo * T_GNSS_S - CYCLE_S  # a late cycle is stamped with its scheduled time
    print(f"{drive.fault}: disengaged {first.t_s - FAULT_AT_S:.3f} s after the start "
          f"(bound {latest - FAULT_AT_S:.3f} s, {unseen} epochs unseen): {first.reason}")
    assert earliest <= first.t_s <= latest, (first.t_s, earliest, latest)
    if drive.reason == "gnss_inconsistent":  # the distance it names is the step (+ the GNSS error)
        m = float(re.search(r"gnss_jump:m=([0-9.]+)", drive.fault).group(1))
        said = re.search(r"fix ([0-9.]+) m from dead reckoning", first.reason)
        assert said and abs(float(said.group(1)) - m) < 0.1, first.reason


def test_no_reinitialisation_before_the_disengagement(drive):
    """The stepped, stale or re-stamped fixes were never fused under the controller: the pose the
    loop steered by stayed on the truth (the stack's own e_y agrees with the true one)."""
    demo = drive.demo
    res, truth = demo.result, demo.node.truth()
    t_dis = _first_disengagement(res).t_s
    w = (res.t_s >= FAULT_AT_S) & (res.t_s < t_dis) & res.pose_valid
    true_ey = np.interp(res.t_s[w], truth.t_s, truth.e_y_m)
    assert np.all(np.abs(res.e_y_cog_m[w] - true_ey) < 0.1)


def test_true_lateral_error_stays_below_1m_until_the_disengagement(drive):
    demo = drive.demo
    truth = demo.node.truth()
    t_dis = _first_disengagement(demo.result).t_s
    upto = truth.t_s <= t_dis
    assert np.abs(truth.e_y_m[upto]).max() < MAX_TRUE_EY_M


def test_the_wheel_ramps_out_after_the_first_release(drive):
    """The EPS leaves ACTIVE after the stack's ENABLE=0; the check on the first release only (up to
    1 s later or the next activation, whichever comes first)."""
    truth = drive.demo.node.truth()
    active = truth.steer_mode == SteerMode.ACTIVE
    releases = np.flatnonzero(active[:-1] & ~active[1:]) + 1
    t_dis = _first_disengagement(drive.demo.result).t_s
    # (a node tick is stamped with its scheduled time: a late one reads frames sent after it)
    assert len(releases) and truth.t_s[releases[0]] >= t_dis - NODE_TICK_S - 1e-9
    i = releases[0]
    again = np.flatnonzero(active[i:])
    end = i + again[0] if len(again) else len(active)
    end = min(end, int(np.searchsorted(truth.t_s, truth.t_s[i] + 1.0)))
    cut = SimpleNamespace(t_s=truth.t_s[:end], steer_mode=truth.steer_mode[:end], sw_angle_rad=truth.sw_angle_rad[:end])
    assert_wheel_ramps_out_bounded(cut, 1)
