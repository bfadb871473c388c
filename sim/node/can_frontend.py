"""The node's CAN front end: where the simulated car meets the bus, as its ECUs and sensors would.

Reception: ``receive`` drains the bus without blocking (at most ``MAX_FRAMES_PER_TICK``) into a
``CanStore`` that judges the frames the vehicle receives (checksum, counter, range: dbc/README.md).
Every STEER_CMD with a good checksum goes to the EPS's stream check (one sender per command,
sim.steering_ecu); each accepted STEER_CMD / ACCEL_CMD whose message is valid goes to its ECU
(which also enforces its own angle, rate and counter rules), stamped with the tick time. With a
steering key the EPS authenticates every STEER_CMD first (vehicle_io.secoc).

Transmission: ``transmit`` sends the frames due at tick k of dbc/latctl.dbc's GenMsgCycleTime
(STEER_STATUS and IMU 10 ms, WHEEL_SPEEDS and POWERTRAIN_STATUS 20 ms on alternate ticks,
DRIVER_INPUT 50 ms), each message with its own rolling counter and the checksum (vehicle_io.can_codec).
A failing send (full queue, bus-off) is counted, never raised: it must not stop the physics.

The CAN faults (sim.faults) act here, on the frames sent and received: loss, delay, batching,
corruption, counter skips, frozen and biased signals, silence, garbage, and a second STEER_CMD
sender (``steer_hijack``: its frames go onto the bus and to this node's EPS as received frames).

Choices where the contract is silent: the steering rate is the true rate (the sensor model has no
rate sensor noise); all four wheel speeds report the one noisy wheel-speed measurement (the sensor
model has no track width, so no left/right split); ACCEL_ACTUAL is the powertrain's own output
(noise-free).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import can

from sim.driver_input import DriverButtons
from sim.faults import FaultInjector
from sim.node.ecus import EcuOutput, Ecus
from sim.sensors import Measurements
from vehicle_io.can_codec import CanCodec
from vehicle_io.can_store import CanStore

log = logging.getLogger(__name__)

STEER_CMD, ACCEL_CMD = "STEER_CMD", "ACCEL_CMD"
RX_MESSAGES = (STEER_CMD, ACCEL_CMD)
"""The commands the car receives."""
TX_MESSAGES = ("STEER_STATUS", "IMU", "WHEEL_SPEEDS", "POWERTRAIN_STATUS", "DRIVER_INPUT")
"""The frames the node sends (ECU status, sensors, the driver's buttons)."""
MAX_FRAMES_PER_TICK = 1000
"""Bound on one drain of the bus, so a flood cannot starve the physics."""


@dataclass(slots=True)
class BusReadings:
    """What the sensor frames of one tick report (scalars)."""

    sw_angle_rad: float
    """Measured steering-wheel angle (STEER_STATUS.ANGLE_RAD)."""
    sw_rate_radps: float
    """True steering-wheel rate (no rate sensor noise)."""
    yaw_rate_radps: float
    accel_long_mps2: float
    accel_lat_mps2: float
    speed_mps: float
    """Measured wheel speed (all four wheels, POWERTRAIN_STATUS.SPEED_MPS)."""
    accel_actual_mps2: float
    """The powertrain's own output (noise-free)."""

    @classmethod
    def from_measurements(cls, meas: Measurements, sw_rate_radps: float, accel_actual_mps2: float) -> BusReadings:
        return cls(float(meas.sw_angle_rad[0]), sw_rate_radps, float(meas.yaw_rate_radps[0]),
                   float(meas.accel_x_mps2[0]), float(meas.accel_y_mps2[0]), float(meas.speed_mps[0]),
                   accel_actual_mps2)


class CanFrontEnd:
    """The bus side of one simulated car (see the module docstring)."""

    def __init__(self, bus: can.BusABC, codec: CanCodec, ecus: Ecus, buttons: DriverButtons,
                 faults: FaultInjector, tick_s: float, clock: Callable[[], float]) -> None:
        """``clock``: the node clock's ``now`` (the store's default reception time)."""
        self.bus = bus
        self.codec = codec
        self.ecus = ecus
        self.buttons = buttons
        self.faults = faults
        self.store = CanStore(codec, node="EPS", required=RX_MESSAGES, clock=clock)
        self.store.add_frame_callback(self._observe)
        self._rx_names = {codec.spec(n).frame_id: n for n in RX_MESSAGES}
        self._steer_id = codec.spec(STEER_CMD).frame_id
        self._steer_counter: int | None = None
        """COUNTER of the last STEER_CMD with a good checksum on the bus (steer_hijack continues it)."""
        self._steer_freshness: int | None = None
        """Its FRESHNESS (steer_hijack continues it too, but cannot make the MAC)."""
        # Transmit schedule: every `every` ticks at phase `phase` (20 ms messages on alternate ticks).
        self._tx: list[tuple[str, int, int]] = []
        for i, name in enumerate(TX_MESSAGES):
            cycle_s = codec.spec(name).cycle_time_s
            every = round(cycle_s / tick_s)
            if every < 1 or abs(every * tick_s - cycle_s) > 1e-9:
                raise ValueError(f"{name}: cycle time is not a multiple of the {tick_s * 1e3:.0f} ms tick")
            self._tx.append((name, every, i % every))
        self.tx_count = dict.fromkeys(TX_MESSAGES, 0)
        """Frames encoded per message (the next COUNTER, before skips, is this mod 16)."""
        self.frames_sent = 0
        self.send_errors = 0

    # --- reception ------------------------------------------------------------------------------

    def receive(self, t_s: float, v_mps: float) -> None:
        """Drain the bus at tick time ``t_s``; ``v_mps``: the speed the EPS knows (its rate limit)."""
        inj = self.faults
        for _ in range(MAX_FRAMES_PER_TICK):
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            if inj.rx_active:
                msg = inj.receive(t_s, self._rx_names.get(msg.arbitration_id), msg)
                if msg is None:
                    continue
            self._accept(t_s, msg, v_mps)
        if inj.rx_active:
            for msg in inj.due_rx(t_s):
                self._accept(t_s, msg, v_mps)

    def _observe(self, ev) -> None:
        """Every STEER_CMD with a good checksum, before the store's counter verdict, to the EPS's
        stream check (a second sender shows in counters and spacing, also in frames it rejects)."""
        f = ev.frame
        if f.name == STEER_CMD and f.valid_checksum:
            self._steer_counter, self._steer_freshness = f.counter, int(f.signals.get("FRESHNESS", 0))
            self.ecus.eps.on_frame(ev.rx_time_s, f.counter, f.signals.get("ENABLE") == 1)

    def _accept(self, t_s: float, msg: can.Message, v_mps: float) -> None:
        eps = self.ecus.eps
        if msg.arbitration_id == self._steer_id and not msg.is_extended_id and not eps.authenticate(msg):
            return  # with a key: forged, replayed or corrupted, before every other rule; keeps nothing alive
        if self.store.feed(msg, now=t_s) is not None:
            return
        name = self._rx_names.get(msg.arbitration_id)
        if name is None or not self.store.valid(name, t_s):
            return
        latest = self.store.get(name)
        if latest is None:  # valid implies a frame was kept; for the type checker
            return
        sig = latest.signals
        if name == STEER_CMD:
            eps.on_command(t_s, sig["ANGLE_REQ_RAD"], sig["ENABLE"] == 1, v_mps, latest.counter)
        else:
            self.ecus.pt.on_command(t_s, sig["ACCEL_REQ_MPS2"], sig["ENABLE"] == 1)

    def hijack(self, t_s: float, sw_angle_rad: float, v_mps: float, publish: bool) -> None:
        """steer_hijack: a second sender's STEER_CMD onto the bus (the stack can see it) and to this
        node's EPS as a received frame (a bus does not hand a node what it sent itself)."""
        frames = self.faults.hijack(sw_angle_rad, self._steer_counter, self._steer_freshness)
        for msg in frames:
            self._accept(t_s, msg, v_mps)
            if publish:
                self.put(msg)
        if frames:  # what the other sender continues next, also where the EPS ignored its frames
            last = self.codec.decode(frames[-1])
            self._steer_counter, self._steer_freshness = last.counter, int(last.signals["FRESHNESS"])

    # --- transmission ---------------------------------------------------------------------------

    def transmit(self, k: int, t_s: float, readings: BusReadings, ecu: EcuOutput) -> None:
        """The frames due at tick ``k`` (time ``t_s``), then the delayed frames now due and the garbage."""
        for name, every, phase in self._tx:
            if k % every != phase:
                continue
            if name == "STEER_STATUS":
                self._send(t_s, name, {"ANGLE_RAD": readings.sw_angle_rad, "RATE_RADPS": readings.sw_rate_radps,
                                       "TORQUE_NM": ecu.torque_nm, "MODE": int(ecu.steer_mode)})
            elif name == "IMU":
                self._send(t_s, name, {"YAW_RATE_RADPS": readings.yaw_rate_radps,
                                       "ACCEL_LONG_MPS2": readings.accel_long_mps2,
                                       "ACCEL_LAT_MPS2": readings.accel_lat_mps2})
            elif name == "WHEEL_SPEEDS":
                self._send(t_s, name, dict.fromkeys(("FL_MPS", "FR_MPS", "RL_MPS", "RR_MPS"), readings.speed_mps))
            elif name == "DRIVER_INPUT":
                self._send(t_s, name, self.buttons.state(t_s))
            else:
                self._send(t_s, name, {"ACCEL_ACTUAL_MPS2": readings.accel_actual_mps2,
                                       "SPEED_MPS": readings.speed_mps, "MODE": int(ecu.pt_mode)})

    def release(self, t_s: float, publish: bool) -> None:
        """Frames a fault held back that are due at ``t_s``, and ``can_garbage``'s frames: onto the bus
        when ``publish`` (a held frame due during a catch-up tick is dropped, as it would be late)."""
        inj = self.faults
        if inj.idle:
            return
        late = inj.due_tx(t_s) if inj.tx_active else ()
        for msg in late if publish else ():
            self.put(msg)
        for msg in inj.garbage(t_s) if inj.garbage_faults and publish else ():
            self.put(msg)

    def _send(self, t_s: float, name: str, signals: dict[str, float]) -> None:
        inj = self.faults
        n = self.tx_count[name]
        if inj.tx_active:
            signals, skip = inj.sensor_signals(name, signals)
            n += skip
        self.tx_count[name] = n + 1
        msg = self.codec.encode(name, signals, n, clip=True)
        if inj.tx_active:
            held = inj.transmit(t_s, name, msg)
            if held is None:
                return  # lost, or held back (``release`` sends it when due)
            msg = held
        self.put(msg)

    def put(self, msg: can.Message) -> None:
        """One frame onto the bus; a failure is counted and logged (the first, then every 1000th)."""
        try:
            self.bus.send(msg)
            self.frames_sent += 1
        except can.CanError as exc:  # a full tx queue or a bus-off must not stop the physics
            self.send_errors += 1
            if self.send_errors == 1 or self.send_errors % 1000 == 0:
                log.warning("CAN send failed (%d so far): %s", self.send_errors, exc)

    def warm_up(self) -> None:
        """Encode every message once (cantools' first calls are slow)."""
        for name in TX_MESSAGES:
            self.codec.encode(name, dict.fromkeys(self.codec.signal_names(name), 0), 0)
