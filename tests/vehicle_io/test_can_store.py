"""Reception store: frame acceptance, counters, timeouts, can_valid hysteresis; python-can virtual bus."""

from __future__ import annotations

import argparse
import time
import uuid

import can
import pytest

from vehicle_io.can_bus import add_can_args, open_bus, open_bus_from_args
from vehicle_io.can_codec import CanCodec
from vehicle_io.can_store import UNKNOWN_MESSAGE, CanStore, RxEvent, start_notifier

STEER = {"ANGLE_RAD": 0.5, "RATE_RADPS": -0.25, "TORQUE_NM": 1.5, "MODE": 2}
PAYLOADS = {
    "STEER_STATUS": STEER,
    "IMU": {"YAW_RATE_RADPS": 0.1, "ACCEL_LONG_MPS2": 0.2, "ACCEL_LAT_MPS2": -0.3},
    "WHEEL_SPEEDS": {"FL_MPS": 10.0, "FR_MPS": 10.1, "RL_MPS": 9.9, "RR_MPS": 10.05},
    "POWERTRAIN_STATUS": {"ACCEL_ACTUAL_MPS2": 0.4, "SPEED_MPS": 10.0, "MODE": 2},
    "DRIVER_INPUT": {"ENGAGE_BTN": 0, "CANCEL_BTN": 0},
}


class FakeClock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def codec() -> CanCodec:
    return CanCodec()


def steer(codec: CanCodec, counter: int, angle: float = 0.5) -> can.Message:
    return codec.encode("STEER_STATUS", {**STEER, "ANGLE_RAD": angle}, counter)


def test_in_sequence_frames_are_accepted_with_store_time(codec: CanCodec) -> None:
    clock = FakeClock()
    store = CanStore(codec, clock=clock)
    assert store.get("STEER_STATUS") is None and store.status("STEER_STATUS") == "missing"
    for k in range(20):  # wraps the 4-bit counter
        clock.t = 100.0 + 0.01 * k
        msg = steer(codec, k, angle=0.01 * k)
        msg.timestamp = 12345.0  # interface time is not the store's
        assert store.feed(msg) is None  # no ``now``: the store's clock
    latest = store.get("STEER_STATUS")
    assert latest.counter == 19 % 16 and latest.rx_time_s == pytest.approx(100.19)
    assert latest.signals["ANGLE_RAD"] == pytest.approx(0.19, abs=5e-4) and latest.bus_timestamp_s == 12345.0
    assert store.accepted_counts()["STEER_STATUS"] == 20 and store.rejected_counts() == {}
    with pytest.raises(TypeError):
        latest.signals["ANGLE_RAD"] = 0.0  # read-only for every reader


def corrupt(msg: can.Message) -> can.Message:
    data = bytearray(msg.data)
    data[0] ^= 0x10
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=data)


def test_bad_checksum_never_used_and_next_frame_resyncs(codec: CanCodec) -> None:
    store = CanStore(codec, clock=FakeClock())
    store.feed(steer(codec, 0, angle=0.1), now=1.00)
    assert store.feed(corrupt(steer(codec, 1, angle=0.7)), now=1.01) == "checksum"
    assert store.get("STEER_STATUS").signals["ANGLE_RAD"] == pytest.approx(0.1)
    # the bad frame's counter is not trusted, so the next one looks like a jump: rejected too
    assert store.feed(steer(codec, 2, angle=0.8), now=1.02) == "counter_skip"
    assert store.get("STEER_STATUS").signals["ANGLE_RAD"] == pytest.approx(0.1)
    assert store.feed(steer(codec, 3, angle=0.9), now=1.03) is None
    assert store.get("STEER_STATUS").signals["ANGLE_RAD"] == pytest.approx(0.9)
    assert store.rejected_counts() == {"STEER_STATUS": {"checksum": 1, "counter_skip": 1}}


def test_skipped_and_repeated_counters_never_used(codec: CanCodec) -> None:
    store = CanStore(codec, clock=FakeClock())
    store.feed(steer(codec, 0, angle=0.0), now=1.00)
    store.feed(steer(codec, 1, angle=0.1), now=1.01)
    assert store.feed(steer(codec, 3, angle=0.3), now=1.02) == "counter_skip"
    assert store.get("STEER_STATUS").counter == 1
    assert store.feed(steer(codec, 3, angle=0.33), now=1.03) == "counter_repeat"
    assert store.get("STEER_STATUS").counter == 1
    assert store.feed(steer(codec, 4, angle=0.4), now=1.04) is None  # continues the new reference
    assert store.get("STEER_STATUS").signals["ANGLE_RAD"] == pytest.approx(0.4)
    assert store.rejected_counts()["STEER_STATUS"] == {"counter_skip": 1, "counter_repeat": 1}


def test_wrong_length_range_and_unknown_ids_never_used(codec: CanCodec) -> None:
    store = CanStore(codec, clock=FakeClock())
    store.feed(steer(codec, 0, angle=0.2), now=1.0)
    short = can.Message(arbitration_id=0x200, is_extended_id=False, data=bytes(steer(codec, 1).data)[:6])
    assert store.feed(short, now=1.01) == "length"
    stranger = can.Message(arbitration_id=0x7AB, is_extended_id=False, data=bytes(8))
    assert store.feed(stranger, now=1.02) == "unknown_id"
    extended = can.Message(arbitration_id=0x200, is_extended_id=True, data=bytes(8))
    assert store.feed(extended, now=1.03) == "unknown_id"
    assert store.get("STEER_STATUS").counter == 0 and store.get("STEER_STATUS").rx_time_s == 1.0
    assert store.rejected_counts() == {"STEER_STATUS": {"length": 1}, UNKNOWN_MESSAGE: {"unknown_id": 2}}


@pytest.mark.parametrize("name", sorted(PAYLOADS))
def test_timeout_after_ten_cycles(codec: CanCodec, name: str) -> None:
    cycle = codec.db.get_message_by_name(name).cycle_time / 1000.0  # GenMsgCycleTime, read by cantools
    store = CanStore(codec, clock=FakeClock())
    store.feed(codec.encode(name, PAYLOADS[name], 0), now=50.0)
    assert store.valid(name, now=50.0)
    assert store.valid(name, now=50.0 + 10 * cycle - 1e-9)
    assert not store.valid(name, now=50.0 + 10 * cycle + 1e-6)
    assert store.status(name, now=50.0 + 10 * cycle + 1e-6) == "timeout"
    # a sender that comes back starts a new sequence: any counter is accepted
    assert store.feed(codec.encode(name, PAYLOADS[name], 9), now=60.0) is None
    assert store.valid(name, now=60.0)


def test_clock_default_is_used(codec: CanCodec) -> None:
    clock = FakeClock(7.0)
    store = CanStore(codec, clock=clock)
    store.on_message_received(steer(codec, 0))
    assert store.get("STEER_STATUS").rx_time_s == 7.0 and store.valid("STEER_STATUS")
    clock.t = 7.0 + 0.2
    assert not store.valid("STEER_STATUS")


def test_too_many_rejections_in_the_window_invalidate(codec: CanCodec) -> None:
    store = CanStore(codec, clock=FakeClock(), window_frames=10, max_window_errors=2)
    t, k = 1.0, 0
    for _ in range(3):  # good, bad, good, bad, ...: each corrupted frame costs two (see module doc)
        store.feed(steer(codec, k), now=t)
        store.feed(corrupt(steer(codec, k + 1)), now=t + 0.01)
        t, k = t + 0.02, k + 2
    assert store.status("STEER_STATUS", now=t) == "errors"
    # window now: ok, then 5 rejected; the next frame is rejected too (counter after a bad checksum)
    for i in range(9):  # the 10-frame window slides until only 2 rejections remain in it
        assert store.status("STEER_STATUS", now=t) == "errors", i
        store.feed(steer(codec, k), now=t)
        t, k = t + 0.01, k + 1
    assert store.status("STEER_STATUS", now=t) == "ok"
    assert store.rejected_counts()["STEER_STATUS"] == {"checksum": 3, "counter_skip": 3}


class Senders:
    """The vehicle side: every message the stack receives, at its DBC cycle, on a 1 ms grid."""

    def __init__(self, codec: CanCodec, store: CanStore) -> None:
        self.codec, self.store, self.counters = codec, store, dict.fromkeys(store.required, 0)

    def run(self, t0: float, t1: float, skip: tuple[str, ...] = ()) -> None:
        for ms in range(round(t0 * 1000), round(t1 * 1000)):
            for name in self.store.required:
                if ms % round(self.codec.spec(name).cycle_time_s * 1000) == 0 and name not in skip:
                    frame = self.codec.encode(name, PAYLOADS[name], self.counters[name])
                    self.counters[name] += 1
                    assert self.store.feed(frame, now=ms / 1000.0) is None


def test_can_valid_hysteresis(codec: CanCodec) -> None:
    store = CanStore(codec, clock=FakeClock(), recover_s=0.2)
    feed_all = Senders(codec, store).run
    assert set(store.required) == set(PAYLOADS)
    assert not store.can_valid(now=0.0)
    feed_all(0.0, 0.05)
    assert store.can_valid(now=0.05) is False  # all valid since now: not yet 0.2 s
    feed_all(0.05, 0.2)
    assert store.can_valid(now=0.2) is False
    feed_all(0.2, 0.26)
    assert store.can_valid(now=0.26) is True  # 0.21 s of continuous validity at the checks
    # IMU stops: invalid as soon as it times out (10 cycles = 0.1 s after its last frame)
    feed_all(0.26, 0.5, skip=("IMU",))
    last_imu = store.get("IMU").rx_time_s
    assert store.can_valid(now=last_imu + 0.1) is True
    assert store.can_valid(now=last_imu + 0.1 + 1e-6) is False
    assert store.invalid_messages(now=last_imu + 0.11) == {"IMU": "timeout"}
    # IMU back: valid again only after 0.2 s of checks that all saw validity
    feed_all(0.5, 0.52)
    assert store.can_valid(now=0.52) is False
    feed_all(0.52, 0.65)
    assert store.can_valid(now=0.65) is False
    feed_all(0.65, 0.73)
    assert store.can_valid(now=0.73) is True
    assert store.rejected_counts() == {}


def test_required_messages_are_configurable(codec: CanCodec) -> None:
    store = CanStore(codec, node="EPS", clock=FakeClock(), recover_s=0.0)
    assert store.required == ("STEER_CMD",)
    store.feed(codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": 0.1, "ENABLE": 1}, 0), now=1.0)
    assert store.can_valid(now=1.0) and not store.can_valid(now=1.6)
    with pytest.raises(ValueError, match="unknown CAN message"):
        CanStore(codec, required=["NOPE"])
    with pytest.raises(ValueError, match="unknown CAN message"):
        store.get("NOPE")


def test_frame_callbacks_see_every_frame_and_cannot_break_reception(codec: CanCodec) -> None:
    store = CanStore(codec, clock=FakeClock(3.0))
    seen: list[RxEvent] = []
    store.add_frame_callback(seen.append)
    store.add_frame_callback(lambda ev: 1 / 0)
    store.on_message_received(steer(codec, 0))
    store.on_message_received(corrupt(steer(codec, 1)))
    assert [e.reason for e in seen] == [None, "checksum"]
    assert seen[0].frame.name == "STEER_STATUS" and seen[0].rx_time_s == 3.0
    assert store.callback_errors == 2 and isinstance(store.last_callback_error, ZeroDivisionError)
    assert store.get("STEER_STATUS").counter == 0


def test_bad_store_parameters(codec: CanCodec) -> None:
    with pytest.raises(ValueError):
        CanStore(codec, timeout_cycles=0)


# --- python-can: bus opening and the virtual interface ---------------------------------------------


def wait_for(cond, timeout_s: float = 5.0) -> bool:
    """Poll a condition another thread makes true (reception), not a timing assertion."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.002)
    return cond()


def test_virtual_bus_round_trip_through_notifier(codec: CanCodec) -> None:
    channel = f"latctl-test-{uuid.uuid4().hex}"
    tx, rx = open_bus("virtual", channel), open_bus("virtual", channel)
    raw = can.BufferedReader()  # stands for another listener on the same Notifier (the MCAP logger)
    store = CanStore(codec, recover_s=0.0)
    notifier = start_notifier(rx, store, [raw])
    try:
        n = 20
        for k in range(n):
            for name, payload in PAYLOADS.items():
                tx.send(codec.encode(name, payload, k))
        tx.send(corrupt(codec.encode("IMU", PAYLOADS["IMU"], n)))
        assert wait_for(lambda: sum(store.accepted_counts().values()) == n * len(PAYLOADS))
        assert wait_for(lambda: "IMU" in store.rejected_counts())
        assert store.rejected_counts() == {"IMU": {"checksum": 1}}
        for name, payload in PAYLOADS.items():
            latest = store.get(name)
            assert latest.counter == (n - 1) % 16
            msg = codec.db.get_message_by_name(name)
            for sig, v in payload.items():
                assert latest.signals[sig] == pytest.approx(v, abs=msg.get_signal_by_name(sig).scale)
        assert store.can_valid(now=max(store.get(name).rx_time_s for name in PAYLOADS))
        frames = []
        while (m := raw.get_message(0.0)) is not None:
            frames.append(m)
        assert len(frames) == n * len(PAYLOADS) + 1  # every raw frame, the corrupted one too
        assert tx.recv(timeout=0.05) is None  # a bus never receives its own frames
    finally:
        notifier.stop()
        tx.shutdown()
        rx.shutdown()


def test_open_bus_errors_are_one_line_value_errors() -> None:
    with pytest.raises(ValueError, match="CAN interface unavailable") as err:
        open_bus("no_such_interface", "x")
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="cannot open CAN bus") as err:
        open_bus("socketcan", "nosuchcan9")  # no AF_CAN on the host, no such device in the VM
    assert "\n" not in str(err.value)


def test_open_bus_falls_back_to_python_can_config(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.canrc of the user's in the way
    monkeypatch.delenv("CAN_CONFIG", raising=False)
    monkeypatch.delenv("CAN_BITRATE", raising=False)
    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.delenv("CAN_CHANNEL", raising=False)
    with pytest.raises(ValueError, match="no CAN interface given"):
        open_bus()
    channel = f"latctl-env-{uuid.uuid4().hex}"
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    a, b = open_bus(), open_bus("virtual", channel)
    try:
        assert channel in a.channel_info
        a.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01"))
        got = b.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == 0x123
    finally:
        a.shutdown()
        b.shutdown()


def test_add_can_args_follows_python_can() -> None:
    parser = argparse.ArgumentParser()
    add_can_args(parser)
    channel = f"latctl-args-{uuid.uuid4().hex}"
    args = parser.parse_args(["-i", "virtual", "-c", channel, "-b", "500000"])
    assert (args.interface, args.channel, args.bitrate) == ("virtual", channel, 500000)
    bus = open_bus_from_args(args)
    try:
        assert channel in bus.channel_info
    finally:
        bus.shutdown()
    with pytest.raises(SystemExit):
        parser.parse_args(["-i", "no_such_interface"])


class _EchoingBus:
    """A fake inner bus: what an echoing interface does (every frame sent comes back), plus frames
    of other senders queued with ``inject``."""

    channel_info = "fake echoing bus"
    channel = "fake"

    def __init__(self) -> None:
        self.queue: list = []

    def send(self, msg, timeout=None) -> None:
        self.queue.append(msg)

    def inject(self, msg) -> None:
        self.queue.append(msg)

    def recv(self, timeout=None):
        return self.queue.pop(0) if self.queue else None

    def shutdown(self) -> None:
        pass


def _m(fid, data, ext=False):
    import can

    return can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=ext)


def test_own_echo_filter_drops_only_the_echoes_of_what_it_sent_and_drains_through_them():
    from vehicle_io.can_bus import OwnEchoFilter

    inner = _EchoingBus()
    bus = OwnEchoFilter(inner, own_ids=[0x100, 0x110])
    try:
        bus.send(_m(0x100, b"\x01"))
        bus.send(_m(0x110, b"\x01"))
        inner.inject(_m(0x200, b"\x07"))       # another node's id
        bus.send(_m(0x100, b"\x02"))
        inner.inject(_m(0x100, b"\x09"))       # our id, content we never sent: another sender
        inner.inject(_m(0x100, b"\x01", True))  # same data and number, extended id: not ours
        inner.inject(_m(0x100, b"\x02"))       # a copy of our last frame after its echo: another sender
        got = []
        while (m := bus.recv(0.0)) is not None:  # a tick's non-blocking drain
            got.append((m.arbitration_id, bytes(m.data), m.is_extended_id))
        assert got == [(0x200, b"\x07", False), (0x100, b"\x09", False), (0x100, b"\x01", True),
                       (0x100, b"\x02", False)]
        assert bus.echoes_dropped == 3 and bus.foreign_own_id_frames == 2 and bus.echoes_missed == 0
    finally:
        bus.shutdown()


def test_own_echo_filter_matches_in_order_and_forgets_echoes_that_never_came(monkeypatch):
    from vehicle_io import can_bus
    from vehicle_io.can_bus import OwnEchoFilter

    now = [100.0]
    monkeypatch.setattr(can_bus.time, "monotonic", lambda: now[0])
    inner = _EchoingBus()
    bus = OwnEchoFilter(inner, window_s=1.0)
    bus.send(_m(0x100, b"\x05"))
    bus.send(_m(0x100, b"\x05"))  # the same content twice (a counter wraps every 16 frames)
    inner.queue.clear()           # both echoes lost
    now[0] += 0.5
    # a foreign frame equal to a pending one is taken for its echo (the real echo would then pass)
    inner.inject(_m(0x100, b"\x05"))
    assert bus.recv(0.0) is None and bus.echoes_dropped == 1
    now[0] += 0.6  # past the window: the second one is forgotten
    inner.inject(_m(0x100, b"\x05"))
    assert bus.recv(0.0) is not None
    assert bus.echoes_missed == 1


def test_a_frame_that_failed_to_send_leaves_no_echo_to_wait_for():
    import can

    from vehicle_io.can_bus import OwnEchoFilter

    class Full(_EchoingBus):
        def send(self, msg, timeout=None):
            raise can.CanOperationError("tx queue full")

    inner = Full()
    bus = OwnEchoFilter(inner)
    with pytest.raises(can.CanError):
        bus.send(_m(0x100, b"\x03"))
    inner.inject(_m(0x100, b"\x03"))
    assert bus.recv(0.0) is not None and bus.echoes_dropped == 0


def _private_groups(n: int) -> list[dict]:
    """``open_bus`` options of n distinct udp_multicast groups on one port, the kind the process demo
    uses (sim.node_process.private_multicast_bus: a random 239.255 group and port, TTL 0): a fixed
    group on python-can's default port received another run's STEER_CMD frames in a full-suite run."""
    from sim.node_process import private_multicast_bus

    first = private_multicast_bus()
    groups = {first["channel"]}
    while len(groups) < n:
        groups.add(private_multicast_bus()["channel"])
    return [{**first, "channel": g} for g in sorted(groups)]


def test_over_udp_multicast_a_second_sender_of_our_id_is_received_and_our_echoes_are_not():
    import can

    from vehicle_io.can_bus import open_bus

    (group,) = _private_groups(1)
    try:
        stack, other = open_bus(**group, own_ids=[0x100]), open_bus(**group)
    except ValueError as exc:
        pytest.skip(f"udp_multicast unavailable here: {exc}")
    try:
        for i in range(5):
            stack.send(can.Message(arbitration_id=0x100, data=bytes([i] * 8), is_extended_id=False))
        other.send(can.Message(arbitration_id=0x100, data=bytes([9] * 8), is_extended_id=False))
        got = []
        while (m := stack.recv(0.3)) is not None:
            got.append(bytes(m.data))
        assert got == [bytes([9] * 8)]  # the other sender's frame, none of our five echoes
        assert stack.echoes_dropped == 5 and stack.foreign_own_id_frames == 1
    finally:
        stack.shutdown()
        other.shutdown()


def test_udp_multicast_buses_on_two_groups_do_not_hear_each_other():
    import can

    from vehicle_io.can_bus import open_bus

    try:
        ga, gb = _private_groups(2)
        a1, a2 = open_bus(**ga), open_bus(**ga)
        b1, b2 = open_bus(**gb), open_bus(**gb)
    except ValueError as exc:
        pytest.skip(f"udp_multicast unavailable here: {exc}")
    try:
        a1.send(can.Message(arbitration_id=0x11, data=b"a", is_extended_id=False))
        b1.send(can.Message(arbitration_id=0x22, data=b"b", is_extended_id=False))

        def drain(bus):
            out = []
            while (m := bus.recv(0.3)) is not None:
                out.append(m.arbitration_id)
            return out

        # each group's peer gets its group's frame only (same port: Linux would deliver both)
        assert drain(a2) == [0x11]
        assert drain(b2) == [0x22]
    finally:
        for bus in (a1, a2, b1, b2):
            bus.shutdown()
