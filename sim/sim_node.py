"""The simulator node: the simulated car in real time behind the CAN contract and a GNSS serial port.

It stands in for the vehicle of §6.1 so the real-time stack runs unchanged against it: the stack
sends STEER_CMD / ACCEL_CMD at 20 Hz; the node answers as the car's ECUs and sensors would, with the
frames of dbc/latctl.dbc at their GenMsgCycleTime (STEER_STATUS and IMU 10 ms, WHEEL_SPEEDS and
POWERTRAIN_STATUS 20 ms, the driver's buttons DRIVER_INPUT 50 ms (sim.driver_input), rolling counters
and checksums) and NMEA (GGA with RTK fixed, RMC, HDT, GST) on a pseudo-terminal at the GNSS rate.

One tick every 10 ms of the node's clock (``ScaledClock``: rate > 1 runs faster than real time), on
absolute deadlines t_k = k * 10 ms of that clock:

1. start and end the scheduled faults that are due (sim.faults: by time or by distance; driver
   override and actuator faults among them);
2. drain the bus without blocking into a ``CanStore`` that judges the frames the vehicle receives
   (checksum, counter, range: dbc/README.md); every STEER_CMD with a good checksum goes to the EPS's
   stream check (one sender per command, sim.steering_ecu), each accepted STEER_CMD / ACCEL_CMD
   whose message is valid to its ECU (which also enforces its own angle, rate and counter rules),
   stamped with the tick time; a ``steer_hijack`` fault's frames are received here too;
3. the ECUs decide the steering-wheel angle reference (tracked by the PD of §5.1.1 inside the
   vehicle) and the acceleration request;
4. the sensors (sim.sensors, noise, bias and the GNSS latency) sample the true state at t_k, the
   due frames and the GNSS sentences go out;
5. the truth is recorded and the vehicle (sim.vehicle, N = 1) advances one 10 ms substep.

Everything runs in the caller's thread (``run``) or one thread of its own (``start``), so the ECUs
need no locks. Times (events, truth, the store) are the node clock's seconds; GNSS UTC is
``utc_start`` + the measurement time on that clock. The physics never leaves the clock: a tick that
starts late runs at once; more than ``MAX_BACKLOG_S`` behind (an overloaded machine), ticks run
*unpublished* (bus drained, ECUs, sensors sampled, physics stepped, but no frames or NMEA sent) until
the node has caught up, so a backlog never bursts onto the bus and the car never slows down in time;
the stack sees what an overloaded ECU would give it: frames missing, counters still continuous.

Faults (the ``faults`` argument, ``inject_fault``, ``trigger_driver_override``) act through a
``sim.faults.FaultInjector``: on the frames sent and received, on the sensor values, on the NMEA
writer and on the ECUs and vehicle parameters. Every start and end is kept in ``fault_events`` and,
once ``attach_logger`` has given the node a drive logger, written to its ``/events`` as kind
``sim_fault`` (earlier events are written when it is attached). A fault without a duration has no
end event.

Choices where the contract is silent: the steering rate is the true rate (the sensor model has no
rate sensor noise); all four wheel speeds report the one noisy wheel-speed measurement of the sensor
model (it has no track width, so no left/right split); ACCEL_ACTUAL is the powertrain's own output
(noise-free); the RMC speed is the measured speed at output time; GST reports the configured RTK
sigma (floored at 5 mm, what receivers claim at best, when the noise is off).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

import can
import numpy as np

from controllers.vehicle_params import VehicleParams, default_vehicle
from reference.criteria import END_TOLERANCE_M
from reference.trajectories import Trajectory
from sim.driver_input import ButtonPress, DriverButtons
from sim.faults import FaultEvent, FaultInjector, FaultSpec, Trigger
from sim.nmea_out import epoch_from_enu, sentences
from sim.pty_port import PtyPort
from sim.sensors import SensorConfig, SensorModel
from sim.steering_ecu import DEFAULT_COMMAND_TIMEOUT_S, PowertrainEcu, SteeringEcu, SteeringLimits, SteerMode
from sim.vehicle import DEFAULT_SUBSTEP_S, BatchVehicle, VehicleState
from vehicle_io.can_codec import CanCodec
from vehicle_io.can_store import CanStore
from vehicle_io.clock import ScaledClock
from vehicle_io.localization import LocalFrame
from vehicle_io.nmea import FixQuality
from vehicle_io.secoc import SecOcReceiver, SecuredLayout

log = logging.getLogger(__name__)

TICK_S = DEFAULT_SUBSTEP_S
"""Node period: the sensors' fastest cycle (10 ms) and one vehicle substep."""
DEFAULT_UTC_START = datetime(2024, 6, 3, 10, 0, 0, tzinfo=UTC)
END_HOLD_S = 1.0
"""After the car has stopped at the path's end the node keeps publishing this long, then returns."""
STOPPED_MPS = 0.05
MAX_BACKLOG_S = 0.05
"""A tick this late (node clock) runs unpublished, to catch up without a burst of stale frames."""
PROJECT_EVERY = 10
"""Ticks between online projections on the path (0.1 s: 3.3 m at 120 km/h, well inside the
projection's 25 m search window)."""
MAX_FRAMES_PER_TICK = 1000
"""Bound on one drain of the bus, so a flood cannot starve the physics."""
GST_FLOOR_M = 0.005
UNRECORDED_TICK_TIMES = 6000
"""Tick timings kept without ``record_truth`` (the last minute), so a soak's memory stays flat."""

STEER_CMD, ACCEL_CMD = "STEER_CMD", "ACCEL_CMD"
SENSOR_MESSAGES = ("STEER_STATUS", "IMU", "WHEEL_SPEEDS", "POWERTRAIN_STATUS", "DRIVER_INPUT")
_SCHEDULE_TOL = 1e-9
_PROJECT_CHUNK = 4096


@dataclass(frozen=True)
class TruthSeries:
    """The true state at every tick, (T,) arrays; pose at the CoG in the path's ENU frame."""

    t_s: np.ndarray
    """Node clock [s]."""
    x_m: np.ndarray
    y_m: np.ndarray
    psi_rad: np.ndarray
    v_mps: np.ndarray
    s_m: np.ndarray
    """Arc length of the CoG's projection on the path."""
    e_y_m: np.ndarray
    """Lateral error of the CoG, positive left of the path."""
    sw_angle_rad: np.ndarray
    sw_ref_rad: np.ndarray
    """Reference the EPS angle PD tracks (the request while active, the held angle otherwise)."""
    accel_req_mps2: np.ndarray
    steer_mode: np.ndarray
    """STEER_STATUS.MODE (sim.steering_ecu.SteerMode)."""
    pt_mode: np.ndarray
    """POWERTRAIN_STATUS.MODE (sim.steering_ecu.PowertrainMode)."""

    def __len__(self) -> int:
        return len(self.t_s)


_TRUTH_FIELDS = tuple(TruthSeries.__dataclass_fields__)
_RECORDED = tuple(f for f in _TRUTH_FIELDS if f not in ("s_m", "e_y_m"))
"""Recorded per tick, in this order; s_m and e_y_m are projected afterwards."""


@dataclass(frozen=True)
class TickStats:
    """Timing of the node's published ticks (compute time, excluding the sleep) and I/O counts."""

    ticks: int
    p50_s: float
    p99_s: float
    max_s: float
    cpu_p50_s: float
    """The same in CPU time of the node's thread: without the preemption a loaded machine adds."""
    cpu_p99_s: float
    late_ticks: int
    """Ticks that started more than one period (node clock) after their deadline."""
    unpublished_ticks: int
    """Ticks run without sending (more than ``MAX_BACKLOG_S`` late): the machine could not keep up."""
    send_errors: int
    frames_sent: int
    gnss_epochs: int
    gnss_writes_dropped: int


class SimulatorNode:
    """The simulated car on a CAN bus and a GNSS pty; see the module docstring."""

    def __init__(
        self,
        bus: can.BusABC,
        trajectory: Trajectory,
        *,
        vehicle: VehicleParams | None = None,
        sensors: SensorConfig | None = None,
        seed: int | None = 0,
        clock: ScaledClock,
        gnss_port: PtyPort | None = None,
        codec: CanCodec | None = None,
        utc_start: datetime = DEFAULT_UTC_START,
        command_timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S,
        faults: Iterable[FaultSpec] = (),
        presses: Iterable[ButtonPress] = (),
        reengage_after_s: float | None = None,
        ecu_limits: bool = True,
        record_truth: bool = True,
        logger=None,
        steer_key: bytes | None = None,
    ) -> None:
        """``ecu_limits``: the EPS enforces its own angle/rate limits (sim.steering_ecu); ``record_truth``:
        keep the truth of every tick (``truth()``; off for soak runs, whose memory must stay flat);
        ``presses``: the driver's scheduled DRIVER_INPUT button presses (sim.driver_input);
        ``reengage_after_s``: a safety driver who presses engage this long after the EPS is seen out of
        ACTIVE (at the start, after a release), and again every as long while it stays out (the stack
        never re-engages by itself: unattended runs such as the soak need this driver; None: none);
        ``logger``: a drive logger for the fault events (or ``attach_logger`` later); ``steer_key``: the
        EPS verifies every STEER_CMD with this key (vehicle_io.secoc) and ignores one that fails, None:
        not authenticated."""
        self.bus = bus
        self.trajectory = trajectory
        self.params = vehicle or default_vehicle()
        self.sensor_config = sensors if sensors is not None else SensorConfig()
        self.clock = clock
        self.gnss_port = gnss_port
        self.codec = codec or CanCodec()
        self.utc_start = utc_start if utc_start.tzinfo else utc_start.replace(tzinfo=UTC)
        self.frame = LocalFrame(trajectory.origin_lat_deg, trajectory.origin_lon_deg)

        self.store = CanStore(self.codec, node="EPS", required=(STEER_CMD, ACCEL_CMD), clock=clock.now)
        self.eps = SteeringEcu(command_timeout_s, SteeringLimits.for_vehicle(self.params) if ecu_limits else None,
                               command_period_s=self.codec.spec(STEER_CMD).cycle_time_s,
                               verifier=None if steer_key is None
                               else SecOcReceiver(steer_key, SecuredLayout.from_codec(self.codec, STEER_CMD)))
        self.pt = PowertrainEcu(command_timeout_s)
        self.car = BatchVehicle(self.params, 1, TICK_S)
        x0, y0, psi0, _ = trajectory.path.evaluate(np.zeros(1))
        st = VehicleState.zeros(1)
        st.x_m[:], st.y_m[:], st.psi_rad[:] = x0, y0, psi0
        self.car.reset(st)
        self.sensors = SensorModel(self.sensor_config, 1, seed)

        self._rx_names = {self.codec.spec(n).frame_id: n for n in (STEER_CMD, ACCEL_CMD)}
        self.store.add_frame_callback(self._observe)
        self._steer_id = self.codec.spec(STEER_CMD).frame_id
        self._steer_counter: int | None = None
        """COUNTER of the last STEER_CMD with a good checksum on the bus (steer_hijack continues it)."""
        self._steer_freshness: int | None = None
        """Its FRESHNESS (steer_hijack continues it too, but cannot make the MAC)."""
        # Transmit schedule: every `every` ticks at phase `phase` (20 ms messages on alternate ticks).
        self._tx: list[tuple[str, int, int]] = []
        for i, name in enumerate(SENSOR_MESSAGES):
            every = round(self.codec.spec(name).cycle_time_s / TICK_S)
            if every < 1 or abs(every * TICK_S - self.codec.spec(name).cycle_time_s) > 1e-9:
                raise ValueError(f"{name}: cycle time is not a multiple of the {TICK_S * 1e3:.0f} ms tick")
            self._tx.append((name, every, i % every))
        self._tx_count = dict.fromkeys(SENSOR_MESSAGES, 0)
        c = self.sensor_config
        sigma = math.hypot(c.gnss_position_sigma_m, c.gnss_position_jitter_m) if c.enabled else 0.0
        self._gst_sigma_m = max(sigma, GST_FLOOR_M)

        self.faults = FaultInjector(self.codec, seed, SENSOR_MESSAGES, (STEER_CMD, ACCEL_CMD), TICK_S)
        self.buttons = DriverButtons(presses)
        if reengage_after_s is not None and not (math.isfinite(reengage_after_s) and reengage_after_s > 0):
            raise ValueError(f"re-engage delay must be a positive number of seconds, not {reengage_after_s}")
        self.reengage_after_s = reengage_after_s
        self.reengage_presses = 0
        """Engage presses the safety driver of ``reengage_after_s`` made."""
        self._next_reengage_s: float | None = None
        for spec in faults:
            self.faults.add(spec)
        self.logger = None
        self._logged_events = 0
        self._log_lock = threading.Lock()
        self.record_truth = bool(record_truth)
        self._rows: list[tuple] = []
        self._tick_times: deque[tuple[float, float]] = deque(maxlen=None if record_truth else UNRECORDED_TICK_TIMES)
        self._s_guess: np.ndarray | None = None
        self._s_track: deque[tuple[float, float]] = deque(maxlen=None if record_truth else 16)
        """(t, s) of the online projections; s unwrapped over laps on a closed path."""
        self._laps = 0
        self._dist_m = 0.0
        self._t = 0.0
        self._truth_cache: dict[str, np.ndarray] = {}
        self._end_t: float | None = None
        self.late_ticks = 0
        self.unpublished_ticks = 0
        self.send_errors = 0
        self.frames_sent = 0
        self.gnss_epochs = 0
        self._gnss_last: bytes | None = None
        """The receiver's last epoch as written before any line fault (what gnss_stuck repeats)."""
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._ran = False

    # --- scheduled events (any thread) ----------------------------------------------------------

    def trigger_driver_override(self, at_s: float, duration_s: float) -> None:
        """The driver takes the wheel at node time ``at_s`` for ``duration_s`` (sim.steering_ecu rules)."""
        if not duration_s >= 0 or not math.isfinite(at_s):
            raise ValueError("driver override: at_s finite, duration_s >= 0")
        dur = Trigger(float(duration_s), "s") if math.isfinite(duration_s) else None
        self.faults.add(FaultSpec("override", {}, Trigger(float(at_s), "s"), dur))

    def press(self, button: str, at_s: float, hold_s: float | None = None) -> None:
        """The driver presses ``button`` (engage, cancel) at node time ``at_s`` (DRIVER_INPUT frames)."""
        self.buttons.add(ButtonPress(button, float(at_s)) if hold_s is None else ButtonPress(button, at_s, hold_s))

    def _safety_driver(self, t: float) -> None:
        """Press engage ``reengage_after_s`` after the steering is seen out of ACTIVE (at the start or
        after a release), and again as long after each press while it stays out (a refused request
        needs a new one)."""
        after = self.reengage_after_s
        assert after is not None  # called with a safety driver only (tick)
        if self.eps.mode == SteerMode.ACTIVE:
            self._next_reengage_s = None
        elif self._next_reengage_s is None:
            self._next_reengage_s = t + after
        if self._next_reengage_s is not None and t >= self._next_reengage_s - _SCHEDULE_TOL:
            self.press("engage", t)
            self.reengage_presses += 1
            self._next_reengage_s = t + after

    def inject_fault(self, at_s: float, duration_s: float = math.inf, *, ecu: str = "steering") -> None:
        """A fault of ``ecu`` (``steering``, ``powertrain`` or ``both``) from ``at_s`` for ``duration_s``."""
        if ecu not in ("steering", "powertrain", "both"):
            raise ValueError(f"inject_fault: ecu must be steering, powertrain or both, not {ecu!r}")
        if not duration_s > 0 or not math.isfinite(at_s):
            raise ValueError("inject_fault: at_s finite, duration_s > 0")
        dur = Trigger(float(duration_s), "s") if math.isfinite(duration_s) else None
        self.faults.add(FaultSpec("actuator_fault", {"ecu": ecu}, Trigger(float(at_s), "s"), dur))

    @property
    def fault_events(self) -> list[FaultEvent]:
        """Every fault start and end so far (node time, distance), in order."""
        return list(self.faults.events)

    def attach_logger(self, logger) -> None:
        """Write fault events to ``logger.log_event`` from now on, and the ones before now at once."""
        with self._log_lock:
            self.logger = logger
        self._log_fault_events()

    def _log_fault_events(self) -> None:
        with self._log_lock:
            logger = self.logger
            if logger is None:
                return
            events = self.faults.events[self._logged_events:]
            self._logged_events += len(events)
            for ev in events:
                logger.log_event("sim_fault", f"{ev.phase} {ev.text}", "fault" if ev.phase == "start" else "info",
                                 t_s=ev.t_s, fault=ev.kind, phase=ev.phase, index=ev.index, dist_m=ev.dist_m)

    def _fire_events(self, t: float) -> None:
        events = self.faults.step(t, self._dist_m, self)
        for ev in events:
            log.info("t=%.2f s (%.1f m): fault %s %s", t, ev.dist_m, ev.phase, ev.text)
        if events and self.logger is not None:
            self._log_fault_events()

    # --- one tick -------------------------------------------------------------------------------

    def _receive(self, t: float) -> None:
        inj = self.faults
        for _ in range(MAX_FRAMES_PER_TICK):
            msg = self.bus.recv(timeout=0)
            if msg is None:
                break
            if inj.rx_active:
                msg = inj.receive(t, self._rx_names.get(msg.arbitration_id), msg)
                if msg is None:
                    continue
            self._accept(t, msg)
        if inj.rx_active:
            for msg in inj.due_rx(t):
                self._accept(t, msg)

    def _observe(self, ev) -> None:
        """Every STEER_CMD with a good checksum, before the store's counter verdict, to the EPS's
        stream check (a second sender shows in counters and spacing, also in frames it rejects)."""
        f = ev.frame
        if f.name == STEER_CMD and f.valid_checksum:
            self._steer_counter, self._steer_freshness = f.counter, int(f.signals.get("FRESHNESS", 0))
            self.eps.on_frame(ev.rx_time_s, f.counter, f.signals.get("ENABLE") == 1)

    def _accept(self, t: float, msg: can.Message) -> None:
        if msg.arbitration_id == self._steer_id and not msg.is_extended_id and not self.eps.authenticate(msg):
            return  # with a key: forged, replayed or corrupted, before every other rule; keeps nothing alive
        if self.store.feed(msg, now=t) is not None:
            return
        name = self._rx_names.get(msg.arbitration_id)
        if name is None or not self.store.valid(name, t):
            return
        latest = self.store.get(name)
        assert latest is not None  # valid: accepted before
        sig = latest.signals
        if name == STEER_CMD:
            self.eps.on_command(t, sig["ANGLE_REQ_RAD"], sig["ENABLE"] == 1, float(self.car.state.v_x_mps[0]),
                                latest.counter)
        else:
            self.pt.on_command(t, sig["ACCEL_REQ_MPS2"], sig["ENABLE"] == 1)

    def _hijack(self, t: float, publish: bool) -> None:
        """steer_hijack: a second sender's STEER_CMD onto the bus (the stack can see it) and to this
        node's EPS as a received frame (a bus does not hand a node what it sent itself)."""
        frames = self.faults.hijack(float(self.car.state.sw_angle_rad[0]), self._steer_counter, self._steer_freshness)
        for msg in frames:
            self._accept(t, msg)
            if publish:
                self._put(msg)
        if frames:  # what the other sender continues next, also where the EPS ignored its frames
            last = self.codec.decode(frames[-1])
            self._steer_counter, self._steer_freshness = last.counter, int(last.signals["FRESHNESS"])

    def _send(self, name: str, signals: dict[str, float]) -> None:
        inj = self.faults
        n = self._tx_count[name]
        if inj.tx_active:
            signals, skip = inj.sensor_signals(name, signals)
            n += skip
        self._tx_count[name] = n + 1
        msg = self.codec.encode(name, signals, n, clip=True)
        if inj.tx_active:
            sent = inj.transmit(self._t, name, msg)
            if sent is None:
                return
            msg = sent
        self._put(msg)

    def _put(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
            self.frames_sent += 1
        except can.CanError as exc:  # a full tx queue or a bus-off must not stop the physics
            self.send_errors += 1
            if self.send_errors == 1 or self.send_errors % 1000 == 0:
                log.warning("CAN send failed (%d so far): %s", self.send_errors, exc)

    def _tick(self, k: int, publish: bool = True) -> None:
        t = k * TICK_S
        self._t = t
        self._fire_events(t)
        self._receive(t)
        if self.faults.hijack_faults:
            self._hijack(t, publish)
        p = self.params
        st = self.car.state
        sw, sw_rate, v = float(st.sw_angle_rad[0]), float(st.sw_rate_radps[0]), float(st.v_x_mps[0])
        sw_ref = self.eps.update(t, sw)
        if self.reengage_after_s is not None:
            self._safety_driver(t)
        sw_ref_rate = self.eps.reference_rate(t)
        a_req = self.pt.update(t, v)
        forces = self.car.last_forces
        a_y = (forces.fy_front_n + forces.fy_rear_n) / p.mass_kg if forces is not None else np.zeros(1)
        meas = self.sensors.measure(t, st.x_m, st.y_m, st.psi_rad, st.v_x_mps, st.yaw_rate_radps,
                                    st.accel_applied_mps2, a_y, st.sw_angle_rad)
        speed = float(meas.speed_mps[0])
        for name, every, phase in self._tx if publish else ():
            if k % every != phase:
                continue
            if name == "STEER_STATUS":
                torque = p.pd_kp_nm_per_rad * (sw_ref - sw) + p.pd_kd_nms_per_rad * (sw_ref_rate - sw_rate)  # T_c
                self._send(name, {"ANGLE_RAD": float(meas.sw_angle_rad[0]), "RATE_RADPS": sw_rate,
                                  "TORQUE_NM": torque, "MODE": int(self.eps.mode)})
            elif name == "IMU":
                self._send(name, {"YAW_RATE_RADPS": float(meas.yaw_rate_radps[0]),
                                  "ACCEL_LONG_MPS2": float(meas.accel_x_mps2[0]),
                                  "ACCEL_LAT_MPS2": float(meas.accel_y_mps2[0])})
            elif name == "WHEEL_SPEEDS":
                self._send(name, dict.fromkeys(("FL_MPS", "FR_MPS", "RL_MPS", "RR_MPS"), speed))
            elif name == "DRIVER_INPUT":
                self._send(name, {**self.buttons.state(t)})  # dict[str, int] -> dict[str, float]
            else:
                self._send(name, {"ACCEL_ACTUAL_MPS2": float(st.accel_applied_mps2[0]), "SPEED_MPS": speed,
                                  "MODE": int(self.pt.mode)})
        inj = self.faults
        if not inj.idle:
            late = inj.due_tx(t) if inj.tx_active else ()
            for msg in late if publish else ():
                self._put(msg)
            for msg in inj.garbage(t) if inj.garbage_faults and publish else ():
                self._put(msg)
        if meas.gnss_new and self.gnss_port is not None and publish:
            self._send_gnss(t, meas, speed)
        path = self.trajectory.path
        if k % PROJECT_EVERY == 0 or self._s_guess is None:
            # Progress along the path for the end check; the truth's s and e_y per tick are projected
            # in one vectorized batch in truth() (projecting every tick costs more than the physics).
            proj = path.project(st.x_m, st.y_m, self._s_guess)
            self._s_guess = proj.s_m
            s_now = float(proj.s_m[0])
            if (path.closed and self._s_track
                    and s_now + self._laps * path.length_m < self._s_track[-1][1] - 0.5 * path.length_m):
                self._laps += 1  # crossed the start line
            self._dist_m = s_now + self._laps * path.length_m
            self._s_track.append((t, self._dist_m))
            if (self._end_t is None and not path.closed and s_now >= self.trajectory.length_m - END_TOLERANCE_M
                    and v < STOPPED_MPS):
                self._end_t = t
                log.info("t=%.2f s: trajectory end reached, stopped", t)
        else:
            self._dist_m += v * TICK_S  # between projections: dead reckoning along the path
        if self.record_truth:
            self._rows.append((t, float(st.x_m[0]), float(st.y_m[0]), float(st.psi_rad[0]), v,
                               sw, sw_ref, a_req, int(self.eps.mode), int(self.pt.mode)))
        self.car.step(sw_ref, a_req, TICK_S, sw_ref_rate)

    def _send_gnss(self, t: float, meas, speed: float) -> None:
        inj = self.faults
        if inj.gnss_faults and inj.gnss_stuck:
            data = self._gnss_last  # the receiver re-sends its last epoch verbatim
            if data is None:
                return
            inj.nmea_counts["gnss_stuck"] += 1
        else:
            data = self._gnss_last = self._gnss_epoch(t, meas, speed)
        if inj.gnss_faults:
            data = inj.nmea(data)
            if data is None:
                return
        assert self.gnss_port is not None  # called with a GNSS port only (tick)
        self.gnss_port.write(data)
        self.gnss_epochs += 1

    def _gnss_epoch(self, t: float, meas, speed: float) -> bytes:
        """The receiver's sentences for the epoch measured gnss_age_s before t (faults on position,
        quality and UTC applied)."""
        t_meas = t - meas.gnss_age_s
        inj = self.faults
        gx, gy, psi = float(meas.gnss_x_m[0]), float(meas.gnss_y_m[0]), float(meas.gnss_psi_rad[0])
        quality: int = FixQuality.RTK_FIXED
        sigma, back_s = 0.0, 0.0
        if inj.gnss_faults:
            quality, sigma = inj.gnss_quality(FixQuality.RTK_FIXED)
            de, dn, back_s = inj.gnss_shift(psi)
            gx, gy = gx + de, gy + dn
        if sigma > 0.0:
            de, dn = inj.gnss_noise(sigma)
            gx, gy = gx + de, gy + dn
        std = max(self._gst_sigma_m, sigma)
        epoch = epoch_from_enu(
            self.frame, gx, gy, 0.0, speed, psi, self.utc_start + timedelta(seconds=t_meas - back_s),
            fix_quality=quality, std_lat_m=std, std_lon_m=std, std_alt_m=2.0 * std,
        )
        return sentences(epoch)

    # --- running --------------------------------------------------------------------------------

    @property
    def end_reached(self) -> bool:
        """The car has stopped within END_TOLERANCE_M of the path's end."""
        return self._end_t is not None

    @property
    def end_time_s(self) -> float | None:
        return self._end_t

    @property
    def distance_m(self) -> float:
        """Distance along the trajectory so far (laps included on a closed circuit) [m]."""
        return self._dist_m

    @property
    def laps(self) -> int:
        """Start-line crossings on a closed circuit."""
        return self._laps

    @property
    def frames_by_message(self) -> dict[str, int]:
        """Sensor frames encoded for sending per message (= frames sent when no fault drops or skips)."""
        return dict(self._tx_count)

    def run(self, stop_event: threading.Event | None = None, max_duration_s: float | None = None) -> TickStats:
        """Tick until ``stop_event`` is set, ``max_duration_s`` of node time has passed, or the car
        has stopped at the path's end (then ``END_HOLD_S`` more). A tick's exception is logged,
        kept in ``error`` and re-raised here. One run per node."""
        if self._ran:
            raise RuntimeError("SimulatorNode.run: a node runs once (make a new one)")
        self._ran = True
        stop = stop_event or threading.Event()
        self._warm_up()
        k = math.ceil(self.clock.now() / TICK_S - _SCHEDULE_TOL)
        k_last = None if max_duration_s is None else k + round(max_duration_s / TICK_S)
        try:
            while not stop.is_set():
                deadline = k * TICK_S
                self.clock.sleep_until(deadline)
                behind = self.clock.now() - deadline
                publish = behind <= MAX_BACKLOG_S
                if not publish:
                    self.unpublished_ticks += 1
                if behind > TICK_S:
                    self.late_ticks += 1
                w0, c0 = time.perf_counter(), time.thread_time()
                self._tick(k, publish)
                if publish:  # the representative cost; catch-up ticks skip the I/O
                    self._tick_times.append((time.perf_counter() - w0, time.thread_time() - c0))
                k += 1
                if self._end_t is not None and k * TICK_S >= self._end_t + END_HOLD_S - _SCHEDULE_TOL:
                    break
                if k_last is not None and k >= k_last:
                    break
        except Exception as exc:
            log.exception("simulator node: tick %d failed", k)
            self.error = exc
            raise
        return self.stats()

    def _warm_up(self) -> None:
        """Run the costly first calls (cantools, pymap3d, pynmeagps, numpy paths) once before the
        schedule starts: cold, the first tick takes ~10 ms and puts a fast clock behind at once."""
        for name in SENSOR_MESSAGES:
            self.codec.encode(name, dict.fromkeys(self.codec.signal_names(name), 0), 0)
        sentences(epoch_from_enu(self.frame, 0.0, 0.0, 0.0, 0.0, 0.0, self.utc_start))
        self.trajectory.path.project(self.car.state.x_m, self.car.state.y_m, None)
        shadow = BatchVehicle(self.params, 1, TICK_S)
        shadow.reset(self.car.state)
        shadow.step(0.0, 0.0, TICK_S)

    def start(self, stop_event: threading.Event, max_duration_s: float | None = None) -> threading.Thread:
        """``run`` in a daemon thread; ``join`` waits for it and re-raises a tick's error."""
        def target() -> None:
            try:
                self.run(stop_event, max_duration_s)
            except Exception:  # noqa: BLE001 - kept in self.error, re-raised by join()
                pass

        self._thread = threading.Thread(target=target, name="sim-node", daemon=True)
        self._thread.start()
        return self._thread

    def join(self, timeout_s: float | None = None) -> TickStats:
        """Wait for the thread of ``start``; re-raise its error; TimeoutError if it is still running."""
        if self._thread is None:
            raise RuntimeError("SimulatorNode.join: not started")
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise TimeoutError("simulator node still running")
        if self.error is not None:
            raise self.error
        return self.stats()

    # --- results --------------------------------------------------------------------------------

    def truth(self) -> TruthSeries:
        """The truth recorded so far (safe to call while running)."""
        rows = list(self._rows)
        n = len(rows)
        cache = self._truth_cache
        done = len(cache.get("t_s", ()))
        if n > done:
            cols = np.array(rows[done:], dtype=float).reshape(-1, len(_RECORDED)).T
            new = {f: cols[i] for i, f in enumerate(_RECORDED)}
            # s_guess from the online projections, interpolated to every tick (sparse and monotone).
            track = np.array(list(self._s_track), dtype=float).reshape(-1, 2)
            guess = np.interp(new["t_s"], track[:, 0], track[:, 1])
            if self.trajectory.path.closed:  # the track is unwrapped over laps
                guess = np.mod(guess, self.trajectory.path.length_m)
            s_m, e_y = np.empty(len(guess)), np.empty(len(guess))
            for a in range(0, len(guess), _PROJECT_CHUNK):  # bounded memory (chunk x search window)
                sl = slice(a, a + _PROJECT_CHUNK)
                proj = self.trajectory.path.project(new["x_m"][sl], new["y_m"][sl], guess[sl])
                s_m[sl], e_y[sl] = proj.s_m, proj.e_y_m
            new["s_m"], new["e_y_m"] = s_m, e_y
            for f in _TRUTH_FIELDS:
                cache[f] = np.concatenate([cache[f], new[f]]) if f in cache else new[f]
        if not cache:
            return TruthSeries(**{f: np.zeros(0) for f in _TRUTH_FIELDS})
        out = {f: cache[f][:n] for f in _TRUTH_FIELDS}
        out["steer_mode"] = out["steer_mode"].astype(np.int8)
        out["pt_mode"] = out["pt_mode"].astype(np.int8)
        return TruthSeries(**out)

    def stats(self) -> TickStats:
        times = np.array(self._tick_times, dtype=float).reshape(-1, 2)
        n = len(times)
        wall = np.percentile(times[:, 0], [50, 99, 100]) if n else np.full(3, math.nan)
        cpu = np.percentile(times[:, 1], [50, 99]) if n else np.full(2, math.nan)
        return TickStats(
            ticks=n, p50_s=float(wall[0]), p99_s=float(wall[1]), max_s=float(wall[2]),
            cpu_p50_s=float(cpu[0]), cpu_p99_s=float(cpu[1]), late_ticks=self.late_ticks,
            unpublished_ticks=self.unpublished_ticks,
            send_errors=self.send_errors, frames_sent=self.frames_sent, gnss_epochs=self.gnss_epochs,
            gnss_writes_dropped=self.gnss_port.writes_dropped if self.gnss_port is not None else 0,
        )

    @property
    def steer_mode(self) -> SteerMode:
        return self.eps.mode
