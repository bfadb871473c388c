"""The real-time stack against the simulator node over python-can's virtual bus (one process).

Runs on a clock a few times faster than real time; a loaded CI machine may then miss deadlines,
which the loop counts but which do not change what these tests check.
"""

import numpy as np
import pytest

from controllers.command_limits import max_rate_radps
from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.demo_runs import run_virtual_demo
from latctl.stack import drive_summary
from reference.trajectories import get_trajectory
from sim.closed_loop import simulate
from vehicle_io.can_codec import CanCodec

# a real-time drive of T3 (session fixture, ~30 s) and one real-time drive per test
pytestmark = [pytest.mark.slow, pytest.mark.realtime]

P = default_vehicle()
SPEEDUP = 1.0  # real time: a faster clock shrinks the 100 ms CAN timeouts below what a loaded machine keeps
FAULT_AT_S = 4.0


@pytest.fixture(scope="module")
def t3():
    return get_trajectory("T3")


@pytest.fixture(scope="module")
def full_drive(realtime_t3):
    """The whole of T3 in real time (tests/conftest.py's realtime_t3, lqr-1: its steering is the
    fastest, so the rate bound below is checked where it is nearest)."""
    return realtime_t3.demo


def _disengagements_after(res, t0):
    return [d for d in res.disengagements if d["t_s"] >= t0 - 1e-9]


def test_drive_completes_engaged_without_disengagement(full_drive, t3, realtime_t3):
    res = full_drive.result
    row = drive_summary(res, t3, get_setup(realtime_t3.setup))
    assert row["success"], row
    assert res.disengagements == []
    assert res.engaged.mean() > 0.9
    # Engaged by the automatic request once the pose is valid: at worst the CAN store's recovery
    # window (all inputs valid for recover_s) and then the engage machine's settle time, two cycles
    # to see them and 50 ms of thread latency (the start itself, imports and the first GNSS epoch,
    # depends on the machine's load).
    settle, recover = full_drive.stack.loop.engage.settle_s, full_drive.stack.store.recover_s
    assert res.t_s[np.argmax(res.engaged)] - res.t_s[np.argmax(res.pose_valid)] <= recover + settle + 2 * 0.05 + 0.05


def test_same_metrics_as_lockstep_within_tolerance(full_drive, t3, realtime_t3):
    """Over CAN the sensors and timing differ from the lockstep simulation (NMEA and CAN
    quantisation, frame latency and jitter, ZOH phase; both run the one localization filter): the
    tolerance is 0.05 m or 30 % on IAE and 0.3 m on MLE of the true CoG error."""
    lock = simulate(t3, get_setup(realtime_t3.setup), seed=realtime_t3.seed).metrics()[0]
    truth = full_drive.node.truth()
    e = truth.e_y_m[np.isfinite(truth.e_y_m)]
    iae_can, mle_can = np.mean(np.abs(e)), np.max(np.abs(e))
    assert abs(iae_can - lock["iae_m"]) < max(0.05, 0.3 * lock["iae_m"]), (iae_can, lock)
    assert abs(mle_can - lock["mle_m"]) < 0.3, (mle_can, lock)


def test_command_never_exceeds_angle_and_rate_limits(full_drive):
    res = full_drive.result
    eng = res.engaged
    assert np.all(np.abs(res.sw_angle_cmd_rad) <= P.max_steering_wheel_angle_rad + 1e-9)
    # on the cycle timestamps, the time base the limiter and the safety gate share
    rate = np.abs(np.diff(res.sw_angle_cmd_rad)) / np.diff(res.t_s)
    both = eng[1:] & eng[:-1]
    v = np.nan_to_num(res.v_mps[:-1], nan=0.0)
    assert np.all(rate[both] <= max_rate_radps(P, v[both]) + 1e-6)


def _short_drive(t3, prepare, t_max=8.0):
    return run_virtual_demo(t3, get_setup("pid-1"), P, speedup=SPEEDUP, seed=2, t_max_s=t_max, prepare=prepare).result


def _first_disengagement(res, after=FAULT_AT_S - 0.5):
    dis = _disengagements_after(res, after)
    assert dis, f"no disengagement: {res.disengagements}"
    return dis[0]


def test_driver_override_disengages_within_one_cycle_and_only_a_new_request_re_engages(t3):
    """The override ends at 5 s; the stack stays disengaged until the driver presses engage at 6 s,
    then engages within a DRIVER_INPUT cycle + a loop cycle + 40 ms of thread latency."""
    press_at = FAULT_AT_S + 2.0

    def prepare(node, bus, port):
        node.trigger_driver_override(FAULT_AT_S, 1.0)
        node.press("engage", press_at)

    res = _short_drive(t3, prepare)
    d = _first_disengagement(res)
    assert "driver_override" in d["reason"]
    assert FAULT_AT_S <= d["t_s"] <= FAULT_AT_S + 0.05 + 0.03  # one cycle + a STEER_STATUS period
    assert not res.engaged[(res.t_s > d["t_s"]) & (res.t_s < press_at)].any(), "re-engaged without a request"
    on = [tr for tr in res.transitions if tr.to_state == "engaged" and tr.t_s > d["t_s"]]
    assert len(on) == 1 and press_at <= on[0].t_s <= press_at + 0.05 + 0.05 + 0.04, res.transitions
    assert res.engaged[res.t_s > on[0].t_s].all()


def test_actuator_fault_disengages(t3):
    res = _short_drive(t3, lambda node, bus, port: node.inject_fault(FAULT_AT_S, 1.0))
    d = _first_disengagement(res)
    assert "fault" in d["reason"]
    assert d["t_s"] <= FAULT_AT_S + 0.08


def test_stale_imu_disengages(t3):
    imu_id = CanCodec().spec("IMU").frame_id

    def prepare(node, bus, port):
        send = bus.send

        def dropping(msg, timeout=None):
            if msg.arbitration_id == imu_id and node.clock.now() >= FAULT_AT_S:
                return None
            return send(msg, timeout)

        bus.send = dropping

    res = _short_drive(t3, prepare, t_max=6.0)
    d = _first_disengagement(res)
    assert "IMU" in d["reason"]
    # Timeout after 10 IMU cycles (100 ms), seen by the next loop cycle.
    assert d["t_s"] <= FAULT_AT_S + 0.1 + 0.05 + 0.01
    assert not res.engaged[res.t_s > FAULT_AT_S + 0.2].any()


def _gnss_outage(duration_s):
    def prepare(node, bus, port):
        write = port.write

        def dropping(data):
            t = node.clock.now()
            if FAULT_AT_S <= t < FAULT_AT_S + duration_s:
                return True
            return write(data)

        port.write = dropping
    return prepare


def test_gnss_outage_over_one_second_disengages(t3):
    res = _short_drive(t3, _gnss_outage(3.0), t_max=7.0)
    d = _first_disengagement(res)
    assert "gnss_timeout" in d["reason"]
    # The last fix was measured one latency before the outage; dead reckoning covers 1 s.
    assert FAULT_AT_S + 0.8 <= d["t_s"] <= FAULT_AT_S + 1.15


def test_short_gnss_outage_is_bridged(t3):
    res = _short_drive(t3, _gnss_outage(0.7), t_max=7.0)
    assert _disengagements_after(res, FAULT_AT_S - 0.5) == []


def test_safety_gate_blocks_a_broken_limiter_and_disengages(t3, monkeypatch):
    """A bug in the stack's own limiting (here: a 1 rad step on every command) never reaches the car."""
    import controllers.lateral_step as step_mod

    real = step_mod.limit_command
    monkeypatch.setattr(step_mod, "limit_command", lambda p, cmd, prev, v, dt: real(p, cmd, prev, v, dt) + 1.0)
    demo = run_virtual_demo(t3, get_setup("pid-1"), P, speedup=SPEEDUP, seed=2, t_max_s=4.0)
    res = demo.result
    dis = res.disengagements
    assert dis and all("safety_gate" in d["reason"] for d in dis), dis
    truth = demo.node.truth()
    ref_rate = np.abs(np.diff(truth.sw_ref_rad)) / np.diff(truth.t_s)
    assert ref_rate.max() < P.max_steering_wheel_rate_radps * 1.05


def test_never_engages_off_the_path(t3):
    """A car 3 m beside the path (e.g. after a long disengagement) must not be steered back by the loop."""

    def prepare(node, bus, port):
        st = node.car.state
        st.y_m[:] += 3.0  # T3 starts heading East: +y is 3 m to the left
        node.car.reset(st)

    res = run_virtual_demo(t3, get_setup("pid-1"), P, speedup=SPEEDUP, seed=2, t_max_s=3.0, prepare=prepare).result
    assert not res.engaged.any()
    assert np.nanmax(np.abs(res.e_y_cog_m)) > 2.0


def test_demo_max_time_ends_a_lapped_circuit(tmp_path):
    import json
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "latctl.cli", "demo", "-t", "C1", "--max-time", "3", "--speedup", "4",
                        "--no-log", "--json"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    row = json.loads(p.stdout)
    # 3 s at 20 Hz: the loop stops on its own clock, not at a path end (a circuit has none)
    assert 55 <= row["cycles"] <= 62
    assert row["duration_s"] == pytest.approx(3.0, abs=0.06)
    assert row["disengagements"] == []
