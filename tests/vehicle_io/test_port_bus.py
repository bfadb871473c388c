"""PortBus keeps the store's rules on a car's bus (vehicle_io.port_bus), on the VW MQB port.

The car's frames are made by the simulator's side of the port from canonical frames; the stack's
side turns them back, and a CanStore judges the result as it judges our contract's frames: a bad
car checksum or a car value outside our range is a rejected frame, a car counter skip is a
counter_skip, a silent second source stops the canonical message, a good frame round-trips within
the car's step.
"""

from __future__ import annotations

import math
from collections import deque

import can
import pytest

from vehicle_io.can_store import CanStore
from vehicle_io.port import load_port
from vehicle_io.port_bus import PortBus, on_port, port_codec

pytest.importorskip("opendbc", reason="the car ports need opendbc: pip install 'latctl[cars]'")


class _Wire(can.BusABC):
    """A bus that hands out what was queued and keeps what was sent."""

    def __init__(self) -> None:
        self.rx: deque[can.Message] = deque()
        self.sent: list[can.Message] = []
        super().__init__(channel="wire")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None):
        return (self.rx.popleft() if self.rx else None), False


class _Rig:
    def __init__(self) -> None:
        self.port = load_port("vw-mqb")
        self.codec = port_codec(self.port)
        self.t = 0.0
        self.car_wire, self.stack_wire = _Wire(), _Wire()
        self.car = PortBus(self.car_wire, self.port, self.codec, "car")
        self.stack = PortBus(self.stack_wire, self.port, self.codec, "stack", clock=lambda: self.t)
        self.store = CanStore(self.codec, required=("STEER_STATUS",), clock=lambda: self.t)
        self.n = 0

    def car_frames(self, angle_rad: float, mode: str = "active") -> dict[str, can.Message]:
        """The car's frames for one canonical STEER_STATUS (by car message name)."""
        self.car_wire.sent.clear()
        self.car.send(self.codec.encode("STEER_STATUS", {"ANGLE_RAD": angle_rad, "RATE_RADPS": 0.0, "TORQUE_NM": 0.0,
                                                         "MODE": mode}, self.n))
        self.n += 1
        db = self.port.car_db
        assert db is not None
        return {db.get_message_by_frame_id(m.arbitration_id).name: m for m in self.car_wire.sent}

    def deliver(self, *frames: can.Message) -> list[str | None]:
        """The frames through the stack's side into the store, 10 ms apart: the store's verdicts."""
        out = []
        for f in frames:
            self.t += 0.01
            self.stack_wire.rx.append(f)
            while (msg := self.stack.recv(0)) is not None:
                out.append(self.store.feed(msg, self.t))
        return out

    def cycle(self, angle_rad: float) -> list[str | None]:
        f = self.car_frames(angle_rad)
        return self.deliver(f["LH_EPS_03"], f["LWI_01"])  # the pacing message (LWI_01) last


@pytest.fixture
def rig():
    r = _Rig()
    yield r
    r.car.shutdown()  # and the wires they wrap
    r.stack.shutdown()


def test_good_frames_round_trip_within_the_cars_step(rig: _Rig) -> None:
    f = rig.car_frames(-1.234)
    bits = rig.port.car_db.decode_message(f["LWI_01"].arbitration_id, f["LWI_01"].data)
    assert bits["LWI_VZ_Lenkradwinkel"] == 1 and bits["LWI_Lenkradwinkel"] == pytest.approx(70.7, abs=0.05)
    assert rig.deliver(f["LH_EPS_03"], f["LWI_01"]) == [None]
    latest = rig.store.get("STEER_STATUS")
    assert latest is not None
    step = math.radians(0.1)  # LWI_Lenkradwinkel's scale
    assert abs(latest.signals["ANGLE_RAD"] + 1.234) <= step / 2 + 0.0005  # plus half our 0.001 rad
    assert latest.signals["MODE"] == rig.codec.value_of("STEER_STATUS", "MODE", "active")


def test_bad_car_checksum_is_a_rejection_and_costs_two_frames(rig: _Rig) -> None:
    assert rig.cycle(0.1) == [None]
    f = rig.car_frames(0.1)
    bad = bytearray(f["LWI_01"].data)
    bad[3] ^= 0x01
    corrupted = can.Message(arbitration_id=f["LWI_01"].arbitration_id, is_extended_id=False, data=bytes(bad))
    assert rig.deliver(f["LH_EPS_03"], corrupted) == ["checksum"]
    assert rig.cycle(0.1) == ["counter_skip"]  # as on our contract: the bad frame is no reference
    assert rig.cycle(0.1) == [None]
    assert rig.stack.dropped["checksum"] == 1


def test_car_counter_skip_is_a_counter_skip(rig: _Rig) -> None:
    assert rig.cycle(0.2) == [None]
    rig.car_frames(0.2)  # one car frame the stack never hears
    assert rig.cycle(0.2) == ["counter_skip"]


def test_a_silent_second_source_stops_the_canonical_message(rig: _Rig) -> None:
    """LH_EPS_03 (the EPS state) silent: no STEER_STATUS is made after its 100 ms timeout."""
    assert rig.cycle(0.0) == [None]
    made = [rig.deliver(rig.car_frames(0.0)["LWI_01"]) for _ in range(15)]
    assert made[:9] == [[None]] * 9  # within 100 ms of the last LH_EPS_03
    assert made[-1] == []
    assert rig.stack.dropped["stale_source"] > 0
    rig.t += 0.05
    assert rig.store.status("STEER_STATUS") == "timeout"


def test_a_car_value_outside_our_range_is_never_used(rig: _Rig) -> None:
    """LWI_01 can carry 819 deg (14.3 rad); STEER_STATUS.ANGLE_RAD ends at 9 rad."""
    f = rig.car_frames(0.0)
    car = rig.port.car_db.get_message_by_name("LWI_01")
    values = car.decode(f["LWI_01"].data, decode_choices=False)
    values["LWI_Lenkradwinkel"] = 700.0
    data = bytearray(car.encode(values, strict=False))
    lwi = rig.port.messages["LWI_01"]
    data[0] = lwi.integrity.checksum(lwi.frame_id, bytes(data), 0, int(values["COUNTER"]))
    frame = can.Message(arbitration_id=lwi.frame_id, is_extended_id=False, data=bytes(data))
    assert rig.deliver(f["LH_EPS_03"], frame) == ["checksum"]
    assert rig.store.get("STEER_STATUS") is None and rig.stack.dropped["range"] == 1


def test_our_frames_pass_and_other_car_traffic_is_dropped(rig: _Rig) -> None:
    pt = rig.codec.encode("POWERTRAIN_STATUS", {"ACCEL_ACTUAL_MPS2": 0.0, "SPEED_MPS": 5.0, "MODE": "ready"}, 0)
    other = can.Message(arbitration_id=0x40, is_extended_id=False, data=bytes(8))  # the car's Airbag_01
    assert rig.deliver(other, pt) == [None]
    assert rig.stack.dropped["unbound"] == 1
    latest = rig.store.get("POWERTRAIN_STATUS")
    assert latest is not None and latest.signals["SPEED_MPS"] == pytest.approx(5.0)


def test_the_latctl_port_leaves_the_bus_alone() -> None:
    wire = _Wire()
    port = load_port("latctl")
    assert on_port(wire, port, port_codec(port), "stack") is wire
    wire.shutdown()


# --- the steering command as the car's own message (the Toyota port's STEERING_LTA) ----------------


@pytest.fixture
def toyota():
    port = load_port("toyota")
    codec = port_codec(port)
    stack_wire, car_wire = _Wire(), _Wire()
    stack, car = PortBus(stack_wire, port, codec, "stack"), PortBus(car_wire, port, codec, "car")
    yield port, codec, stack, stack_wire, car, car_wire
    stack.shutdown()
    car.shutdown()


def test_steer_cmd_goes_out_as_the_cars_message_with_its_counter_and_checksum(toyota) -> None:
    """Checksums by opendbc's own toyota_checksum; the angle within half the car's step; both
    request bits carry ENABLE; the 6-bit counter counts on past 16."""
    from opendbc.car.toyota.toyotacan import toyota_checksum

    port, codec, stack, stack_wire, _, _ = toyota
    lta = port.car_db.get_message_by_name("STEERING_LTA")
    counters = []
    for k in range(20):
        stack.send(codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": -0.5 + 0.01 * k, "ENABLE": k % 2}, k))
        frame = stack_wire.sent[-1]
        assert frame.arbitration_id == lta.frame_id
        assert frame.data[7] == toyota_checksum(frame.arbitration_id, None, bytearray(frame.data))
        v = lta.decode(frame.data, decode_choices=False)
        assert abs(math.radians(v["STEER_ANGLE_CMD"]) - (-0.5 + 0.01 * k)) <= math.radians(0.0573) / 2 + 1e-9
        assert v["STEER_REQUEST"] == v["STEER_REQUEST_2"] == k % 2
        assert (v["SETME_X1"], v["PERCENTAGE"]) == (1, 100)
        counters.append(int(v["COUNTER"]))
    assert counters == [(counters[0] + i) % 64 for i in range(20)] and max(counters) >= 16


def test_the_car_side_hands_the_eps_a_steer_cmd_and_spoils_a_bad_one(toyota) -> None:
    port, codec, stack, stack_wire, car, car_wire = toyota
    store = CanStore(codec, node="EPS", required=("STEER_CMD",), clock=lambda: 0.0)
    verdicts = []
    for k in range(3):
        stack.send(codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": 0.3, "ENABLE": 1}, k))
        frame = stack_wire.sent[-1]
        if k == 1:
            frame = can.Message(arbitration_id=frame.arbitration_id, is_extended_id=False,
                                data=bytes(frame.data[:2]) + bytes((frame.data[2] ^ 0x10,)) + bytes(frame.data[3:]))
        car_wire.rx.append(frame)
        verdicts.append(store.feed(car.recv(0), 0.05 * k))
    assert verdicts == [None, "checksum", "counter_skip"]
    latest = store.get("STEER_CMD")
    assert latest is not None and latest.signals["ENABLE"] == 1
    assert abs(latest.signals["ANGLE_REQ_RAD"] - 0.3) <= 0.0011


def test_a_second_sender_of_the_cars_message_reaches_the_stack_as_steer_cmd(toyota) -> None:
    """So the one-sender monitor (vehicle_io.monitors.ForeignSenderMonitor) sees the camera's frames."""
    _, codec, stack, stack_wire, car, car_wire = toyota
    car.send(codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": 0.1, "ENABLE": 1}, 0))  # another node's command
    stack_wire.rx.append(car_wire.sent[-1])
    got = stack.recv(0)
    assert got is not None and codec.decode(got).name == "STEER_CMD" and codec.decode(got).valid


def test_a_car_output_narrows_the_gate_never_widens_it(toyota) -> None:
    """The Toyota port's bound is STEER_ANGLE_CMD's DBC range (540 deg, read here from the DBC),
    wider than the gate's 480 deg: the gate keeps 480; a narrower bound narrows it."""
    from controllers.vehicle_params import default_vehicle
    from vehicle_io.safety_gate import GateLimits, SafetyGate

    port, codec, *_ = toyota
    sig = port.car_db.get_message_by_name("STEERING_LTA").get_signal_by_name("STEER_ANGLE_CMD")
    assert port.output is not None
    assert port.output.angle_bound_rad == pytest.approx(math.radians(min(-sig.minimum, sig.maximum)))
    limits = GateLimits.for_vehicle(default_vehicle())
    plain = SafetyGate(codec, limits).max_angle_rad
    assert SafetyGate(codec, limits, output_angle_bound_rad=port.output.angle_bound_rad).max_angle_rad == plain
    assert SafetyGate(codec, limits, output_angle_bound_rad=1.0).max_angle_rad == 1.0
    assert SafetyGate(codec, limits, output_angle_bound_rad=math.nan).max_angle_rad == 0.0


def test_a_drain_with_timeout_0_reads_past_frames_that_give_nothing(rig: _Rig) -> None:
    """The car's other traffic and a non-pacing source make no canonical frame; recv(0) reads on to
    the pacing one (the virtual-time stack and the simulator drain each tick this way)."""
    f = rig.car_frames(0.0)
    rig.stack_wire.rx.extend([can.Message(arbitration_id=0x40, is_extended_id=False, data=bytes(8)),
                              f["LH_EPS_03"], f["LWI_01"]])
    got = rig.stack.recv(0)
    assert got is not None and rig.codec.decode(got).name == "STEER_STATUS"
    assert rig.stack.recv(0) is None
