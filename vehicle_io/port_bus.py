"""A bus that speaks a car's CAN on one side and the stack's canonical messages on the other.

``PortBus`` wraps a python-can bus with a port (vehicle_io.port); everything above it (CanStore,
monitors, engage, safety gate, the simulator node's front end) is unchanged and sees the canonical
messages of dbc/latctl.dbc, at the port's periods (CanCodec's ``cycle_times_s``).

- ``role="stack"`` (the car's computer): each frame of a car message the port reads is judged
  (length, the message's integrity scheme, counter continuity) and decoded; a frame of the message
  that paces a canonical message (its shortest-period source) makes one canonical frame from the
  latest accepted values of all its sources, converted to our units and signs. Its COUNTER is the
  car frame's (mod 16) when the car message counts, so a repeat or a skip on the car's bus is one in
  the store too; a car frame with a bad checksum or a value outside our DBC range becomes a canonical
  frame with a bad checksum, so the store's rejection window counts it as on our contract. A
  canonical frame is made only while every other source has an accepted frame younger than its
  timeout (else the canonical message times out in the store). Frames of messages on our contract
  (``latctl`` inputs, the commands) pass unchanged; the car's other traffic is dropped and counted.
- ``role="car"`` (the simulator): the node's canonical sensor frames become the car's frames (each
  car message paced by the first canonical message it feeds, at its own period), with the car's
  counter and checksum; a canonical frame with a bad checksum (a fault) gives car frames with a bad
  one; a state the car's table lacks (e.g. our driver_override on a car without one) is sent as the
  first state the table lists. Everything else passes unchanged.

With a car steering output (vehicle_io.port.SteerOutput) STEER_CMD leaves as the car's message
(its counter and checksum), and on either side a frame of that message arrives as STEER_CMD: the
simulated EPS's command, or on the stack's side a second sender for the one-sender monitor.

Raw listeners (``add_raw_listener``: the drive log) see the frames as they were on the car's bus.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from vehicle_io.can_codec import CanCodec
from vehicle_io.port import CarMessage, InputBinding, Port, SignalBinding, field_range

ROLES = ("stack", "car")
STEER_CMD = "STEER_CMD"


@dataclass
class _Source:
    """Latest accepted values of one car message (stack side)."""

    values: dict[str, float] | None = None
    rx_time_s: float = float("-inf")
    ref_counter: int | None = None


def _car_value(b: SignalBinding, values: dict[str, Any]) -> float:
    raw = float(values[b.signal])
    if b.values is not None:
        assert b.default is not None  # state tables always have one (vehicle_io.port)
        return float(b.values.get(int(raw), b.default))
    if b.sign_signal is not None and int(values[b.sign_signal]):
        raw = -raw
    return b.factor * raw


def _canonical_to_car(b: SignalBinding, value: float, out: dict[str, float]) -> None:
    if b.values is not None:  # a state the car does not have: the first one the port's table lists
        out[b.signal] = next((car for car, ours in b.values.items() if ours == int(value)), next(iter(b.values)))
        return
    raw = value / b.factor
    if b.sign_signal is not None:
        out[b.sign_signal] = int(raw < 0)
        raw = abs(raw)
    out[b.signal] = raw


class PortBus(can.BusABC):
    """``inner`` seen through ``port`` (module docstring); ``canon``: the canonical codec at the
    port's periods (``CanCodec(cycle_times_s=port.cycle_times_s())``)."""

    def __init__(self, inner: can.BusABC, port: Port, canon: CanCodec, role: str,
                 clock=time.monotonic) -> None:
        if role not in ROLES:
            raise ValueError(f"PortBus role must be one of {ROLES}, not {role!r}")
        assert port.car_db is not None  # a port with car inputs has its DBC
        self._inner, self.port, self.canon, self.role, self.clock = inner, port, canon, role, clock
        self._db = port.car_db
        self._by_id = {m.frame_id: m for m in port.messages.values()}
        self._paced: dict[str, list[InputBinding]] = {}
        for b in port.inputs.values():
            self._paced.setdefault(b.sources[0], []).append(b)
        self._src = {n: _Source() for n in port.messages}
        self._judged = {m for b in port.inputs.values() for m in b.sources[1:]}
        """Car messages whose counters are judged here: the sources that pace nothing (the pacing
        ones and the steering command hand their counter on to a store that judges it)."""
        self._pending: deque[can.Message] = deque()
        self._lock = threading.Lock()
        self._raw: list[can.Listener] = []
        self._tx_hooks: list[Callable[[can.Message], object]] = []
        self._canon_count: Counter[str] = Counter()
        # car side: which canonical message paces each car message, and every how many of its frames
        self._owner: dict[str, tuple[str, int]] = {}
        self._latest_canon: dict[str, dict[str, float]] = {}
        for b in port.inputs.values():
            for s in b.signals:
                if s.message in self._owner:
                    continue
                every = port.messages[s.message].period_s / canon.spec(b.target).cycle_time_s
                if abs(every - round(every)) > 1e-9 or round(every) < 1:
                    raise ValueError(f"port {port.name}: {s.message}'s period is not a multiple of {b.target}'s")
                self._owner[s.message] = (b.target, round(every))
        self._tx_count: Counter[str] = Counter()
        self._ours = {canon.spec(n).frame_id for n in canon.message_names if n not in port.inputs}
        """Ids of the messages on our contract (passing unchanged)."""
        self._steer_id = canon.spec(STEER_CMD).frame_id
        self._out_car = port.messages[port.output.message] if port.output is not None else None
        """The car's steering-command message STEER_CMD goes out as (None: STEER_CMD itself)."""
        self.dropped: Counter[str] = Counter()
        """Car frames not used, by reason (unbound id, length, checksum, counter, stale source, range)."""
        self.channel_info = f"{inner.channel_info} (port {port.name})"
        super().__init__(channel=getattr(inner, "channel", None) or "port")

    def add_raw_listener(self, listener: can.Listener) -> None:
        """``listener.on_message_received`` gets every frame received, as it was on the car's bus."""
        self._raw.append(listener)

    def add_tx_hook(self, hook: Callable[[can.Message], object]) -> None:
        """``hook(frame)`` gets every car frame this bus made of a command and sent (the drive log's
        ``log_can_tx``: the command itself is logged by the loop as our STEER_CMD)."""
        self._tx_hooks.append(hook)

    # --- python-can ------------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._out_car is not None and msg.arbitration_id == self._steer_id and not msg.is_extended_id:
            car = self._command_to_car(msg)  # the stack's command (or, on the car's side, a hijacker's)
            self._inner.send(car, timeout)
            for hook in self._tx_hooks:
                hook(car)
            return
        if self.role == "stack":
            self._inner.send(msg, timeout)
            return
        frame = self.canon.decode(msg)
        binding = self.port.inputs.get(frame.name or "")
        if binding is None:
            self._inner.send(msg, timeout)
            return
        for car in self._car_frames(binding, frame.signals, frame.counter, frame.valid_checksum):
            self._inner.send(car, timeout)

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._lock:
                if self._pending:
                    return self._pending.popleft(), False
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self._inner.recv(left)
            if msg is None:
                return None, False
            if self.role == "stack":
                for listener in self._raw:
                    listener.on_message_received(msg)
            if self._out_car is not None and msg.arbitration_id == self._out_car.frame_id and not msg.is_extended_id:
                out = self._command_from_car(msg)  # the EPS's command, or on the stack's side a second sender
            elif self.role == "car":
                out = msg
            else:
                out = self._from_car(msg)
            if out is not None:
                return out, False
            # nothing to hand on: read on (past the deadline without waiting) until a frame or an empty queue,
            # so that a drain with timeout 0 gets every frame that is there

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()

    # --- stack side: car frames to canonical ones --------------------------------------------------

    def _from_car(self, msg: can.Message) -> can.Message | None:
        fid = int(msg.arbitration_id)
        car = None if msg.is_extended_id else self._by_id.get(fid)
        if car is None:
            if not msg.is_extended_id and fid in self._ours:
                return msg  # on our contract: passes unchanged
            self.dropped["unbound"] += 1
            return None
        now = self.clock()
        ok, values, counter = self._judge(car, msg)
        src = self._src[car.name]
        if ok:
            src.values, src.rx_time_s = values, now
        out = []
        for b in self._paced.get(car.name, ()):
            frame = self._canonical(b, now, counter, good=ok and values is not None)
            if frame is not None:
                out.append(frame)
        if not out:
            return None
        with self._lock:
            self._pending.extend(out[1:])
        return out[0]

    def _judge(self, car: CarMessage, msg: can.Message) -> tuple[bool, dict[str, Any] | None, int | None]:
        data = bytes(msg.data or b"")
        if len(data) != car.length_bytes:
            self.dropped["length"] += 1
            return False, None, None
        try:
            decoded = self._db.get_message_by_name(car.name).decode(data, decode_choices=False, scaling=True)
        except Exception:  # noqa: BLE001 - a receiver must survive any payload
            self.dropped["undecodable"] += 1
            return False, None, None
        assert isinstance(decoded, dict)  # not a container message (vehicle_io.port refuses those)
        values = {k: v for k, v in decoded.items() if isinstance(v, int | float)}  # no choices: all numbers
        counter = int(values[car.counter_signal]) if car.counter_signal else None
        if car.integrity.has_checksum:
            want = car.integrity.checksum(car.frame_id, data, car.checksum_byte, counter)
            if int(values[car.checksum_signal or ""]) != want:
                self.dropped["checksum"] += 1
                return False, None, counter
        src = self._src[car.name]
        if counter is not None and src.ref_counter is not None and car.name in self._judged:
            # a pacing message's counter goes on to the canonical frame (the store judges it there)
            step = (counter - src.ref_counter) % car.counter_modulus
            timed_out = self.clock() - src.rx_time_s > car.timeout_s
            if step != 1 and not timed_out:
                src.ref_counter = counter
                self.dropped["counter"] += 1
                return False, None, counter
        src.ref_counter = counter
        return True, values, counter

    def _canonical(self, b: InputBinding, now: float, counter: int | None, good: bool) -> can.Message | None:
        values: dict[str, float] = dict.fromkeys(self.canon.signal_names(b.target), 0.0)
        for s in b.signals:
            src = self._src[s.message]
            if src.values is None or now - src.rx_time_s > self.port.messages[s.message].timeout_s:
                if s.message != b.sources[0]:
                    self.dropped["stale_source"] += 1
                    return None
                good = False
                continue
            values[s.target] = _car_value(s, src.values)
        self._canon_count[b.target] += 1
        n = counter if counter is not None else self._canon_count[b.target]
        try:
            frame = self.canon.encode(b.target, values, n)
        except ValueError:
            frame = self.canon.encode(b.target, values, n, clip=True)
            self.dropped["range"] += 1
            good = False
        return frame if good else self._spoiled(b.target, frame)

    def _spoiled(self, name: str, frame: can.Message) -> can.Message:
        """``frame`` with a wrong checksum: a rejection the store must count."""
        data = bytearray(frame.data)
        data[self.canon.spec(name).checksum_byte] ^= 0xFF
        return can.Message(arbitration_id=frame.arbitration_id, is_extended_id=False, data=bytes(data))

    # --- the steering command as the car's own message ---------------------------------------------

    def _command_to_car(self, msg: can.Message) -> can.Message:
        """STEER_CMD (judged by the safety gate before it got here) as the car's message."""
        out, car = self.port.output, self._out_car
        assert out is not None and car is not None
        frame = self.canon.decode(msg)
        values: dict[str, float] = {s.name: 0 for s in self._db.get_message_by_name(car.name).signals}
        values.update(out.constants)
        values[out.angle.signal] = float(frame.signals.get("ANGLE_REQ_RAD", 0.0)) / out.angle.factor
        for e in out.enable:
            values[e] = int(frame.signals.get("ENABLE", 0))
        return self._encode_values(car, values, None, frame.valid)

    def _command_from_car(self, msg: can.Message) -> can.Message | None:
        """The car's steering-command frame as STEER_CMD (a bad car frame: one with a bad checksum)."""
        out, car = self.port.output, self._out_car
        assert out is not None and car is not None
        ok, values, counter = self._judge(car, msg)
        if values is None:
            if counter is None:
                return None  # not even a counter: nothing to pass on
            values = dict.fromkeys((s.name for s in self._db.get_message_by_name(car.name).signals), 0)
        cmd = {"ANGLE_REQ_RAD": out.angle.factor * float(values[out.angle.signal]),
               "ENABLE": int(all(int(values[e]) for e in out.enable))}
        self._canon_count[STEER_CMD] += 1
        n = counter if counter is not None else self._canon_count[STEER_CMD]
        try:
            frame = self.canon.encode(STEER_CMD, cmd, n)
        except ValueError:
            frame, ok = self.canon.encode(STEER_CMD, cmd, n, clip=True), False
            self.dropped["range"] += 1
        return frame if ok else self._spoiled(STEER_CMD, frame)

    # --- car side: canonical frames to car ones ----------------------------------------------------

    def _car_frames(self, b: InputBinding, signals: dict[str, Any], counter: int | None,
                    good: bool) -> list[can.Message]:
        self._latest_canon[b.target] = {k: float(v) for k, v in signals.items()}
        self._canon_count[b.target] += 1
        out = []
        for name, (owner, every) in self._owner.items():
            if owner != b.target or (self._canon_count[b.target] - 1) % every:
                continue
            out.append(self._encode_car(self.port.messages[name], counter if every == 1 else None, good))
        return out

    def _encode_car(self, car: CarMessage, canon_counter: int | None, good: bool) -> can.Message:
        msg = self._db.get_message_by_name(car.name)
        values: dict[str, float] = {s.name: 0 for s in msg.signals}
        for b in self.port.inputs.values():
            latest = self._latest_canon.get(b.target)
            for s in b.signals:
                if s.message == car.name and latest is not None and s.target in latest:
                    _canonical_to_car(s, latest[s.target], values)
        return self._encode_values(car, values, canon_counter, good)

    def _encode_values(self, car: CarMessage, values: dict[str, float], canon_counter: int | None,
                       good: bool) -> can.Message:
        """A car frame: ``values`` saturated at their fields, the counter (ours, or the canonical one
        where the car's also counts mod 16) and the checksum (wrong unless ``good``)."""
        msg = self._db.get_message_by_name(car.name)
        for sig in msg.signals:  # a sensor saturates where its field ends (opendbc's ranges often are not it)
            lo, hi = field_range(sig)
            values[sig.name] = min(max(values[sig.name], lo), hi)
        self._tx_count[car.name] += 1
        counter = None
        if car.counter_signal is not None:
            n = canon_counter if canon_counter is not None and car.counter_modulus == 16 else self._tx_count[car.name]
            counter = int(n) % car.counter_modulus
            values[car.counter_signal] = counter
        data = bytearray(msg.encode(values, scaling=True, padding=False, strict=False))
        if car.integrity.has_checksum:
            cs = car.integrity.checksum(car.frame_id, bytes(data), car.checksum_byte, counter)
            data[car.checksum_byte] = cs if good else cs ^ 0xFF
        return can.Message(arbitration_id=car.frame_id, is_extended_id=False, data=bytes(data))


def port_codec(port: Port | None) -> CanCodec:
    """The canonical codec at ``port``'s periods (dbc/latctl.dbc's own without a car port)."""
    return CanCodec() if port is None or port.is_identity else CanCodec(cycle_times_s=port.cycle_times_s())


def on_port(bus: can.BusABC, port: Port | None, codec: CanCodec, role: str) -> can.BusABC:
    """``bus`` seen through ``port`` by ``role`` (``stack``, ``car``); the bus itself on our contract."""
    return bus if port is None or port.is_identity else PortBus(bus, port, codec, role)
