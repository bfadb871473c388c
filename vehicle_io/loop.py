"""The 20 Hz lateral control loop of Fig. 1, over CAN and GNSS.

Each cycle, on an absolute-deadline schedule: read the latest valid CAN inputs (steering status,
IMU, wheel speeds) and GNSS solution, localize (pose predicted to the cycle time), and run the
lateral pipeline the lockstep simulation runs (controllers.lateral_step, N = 1: errors and
feedforward, controller, Eq. 24, the shared command limits, the speed controller) in its two
phases around the engage decision; send STEER_CMD and ACCEL_CMD. Everything car-specific stays here:
the CAN inputs and their monitors, the engage machine, the safety gate, SecOC, encoding, logging.

While not engaged the steering command follows the measured angle, so engaging causes no step,
and the controller is reset at the engage transition. The engage state machine (vehicle_io.engage)
engages only on a request (the DRIVER_INPUT engage button, read here from the CAN store; a terminal
key; the simulator's one automatic request) and disengages within the cycle in which any input
turns stale or invalid, the safety gate blocks a frame, or the controller or the feedforward gives a
non-finite or out-of-range output (u_fb, u_ff outside [-1, 1] of Eq. 24/25, delta_t not finite):
that cycle sends the disengaged frames (ENABLE=0, following the measured wheel) and the loop runs
on. One time base: the limiter steps by the time since the previous cycle's command (its cycle
time, capped at two periods), the same timestamps the safety gate measures the rate on. Compute
time, start jitter and deadline misses of every cycle are kept; the automatic garbage collector is
kept out of the cycle (it runs in the slack after the frames are sent); SCHED_FIFO and CPU affinity
are requested when permitted and silently skipped when not. With a steering key (``steer_auth``,
vehicle_io.secoc) every STEER_CMD that passed the gate gets its FRESHNESS and MAC just before it is
sent: the gate judges exactly the values that leave (only FRESHNESS, MAC and CHECKSUM change).
"""

from __future__ import annotations

import gc
import logging
import math
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import numpy as np

from controllers.excitation import SteeringExcitation
from controllers.geometry import Path
from controllers.interface import Controller, Setup
from controllers.lateral_step import CommandInput, LateralStep, PoseInput, SetupSlice
from controllers.observe import warm_up
from controllers.sampling import CONTROL_PERIOD_S, check_period
from controllers.speed_control import SpeedPlan
from controllers.vehicle_params import VehicleParams
from vehicle_io import monitors
from vehicle_io.can_codec import CanCodec
from vehicle_io.can_store import CanStore
from vehicle_io.clock import RateKeeper, ScaledClock
from vehicle_io.cpu_steal import StealMonitor
from vehicle_io.engage import DRIVER_INPUT, ButtonInput, EngageMachine, Transition
from vehicle_io.localization import Localization
from vehicle_io.safety_gate import GateContext, GateLimits, SafetyGate
from vehicle_io.secoc import SecOcSender

STEER_READY_MODES = (1, 2)  # STEER_STATUS.MODE ready, active (DBC VAL_ table)
STEER_MODE_NAMES = {0: "manual", 1: "ready", 2: "active", 3: "driver_override", 4: "fault"}
REQUIRED_MESSAGES = ("STEER_STATUS", "IMU", "WHEEL_SPEEDS", "POWERTRAIN_STATUS")
MAX_ENGAGED_LATERAL_ERROR_M = 2.0
"""Beyond this CoG lateral error the car is not where the path is: never engage, disengage (below §5.3's
3 m failure limit, so the driver gets the car back before a run would count as failed)."""
MAX_ENGAGED_HEADING_ERROR_RAD = 0.6
log = logging.getLogger(__name__)
"""Transitions only (engage, disengage and why, refusals, deadline misses): never a line per cycle."""


_SEVERITY_LEVEL = {"info": logging.INFO, "warning": logging.WARNING, "fault": logging.ERROR}


class GnssSource(Protocol):
    def latest(self) -> Any: ...


class DriveLogger(Protocol):
    """What the loop hands to a drive log (vehicle_io.mcap_log implements it)."""

    def log_cycle(self, record: dict) -> None: ...

    def log_engage(self, from_state: str, to_state: str, reason: str, t_s: float) -> None: ...

    def log_can_tx(self, msg: can.Message) -> None: ...

    def log_event(self, kind: str, message: str, severity: str = "info", t_s: float | None = None,
                  **details: Any) -> None: ...

    def log_fix(self, latitude_deg: float, longitude_deg: float, altitude_m: float = 0.0) -> None: ...

    def log_pose(self, x_m: float, y_m: float, yaw_rad: float) -> None: ...


class CycleSink(Protocol):
    """Where ``ControlLoop.run`` puts every cycle's record (the drive log gets each one anyway,
    through the loop's logger): a list keeps them all, ``DropRecords`` none, a streaming consumer
    (the soak's statistics) its figures. A true return ends the drive after that cycle."""

    def append(self, record: dict) -> bool | None: ...


class DropRecords:
    """A sink that keeps nothing (the records still stream to the drive log)."""

    def append(self, record: dict) -> None:
        return None


@dataclass(frozen=True)
class LoopConfig:
    period_s: float = CONTROL_PERIOD_S
    """T_s: 20 Hz (§5.1.3, §6.1); the controller must be discretised for it."""
    t_max_s: float = 600.0
    """The drive ends after this long at the latest."""
    realtime: bool = False
    """Ask for SCHED_FIFO (priority ``fifo_priority``) and pin to ``cpu`` when permitted."""
    fifo_priority: int = 10
    cpu: int | None = None
    gc_every_cycles: int = 20
    """A young-generation collection in the slack after every this many cycles."""


@dataclass
class DriveResult:
    """Per-cycle series of a drive (1-D arrays) and its timing figures."""

    t_s: np.ndarray
    s_m: np.ndarray
    e_y_cog_m: np.ndarray
    e_y_preview_m: np.ndarray
    e_psi_rad: np.ndarray
    kappa_1pm: np.ndarray
    u_ff: np.ndarray
    u_fb: np.ndarray
    sw_angle_cmd_rad: np.ndarray
    sw_angle_meas_rad: np.ndarray
    v_mps: np.ndarray
    engaged: np.ndarray
    pose_valid: np.ndarray
    compute_ms: np.ndarray
    """Wall time from the cycle's start to its frames encoded and gated (receive, localize,
    control, encode) [ms]."""
    compute_cpu_ms: np.ndarray
    """The same in the loop thread's CPU time: without preemption and other threads' GIL time [ms]."""
    cycle_ms: np.ndarray
    """Wall time from the cycle's start to its last frame sent: compute plus the bus's send calls
    (the interface's cost: a loopback multicast send wakes every listener of the host) [ms]."""
    jitter_ms: np.ndarray
    deadline_misses: int
    transitions: list[Transition]
    end_reached: bool
    max_cmd_rate_radps: float = 0.0
    deadline_misses_in_steal: int = 0
    """Misses that came with at least one period of hypervisor steal (vehicle_io.cpu_steal)."""
    cpu_steal_s: float | None = None
    """CPU time the hypervisor took from the machine during the drive, all CPUs [s] (None: unknown)."""
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    engage_events: list[dict] = field(default_factory=list)
    """Engage requests, refusals and cancels (vehicle_io.engage.EngageEvent as dicts)."""

    @property
    def disengagements(self) -> list[dict]:
        return [{"t_s": round(tr.t_s, 3), "reason": tr.reason} for tr in self.transitions
                if tr.to_state == "disengaged"]

    def timing(self) -> dict:
        def p(a, q):
            return float(np.percentile(a, q)) if len(a) else math.nan
        return {"cycles": len(self.t_s), "cycle_compute_p50_ms": p(self.compute_ms, 50),
                "cycle_compute_p99_ms": p(self.compute_ms, 99),
                "cycle_compute_max_ms": float(self.compute_ms.max()) if len(self.t_s) else math.nan,
                "cycle_cpu_p50_ms": p(self.compute_cpu_ms, 50), "cycle_cpu_p99_ms": p(self.compute_cpu_ms, 99),
                "cycle_sent_p50_ms": p(self.cycle_ms, 50), "cycle_sent_p99_ms": p(self.cycle_ms, 99),
                "jitter_p50_ms": p(self.jitter_ms, 50), "jitter_p99_ms": p(self.jitter_ms, 99),
                "deadline_misses": self.deadline_misses, "deadline_misses_in_steal": self.deadline_misses_in_steal,
                "cpu_steal_s": self.cpu_steal_s}


def command_dt(t_s: float, t_prev_s: float | None, period_s: float) -> float:
    """The limiter's step time: the time since the previous command, on the timestamps the safety
    gate measures the rate on (one time base), within [0, 2 periods] (a late cycle does not make up
    for the ones it missed in one step); one period for the first command."""
    if t_prev_s is None:
        return period_s
    return min(max(t_s - t_prev_s, 0.0), 2.0 * period_s)


def rear_wheel_speed_mps(wheel_speeds: Any | None) -> float:
    """The car's speed from CAN [m/s]: the rear wheels' mean of the latest WHEEL_SPEEDS frame (free-rolling
    on a front-wheel-drive car), NaN without one. The odometry's input, so while the pose is valid also
    the pose's speed, which the limiter steps on; and the safety gate's speed whatever the pose (an
    invalid pose has none, and 0 is the rate schedule's most permissive entry; NaN: its lowest rate),
    so a rate-saturated command passes the gate."""
    if wheel_speeds is None:
        return math.nan
    sig = wheel_speeds.signals
    return 0.5 * (float(sig["RL_MPS"]) + float(sig["RR_MPS"]))


def request_realtime(priority: int, cpu: int | None) -> list[str]:
    """SCHED_FIFO and CPU affinity for the calling thread where permitted; returns what was granted."""
    granted = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        granted.append(f"SCHED_FIFO {priority}")
    except (AttributeError, PermissionError, OSError):
        pass
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            granted.append(f"cpu {cpu}")
        except (AttributeError, PermissionError, OSError, ValueError):
            pass
    return granted


class ControlLoop:
    """One drive: ``run()`` until the path's end, ``t_max_s`` or ``stop``."""

    def __init__(
        self,
        *,
        bus: can.BusABC,
        codec: CanCodec,
        store: CanStore,
        gnss: GnssSource,
        localization: Localization,
        path: Path,
        plan: SpeedPlan,
        vehicle: VehicleParams,
        setup: Setup,
        controller: Controller,
        clock: ScaledClock,
        config: LoopConfig = LoopConfig(),
        engage: EngageMachine | None = None,
        logger: DriveLogger | None = None,
        straight_sections: Sequence[tuple[float, float]] = (),
        gate: SafetyGate | None = None,
        frozen_signals: tuple[monitors.FrozenSignal, ...] = monitors.FROZEN_SIGNALS,
        steer_auth: SecOcSender | None = None,
        excitation: SteeringExcitation | None = None,
    ) -> None:
        """``frozen_signals``: the noisy signals checked for frozen values (() for noise-free sensors);
        ``steer_auth``: authenticates every STEER_CMD sent (None: FRESHNESS and MAC stay 0);
        ``excitation``: the trajectory's planned steering excitation (controllers.excitation), added
        by the pipeline before the command limits and so checked by the gate like any command."""
        check_period(controller.name, controller.dt_s, config.period_s)  # before anything is started
        self.bus, self.codec, self.store, self.gnss, self.loc = bus, codec, store, gnss, localization
        self.path, self.plan, self.p, self.setup, self.ctrl = path, plan, vehicle, setup, controller
        self.clock, self.cfg = clock, config
        self.engage = engage if engage is not None else EngageMachine()
        self.logger = logger
        self.straight_sections = list(straight_sections)
        self.gate = gate or SafetyGate(codec, GateLimits.for_vehicle(vehicle))
        self.steer_auth = steer_auth
        # The limiter never asks for more than the gate's capped limits (vehicle_io.safety_gate).
        self._limits_p = vehicle.with_(
            max_steering_wheel_angle_rad=min(vehicle.max_steering_wheel_angle_rad, self.gate.max_angle_rad),
            max_steering_wheel_rate_radps=min(vehicle.max_steering_wheel_rate_radps, self.gate.rate_at(0.0)))
        self._t_prev: float | None = None
        self.lateral = LateralStep(path, plan, vehicle, [SetupSlice(setup, controller, 1)], config.period_s,
                                   limits=self._limits_p, excitation=excitation)
        """Pose to commands (controllers.lateral_step): the lockstep simulation's pipeline, N = 1."""
        warm_up()  # the numba kernels' first calls (0.5-2 s), here rather than in the first cycle
        self._cmd_prev = 0.0
        self._tx_count = 0
        self._last_fix_rx = -math.inf
        self.stop_event = threading.Event()
        self.last_record: dict | None = None
        """The latest cycle's record (read by latctl.live's status line from its own thread)."""
        self.deadline_misses = 0
        self._miss_line_t = -math.inf
        self.granted: list[str] = []
        self.follow = monitors.FollowMonitor()
        self.frozen = monitors.FrozenSignalMonitor(codec, frozen_signals)
        self.arrival = monitors.ArrivalMonitor(codec, REQUIRED_MESSAGES)
        store.add_frame_callback(self.arrival.on_frame)
        self.foreign = monitors.ForeignSenderMonitor(codec)  # latched: never re-engages after it
        store.add_frame_callback(self.foreign.on_frame)
        self.buttons = ButtonInput(self.engage, codec.spec(DRIVER_INPUT).cycle_time_s)
        store.add_frame_callback(self.buttons.on_frame)

    # -- one cycle --------------------------------------------------------------------------------

    def _inputs(self, t: float) -> tuple[dict, dict[str, str]]:
        """Latest CAN inputs and the checks that fail."""
        failures: dict[str, str] = {}
        if self.gate.fault_active(t):
            failures["safety_gate"] = self.gate.last_violation or "latched"
        st = self.store
        if not st.can_valid(t):
            bad = st.invalid_messages(t)
            failures["can"] = ", ".join(f"{k} {v}" for k, v in sorted(bad.items())) or "recovering"
        vals: dict[str, Any] = st.get_many(REQUIRED_MESSAGES)
        # all(): a Latest is always true, None false; ``None in`` would call Latest.__eq__ on each
        if "can" not in failures and not all(vals.values()):
            failures["can"] = f"{next(name for name, latest in vals.items() if latest is None)} missing"
        steer = vals["STEER_STATUS"]
        if steer is not None:
            mode = int(steer.signals["MODE"])
            if mode not in STEER_READY_MODES:
                failures["actuator"] = STEER_MODE_NAMES.get(mode, f"mode {mode}")
            follow = self.follow.update(t, self.engage.engaged, self._cmd_prev, float(steer.signals["ANGLE_RAD"]))
            if follow is not None:
                failures["actuator_follow"] = follow
        pt = vals["POWERTRAIN_STATUS"]
        if (why := monitors.powertrain_failure(pt)) is not None:
            failures["powertrain"] = why
        ws = vals["WHEEL_SPEEDS"]
        speed = max(rear_wheel_speed_mps(ws) if ws is not None else 0.0,
                    abs(pt.signals["SPEED_MPS"]) if pt is not None else 0.0)
        if (frozen := self.frozen.update(speed, vals)) is not None:
            failures["frozen"] = frozen
        if (late := self.arrival.failure()) is not None:
            failures["can_timing"] = late
        if (foreign := self.foreign.failure()) is not None:
            failures["foreign_sender"] = foreign
            if self.foreign.first_report() and self.logger is not None:
                self.logger.log_event("foreign_sender", foreign, "fault", t_s=t, counts=self.foreign.counts())
        return vals, failures

    def cycle(self, t: float, jitter_s: float) -> dict:
        t_start = time.perf_counter()
        c_start = time.thread_time()
        vals, failures = self._inputs(t)
        imu, ws, status = vals["IMU"], vals["WHEEL_SPEEDS"], vals["STEER_STATUS"]
        v_rear = rear_wheel_speed_mps(ws)  # the odometry's speed and the safety gate's
        odometry = None
        if imu is not None and ws is not None:
            odometry = (max(imu.rx_time_s, ws.rx_time_s), v_rear, imu.signals["YAW_RATE_RADPS"])
        sol = self.gnss.latest()
        # odometry, engaged (no re-initialisation of the pose under the controller), GNSS, pose: one call
        pose = self.loc.cycle(t, odometry, self.engage.engaged, sol.fix, sol.heading, sol.accuracy, sol.velocity)
        if not pose.valid:
            failures["pose"] = f"{pose.reason}: {pose.detail}" if pose.detail else pose.reason
        sw_meas = float(status.signals["ANGLE_RAD"]) if status is not None else self._cmd_prev
        trk = self.lateral.observe(PoseInput(pose.x_m, pose.y_m, pose.psi_rad, pose.v_mps, pose.yaw_rate_radps,
                                             pose.valid, self._cmd_prev))
        if trk.speed_faults:  # NaN passes min/max: it would reach the encoder (the request is 0 instead)
            failures["speed_control"] = trk.speed_faults[0]
        if pose.valid:
            e_y0, e_psi0 = trk.e_y_cog_m, trk.e_psi_rad
            if not (abs(e_y0) <= MAX_ENGAGED_LATERAL_ERROR_M and abs(e_psi0) <= MAX_ENGAGED_HEADING_ERROR_RAD):
                failures["tracking"] = f"off the path (e_y {e_y0:+.2f} m, e_psi {e_psi0:+.2f} rad)"
        tr = self.engage.update(t, failures)
        self._log_engage(tr)
        engaged = self.engage.engaged
        dt_cmd = command_dt(t, self._t_prev, self.cfg.period_s)
        # The engage edge resets the controller and the speed integrator; not engaged (or an output
        # fault): the command follows the wheel, so engaging causes no step.
        out = self.lateral.command(trk, CommandInput(engaged, tr is not None and tr.to_state == "engaged", sw_meas,
                                                     self._cmd_prev, dt_cmd))
        if out.output_faults:
            failures["controller_output"] = out.output_faults[0]
            self._log_engage(self.engage.fail(t, failures))
            engaged = False  # the value is in the reason; u_fb is 0 (a NaN column would void the metrics)
        cmd, a_req = out.sw_angle_cmd_rad, out.accel_req_mps2
        ctx = GateContext(t, engaged, sw_meas, v_rear)
        gate_violation: str | None = None
        steer: can.Message | None  # None: the gate blocked even the disengaged commands
        accel: can.Message | None
        steer = self.codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": cmd, "ENABLE": int(engaged)}, self._tx_count,
                                  clip=True)
        accel = self.codec.encode("ACCEL_CMD", {"ACCEL_REQ_MPS2": a_req, "ENABLE": int(engaged)}, self._tx_count,
                                  clip=True)
        violation = self.gate.check(steer, ctx) or self.gate.check(accel, ctx)
        if violation is not None:
            # Blocked: disengage now and send the disengaged commands instead (they pass the gate).
            gate_violation = violation
            self._log_engage(self.engage.fail(t, {**failures, "safety_gate": violation}))
            if self.logger is not None:
                self.logger.log_event("safety_gate", violation, "fault", t_s=t)
            engaged, cmd, a_req = False, sw_meas, 0.0
            ctx = GateContext(t, False, sw_meas, v_rear)
            steer = self.codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": cmd, "ENABLE": 0}, self._tx_count, clip=True)
            accel = self.codec.encode("ACCEL_CMD", {"ACCEL_REQ_MPS2": 0.0, "ENABLE": 0}, self._tx_count, clip=True)
            if self.gate.check(steer, ctx) is not None or self.gate.check(accel, ctx) is not None:
                steer = accel = None  # nothing that passes: the ECUs time out to manual
        if steer is not None and self.steer_auth is not None:
            steer = self.steer_auth.protect(steer)  # after the gate: only FRESHNESS, MAC, CHECKSUM change
        t_ready, c_ready = time.perf_counter(), time.thread_time()  # frames encoded and gated
        for msg in (steer, accel):
            if msg is not None:
                self._send(msg)
        t_sent = time.perf_counter()
        # The cycle's record after its frames: nothing in it is needed to send them.
        rec: dict[str, Any] = {"t_s": t, "pose_valid": pose.valid, "sw_angle_meas_rad": sw_meas}
        rec.update(out.row(0))
        if gate_violation is not None:
            rec["gate_violation"] = gate_violation
        logger = self.logger
        if logger is not None:  # after the frames: the cycle's fix and pose are logged, not waited for
            fix = sol.fix
            if fix is not None and fix.rx_time_s != self._last_fix_rx and fix.has_position:
                self._last_fix_rx = fix.rx_time_s
                logger.log_fix(fix.lat_deg, fix.lon_deg, fix.height_m)
            if pose.valid:
                logger.log_pose(pose.x_m, pose.y_m, pose.psi_rad)
        rec["cmd_rate_radps"] = (cmd - self._cmd_prev) / dt_cmd if dt_cmd > 0 else 0.0
        self._cmd_prev = cmd
        self._t_prev = t
        self._tx_count += 1
        rec.update(engaged=engaged, sw_angle_cmd_rad=cmd, accel_req_mps2=a_req,
                   compute_ms=(t_ready - t_start) * 1e3, compute_cpu_ms=(c_ready - c_start) * 1e3,
                   cycle_ms=(t_sent - t_start) * 1e3, jitter_ms=jitter_s * 1e3,
                   straight=self._straight(rec.get("s_m", math.nan)), failures="; ".join(
                       f"{k}: {v}" for k, v in sorted(failures.items())))
        if self.logger is not None:
            self.logger.log_cycle(rec)
        self.last_record = rec
        return rec

    def _log_engage(self, tr: Transition | None) -> None:
        """The transition (if any) and the engage machine's new events into the drive log."""
        events = self.engage.take_events()
        for ev in events:  # rare: a queued logging record each (latctl.live), no I/O here
            log.log(_SEVERITY_LEVEL.get(ev.severity, logging.INFO), "t=%.2f s: %s: %s", ev.t_s, ev.kind, ev.message)
        if tr is not None:
            if tr.to_state == "engaged":
                log.info("t=%.2f s: engaged (%s)", tr.t_s, tr.reason)
            else:
                log.warning("t=%.2f s: disengaged: %s", tr.t_s, tr.reason)
        if self.logger is None:
            return
        for ev in events:
            self.logger.log_event(ev.kind, ev.message, ev.severity, t_s=ev.t_s)
        if tr is not None:
            self.logger.log_engage(tr.from_state, tr.to_state, tr.reason, t_s=tr.t_s)

    def note_misses(self, t: float, misses: int) -> None:
        """After a cycle's frames are sent: a warning when the deadline-miss count grew, at most one
        line per second of drive time (a loaded machine misses in runs; the summary has them all)."""
        if misses > self.deadline_misses and t - self._miss_line_t >= 1.0:
            self._miss_line_t = t
            log.warning("t=%.2f s: deadline missed (%d in all so far)", t, misses)
        self.deadline_misses = misses

    def _straight(self, s: float) -> bool:
        return any(a <= s <= b for a, b in self.straight_sections)

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.005)
        except can.CanError:
            pass  # a full tx queue: the receiver's timeout handles a lost command
        if self.logger is not None:
            self.logger.log_can_tx(msg)

    # -- the drive ----------------------------------------------------------------------------------

    def run(self, sink: CycleSink | None = None) -> DriveResult:
        """Drive until the path's end, ``t_max_s``, ``stop_event`` or the sink says so. Every
        cycle's record goes to ``sink`` (default: a new list); the DriveResult's series are the
        records of a list sink, and empty with another one (its timing figures, transitions and
        events are the drive's either way)."""
        cfg = self.cfg
        if cfg.realtime:
            self.granted = request_realtime(cfg.fifo_priority, cfg.cpu)
        sink = [] if sink is None else sink
        rows: list[dict] = sink if isinstance(sink, list) else []
        cycles = 0
        gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()  # everything alive now is never scanned again
        gc.disable()
        keeper = RateKeeper(self.clock, cfg.period_s)
        steal = StealMonitor(cfg.period_s / self.clock.rate, sample_every_cycles=cfg.gc_every_cycles)
        steal.sample()
        end_reached = False
        try:
            while not self.stop_event.is_set():
                jitter = keeper.wait()
                t = self.clock.now() - jitter  # the cycle's own (scheduled) time
                rec = self.cycle(t, jitter)
                cycles += 1
                if cycles % cfg.gc_every_cycles == 0:
                    gc.collect(0)
                steal.after_cycle(keeper.misses)  # in the slack: was a miss the host's?
                self.note_misses(t, keeper.misses)
                if sink.append(rec):
                    break
                if self.at_end(rec):
                    end_reached = True
                    break
                if t - keeper.start_s > cfg.t_max_s:
                    break
        finally:
            gc.unfreeze()
            if gc_was_enabled:
                gc.enable()
        steal.sample()
        return self._result(rows, keeper.misses, end_reached, steal)

    def at_end(self, rec: dict) -> bool:
        """The cycle of ``rec`` found the car stopped at the path's end (within the plan's tolerance)."""
        s = rec.get("s_m", math.nan)
        return s >= self.plan.s_m[-1] - self.plan.end_tolerance_m and rec.get("v_mps", 1.0) < 0.2

    def result(self, rows: list[dict], misses: int, end_reached: bool,
               steal: StealMonitor | None = None) -> DriveResult:
        """The DriveResult of the cycle records ``rows`` (``run``'s, or a caller's own schedule's)."""
        return self._result(rows, misses, end_reached, steal)

    def _result(self, rows: list[dict], misses: int, end_reached: bool,
                steal: StealMonitor | None = None) -> DriveResult:
        def col(key, default=math.nan):
            return np.array([r.get(key, default) for r in rows], dtype=float)

        diag_keys = sorted({k for r in rows for k in r if k.startswith("mpc_")})
        rates = np.abs(col("cmd_rate_radps", 0.0))
        eng = col("engaged", 0.0).astype(bool)
        return DriveResult(
            t_s=col("t_s"), s_m=col("s_m"), e_y_cog_m=col("e_y_cog_m"), e_y_preview_m=col("e_y_preview_m"),
            e_psi_rad=col("e_psi_rad"), kappa_1pm=col("kappa_1pm"), u_ff=col("u_ff"), u_fb=col("u_fb"),
            sw_angle_cmd_rad=col("sw_angle_cmd_rad"), sw_angle_meas_rad=col("sw_angle_meas_rad"),
            v_mps=col("v_mps"), engaged=eng, pose_valid=col("pose_valid", 0.0).astype(bool),
            compute_ms=col("compute_ms"), compute_cpu_ms=col("compute_cpu_ms"), cycle_ms=col("cycle_ms"),
            jitter_ms=col("jitter_ms"),
            deadline_misses=misses, deadline_misses_in_steal=steal.misses_in_steal if steal else 0,
            cpu_steal_s=steal.total_s if steal else None,
            transitions=list(self.engage.transitions), end_reached=end_reached,
            engage_events=[{"t_s": round(e.t_s, 3), "kind": e.kind, "message": e.message}
                           for e in self.engage.events],
            max_cmd_rate_radps=float(rates[eng].max()) if eng.any() else 0.0,
            diagnostics={k: col(k) for k in diag_keys},
        )
