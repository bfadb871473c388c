"""The independent safety gate: each rule blocks what it must and passes what it must."""

import can
import numpy as np
import pytest

from controllers.command_limits import limit_command, max_rate_radps
from controllers.vehicle_params import default_vehicle
from vehicle_io.can_codec import CanCodec
from vehicle_io.safety_gate import GateContext, GateLimits, SafetyGate

P = default_vehicle()
CODEC = CanCodec()


def _gate():
    return SafetyGate(CODEC, GateLimits.for_vehicle(P))


def _steer(angle, enable, counter=0):
    return CODEC.encode("STEER_CMD", {"ANGLE_REQ_RAD": angle, "ENABLE": enable}, counter)


def _accel(a, enable, counter=0):
    return CODEC.encode("ACCEL_CMD", {"ACCEL_REQ_MPS2": a, "ENABLE": enable}, counter)


def test_whitelist_blocks_everything_but_the_stack_commands():
    g = _gate()
    ctx = GateContext(0.0, True, 0.0, 10.0)
    status = CODEC.encode("STEER_STATUS", {"ANGLE_RAD": 0, "RATE_RADPS": 0, "TORQUE_NM": 0, "MODE": 2}, 0)
    assert g.check(status, ctx).startswith("whitelist")
    assert g.check(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False), ctx).startswith("whitelist")
    assert g.check(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=True), ctx).startswith("whitelist")
    assert g.fault_active(0.5) and not g.fault_active(1.5)


def test_engaged_only_and_follow_rule():
    g = _gate()
    assert g.check(_steer(0.3, 1), GateContext(0.0, False, 0.3, 5.0)).startswith("engaged_only")
    assert g.check(_accel(0.5, 1), GateContext(1.0, False, 0.3, 5.0)).startswith("engaged_only")
    g = _gate()
    assert g.check(_steer(0.32, 0), GateContext(0.0, False, 0.30, 5.0)) is None
    assert g.check(_steer(0.50, 0), GateContext(0.05, False, 0.30, 5.0)).startswith("follow")


def test_angle_limit():
    g = _gate()
    assert g.check(_steer(P.max_steering_wheel_angle_rad, 1), GateContext(0.0, True, 8.3, 1.0)) is None
    g = _gate()
    assert g.check(_steer(8.6, 1), GateContext(0.0, True, 8.3, 1.0)).startswith("angle")


@pytest.mark.parametrize("v", [0.0, 5.0, 15.0, 25.0, 35.0, 50.0])
def test_rate_limit_matches_the_loop_schedule_independently(v):
    """What the loop's limiter lets through passes; 10 % more than its rate is blocked."""
    lim = GateLimits.for_vehicle(P)
    assert lim.rate_at(v) == pytest.approx(float(max_rate_radps(P, v)), rel=1e-12)
    g = _gate()
    t, angle = 0.0, 0.0
    assert g.check(_steer(angle, 1), GateContext(t, True, 0.0, v)) is None
    for _ in range(10):  # the loop's own limiter, ramping to a far target
        t += 0.05
        angle = float(limit_command(P, 8.0, angle, v, 0.05))
        assert g.check(_steer(angle, 1, 1), GateContext(t, True, 0.0, v)) is None
    t += 0.05
    too_fast = angle + 1.1 * lim.rate_at(v) * 0.05
    assert g.check(_steer(too_fast, 1), GateContext(t, True, 0.0, v)).startswith("rate")


def test_rate_cap_per_message():
    g = _gate()
    assert g.check(_accel(0.0, 0), GateContext(0.0, False, 0.0, 0.0)) is None
    assert g.check(_accel(0.0, 0), GateContext(0.01, False, 0.0, 0.0)).startswith("rate_cap")
    assert g.check(_accel(0.0, 0), GateContext(0.05, False, 0.0, 0.0)) is None


def test_accel_limits_and_malformed_frames():
    g = _gate()
    assert g.check(_accel(-9.0, 1), GateContext(0.0, True, 0.0, 10.0)).startswith("accel")
    bad = _steer(0.0, 0)
    bad.data[7] ^= 0xFF
    assert _gate().check(bad, GateContext(0.0, False, 0.0, 0.0)).startswith("malformed")
    assert sum(g.violations.values()) == 1


def test_counts_passed_and_violations():
    g = _gate()
    rng = np.random.default_rng(0)
    for k in range(20):
        g.check(_steer(float(rng.normal(0, 0.01)), 0), GateContext(0.05 * k, False, 0.0, 0.0))
    assert g.passed == 20 and not g.violations
