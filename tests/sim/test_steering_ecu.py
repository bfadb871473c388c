"""The actuator ECUs' gatekeeping rules (sim/steering_ecu.py), without a bus."""

from __future__ import annotations

import pytest

from controllers.vehicle_params import default_vehicle
from sim.steering_ecu import PowertrainEcu, PowertrainMode, SteeringEcu, SteeringLimits, SteerMode
from vehicle_io.can_codec import CanCodec

DT = 0.01
PERIOD = 0.05


def _stream(ecu, t0, t1, value, enable, period=PERIOD):
    """Commands every ``period`` from t0 to t1 (inclusive-ish), the ECU updated every 10 ms tick."""
    modes = []
    k0, k1 = round(t0 / DT), round(t1 / DT)
    every = round(period / DT)
    for k in range(k0, k1):
        t = k * DT
        if (k - k0) % every == 0:
            ecu.on_command(t, value, enable)
        ecu.update(t, 0.0)
        modes.append(ecu.mode)
    return modes


def test_modes_match_the_dbc_value_tables():
    codec = CanCodec()
    assert codec.choices("STEER_STATUS", "MODE") == {m.value: m.name.lower() for m in SteerMode}
    assert codec.choices("POWERTRAIN_STATUS", "MODE") == {m.value: m.name.lower() for m in PowertrainMode}


def test_manual_without_commands_and_the_wheel_stays_where_it_is():
    ecu = SteeringEcu()
    assert ecu.update(0.0, 0.7) == 0.7
    assert ecu.mode == SteerMode.MANUAL
    # The reference is the angle when it stopped being active, not re-read (no drift).
    assert ecu.update(0.01, 0.69) == 0.7


def test_enable_zero_is_ready_enable_one_is_active_and_follows_the_request():
    ecu = SteeringEcu()
    ecu.on_command(0.0, 0.3, enable=False)
    assert ecu.update(0.0, 0.1) == 0.1
    assert ecu.mode == SteerMode.READY
    ecu.on_command(0.05, 0.3, enable=True)
    assert ecu.update(0.05, 0.1) == 0.3
    assert ecu.mode == SteerMode.ACTIVE
    ecu.on_command(0.10, -0.2, enable=True)
    assert ecu.update(0.10, 0.25) == -0.2
    # ENABLE back to 0: ready, the wheel is held at its angle of that moment.
    ecu.on_command(0.15, 0.5, enable=False)
    assert ecu.update(0.15, -0.1) == -0.1
    assert ecu.mode == SteerMode.READY


def test_first_engagement_needs_no_edge():
    ecu = SteeringEcu()
    ecu.on_command(0.0, 0.4, enable=True)
    assert ecu.update(0.0, 0.0) == 0.4
    assert ecu.mode == SteerMode.ACTIVE


def test_falls_back_to_manual_200ms_after_the_last_accepted_command():
    ecu = SteeringEcu()
    modes = _stream(ecu, 0.0, 1.0, 0.2, True)
    assert set(modes) == {SteerMode.ACTIVE}  # a 50 ms stream never times out
    last_cmd = 95 * DT
    for k in range(100, 140):
        t = k * DT
        ref = ecu.update(t, 0.15)
        if t - last_cmd <= 0.2 + 1e-9:
            assert ecu.mode == SteerMode.ACTIVE and ref == 0.2, t
        else:
            assert ecu.mode == SteerMode.MANUAL and ref == 0.15, t
    # The stack comes back with ENABLE=1: that is its consent, no edge needed after a timeout.
    ecu.on_command(1.5, 0.1, True)
    assert ecu.update(1.5, 0.15) == 0.1 and ecu.mode == SteerMode.ACTIVE


def test_a_slower_stream_than_the_timeout_is_not_alive():
    ecu = SteeringEcu()
    modes = _stream(ecu, 0.0, 2.0, 0.2, True, period=0.25)
    assert SteerMode.MANUAL in modes and SteerMode.ACTIVE in modes


def test_driver_override_ignores_commands_and_needs_an_enable_edge():
    ecu = SteeringEcu()
    _stream(ecu, 0.0, 0.5, 0.3, True)
    assert ecu.mode == SteerMode.ACTIVE
    ecu.trigger_driver_override(0.5)  # from the latest update, 0.49
    held = ecu.update(0.50, 0.28)
    assert ecu.mode == SteerMode.DRIVER_OVERRIDE and held == 0.28
    # Commands during the override: ignored, the driver holds the wheel where it is.
    modes = _stream(ecu, 0.5, 0.99, -1.0, True)
    assert set(modes) == {SteerMode.DRIVER_OVERRIDE}
    assert ecu.update(0.985, 0.1) == 0.28
    # An ENABLE=0 during the override does not arm.
    _stream(ecu, 0.5, 0.95, -1.0, False)
    # After the override: the stream is alive, ENABLE=1 is not enough.
    modes = _stream(ecu, 1.0, 1.5, -1.0, True)
    assert set(modes) == {SteerMode.READY}
    assert ecu.update(1.5, 0.2) == 0.28
    # ENABLE 0 then 1 re-engages.
    _stream(ecu, 1.5, 1.6, -1.0, False)
    assert ecu.mode == SteerMode.READY
    _stream(ecu, 1.6, 1.7, -0.4, True)
    assert ecu.mode == SteerMode.ACTIVE and ecu.update(1.7, 0.0) == -0.4


def test_override_ends_in_manual_without_a_stream():
    ecu = SteeringEcu()
    ecu.update(0.1, 0.0)
    assert ecu.mode == SteerMode.MANUAL
    ecu.trigger_driver_override(0.3)
    assert ecu.mode_at(0.2) == SteerMode.DRIVER_OVERRIDE
    assert ecu.mode_at(0.41) == SteerMode.MANUAL
    with pytest.raises(ValueError):
        ecu.trigger_driver_override(-1.0)


def test_fault_blocks_everything_until_cleared_and_re_enabled():
    ecu = SteeringEcu()
    _stream(ecu, 0.0, 0.3, 0.3, True)
    ecu.inject_fault(True)
    modes = _stream(ecu, 0.3, 0.8, 0.6, False)  # even ENABLE=0 during the fault does not arm
    assert set(modes) == {SteerMode.FAULT}
    assert ecu.update(0.8, 0.0) != 0.6
    ecu.inject_fault(False)
    modes = _stream(ecu, 0.8, 1.0, 0.6, True)
    assert set(modes) == {SteerMode.READY}
    _stream(ecu, 1.0, 1.05, 0.6, False)
    _stream(ecu, 1.05, 1.1, 0.6, True)
    assert ecu.mode == SteerMode.ACTIVE


def test_powertrain_follows_only_when_active_and_brakes_gently_otherwise():
    pt = PowertrainEcu()
    assert pt.update(0.0, 0.0) == 0.0 and pt.mode == PowertrainMode.NOT_READY
    pt.on_command(0.0, 1.2, False)
    assert pt.update(0.0, 5.0) == -pt.release_decel_mps2 and pt.mode == PowertrainMode.READY
    pt.on_command(0.05, 1.2, True)
    assert pt.update(0.05, 5.0) == 1.2 and pt.mode == PowertrainMode.ACTIVE
    # Stream lost at speed: gentle braking, then held at standstill.
    assert pt.update(0.30, 5.0) == -pt.release_decel_mps2 and pt.mode == PowertrainMode.NOT_READY
    assert pt.update(0.31, 0.0) == 0.0
    pt.inject_fault(True)
    pt.on_command(0.4, 2.0, True)
    assert pt.update(0.4, 3.0) < 0 and pt.mode == PowertrainMode.FAULT
    pt.inject_fault(False)
    pt.on_command(0.45, 2.0, True)
    assert pt.update(0.45, 3.0) < 0 and pt.mode == PowertrainMode.READY
    pt.on_command(0.5, 0.0, False)
    pt.on_command(0.55, 2.0, True)
    assert pt.update(0.55, 3.0) == 2.0 and pt.mode == PowertrainMode.ACTIVE


def test_reference_derivative_is_the_backward_difference_over_one_command_period():
    ecu = SteeringEcu()
    ecu.on_command(0.0, 0.10, enable=True)
    ecu.update(0.0, 0.1)
    assert ecu.reference_rate(0.0) == 0.0  # the first ACTIVE reference: no derivative (bumpless)
    ecu.on_command(0.05, 0.13, enable=True)
    rates = []
    for k in range(5, 12):  # ticks 0.05 .. 0.11 s
        ecu.update(k * DT, 0.12)
        rates.append(ecu.reference_rate(k * DT))
    # (0.13 - 0.10) / 0.05 s for the five 10 ms ticks of one command period, then 0
    assert rates[:5] == pytest.approx([0.6] * 5)
    assert rates[5:] == [0.0, 0.0]
    # leaving ACTIVE holds the wheel without a derivative kick
    ecu.on_command(0.12, 0.5, enable=False)
    ecu.update(0.12, 0.125)
    assert ecu.mode == SteerMode.READY
    assert ecu.reference_rate(0.12) == 0.0


# --- one sender per command (issue #17) -------------------------------------------------------------
# Limits from the vehicle file; the rate bound is the EPS's own schedule (rate_at), so a step of
# 8 rad in 50 ms (160 rad/s) is far beyond it at any speed and a step of 0.01 rad (0.2 rad/s) within.

P = default_vehicle()


def _limited(**kw):
    return SteeringEcu(limits=SteeringLimits.for_vehicle(P), **kw)


def _frames(ecu, t0, n, angle, enable, c0, period=PERIOD, on_frame=True):
    """``n`` frames of one sender from ``t0`` (counter from ``c0``), each seen by the stream check
    (``on_frame``) and then used as an accepted command, the ECU updated at each; returns used flags."""
    used = []
    for i in range(n):
        t = round(t0 + i * period, 6)
        if on_frame:
            ecu.on_frame(t, (c0 + i) % 16, enable)
        used.append(ecu.on_command(t, angle, enable, 0.0, (c0 + i) % 16))
        ecu.update(t, angle if ecu.mode == SteerMode.ACTIVE else 0.0)
    return used


@pytest.mark.parametrize("with_enable_zero", [False, True])
def test_an_enable_one_step_to_8_rad_is_refused_with_or_without_an_enable_zero_frame_before_it(with_enable_zero):
    ecu = _limited()
    assert all(_frames(ecu, 0.0, 10, 0.5, True, 0))
    assert ecu.mode == SteerMode.ACTIVE
    t, c = 0.5, 10
    if with_enable_zero:  # the stack lets go for one frame: its angle follows the wheel (0.5)
        assert _frames(ecu, t, 1, 0.5, False, c) == [True]
        assert ecu.mode == SteerMode.READY
        t, c = t + PERIOD, c + 1
    assert not ecu.on_command(t, 8.0, True, 0.0, c)
    assert ecu.limit_rejections == {"rate": 1}
    assert ecu.update(t, 0.5) != 8.0


def test_enable_zero_angles_are_rate_history_an_engagement_starts_near_them():
    ecu = _limited()
    assert all(_frames(ecu, 0.0, 10, 0.2, False, 0))  # READY, the stack's frames follow the wheel at 0.2
    assert not ecu.on_command(0.5, 8.0, True, 0.0, 10)  # a step away from the wheel: refused
    assert ecu.limit_rejections["rate"] == 1 and ecu.mode == SteerMode.READY
    assert ecu.on_command(0.55, 0.21, True, 0.0, 11)  # the stack's engagement, one rate step: used
    assert ecu.update(0.55, 0.2) == 0.21 and ecu.mode == SteerMode.ACTIVE


def test_without_commands_for_the_history_time_the_first_request_is_checked_for_its_angle_only():
    ecu = _limited()
    _frames(ecu, 0.0, 5, 0.0, False, 0)
    t = 0.2 + ecu.limits.history_s + 0.1  # the ENABLE=0 angles have left the history
    assert ecu.on_command(t, 2.0, True, 0.0, 5)
    assert not ecu.on_command(t + PERIOD, P.max_steering_wheel_angle_rad + 0.01, True, 0.0, 6)
    assert ecu.limit_rejections == {"angle": 1}


def test_after_a_disengage_an_enable_one_whose_counter_repeats_or_jumps_is_refused():
    ecu = _limited()
    _frames(ecu, 0.0, 6, 0.3, True, 0)          # ACTIVE, counters 0..5
    _frames(ecu, 0.3, 1, 0.3, False, 6)         # disengaged: ENABLE=0 with counter 6
    assert ecu.mode == SteerMode.READY
    assert not ecu.on_command(0.35, 0.3, True, 0.0, 6)  # a repeat
    assert not ecu.on_command(0.40, 0.3, True, 0.0, 9)  # a jump
    assert ecu.limit_rejections == {"counter": 2} and ecu.update(0.4, 0.3) == 0.3 and ecu.mode == SteerMode.READY
    assert not ecu.limit_fault  # an unconfirmed engagement is refused, it is not a limit fault
    # ENABLE=0 frames carry no consent and are used whatever their counter; they re-anchor it.
    assert ecu.on_command(0.45, 0.3, False, 0.0, 12)
    assert ecu.on_command(0.50, 0.3, True, 0.0, 13)
    ecu.update(0.5, 0.3)
    assert ecu.mode == SteerMode.ACTIVE
    # While ACTIVE a jump (a lost frame) is the receiver's business: used.
    assert ecu.on_command(0.60, 0.3, True, 0.0, 15)


@pytest.mark.parametrize("pattern, conflict", [
    ("one sender, 50 ms", False),
    ("a lost frame", False),
    ("two frames in one tick (a late one), counter +1", False),
    ("a repeated counter", True),
    ("a counter going back", True),
    ("a close frame whose counter jumps", True),
    ("8 ahead (7 lost: half the modulus, still forward)", False),
    ("9 ahead (read as 7 back)", True),
])
def test_the_stream_check_tells_a_second_sender_from_one_sender_with_losses_and_jitter(pattern, conflict):
    ecu = SteeringEcu()
    times, counters = [0.0, 0.05, 0.1], [0, 1, 2]
    extra = {"one sender, 50 ms": (0.15, 3), "a lost frame": (0.2, 4),
             "two frames in one tick (a late one), counter +1": (0.1, 3), "a repeated counter": (0.15, 2),
             "a counter going back": (0.15, 0), "a close frame whose counter jumps": (0.11, 4),
             "8 ahead (7 lost: half the modulus, still forward)": (0.15, 10), "9 ahead (read as 7 back)": (0.15, 11),
             }[pattern]
    seen = [ecu.on_frame(t, c, True) for t, c in zip([*times, extra[0]], [*counters, extra[1]], strict=True)]
    assert seen == [False, False, False, conflict]
    assert ecu.stream_fault == conflict and ecu.stream_conflicts == int(conflict)


def test_a_counter_after_a_gap_longer_than_the_timeout_starts_a_new_stream():
    ecu = SteeringEcu()
    ecu.on_frame(0.0, 5, True)
    assert not ecu.on_frame(0.0 + ecu.command_timeout_s + 0.05, 5, True)


def _hijacked(ecu, t0, t1, stack_enable, stack_c0=0):
    """The stack's frames every 50 ms and a second sender's every 10 ms tick in between, continuing
    the last counter seen with ENABLE=1 (steer_hijack); both reach the stream check, the frames a
    receiver's E2E check would accept (counter + 1 of the previous frame) reach on_command too."""
    last, stack_c, modes = None, stack_c0, []
    for k in range(round(t0 / DT), round(t1 / DT)):
        t = k * DT
        frames = []
        if k % 5 == 0:
            frames.append((stack_c, stack_enable, 0.0))
            stack_c += 1
        frames.append(((last + 1) % 16 if last is not None else 0, True, 0.01 * k))
        for c, en, angle in frames:
            ecu.on_frame(t, c, en)
            if last is None or (c - last) % 16 == 1:
                ecu.on_command(t, angle, en, 0.0, c)
            last = c
        ecu.update(t, 0.0)
        modes.append(ecu.mode)
    return modes, stack_c


def test_a_second_sender_is_a_stream_fault_the_stacks_enable_zero_leaves_active_whatever_else_is_on_the_bus():
    ecu = _limited()
    _frames(ecu, 0.0, 10, 0.0, True, 0)
    assert ecu.mode == SteerMode.ACTIVE
    # The stack disengages (ENABLE=0) while another sender keeps ENABLE=1 frames coming: FAULT at
    # the stack's first frame after the other's (one 50 ms cycle at most), and never ACTIVE again.
    modes, c = _hijacked(ecu, 0.5, 3.0, stack_enable=False, stack_c0=10)
    assert SteerMode.ACTIVE not in modes[5:]
    assert modes[-1] == SteerMode.FAULT and ecu.stream_faults == 1 and ecu.stream_conflicts >= 40
    # The other sender stops: the stack's clean ENABLE=0 stream clears the fault after stream_clean_s,
    # and only a new ENABLE 0 -> 1 edge engages.
    t_clean = 3.0
    ready_at = None
    for i in range(40):
        t = round(t_clean + i * PERIOD, 6)
        ecu.on_frame(t, (c + i) % 16, False)
        ecu.on_command(t, 0.0, False, 0.0, (c + i) % 16)
        ecu.update(t, 0.0)
        if ready_at is None and ecu.mode == SteerMode.READY:
            ready_at = t
    assert ready_at == pytest.approx(t_clean + ecu.stream_clean_s)
    c += 40
    ecu.on_frame(5.0, c % 16, True)
    ecu.on_command(5.0, 0.0, True, 0.0, c % 16)
    ecu.update(5.0, 0.0)
    assert ecu.mode == SteerMode.ACTIVE


def test_a_second_sender_cannot_take_over_from_a_disengaged_stack():
    ecu = _limited()
    _frames(ecu, 0.0, 10, 0.0, False, 0)  # READY: the stack sends ENABLE=0
    modes, _ = _hijacked(ecu, 0.5, 2.0, stack_enable=False, stack_c0=10)
    active = [m == SteerMode.ACTIVE for m in modes]
    # ACTIVE under the other sender for less than one stack cycle (until the stack's next frame).
    assert sum(active) < PERIOD / DT and not any(active[5:])
    assert ecu.stream_fault


def test_the_stacks_enable_zero_does_not_clear_a_limit_fault_while_another_sender_sends_enable_one():
    ecu = _limited()
    _frames(ecu, 0.0, 4, 0.0, True, 0)
    for i in range(3):  # three impossible requests: limit fault
        ecu.on_command(0.2 + i * PERIOD, 8.0 * (-1) ** i, True, 0.0, 4 + i)
    ecu.update(0.3, 0.0)
    assert ecu.limit_fault and ecu.mode == SteerMode.FAULT
    # The stack sends ENABLE=0 from now on; another node's ENABLE=1 frames get through the receiver
    # too (as accepted commands, no stream check): the fault stays for as long as they come.
    for k in range(100):
        t = 0.4 + k * DT
        if k % 5 == 0:
            ecu.on_command(t, 0.0, False, 0.0)
        if k % 5 == 2:
            ecu.on_command(t, 1.0, True, 0.0)
        ecu.update(t, 0.0)
        assert ecu.mode == SteerMode.FAULT, t
    # The other sender stops: clean for stream_clean_s, then cleared at the next ENABLE=0 frame.
    t0 = 1.4
    for k in range(21):
        ecu.on_command(t0 + k * PERIOD, 0.0, False, 0.0)
        ecu.update(t0 + k * PERIOD, 0.0)
    assert not ecu.limit_fault and ecu.mode == SteerMode.READY


def test_stream_settings_are_checked():
    with pytest.raises(ValueError):
        SteeringEcu(stream_clean_s=-1.0)
    with pytest.raises(ValueError):
        SteeringEcu(counter_modulus=2)
