"""The actuator ECUs' gatekeeping rules (sim/steering_ecu.py), without a bus."""

from __future__ import annotations

import pytest

from sim.steering_ecu import PowertrainEcu, PowertrainMode, SteeringEcu, SteerMode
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
