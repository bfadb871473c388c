"""The simulated vehicle's actuator ECUs as pure state machines: steering (EPS) and powertrain (PT).

They stand where the real ECUs stand in §5.1.1 / §6.1: the stack sends a steering-wheel angle and an
acceleration request at 20 Hz and "dedicated digital positioning controllers" execute them. What the
ECUs add is the gatekeeping every production actuator does before obeying a remote request. No bus
and no clock here: the caller hands in each accepted command frame and the time (``sim.node.can_frontend``
does it from a ``CanStore`` that judged checksum and counter), so the rules test without a bus.

Rules shared by both ECUs (times in seconds on the caller's clock):

- Only frames the receiver accepted (checksum, counter, range: dbc/README.md) reach ``on_command``.
- The command stream is *alive* while the last accepted frame is at most ``command_timeout_s``
  (200 ms, four missed 50 ms cycles) old. Not alive: MANUAL (EPS) / NOT_READY (PT).
- Alive with ENABLE=0: READY (the stack is there but not engaged). Alive with ENABLE=1: ACTIVE,
  provided the ECU is *armed*.
- The ECU starts armed: the stack engages with ENABLE=1 from the first frame. A driver override or
  a fault disarms it: afterwards only an ENABLE 0 -> 1 edge seen after the event has ended re-arms
  it, so the stack can never re-engage without consenting again. A stream timeout does not disarm:
  the ENABLE=1 of a stack that comes back is its consent (if its COUNTER continues: see below).
- During a fault or a driver override frames keep the stream alive but their values and ENABLE are
  ignored.

Outputs when not ACTIVE:
- EPS: the steering-wheel angle reference is the angle at the moment the ECU stopped being active
  (or its first update), i.e. the wheel stays where it is; re-reading the current angle every tick
  would let the self-aligning torque walk the wheel back towards centre.
- PT: a moving car brakes gently (``release_decel_mps2``, 1 m/s^2) to standstill and is then held;
  an ECU that drops out at speed must neither keep the last request nor coast on unattended.

The EPS's own command limits (defence in depth: the stack limits its command and its safety gate
checks it again; a production EPS still refuses a request it cannot have been sent legitimately).
``SteeringLimits`` is the EPS's own table, from VehicleParams, not shared with the stack's code:

- angle: |request| <= delta_max + ``angle_margin_rad``;
- rate: full ``max_steering_wheel_rate_radps`` up to 10 m/s, 30 % of it from 40 m/s, linear in
  between, times (1 + ``rate_margin``). An ENABLE=1 request is checked against every request used
  in the last ``history_s`` (0.5 s): |a - a_j| <= rate * (t - t_j + ``slack_s``) + angle margin.
  Requests arrive on the EPS's 10 ms tick grid and with the stack's start jitter; one may come a
  whole cycle late, back to back with the next. ``slack_s`` (one 50 ms cycle) absorbs that, so a
  stream that moves at the scheduled rate per cycle always passes, while a faster stream is caught
  within the window: over any stretch its average rate stays below
  rate * (1 + slack_s / history_s). (A per-frame delta over the measured spacing would reject a
  legitimate late frame; a token bucket stays empty after one while the stack steers at the limit.)
- the history keeps the ENABLE=0 requests too and survives ENABLE=0: a disengaged stack's angle
  follows the wheel, so an engagement is checked against where the wheel is, and an ENABLE=1 step
  right after an ENABLE=0 frame is refused exactly as without that frame. A driver override or an
  actuator fault clears it (the wheel went elsewhere); a request with nothing used in the last
  ``history_s`` (the first ever, or after a pause) is checked for its angle only (the PD then
  moves the wheel at the actuator's own rate).
- counter: while not ACTIVE (after a disengage: ENABLE=0, timeout, override, fault) an ENABLE=1
  request is used only if its COUNTER continues the last command used (+1): a repeat or a jump is
  refused (``counter``), even where the receiver's E2E check has re-synchronised on a foreign
  frame. ENABLE=0 frames are used whatever their counter and re-anchor it. While ACTIVE the
  receiver's rules apply (a lost frame must not drop the engagement).

A request outside them is *rejected*: counted by reason (``limit_rejections``), its values are not
used (the previous accepted request is held) and the stream stays alive. ``fault_after`` (3)
consecutive angle or rate rejections latch a limit fault: mode FAULT. A single bad frame among good
ones therefore costs one held cycle; a stack that keeps sending impossible requests loses the
steering within 150 ms and has to disengage.

One sender per command (``on_frame``: every STEER_CMD with a good checksum, before the receiver's
counter verdict). A single sender numbers its frames +1 each and sends one per 50 ms cycle. A frame
whose COUNTER repeats the previous frame's, goes back (a step of more than half the modulus), or
that comes less than half a cycle after the previous one with a step other than +1, shows a second
sender (*stream conflict*); frames after a gap longer than the command timeout start afresh. Two
interleaved senders cannot avoid it: between two frames of the stack (c, c+1), 50 ms apart, the
other's frames would need forward steps of 1..8 adding up to 1 (mod 16), i.e. to 17 or more, so at
least two of them: three gaps in 50 ms, of which at least two are under 25 ms on the 10 ms tick
grid; without a conflict both of those steps are +1, and then the third goes back (15). So the
stack's next frame after another sender's shows it, within one 50 ms cycle. Lost frames (forward
jumps at the normal spacing) and a late frame back to back with the next (+1) are not conflicts.
A conflict latches a *stream fault*: mode FAULT (not ACTIVE, whatever the frames say) and the ECU
is disarmed.

Authenticated commands (``verifier``: a SecOC receiver with the STEER_CMD key, vehicle_io.secoc;
dbc/README.md): every received STEER_CMD goes to ``authenticate`` before any rule above, the
receiver's checksum and counter included. A frame whose MAC does not verify (``mac``: forged, or
corrupted) or whose freshness value is not above the last accepted one within the window
(``freshness``: replayed) is counted by reason in ``auth_rejections`` and ignored: it keeps nothing
alive, is no stream conflict and is never used. Without a verifier every frame passes (FRESHNESS and
MAC are not looked at).

Clearing a latched limit or stream fault: at an accepted ENABLE=0 frame once every STEER_CMD seen
in the last ``stream_clean_s`` (1 s, 20 cycles) was ENABLE=0 and conflict-free (a clean,
single-sender, ENABLE=0 stream): an ENABLE=0 of the stack does not clear it while another node
keeps sending ENABLE=1. That ENABLE=0 frame re-arms the ECU, so a new ENABLE 0 -> 1 edge engages.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass
from enum import IntEnum

from controllers.vehicle_params import VehicleParams

DEFAULT_COMMAND_TIMEOUT_S = 0.2
DEFAULT_STREAM_CLEAN_S = 1.0
"""A latched limit or stream fault clears only after this long of a single-sender ENABLE=0 stream
(20 command cycles: a second sender that keeps sending shows itself many times over)."""
COUNTER_MODULUS = 16
"""STEER_CMD's COUNTER runs 0..15 (dbc/README.md)."""
RELEASE_DECEL_MPS2 = 1.0
STANDSTILL_MPS = 0.05
_TIME_EPS_S = 1e-9  # times on a 10 ms grid are not exact binary fractions


class SteerMode(IntEnum):
    """STEER_STATUS.MODE (VAL_ table of dbc/latctl.dbc)."""

    MANUAL = 0
    READY = 1
    ACTIVE = 2
    DRIVER_OVERRIDE = 3
    FAULT = 4


class PowertrainMode(IntEnum):
    """POWERTRAIN_STATUS.MODE (VAL_ table of dbc/latctl.dbc)."""

    NOT_READY = 0
    READY = 1
    ACTIVE = 2
    FAULT = 3


@dataclass(frozen=True)
class SteeringLimits:
    """The EPS's own limits on the requested steering-wheel angle (module docstring)."""

    max_angle_rad: float
    max_rate_radps: float
    """Full rate, up to ``full_rate_speed_mps``."""
    full_rate_speed_mps: float = 10.0
    reduced_rate_speed_mps: float = 40.0
    reduced_rate_fraction: float = 0.3
    """Fraction of the full rate from ``reduced_rate_speed_mps`` on (linear in between)."""
    rate_margin: float = 0.05
    """Relative tolerance on the rate: the stack schedules with its estimated speed, the EPS with its own."""
    angle_margin_rad: float = 0.003
    """Three DBC quantization steps (0.001 rad) of ANGLE_REQ_RAD."""
    slack_s: float = 0.05
    """Timing slack of the rate check: one 50 ms command cycle (a frame a cycle late)."""
    history_s: float = 0.5
    """Accepted requests this recent are checked against."""
    fault_after: int = 3
    """Consecutive rejected requests that latch a limit fault."""

    def __post_init__(self) -> None:
        if not (self.max_angle_rad > 0 and self.max_rate_radps > 0 and self.slack_s >= 0 and self.history_s > 0
                and self.fault_after >= 1 and 0 < self.reduced_rate_fraction <= 1
                and self.reduced_rate_speed_mps > self.full_rate_speed_mps):
            raise ValueError("SteeringLimits: positive angle, rate and history, slack >= 0, fault_after >= 1, "
                             "0 < fraction <= 1, reduced-rate speed above the full-rate speed")

    @classmethod
    def for_vehicle(cls, p: VehicleParams, **overrides) -> SteeringLimits:
        return cls(p.max_steering_wheel_angle_rad, p.max_steering_wheel_rate_radps, **overrides)

    def rate_at(self, speed_mps: float) -> float:
        """Allowed steering-wheel rate at ``speed_mps`` [rad/s], margin included."""
        v = speed_mps if math.isfinite(speed_mps) else 0.0
        frac = (v - self.full_rate_speed_mps) / (self.reduced_rate_speed_mps - self.full_rate_speed_mps)
        frac = min(max(frac, 0.0), 1.0)
        scale = 1.0 - (1.0 - self.reduced_rate_fraction) * frac
        return self.max_rate_radps * scale * (1.0 + self.rate_margin)


class _CommandGate:
    """The rules shared by both ECUs (module docstring): stream liveness, ENABLE, arming, fault."""

    def __init__(self, command_timeout_s: float) -> None:
        if not command_timeout_s > 0:
            raise ValueError("command_timeout_s must be > 0")
        self.command_timeout_s = float(command_timeout_s)
        self.now_s = 0.0
        """Time of the latest update or command [s]."""
        self._last_rx_s = -math.inf
        self._value = 0.0
        self._enable = False
        self._armed = True
        self._fault = False
        self.commands_used = 0

    def _blocked(self, t_s: float) -> bool:
        return self._fault

    def on_command(self, t_s: float, value: float, enable: bool) -> bool:
        """An accepted command frame received at ``t_s``; returns whether its values were used."""
        self.now_s = max(self.now_s, float(t_s))
        self._last_rx_s = float(t_s)
        if self._blocked(t_s):
            return False
        self._value = float(value)
        self._enable = bool(enable)
        if not self._enable:
            self._armed = True
        self.commands_used += 1
        return True

    def inject_fault(self, active: bool) -> None:
        """Enter (``True``) or leave (``False``) the fault state; leaving it needs a new ENABLE edge."""
        self._fault = bool(active)
        if self._fault:
            self._armed = False

    @property
    def fault(self) -> bool:
        return self._fault

    def alive(self, t_s: float) -> bool:
        return t_s - self._last_rx_s <= self.command_timeout_s + _TIME_EPS_S

    def engaged(self, t_s: float) -> bool:
        """Alive, ENABLE=1 and armed (before the ECU-specific blocking states)."""
        return self.alive(t_s) and self._enable and self._armed


class SteeringEcu(_CommandGate):
    """EPS gatekeeper in front of the angle PD of §5.1.1: ``on_frame`` per received STEER_CMD with a
    good checksum, ``on_command`` per accepted one, ``update`` once per tick returns the angle
    reference the PD tracks."""

    def __init__(self, command_timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S,
                 limits: SteeringLimits | None = None, command_period_s: float = 0.05,
                 stream_clean_s: float = DEFAULT_STREAM_CLEAN_S, counter_modulus: int = COUNTER_MODULUS,
                 verifier=None) -> None:
        """``limits=None``: no limits of its own (the bare gatekeeper; the node passes the vehicle's).
        ``verifier``: a ``vehicle_io.secoc.SecOcReceiver`` (authenticated commands) or None.
        ``command_period_s``: STEER_CMD's cycle time, the span of the PD's reference derivative and
        the spacing of one sender's frames. ``stream_clean_s``: how long the observed stream must be
        single-sender ENABLE=0 before a latched limit or stream fault clears."""
        super().__init__(command_timeout_s)
        if not (command_period_s > 0 and stream_clean_s >= 0 and counter_modulus >= 4):
            raise ValueError("command_period_s > 0, stream_clean_s >= 0 and counter_modulus >= 4 required")
        self.limits = limits
        self.command_period_s = float(command_period_s)
        self.stream_clean_s = float(stream_clean_s)
        self.counter_modulus = int(counter_modulus)
        self._last_ref_rad: float | None = None
        self._ref_rate_radps = 0.0
        self._ref_rate_until_s = -math.inf
        self._override_until_s = -math.inf
        self._hold_rad: float | None = None
        self._mode = SteerMode.MANUAL
        self._limit_fault = False
        self._stream_fault = False
        self._recent: deque[tuple[float, float]] = deque()
        """(time, angle) of the requests used in the last ``history_s``, ENABLE=0 ones included;
        empty: the next request is checked for its angle only."""
        self._consecutive_rejections = 0
        self._last_counter: int | None = None
        """COUNTER of the last command used."""
        self._prev_frame: tuple[float, int] | None = None
        """(time, COUNTER) of the last frame ``on_frame`` saw."""
        self._clean_since: float | None = None
        """Start of the current run of observed frames that were all ENABLE=0 and conflict-free."""
        self.limit_rejections: Counter[str] = Counter()
        """Requests refused: ``angle``, ``rate`` or ``counter`` -> count."""
        self.limit_faults = 0
        """Limit faults latched so far."""
        self.stream_conflicts = 0
        """Frames that showed a second sender (module docstring)."""
        self.stream_faults = 0
        """Command-stream faults latched so far."""
        self.verifier = verifier

    def authenticate(self, frame) -> bool:
        """Whether a received STEER_CMD frame (a ``can.Message``) may go on to the other rules: always
        without a verifier; with one, only an authentic and fresh frame (module docstring)."""
        return self.verifier is None or self.verifier.verify(frame) is None

    @property
    def auth_rejections(self) -> Counter[str]:
        """Frames refused by the verifier: ``mac`` / ``freshness`` -> count (empty without one)."""
        return self.verifier.rejections if self.verifier is not None else Counter()

    def _blocked(self, t_s: float) -> bool:
        return self._fault or self._limit_fault or self._stream_fault or t_s < self._override_until_s

    # --- the stream: every frame with a good checksum -------------------------------------------

    def on_frame(self, t_s: float, counter: int, enable: bool) -> bool:
        """A received STEER_CMD with a good checksum, before the receiver's counter verdict (the
        node calls it from its store's frame callback); returns whether it showed a second sender."""
        t = float(t_s)
        prev, self._prev_frame = self._prev_frame, (t, int(counter))
        conflict = False
        if prev is not None and t - prev[0] <= self.command_timeout_s + _TIME_EPS_S:
            m = self.counter_modulus
            step = (int(counter) - prev[1]) % m
            close = t - prev[0] < 0.5 * self.command_period_s - _TIME_EPS_S
            conflict = step == 0 or step > m // 2 or (close and step != 1)
        if conflict:
            self.stream_conflicts += 1
            if not self._stream_fault:
                self._stream_fault = True
                self._armed = False
                self.stream_faults += 1
        self._track_clean(t, enable or conflict)
        return conflict

    def _track_clean(self, t_s: float, dirty: bool) -> None:
        if dirty:
            self._clean_since = None
        elif self._clean_since is None:
            self._clean_since = t_s

    def _clean_for(self, t_s: float) -> bool:
        return self._clean_since is not None and t_s - self._clean_since >= self.stream_clean_s - _TIME_EPS_S

    # --- accepted commands ----------------------------------------------------------------------

    def on_command(self, t_s: float, value: float, enable: bool, speed_mps: float = 0.0,
                   counter: int | None = None) -> bool:
        """An accepted STEER_CMD at ``t_s`` with the vehicle speed the EPS knows (``speed_mps``) and
        its COUNTER (None: not checked); returns whether its values were used (False: blocked, or
        refused by the limits or the counter rule)."""
        t, value = float(t_s), float(value)
        self._track_clean(t, enable)  # also without on_frame (the bare ECU of the unit tests)
        if ((self._limit_fault or self._stream_fault) and not enable and not self._fault
                and t >= self._override_until_s and self._clean_for(t)):
            self._limit_fault = self._stream_fault = False  # single-sender ENABLE=0 long enough: clear
        if self._blocked(t):
            return super().on_command(t, value, enable)
        if (enable and counter is not None and self._mode != SteerMode.ACTIVE and self._last_counter is not None
                and (int(counter) - self._last_counter) % self.counter_modulus != 1):
            return self._refuse(t, "counter", latch=False)
        if self.limits is not None:
            why = self._check_limits(t, value, speed_mps) if enable else None
            if why is not None:
                if counter is not None:
                    self._last_counter = int(counter)  # in sequence, only its values are refused
                return self._refuse(t, why)
            self._remember(t, value)
            if enable:
                self._consecutive_rejections = 0
        if counter is not None:
            self._last_counter = int(counter)
        return super().on_command(t, value, enable)

    def _refuse(self, t_s: float, why: str, latch: bool = True) -> bool:
        self.now_s = max(self.now_s, t_s)
        self._last_rx_s = t_s  # a refused frame still keeps the stream alive
        self.limit_rejections[why] += 1
        if latch:
            self._consecutive_rejections += 1
            if self.limits is not None and self._consecutive_rejections >= self.limits.fault_after:
                self._limit_fault = True
                self._armed = False
                self._consecutive_rejections = 0
                self.limit_faults += 1
        return False

    def _trim(self, t_s: float) -> None:
        recent, lim = self._recent, self.limits
        assert lim is not None  # the rate history exists with limits only (on_command)
        while recent and recent[0][0] < t_s - lim.history_s - _TIME_EPS_S:
            recent.popleft()

    def _remember(self, t_s: float, value: float) -> None:
        """Keep a used request's angle (ENABLE=0 ones follow the wheel) as rate history."""
        lim = self.limits
        assert lim is not None  # called with limits only (on_command)
        if math.isfinite(value) and abs(value) <= lim.max_angle_rad + lim.angle_margin_rad:
            self._recent.append((t_s, value))
        self._trim(t_s)

    def _check_limits(self, t_s: float, value: float, speed_mps: float) -> str | None:
        lim = self.limits
        assert lim is not None  # called with limits only (on_command)
        if not math.isfinite(value) or abs(value) > lim.max_angle_rad + lim.angle_margin_rad:
            return "angle"
        self._trim(t_s)
        rate = lim.rate_at(speed_mps)
        for t_j, a_j in self._recent:
            if abs(value - a_j) > rate * (max(t_s - t_j, 0.0) + lim.slack_s) + lim.angle_margin_rad:
                return "rate"
        return None

    @property
    def limit_fault(self) -> bool:
        """A limit fault is latched (see the module docstring)."""
        return self._limit_fault

    @property
    def stream_fault(self) -> bool:
        """A command-stream fault (a second sender) is latched (see the module docstring)."""
        return self._stream_fault

    def end_driver_override(self, t_s: float) -> None:
        """The driver lets go at ``t_s`` (an override started with an open end)."""
        self._override_until_s = min(self._override_until_s, float(t_s))

    def trigger_driver_override(self, duration_s: float, t_s: float | None = None) -> None:
        """The driver takes the wheel now (``t_s``, default the latest update) for ``duration_s``.

        Overrides scheduled ahead are the caller's business (``SimulatorNode`` fires them on time).
        """
        if not duration_s >= 0:
            raise ValueError("driver override duration must be >= 0")
        t0 = self.now_s if t_s is None else float(t_s)
        self._override_until_s = max(self._override_until_s, t0 + float(duration_s))
        self._armed = False

    def mode_at(self, t_s: float) -> SteerMode:
        if self._fault or self._limit_fault or self._stream_fault:
            return SteerMode.FAULT
        if t_s < self._override_until_s:
            return SteerMode.DRIVER_OVERRIDE
        if not self.alive(t_s):
            return SteerMode.MANUAL
        return SteerMode.ACTIVE if self.engaged(t_s) else SteerMode.READY

    @property
    def mode(self) -> SteerMode:
        """Mode at the latest ``update``."""
        return self._mode

    def update(self, t_s: float, sw_angle_rad: float) -> float:
        """Mode at ``t_s`` given the measured steering-wheel angle; returns the angle reference [rad]."""
        self.now_s = max(self.now_s, float(t_s))
        mode = self.mode_at(t_s)
        if mode == SteerMode.DRIVER_OVERRIDE or self._fault:
            self._recent.clear()  # the wheel went where the driver or a failed actuator took it
        if mode == SteerMode.ACTIVE:
            self._hold_rad = None
            ref = self._value
        else:
            if self._hold_rad is None:
                self._hold_rad = float(sw_angle_rad)
            ref = self._hold_rad
        # The PD differentiates its error (§5.1.1): a new reference is a step of the error whose
        # backward difference over one command period is held for that period (vehicle.py). Only
        # between commands: leaving ACTIVE re-initialises the PD on the held angle (no kick).
        if mode != SteerMode.ACTIVE or self._mode != SteerMode.ACTIVE:
            self._ref_rate_until_s = -math.inf
        elif self._last_ref_rad is not None and ref != self._last_ref_rad:
            self._ref_rate_radps = (ref - self._last_ref_rad) / self.command_period_s
            self._ref_rate_until_s = t_s + self.command_period_s
        self._last_ref_rad = ref
        self._mode = mode
        return ref

    def reference_rate(self, t_s: float) -> float:
        """The PD's reference derivative at ``t_s`` [rad/s] (after ``update`` of that tick)."""
        return self._ref_rate_radps if t_s < self._ref_rate_until_s - _TIME_EPS_S else 0.0


class PowertrainEcu(_CommandGate):
    """Powertrain gatekeeper: ``on_command`` per accepted ACCEL_CMD, ``update`` returns a_req."""

    def __init__(self, command_timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S,
                 release_decel_mps2: float = RELEASE_DECEL_MPS2) -> None:
        super().__init__(command_timeout_s)
        if not release_decel_mps2 > 0:
            raise ValueError("release_decel_mps2 must be > 0")
        self.release_decel_mps2 = float(release_decel_mps2)
        self._mode = PowertrainMode.NOT_READY

    def mode_at(self, t_s: float) -> PowertrainMode:
        if self._fault:
            return PowertrainMode.FAULT
        if not self.alive(t_s):
            return PowertrainMode.NOT_READY
        return PowertrainMode.ACTIVE if self.engaged(t_s) else PowertrainMode.READY

    @property
    def mode(self) -> PowertrainMode:
        return self._mode

    def update(self, t_s: float, speed_mps: float) -> float:
        """Mode at ``t_s``; returns the acceleration request for the vehicle [m/s^2]."""
        self.now_s = max(self.now_s, float(t_s))
        self._mode = self.mode_at(t_s)
        if self._mode == PowertrainMode.ACTIVE:
            return self._value
        return -self.release_decel_mps2 if speed_mps > STANDSTILL_MPS else 0.0
