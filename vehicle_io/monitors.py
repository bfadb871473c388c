"""Run-time monitors for the faults the per-message CAN checks (vehicle_io.can_store) cannot see.

Each monitor turns a symptom into a one-line failure reason for the loop's engage checks:

- ``FollowMonitor`` ("actuator_follow"): the EPS does not reach the angle it was sent (saturated,
  stuck or weak actuator). The simulated EPS (the PD of §5.1.1 on the error) reaches a new reference
  within about one 50 ms command period, so one cycle after a command the wheel is nearer to it than
  the command's last step: |previous command - measured angle| may exceed that step only by noise
  and the PD's steady error under the self-aligning torque. Measured on the real-time demo (pid-1,
  lqr-1 on T3/T4): the excess over the step is at most 0.02 rad; the margin is 0.1 rad (0.05 rad
  tripped in fault-reaction demos on a loaded machine, when the simulator fell behind its clock).
- ``FrozenSignalMonitor`` ("frozen"): a noisy signal whose raw value stays bit-identical while its
  frames keep arriving with good counters and checksums. A sample of a signal with white noise of
  standard deviation sigma, quantised by q, falls in any one quantum with probability at most
  p = q / (sqrt(2 pi) sigma), whatever the true value; m further fresh samples all equal to the
  first have probability at most p**m. ``frozen_samples`` picks the smallest m with p**m below
  ``false_alarm_p`` (1e-12 per check: < 1e-7 per hour of 20 Hz checks). With the sensors' noise of
  ``FROZEN_SIGNALS`` that is 0.3 s (accelerations), 0.45 s (yaw rate), 0.9 s (steering angle,
  wheel speeds). Checked only while the car moves (wheel speeds are exactly 0 at standstill). A
  sensor without noise above its quantum (e.g. ``latctl demo --no-noise``) cannot be checked so:
  construct the loop's monitors with ``frozen_signals=()`` for it.
- ``powertrain_failure`` ("powertrain"): POWERTRAIN_STATUS must be ready or active; the speed
  controller's ACCEL_CMD is executed by it.
- ``ForeignSenderMonitor`` ("foreign_sender"): a frame with an id only the stack may send (its
  commands, vehicle_io.safety_gate.TX_MESSAGES) received by the stack. No interface delivers the
  stack's own frames to it (``receive_own_messages=False``; on udp_multicast the echo filter drops
  its echoes by content, vehicle_io.can_bus), so any such frame comes from a second sender: a node
  that can make the EPS or the powertrain obey it (E2E counter and CRC are unkeyed; a sender that
  continues the counter passes them). One frame suffices: CAN's CRC-15 guards the id, so bus noise
  cannot make one. Latched for the rest of the drive: the second sender is a defect of the vehicle
  (a misconfigured or compromised node, a second stack) that no timeout makes safe again, so the
  stack never re-engages; it is found and removed before the next drive.
- ``ArrivalMonitor`` ("can_timing"): frames that arrive in bursts with long gaps although none was
  lost (a gateway forwarding in batches, a sender stalling): more than ``max_late - 1`` of the last
  ``window_frames`` accepted frames of a message came more than ``gap_cycles`` cycle times after the
  one before. Gaps between 5 and 10 cycle times are invisible to the store (its timeout is 10 cycles,
  the counters stay continuous).

What they cannot detect (a constant CAN delay, GNSS latency beyond the assumed one): docs/architecture.md.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from itertools import groupby

from vehicle_io.can_codec import CanCodec
from vehicle_io.can_store import Latest, RxEvent
from vehicle_io.safety_gate import TX_MESSAGES

POWERTRAIN_READY_MODES = (1, 2)  # POWERTRAIN_STATUS.MODE ready, active (DBC VAL_ table)
POWERTRAIN_MODE_NAMES = {0: "not_ready", 1: "ready", 2: "active", 3: "fault"}


# --- actuator follow ------------------------------------------------------------------------------


@dataclass(frozen=True)
class FollowThresholds:
    margin_rad: float = 0.1
    """Allowed |command - measured| beyond the command's last step (steering-wheel angle) [rad]."""
    persistence_s: float = 0.25
    """The error must stay above the limit this long while engaged (5 cycles: one EPS-rejected
    request costs one held cycle and must not trip it) [s]."""
    hold_s: float = 2.0
    """The failure is reported this long after the error was last seen: once disengaged the command
    follows the wheel and the error vanishes, so without a hold the loop would re-engage into the
    same fault every 0.3 s [s]."""


class FollowMonitor:
    """Steering-wheel angle follow error of an engaged EPS (module docstring)."""

    def __init__(self, thresholds: FollowThresholds = FollowThresholds()) -> None:
        self.th = thresholds
        self._last_cmd: float | None = None
        self._over_since: float | None = None
        self._tripped_at = -math.inf
        self._reason = ""

    def update(self, t_s: float, engaged: bool, cmd_prev_rad: float, meas_rad: float) -> str | None:
        """One cycle: ``cmd_prev_rad`` was sent last cycle (engaged or not), ``meas_rad`` is measured now."""
        step = abs(cmd_prev_rad - self._last_cmd) if self._last_cmd is not None else 0.0
        self._last_cmd = cmd_prev_rad
        err = abs(cmd_prev_rad - meas_rad)
        limit = self.th.margin_rad + step
        if engaged and err > limit:
            if self._over_since is None:
                self._over_since = t_s
            if t_s - self._over_since >= self.th.persistence_s - 1e-9:
                self._tripped_at = t_s
                self._reason = (f"steering does not follow: |cmd - meas| {err:.3f} rad > {limit:.3f} rad "
                                f"for {t_s - self._over_since:.2f} s")
        else:
            self._over_since = None
        # 1e-9 s of slack, as for the persistence: cycle stamps k * 50 ms are not exact in binary, and without
        # it the hold would last 39 or 40 cycles depending on how the trip's stamp rounds.
        if t_s - self._tripped_at <= self.th.hold_s + 1e-9:
            return self._reason
        return None


# --- frozen signals -------------------------------------------------------------------------------


@dataclass(frozen=True)
class FrozenSignal:
    message: str
    signal: str
    noise_sigma: float
    """White noise of the sensor, 1 sigma, in the signal's unit (the sensor's specification)."""
    resolution: float = 0.0
    """The step of the signal where it is coarser than the DBC's: a car's signal behind a port
    (vehicle_io.port.with_car_resolution); 0: the DBC's scale."""


FROZEN_SIGNALS: tuple[FrozenSignal, ...] = (
    FrozenSignal("IMU", "YAW_RATE_RADPS", 0.002),
    FrozenSignal("IMU", "ACCEL_LONG_MPS2", 0.05),
    FrozenSignal("IMU", "ACCEL_LAT_MPS2", 0.05),
    FrozenSignal("STEER_STATUS", "ANGLE_RAD", 0.002),
    *(FrozenSignal("WHEEL_SPEEDS", w, 0.02) for w in ("FL_MPS", "FR_MPS", "RL_MPS", "RR_MPS")),
)
"""The noisy signals and their sensors' noise (those of the simulated sensors, sim.sensors)."""


def same_quantum_bound(quantum: float, noise_sigma: float) -> float:
    """Upper bound on the probability that a noisy sample falls in any given quantum."""
    return min(1.0, quantum / (math.sqrt(2.0 * math.pi) * noise_sigma))


def frozen_samples(quantum: float, noise_sigma: float, false_alarm_p: float = 1e-12) -> int:
    """Fresh samples equal to the first after which a noisy signal counts as frozen."""
    p = same_quantum_bound(quantum, noise_sigma)
    if p >= 1.0:
        raise ValueError(f"noise {noise_sigma:g} is not above the quantum {quantum:g}: frozen values are normal")
    return max(2, math.ceil(math.log(false_alarm_p) / math.log(p)))


@dataclass(frozen=True)
class FrozenThresholds:
    min_speed_mps: float = 2.0
    """Checked only at or above this speed (wheel speeds read exactly 0 at standstill)."""
    false_alarm_p: float = 1e-12
    """Per check (signal and cycle)."""


class FrozenSignalMonitor:
    """Raw values that stop changing while their frames keep coming (module docstring)."""

    def __init__(self, codec: CanCodec, signals: Iterable[FrozenSignal] = FROZEN_SIGNALS,
                 thresholds: FrozenThresholds = FrozenThresholds()) -> None:
        self.th = thresholds
        self.limits: dict[tuple[str, str], int] = {}
        for s in signals:
            q = abs(float(codec.db.get_message_by_name(codec.spec(s.message).name).get_signal_by_name(s.signal).scale))
            q = max(q, s.resolution)
            self.limits[(s.message, s.signal)] = frozen_samples(q, s.noise_sigma, thresholds.false_alarm_p)
        # The checks in ``limits``' order, consecutive signals of one message in one group (its frame
        # looked up once): (message, ((key, signal, limit), ...)).
        self._groups: tuple[tuple[str, tuple[tuple[tuple[str, str], str, int], ...]], ...] = tuple(
            (msg, tuple((key, key[1], limit) for key, limit in items))
            for msg, items in groupby(self.limits.items(), key=lambda item: item[0][0]))
        self._last: dict[tuple[str, str], tuple[float, float, int]] = {}
        """(message, signal) -> (rx time of the last sample seen, its value, fresh samples equal to it since
        it first came); no entry: no sample since the start, the last missing frame or the last stop."""

    def update(self, speed_mps: float, latest: Mapping[str, Latest | None]) -> str | None:
        """One cycle with the latest frames by message; the frozen signals, or None."""
        last = self._last
        if not speed_mps >= self.th.min_speed_mps:  # not moving: every signal starts afresh
            last.clear()
            return None
        frozen = []
        for msg, checks in self._groups:
            frame = latest.get(msg)
            if frame is None:
                for key, _, _ in checks:
                    last.pop(key, None)
                continue
            signals, rx = frame.signals, frame.rx_time_s
            for key, sig, limit in checks:
                value = float(signals[sig])
                prev = last.get(key)
                if prev is None:
                    n = 0
                elif rx == prev[0]:
                    n = prev[2]  # the same frame again: not a new sample
                elif value == prev[1]:
                    n = prev[2] + 1
                else:
                    n = 0
                last[key] = (rx, value, n)
                if n >= limit:
                    frozen.append(f"{msg}.{sig} {value:g} for {n + 1} samples")
        return ", ".join(frozen) or None


# --- powertrain -----------------------------------------------------------------------------------


def powertrain_failure(status: Latest | None) -> str | None:
    """Why POWERTRAIN_STATUS forbids engaging (its mode is not ready/active), or None."""
    if status is None:
        return None  # missing is the CAN check's failure
    mode = int(status.signals["MODE"])
    if mode in POWERTRAIN_READY_MODES:
        return None
    return POWERTRAIN_MODE_NAMES.get(mode, f"mode {mode}")


# --- arrival timing -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ArrivalThresholds:
    gap_cycles: float = 5.0
    """A gap between accepted frames longer than this many cycle times is late (IMU: 50 ms). A
    loaded machine's receive thread adds up to ~10 ms; the store's timeout is 10 cycles."""
    window_frames: int = 30
    max_late: int = 3
    """This many late gaps among the last ``window_frames`` frames make the message irregular."""


class ArrivalMonitor:
    """Late gaps per message, fed by ``CanStore.add_frame_callback`` (receive thread), read by the loop."""

    def __init__(self, codec: CanCodec, messages: Iterable[str],
                 thresholds: ArrivalThresholds = ArrivalThresholds()) -> None:
        self.th = thresholds
        self._gap_s = {codec.spec(m).name: thresholds.gap_cycles * codec.spec(m).cycle_time_s for m in messages}
        self._last_rx: dict[str, float] = {}
        self._late: dict[str, deque[bool]] = {m: deque(maxlen=thresholds.window_frames) for m in self._gap_s}
        self._max_gap: dict[str, float] = dict.fromkeys(self._gap_s, 0.0)
        self._lock = threading.Lock()

    def on_frame(self, event: RxEvent) -> None:
        name = event.frame.name
        if event.reason is not None or name not in self._gap_s:
            return
        with self._lock:
            prev = self._last_rx.get(name)
            self._last_rx[name] = event.rx_time_s
            if prev is not None:
                gap = event.rx_time_s - prev
                self._late[name].append(gap > self._gap_s[name])
                self._max_gap[name] = max(self._max_gap[name], gap)

    def failure(self) -> str | None:
        """The messages arriving irregularly now, or None."""
        with self._lock:
            bad = [f"{m} {n} gaps > {self._gap_s[m] * 1e3:.0f} ms in {len(w)} frames"
                   for m, w in self._late.items() if (n := sum(w)) >= self.th.max_late]
        return ", ".join(bad) or None

    def max_gaps_s(self) -> dict[str, float]:
        """The longest gap seen per message (for reports)."""
        with self._lock:
            return dict(self._max_gap)


# --- foreign sender -------------------------------------------------------------------------------


class ForeignSenderMonitor:
    """Frames of the stack's own transmit ids from another sender (module docstring); latched.

    Fed by ``CanStore.add_frame_callback`` (receive thread) with every frame, whatever the store's
    verdict: a frame with a bad checksum or counter still shows that another node sends the id.
    """

    def __init__(self, codec: CanCodec, messages: Iterable[str] = TX_MESSAGES) -> None:
        self._ids = {codec.spec(m).frame_id: codec.spec(m).name for m in messages}
        self._counts: dict[str, int] = dict.fromkeys(self._ids.values(), 0)
        self._reason: str | None = None
        self._reported = False
        self._lock = threading.Lock()

    def on_frame(self, event: RxEvent) -> None:
        msg = event.msg
        name = None if msg.is_extended_id else self._ids.get(msg.arbitration_id)
        if name is None:
            return
        with self._lock:
            self._counts[name] += 1
            if self._reason is None:
                f = event.frame
                what = (f"counter {f.counter}, ENABLE {f.signals.get('ENABLE')}" if f.valid_checksum
                        else f"rejected: {f.reason}")
                self._reason = (f"{name} frame from another sender at t={event.rx_time_s:.3f} s ({what}); "
                                "latched for the rest of the drive")

    def failure(self) -> str | None:
        """The first foreign frame, once one has come (for ever after), or None."""
        with self._lock:
            return self._reason

    def first_report(self) -> bool:
        """True once: at the first call after the monitor has tripped (the loop logs the event then)."""
        with self._lock:
            if self._reason is None or self._reported:
                return False
            self._reported = True
            return True

    def counts(self) -> dict[str, int]:
        """Foreign frames received so far, per message."""
        with self._lock:
            return dict(self._counts)
