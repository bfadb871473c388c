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


# -- absolute limits (issue #17 item 6) ------------------------------------------------------------

ABSURD = P.with_(max_steering_wheel_angle_rad=100.0, max_steering_wheel_rate_radps=1000.0)
"""A vehicle file asking for 100 rad and 1000 rad/s (the issue's): TOML validation refuses it
(tests/controllers/test_vehicle_validation.py); built in code it must still not widen the gate."""


@pytest.mark.parametrize("limits", [
    GateLimits.for_vehicle(ABSURD),
    GateLimits(100.0, (0.0,), (1000.0,), 50.0, 50.0, angle_margin_rad=1.0),
    GateLimits(float("nan"), (0.0,), (float("nan"),), 3.0, 8.0, angle_margin_rad=float("nan")),
], ids=["absurd-vehicle", "absurd-limits", "nan-limits"])
def test_no_vehicle_or_limits_object_widens_the_hard_bounds(limits):
    from vehicle_io.safety_gate import HARD_ANGLE_MARGIN_RAD, HARD_MAX_SW_ANGLE_RAD, HARD_MAX_SW_RATE_RADPS

    g = SafetyGate(CODEC, limits)
    assert g.max_angle_rad == pytest.approx(HARD_MAX_SW_ANGLE_RAD) and g.rate_at(0.0) == HARD_MAX_SW_RATE_RADPS
    assert g.check(_steer(9.0, 1), GateContext(0.0, True, 8.3, 1.0)).startswith("angle")
    assert g.check(_steer(-9.0, 1), GateContext(0.1, True, -8.3, 1.0)).startswith("angle")
    top = HARD_MAX_SW_ANGLE_RAD + HARD_ANGLE_MARGIN_RAD
    assert g.check(_steer(round(top - 0.0005, 3), 1), GateContext(0.2, True, 8.3, 1.0)) is None
    # 1000 rad/s asked; 10 % above the hard 500 deg/s over one cycle is blocked, the hard rate passes
    g = SafetyGate(CODEC, limits)
    assert g.check(_steer(0.0, 1), GateContext(0.0, True, 0.0, 1.0)) is None
    assert g.check(_steer(0.99 * HARD_MAX_SW_RATE_RADPS * 0.05, 1), GateContext(0.05, True, 0.0, 1.0)) is None
    step = 1.1 * HARD_MAX_SW_RATE_RADPS * 0.05
    assert g.check(_steer(0.99 * HARD_MAX_SW_RATE_RADPS * 0.05 + step, 1),
                   GateContext(0.1, True, 0.0, 1.0)).startswith("rate")


def test_a_negative_limit_blocks_every_enabled_steering_frame():
    g = SafetyGate(CODEC, GateLimits(-1.0, (0.0,), (-5.0,), 3.0, 8.0))
    assert g.max_angle_rad == 0.0
    assert g.check(_steer(0.01, 1), GateContext(0.0, True, 0.0, 1.0)).startswith("angle")
    assert g.check(_steer(0.0, 1), GateContext(0.05, True, 0.0, 1.0)) is None  # no movement at all
    assert g.check(_steer(0.001, 1), GateContext(0.10, True, 0.0, 1.0)) is None  # inside the 2-step margin
    assert g.check(_steer(0.003, 1), GateContext(0.15, True, 0.0, 1.0)).startswith("angle")


def test_the_dbc_range_caps_the_acceleration():
    g = SafetyGate(CODEC, GateLimits.for_vehicle(P.with_(max_accel_mps2=50.0, max_decel_mps2=50.0)))
    lo, hi = CODEC.signal_range("ACCEL_CMD", "ACCEL_REQ_MPS2")
    assert (g.max_accel_mps2, g.max_decel_mps2) == (hi, -lo)


def test_an_enable_0_frame_does_not_reset_the_rate_history():
    """ENABLE=1 at 0 rad, an ENABLE=0 frame at a wheel turned to 8 rad, ENABLE=1 at 8 rad 50 ms later:
    8 rad in 0.1 s since the last enabled frame is far above any rate (issue #17 item 3's hole)."""
    g = _gate()
    assert g.check(_steer(0.0, 1), GateContext(0.0, True, 0.0, 1.0)) is None
    assert g.check(_steer(8.0, 0), GateContext(0.05, False, 8.0, 1.0)) is None
    assert g.check(_steer(8.0, 1), GateContext(0.10, True, 8.0, 1.0)).startswith("rate")


def test_non_finite_context_never_lets_a_frame_through_unchecked():
    g = _gate()
    assert g.check(_steer(0.0, 0), GateContext(float("nan"), False, 0.0, 0.0)).startswith("context")
    assert g._fault_until == -float("inf")  # a NaN time does not set the latch to NaN
    assert _gate().check(_steer(0.0, 0), GateContext(0.0, False, float("nan"), 0.0)).startswith("follow")
    # unknown speed: the lowest rate of the schedule
    assert _gate().rate_at(float("nan")) == pytest.approx(0.3 * P.max_steering_wheel_rate_radps)


# -- one time base (issue #17 item 7) ------------------------------------------------------------

def _jittered_drive(speedup: float, use_command_dt: bool, seed: int = 0) -> tuple[list[str | None], int]:
    """Rate-saturated commands (targets alternating +-8 rad) on cycle timestamps as the loop takes them
    (t = clock.now() - jitter: the scheduled time plus the delay between two clock reads, times the
    clock's speedup, up to 2 ms of wall time; a deadline miss now and then skips slots).
    Returns the gate's verdicts and how many steps were rate-saturated."""
    from vehicle_io.loop import command_dt
    from vehicle_io.safety_gate import hard_rate_at

    rng = np.random.default_rng(seed)
    g, v = _gate(), 5.0
    lim_p = P.with_(max_steering_wheel_rate_radps=min(P.max_steering_wheel_rate_radps, hard_rate_at(v)))
    verdicts, saturated, prev, t_prev, slot = [], 0, 0.0, None, 0
    for k in range(400):
        slot += 1 + (rng.random() < 0.03) * int(rng.integers(1, 3))
        t = slot * 0.05 + speedup * rng.uniform(0.0, 0.002)
        target = 8.0 if (k // 25) % 2 == 0 else -8.0
        dt = command_dt(t, t_prev, 0.05) if use_command_dt else 0.05
        cmd = float(limit_command(lim_p, target, prev, v, dt))
        saturated += abs(abs(cmd - prev) - float(max_rate_radps(lim_p, v)) * dt) < 1e-9
        verdicts.append(g.check(_steer(cmd, 1, k), GateContext(t, True, 0.0, v)))
        prev, t_prev = cmd, t
    return verdicts, saturated


@pytest.mark.parametrize("speedup", [1.0, 2.0, 4.0])
def test_jittered_cycle_times_give_no_false_block_with_rate_saturated_commands(speedup):
    verdicts, saturated = _jittered_drive(speedup, use_command_dt=True)
    assert saturated > 300, "the commands must ride the rate limit"
    assert [v for v in verdicts if v is not None] == []


def test_the_old_fixed_period_limiter_is_blocked_on_the_same_timestamps():
    """The limiter stepping a fixed 50 ms while the gate measures the cycle times (the issue's
    "rate: 7.03 rad/s above 6.98" at --speedup 2): this test's drive must catch it."""
    verdicts, _ = _jittered_drive(2.0, use_command_dt=False)
    assert any(v is not None and v.startswith("rate") for v in verdicts)


def test_a_real_over_rate_frame_is_still_blocked_on_jittered_timestamps():
    g = _gate()
    rate = g.rate_at(5.0)
    assert g.check(_steer(0.0, 1), GateContext(0.0, True, 0.0, 5.0)) is None
    t = 0.0503  # a jittered cycle time
    assert g.check(_steer(1.1 * rate * t, 1), GateContext(t, True, 0.0, 5.0)).startswith("rate")


# -- exact edges and messages (mutation testing: each assert pins one rule's boundary) ------------

def test_violations_are_counted_by_kind_and_the_last_one_kept():
    g = _gate()
    ctx = GateContext(0.0, True, 0.0, 0.0)
    for _ in range(2):
        reason = g.check(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False), ctx)
    assert g.violations == {"whitelist": 2}
    assert g.last_violation == reason == "whitelist: id 0x7FF is not a stack command"


def test_the_latch_ends_exactly_latch_s_after_the_violation():
    g = _gate()
    g.check(_steer(9.0, 1), GateContext(2.0, True, 0.0, 0.0))
    assert g.fault_active(2.0 + g.latch_s - 1e-9) and not g.fault_active(2.0 + g.latch_s)


def test_rate_cap_edge_and_message_late_in_a_drive():
    g = _gate()
    assert g.check(_accel(0.0, 0), GateContext(10.0, False, 0.0, 0.0)) is None
    assert g.check(_accel(0.0, 0), GateContext(10.01, False, 0.0, 0.0)) == \
        "rate_cap: ACCEL_CMD 10.0 ms after the previous one"
    g = _gate()
    assert g.check(_accel(0.0, 0), GateContext(0.0, False, 0.0, 0.0)) is None
    assert g.check(_accel(0.0, 0), GateContext(0.025, False, 0.0, 0.0)) is None  # exactly half a cycle: allowed


def test_accel_limits_are_inclusive_and_exact():
    for a, ok in ((-P.max_decel_mps2, True), (P.max_accel_mps2, True), (P.max_accel_mps2 + 0.001, False),
                  (-P.max_decel_mps2 - 0.001, False), (P.max_accel_mps2 + 0.5, False)):
        verdict = _gate().check(_accel(a, 1), GateContext(0.0, True, 0.0, 10.0))
        assert (verdict is None) == ok, (a, verdict)


def test_follow_tolerance_is_inclusive():
    g = _gate()
    assert g.check(_steer(0.05, 0), GateContext(0.0, False, 0.0, 0.0)) is None
    assert g.check(_steer(0.101, 0), GateContext(0.05, False, 0.0, 0.0)).startswith("follow")


def test_rate_message_and_the_first_engaged_frame_checked_against_the_followed_wheel():
    g = _gate()
    assert g.check(_steer(0.5, 1), GateContext(0.0, True, 0.5, 1.0)) is None
    assert g.check(_steer(1.5, 1), GateContext(0.05, True, 0.5, 1.0)) == "rate: 20.00 rad/s above 6.98"
    # enabled at 0 rad, then disengaged following a wheel at 0.7 rad: engaging again at 0 rad would step
    # the wheel by 0.7 rad in 50 ms (the last frame that passed), however long ago the last enabled one was
    g = _gate()
    assert g.check(_steer(0.0, 1), GateContext(0.0, True, 0.0, 1.0)) is None
    assert g.check(_steer(0.7, 0), GateContext(1.0, False, 0.7, 1.0)) is None
    assert g.check(_steer(0.0, 1), GateContext(1.05, True, 0.7, 1.0)).startswith("rate")
