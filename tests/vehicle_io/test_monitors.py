"""The run-time monitors of vehicle_io.monitors against hand-made sequences."""

from __future__ import annotations

import math
from types import MappingProxyType

import can
import numpy as np
import pytest

from vehicle_io.can_codec import CanCodec, DecodedFrame
from vehicle_io.can_store import Latest, RxEvent
from vehicle_io.monitors import (
    ArrivalMonitor,
    ArrivalThresholds,
    FollowMonitor,
    FollowThresholds,
    ForeignSenderMonitor,
    FrozenSignal,
    FrozenSignalMonitor,
    FrozenThresholds,
    frozen_samples,
    powertrain_failure,
    same_quantum_bound,
)

T = 0.05
CODEC = CanCodec()


# --- follow ---------------------------------------------------------------------------------------


def _follow(cmds, meas, engaged=True, th=None):
    mon = FollowMonitor(th or FollowThresholds())
    return [mon.update(k * T, engaged, c, m) for k, (c, m) in enumerate(zip(cmds, meas, strict=True))]


def test_an_eps_that_covers_half_of_each_step_per_cycle_never_trips():
    # A sine of 3 rad amplitude at 0.5 Hz: up to 9.4 rad/s, i.e. 0.47 rad per cycle.
    k = np.arange(2000)
    cmd = 3.0 * np.sin(2 * math.pi * 0.5 * k * T)
    prev = np.r_[0.0, cmd[:-1]]
    meas = prev + 0.5 * (cmd - prev)  # measured one cycle later: halfway from the old command
    out = _follow(np.r_[0.0, cmd[:-1]], np.r_[0.0, meas[:-1]] + 0.02 * np.sign(np.sin(k)))
    assert all(o is None for o in out)


def test_a_stuck_wheel_under_a_ramp_trips_after_the_persistence_time():
    th = FollowThresholds(margin_rad=0.05, persistence_s=0.25, hold_s=1.0)
    cmd = 0.025 * np.arange(40)  # 0.5 rad/s
    out = _follow(cmd, np.zeros(40), th=th)
    # |cmd_k - 0| = 0.025 k exceeds 0.05 + 0.025 from k = 4 (t = 0.2 s); tripped 0.25 s later.
    first = next(k for k, o in enumerate(out) if o is not None)
    assert first * T == pytest.approx(0.2 + 0.25)
    assert "does not follow" in out[first]


def test_disengaged_never_trips_and_a_trip_is_held_then_released():
    cmd = 0.025 * np.arange(40)
    assert all(o is None for o in _follow(cmd, np.zeros(40), engaged=False))
    th = FollowThresholds(margin_rad=0.05, persistence_s=0.1, hold_s=0.5)
    mon = FollowMonitor(th)
    t_trip = None
    for k in range(30):  # a wheel stuck at 0 under a 1 rad command
        if mon.update(k * T, True, 1.0, 0.0) is not None and t_trip is None:
            t_trip = k * T
    assert t_trip == pytest.approx(0.1)
    # Disengaged: the command follows the wheel; the failure stays for hold_s after the last trip.
    last = 29 * T
    held = [(k * T, mon.update(k * T, False, 0.0, 0.0)) for k in range(30, 60)]
    assert all(r is not None for t, r in held if t <= last + 0.5 - 1e-9)
    assert all(r is None for t, r in held if t > last + 0.5 + 1e-9)


def test_one_held_request_does_not_trip():
    cmd = np.full(40, 0.5)
    meas = np.full(40, 0.5)
    meas[10:12] = 0.0  # two cycles away from the command (an EPS rejection, a hiccup)
    assert all(o is None for o in _follow(cmd, meas))


def test_a_trip_is_held_for_hold_s_whatever_the_cycle_it_tripped_in():
    """hold_s = 2.0 s at 20 Hz is 40 cycles after the last cycle over the limit, then released: the same
    count for every trip time, although stamps k * 50 ms are not exact binary fractions."""
    th = FollowThresholds(margin_rad=0.1, persistence_s=0.25, hold_s=2.0)
    cycles = round(th.hold_s / T)
    for k_trip in range(5, 400, 7):  # the cycle of the last over-limit error
        mon = FollowMonitor(th)
        k_start = k_trip - 5  # five cycles over the limit: persistence 0.25 s reached at k_trip
        for k in range(k_start, k_trip + 1):
            mon.update(k * T, True, 1.0, 0.0)  # a wheel stuck at 0 under a 1 rad command
        held = [mon.update(k * T, False, 0.0, 0.0) for k in range(k_trip + 1, k_trip + cycles + 3)]
        assert all(r is not None for r in held[:cycles]), k_trip
        assert held[cycles:] == [None, None], k_trip


def test_the_reason_gives_the_error_the_limit_and_how_long_it_lasted():
    """A constant 1 rad command (no step, so the limit is the margin) and a wheel stuck at 0: the reason
    reports |cmd - meas| = 1 rad above 0.1 rad, for the persistence time when it trips."""
    mon = FollowMonitor(FollowThresholds(margin_rad=0.1, persistence_s=0.25, hold_s=1.0))
    out = [mon.update(10.0 + k * T, True, 1.0, 0.0) for k in range(6)]
    assert out[:5] == [None] * 5
    assert "1.000 rad > 0.100 rad for 0.25 s" in out[5]


# --- frozen ---------------------------------------------------------------------------------------


def test_the_same_quantum_bound_holds_for_quantised_gaussian_noise():
    rng = np.random.default_rng(1)
    q, sigma = 0.01, 0.02
    for mean in (0.0, 0.003, 0.005, 12.3456):
        raw = np.round((mean + rng.normal(0.0, sigma, 400_000)) / q)
        p_pair = float(np.mean(raw[1:] == raw[:-1]))
        bound = same_quantum_bound(q, sigma)
        assert p_pair <= bound
        assert p_pair >= 0.5 * bound  # not uselessly loose (q / (2 sqrt(pi) sigma) = bound / sqrt(2))


@pytest.mark.parametrize("q, sigma", [(0.01, 0.02), (0.0002, 0.002), (0.001, 0.05), (0.001, 0.002),
                                      (1e-9, 1.0)])  # a quantum far below the noise: 2 samples
def test_frozen_samples_is_the_smallest_run_below_the_false_alarm_rate(q, sigma):
    p = q / (math.sqrt(2 * math.pi) * sigma)
    m = frozen_samples(q, sigma, 1e-12)
    assert p**m < 1e-12 <= p ** (m - 1)
    assert frozen_samples(q, sigma) == m  # 1e-12 is the documented default


def test_the_same_quantum_bound_is_a_probability():
    """A quantum wider than the noise: the bound saturates at 1 (certain), never above."""
    assert same_quantum_bound(1.0, 0.01) == 1.0
    assert same_quantum_bound(0.01, 0.02) == pytest.approx(0.01 / (math.sqrt(2 * math.pi) * 0.02))


def test_a_signal_without_noise_above_its_quantum_is_refused():
    with pytest.raises(ValueError, match="not above the quantum"):
        frozen_samples(0.01, 0.001)


def _latest(msg, signals, rx):
    return Latest(msg, MappingProxyType(signals), 0, rx, rx)


def _wheels(v):
    return dict.fromkeys(("FL_MPS", "FR_MPS", "RL_MPS", "RR_MPS"), v)


def test_noisy_signals_are_not_flagged_and_a_frozen_one_is_after_its_sample_count():
    sig = (FrozenSignal("WHEEL_SPEEDS", "RL_MPS", 0.02), FrozenSignal("IMU", "YAW_RATE_RADPS", 0.002))
    mon = FrozenSignalMonitor(CODEC, sig)
    rng = np.random.default_rng(2)
    n = 40_000  # 2000 s of 20 Hz checks
    v = np.round((10.0 + rng.normal(0, 0.02, n)) / 0.01) * 0.01
    r = np.round((0.05 + rng.normal(0, 0.002, n)) / 0.0002) * 0.0002
    for k in range(n):
        t = k * T
        out = mon.update(10.0, {"WHEEL_SPEEDS": _latest("WHEEL_SPEEDS", _wheels(v[k]), t),
                                "IMU": _latest("IMU", {"YAW_RATE_RADPS": r[k]}, t)})
        assert out is None, (k, out)
    # The yaw rate freezes (frames still fresh): flagged once it has not changed over its limit.
    limit = mon.limits[("IMU", "YAW_RATE_RADPS")]
    first = None
    for j in range(1, 40):
        t = (n + j) * T
        out = mon.update(10.0, {"WHEEL_SPEEDS": _latest("WHEEL_SPEEDS", _wheels(v[j]), t),
                                "IMU": _latest("IMU", {"YAW_RATE_RADPS": r[-1]}, t)})
        if out is not None and first is None:
            first = j
            assert "IMU.YAW_RATE_RADPS" in out and "WHEEL_SPEEDS" not in out
    assert first == limit


def test_a_frame_seen_twice_is_one_sample_and_standstill_is_not_checked():
    mon = FrozenSignalMonitor(CODEC, (FrozenSignal("IMU", "YAW_RATE_RADPS", 0.002),))
    limit = mon.limits[("IMU", "YAW_RATE_RADPS")]
    frame = _latest("IMU", {"YAW_RATE_RADPS": 0.01}, 1.0)
    assert all(mon.update(10.0, {"IMU": frame}) is None for _ in range(5 * limit))  # no new frame
    assert all(mon.update(0.5, {"IMU": _latest("IMU", {"YAW_RATE_RADPS": 0.01}, 2.0 + k * T)}) is None
               for k in range(5 * limit))  # stopped
    outs = [mon.update(10.0, {"IMU": _latest("IMU", {"YAW_RATE_RADPS": 0.01}, 9.0 + k * T)})
            for k in range(limit + 1)]
    assert outs[:-1] == [None] * limit and outs[-1] is not None


def test_the_default_check_times_are_the_documented_ones():
    """Module docstring: with the DBC quanta and the sensors' noise the loop (20 Hz) flags a frozen signal
    after 0.3 s (accelerations), 0.45 s (yaw rate), 0.9 s (steering angle, wheel speeds)."""
    limits = FrozenSignalMonitor(CODEC).limits
    expected = {("IMU", "ACCEL_LONG_MPS2"): 0.3, ("IMU", "ACCEL_LAT_MPS2"): 0.3, ("IMU", "YAW_RATE_RADPS"): 0.45,
                ("STEER_STATUS", "ANGLE_RAD"): 0.9,
                **{("WHEEL_SPEEDS", w): 0.9 for w in ("FL_MPS", "FR_MPS", "RL_MPS", "RR_MPS")}}
    assert {k: round(n * T, 3) for k, n in limits.items()} == expected


def test_the_false_alarm_rate_of_the_thresholds_sets_the_sample_counts():
    """FrozenThresholds.false_alarm_p = 1e-6: each limit is the smallest m with p**m below 1e-6, p from the
    signal's DBC quantum and its noise (fewer samples than at the default 1e-12)."""
    sig = FrozenSignal("IMU", "YAW_RATE_RADPS", 0.002)
    loose = FrozenSignalMonitor(CODEC, (sig,), FrozenThresholds(false_alarm_p=1e-6)).limits[("IMU", "YAW_RATE_RADPS")]
    strict = FrozenSignalMonitor(CODEC, (sig,)).limits[("IMU", "YAW_RATE_RADPS")]
    q = CODEC.db.get_message_by_name("IMU").get_signal_by_name("YAW_RATE_RADPS").scale
    p = q / (math.sqrt(2 * math.pi) * sig.noise_sigma)
    assert p**loose < 1e-6 <= p ** (loose - 1)
    assert loose < strict


def _steer(angle, rx):
    return _latest("STEER_STATUS", {"ANGLE_RAD": angle}, rx)


def test_each_signal_is_checked_even_when_another_message_is_missing():
    """IMU absent (a timeout is the CAN check's failure), the steering angle frozen: still flagged."""
    mon = FrozenSignalMonitor(CODEC, (FrozenSignal("IMU", "YAW_RATE_RADPS", 0.002),
                                      FrozenSignal("STEER_STATUS", "ANGLE_RAD", 0.002)))
    limit = mon.limits[("STEER_STATUS", "ANGLE_RAD")]
    outs = [mon.update(10.0, {"STEER_STATUS": _steer(0.1, k * T)}) for k in range(limit + 1)]
    assert outs[:-1] == [None] * limit
    assert outs[-1] is not None and "STEER_STATUS.ANGLE_RAD" in outs[-1]


def test_frozen_signals_are_checked_from_the_minimum_speed_on():
    """min_speed_mps = 2 m/s: at 2 m/s a frozen angle is flagged after its sample count, just below never."""
    sig = (FrozenSignal("STEER_STATUS", "ANGLE_RAD", 0.002),)
    th = FrozenThresholds(min_speed_mps=2.0)
    for speed, flagged in ((2.0, True), (1.99, False)):
        mon = FrozenSignalMonitor(CODEC, sig, th)
        limit = mon.limits[("STEER_STATUS", "ANGLE_RAD")]
        outs = [mon.update(speed, {"STEER_STATUS": _steer(0.1, k * T)}) for k in range(3 * limit)]
        assert (outs[limit] is not None) == flagged, speed


def test_the_reason_lists_every_frozen_signal_with_its_run_length():
    """Two signals frozen together: one reason, one item per signal, each with the number of identical
    samples (the first one and the ``limit`` fresh ones equal to it)."""
    mon = FrozenSignalMonitor(CODEC, (FrozenSignal("STEER_STATUS", "ANGLE_RAD", 0.002),
                                      FrozenSignal("WHEEL_SPEEDS", "RL_MPS", 0.02)))
    limit = mon.limits[("STEER_STATUS", "ANGLE_RAD")]
    assert limit == mon.limits[("WHEEL_SPEEDS", "RL_MPS")]  # the same p (quantum / noise), so together
    for k in range(limit + 1):
        out = mon.update(10.0, {"STEER_STATUS": _steer(0.1, k * T),
                                "WHEEL_SPEEDS": _latest("WHEEL_SPEEDS", {"RL_MPS": 10.0}, k * T)})
    items = out.split(", ")
    assert items == [f"STEER_STATUS.ANGLE_RAD 0.1 for {limit + 1} samples",
                     f"WHEEL_SPEEDS.RL_MPS 10 for {limit + 1} samples"]


# --- powertrain -----------------------------------------------------------------------------------


@pytest.mark.parametrize("mode, reason", [(0, "not_ready"), (1, None), (2, None), (3, "fault")])
def test_powertrain_must_be_ready_or_active(mode, reason):
    assert powertrain_failure(_latest("POWERTRAIN_STATUS", {"MODE": mode, "SPEED_MPS": 5.0}, 0.0)) == reason
    assert powertrain_failure(None) is None


def test_a_powertrain_mode_outside_the_value_table_forbids_engaging():
    """Only ready and active allow engaging: a value the VAL_ table does not name (a newer or wrong DBC on
    the powertrain's side) is a failure that names the raw mode."""
    why = powertrain_failure(_latest("POWERTRAIN_STATUS", {"MODE": 7, "SPEED_MPS": 5.0}, 0.0))
    assert why is not None and "7" in why


# --- arrival --------------------------------------------------------------------------------------


def _rx(name, t, reason=None):
    spec = CODEC.spec(name)
    frame = DecodedFrame(name, spec.frame_id, {}, True, 0, None)
    return RxEvent(can.Message(arbitration_id=spec.frame_id, data=bytes(8)), frame, t, reason)


def test_regular_frames_with_receive_jitter_and_a_single_loss_gap_are_not_flagged():
    mon = ArrivalMonitor(CODEC, ["IMU"])
    rng = np.random.default_rng(3)
    t = 0.01 * np.arange(5000) + rng.uniform(0, 0.012, 5000)  # up to 12 ms late in the receive thread
    t[2000:] += 0.08  # one gap of 90 ms (frames lost, below the 100 ms timeout)
    for k, tk in enumerate(np.sort(t)):
        mon.on_frame(_rx("IMU", tk))
        assert mon.failure() is None, k


def test_frames_released_in_batches_are_flagged_within_three_batches():
    th = ArrivalThresholds(gap_cycles=5.0, window_frames=30, max_late=3)
    mon = ArrivalMonitor(CODEC, ["IMU", "WHEEL_SPEEDS"], th)
    first = None
    for k in range(200):  # 10 ms frames released 8 at a time every 80 ms
        t = math.ceil((k * 0.01) / 0.08 - 1e-9) * 0.08
        mon.on_frame(_rx("IMU", t))
        mon.on_frame(_rx("WHEEL_SPEEDS", k * 0.02))
        if mon.failure() is not None and first is None:
            first = k
    assert first is not None and first <= 3 * 8 + 1
    assert "IMU" in mon.failure() and "WHEEL_SPEEDS" not in mon.failure()


def test_rejected_frames_do_not_count():
    mon = ArrivalMonitor(CODEC, ["IMU"])
    for k in range(100):
        mon.on_frame(_rx("IMU", k * 0.01))
        mon.on_frame(_rx("IMU", k * 0.01 + 0.3, reason="checksum"))
    assert mon.failure() is None and mon.max_gaps_s()["IMU"] == pytest.approx(0.01)


def test_late_gaps_count_only_within_the_window_and_a_recovered_message_clears():
    """window_frames = 30, max_late = 3: one late gap every 31 frames never makes 3 in a window; after 3 late
    gaps in a row the failure lasts while all 3 are among the last 30 gaps (27 regular ones more), then clears."""
    th = ArrivalThresholds(gap_cycles=5.0, window_frames=30, max_late=3)
    mon = ArrivalMonitor(CODEC, ["IMU"], th)
    t = 0.0
    for k in range(31 * 10):
        t += 0.08 if k % 31 == 0 else 0.01  # IMU: 10 ms; 80 ms is late (> 50 ms)
        mon.on_frame(_rx("IMU", t))
        assert mon.failure() is None, k
    for _ in range(3):
        t += 0.08
        mon.on_frame(_rx("IMU", t))
    assert mon.failure() is not None
    for k in range(th.window_frames - th.max_late):
        t += 0.01
        mon.on_frame(_rx("IMU", t))
        assert mon.failure() is not None, k  # the 3 late gaps are still in the window
    t += 0.01
    mon.on_frame(_rx("IMU", t))
    assert mon.failure() is None


def test_the_arrival_reason_names_each_message_its_late_gaps_and_the_threshold():
    """IMU (10 ms) and WHEEL_SPEEDS (20 ms) both with 3 late gaps: thresholds 5 cycle times = 50 and 100 ms."""
    mon = ArrivalMonitor(CODEC, ["IMU", "WHEEL_SPEEDS"])
    for k in range(4):
        mon.on_frame(_rx("IMU", 0.3 * k))
        mon.on_frame(_rx("WHEEL_SPEEDS", 0.3 * k))
    assert mon.failure().split(", ") == ["IMU 3 gaps > 50 ms in 3 frames", "WHEEL_SPEEDS 3 gaps > 100 ms in 3 frames"]


# --- foreign sender -------------------------------------------------------------------------------


def test_a_frame_of_a_stack_command_id_trips_the_foreign_sender_monitor_and_it_stays_latched():
    from vehicle_io.can_store import CanStore

    store = CanStore(CODEC, node="STACK")
    mon = ForeignSenderMonitor(CODEC)
    store.add_frame_callback(mon.on_frame)
    # Sensor traffic and an extended-id frame with the command's number: not ours to send, no trip.
    for k in range(20):
        store.feed(CODEC.encode("IMU", {"YAW_RATE_RADPS": 0.0, "ACCEL_LONG_MPS2": 0.0, "ACCEL_LAT_MPS2": 0.0}, k),
                   now=k * 0.01)
    store.feed(can.Message(arbitration_id=CODEC.spec("STEER_CMD").frame_id, data=bytes(8), is_extended_id=True),
               now=0.2)
    assert mon.failure() is None and not mon.first_report()
    # One STEER_CMD that passes every E2E check: another node sends the stack's command.
    store.feed(CODEC.encode("STEER_CMD", {"ANGLE_REQ_RAD": 2.0, "ENABLE": 1}, 7), now=0.25)
    why = mon.failure()
    assert why is not None and "STEER_CMD" in why and "another sender" in why and "t=0.250" in why
    assert mon.first_report() and not mon.first_report()  # the loop logs it once
    # A corrupted ACCEL_CMD counts too (someone sends the id), the reason stays the first one.
    bad = CODEC.encode("ACCEL_CMD", {"ACCEL_REQ_MPS2": 1.0, "ENABLE": 1}, 3)
    bad.data[0] ^= 0xFF
    store.feed(bad, now=0.3)
    assert mon.counts() == {"STEER_CMD": 1, "ACCEL_CMD": 1}
    # Latched: nothing more arrives for an hour, and it still fails.
    for k in range(1000):
        store.feed(CODEC.encode("IMU", {"YAW_RATE_RADPS": 0.0, "ACCEL_LONG_MPS2": 0.0, "ACCEL_LAT_MPS2": 0.0},
                                20 + k), now=3600.0 + k * 0.01)
    assert mon.failure() == why


def test_a_corrupted_foreign_frame_alone_trips_it_with_the_store_verdict():
    mon = ForeignSenderMonitor(CODEC, messages=["ACCEL_CMD"])
    bad = CODEC.encode("ACCEL_CMD", {"ACCEL_REQ_MPS2": 1.0, "ENABLE": 1}, 3)
    bad.data[7] ^= 0x01
    frame = CODEC.decode(bad)
    mon.on_frame(RxEvent(bad, frame, 1.5, frame.reason))
    assert "ACCEL_CMD" in mon.failure() and "checksum" in mon.failure()
    # STEER_CMD is not watched by this one
    steer = CODEC.encode("STEER_CMD", {"ANGLE_REQ_RAD": 0.0, "ENABLE": 0}, 0)
    mon.on_frame(RxEvent(steer, CODEC.decode(steer), 1.6, None))
    assert mon.counts() == {"ACCEL_CMD": 1}


def test_every_foreign_frame_is_counted_and_the_reason_shows_what_the_first_one_commanded():
    """Three STEER_CMD frames of another sender, all passing E2E: counted 3; the reason keeps the first
    one's counter and ENABLE (did the other sender try to steer?)."""
    mon = ForeignSenderMonitor(CODEC)
    for k, enable in enumerate((1, 0, 1)):
        msg = CODEC.encode("STEER_CMD", {"ANGLE_REQ_RAD": 0.5, "ENABLE": enable}, 7 + k)
        mon.on_frame(RxEvent(msg, CODEC.decode(msg), 2.0 + k * 0.05, None))
    assert mon.counts() == {"STEER_CMD": 3, "ACCEL_CMD": 0}
    assert "counter 7, ENABLE 1" in mon.failure()
