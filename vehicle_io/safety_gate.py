"""An independent safety gate between the control loop and the CAN writer.

Every frame the stack sends passes ``SafetyGate.check`` on its encoded bytes, decoded here again;
the gate shares no code with the controller's own limiting (controllers.command_limits): limits are
checked twice, as openpilot's panda does. Rules:

- transmit whitelist: only the DBC's command messages of the stack (STEER_CMD, ACCEL_CMD);
- per-message rate cap: frames of one id no closer than ``min_interval_fraction`` of its cycle time;
- STEER_CMD: |angle| <= delta_max (capped: see below); ENABLE only while engaged; while engaged the
  angle changes at most the speed-dependent maximum rate (own table, plus a quantization margin);
  while not engaged the command equals the measured angle within ``follow_tolerance_rad``;
- ACCEL_CMD: ENABLE only while engaged, the request within the powertrain's limits.

A violation blocks the frame (it is not sent), is counted with its reason, and latches a fault for
``latch_s`` that the loop turns into a disengagement (vehicle_io.loop).

Absolute limits. The vehicle file sets the limits (``GateLimits.for_vehicle``), but never beyond hard
bounds that no file can widen: the gate uses min(limit, hard bound) for every frame, whatever
``GateLimits`` it was given (a NaN limit counts as the hard bound, a negative one blocks):

- angle: the DBC's range of STEER_CMD.ANGLE_REQ_RAD (+-9 rad, its edge excluded: ``clip=True``
  clamps onto it) and ``HARD_MAX_SW_ANGLE_RAD`` = 480 deg (8.3776 rad, the DBC's CM_ of ANGLE_REQ_RAD);
- rate: ``HARD_MAX_SW_RATE_RADPS`` = 500 deg/s (8.73 rad/s) to 10 m/s, 30 % of it from 40 m/s
  (the schedule of controllers.command_limits);
- margins: at most two DBC quantization steps (0.002 rad);
- acceleration: the DBC's range of ACCEL_CMD.ACCEL_REQ_MPS2 (-10..5 m/s^2);
- a frame judged with a non-finite time is blocked; a non-finite speed gets the lowest rate of the
  schedule; a non-finite measured angle fails the follow rule.

The rate of an ENABLE=1 frame is checked against the last frame that passed (of either ENABLE) and
against the last ENABLE=1 frame that passed, so an ENABLE=0 frame in between cannot reset the rate
history (issue #17: the same hole in the simulated EPS).

Time base: the gate measures the rate between the timestamps of the frames it is given (the cycle
times of the loop); the loop's limiter steps by the same timestamps (vehicle_io.loop), so a
rate-saturated command passes whatever the jitter of the cycle times. Why the hard bounds are these
(production EPSs, openpilot, ISO 11270): docs/architecture.md.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import can

from controllers.vehicle_params import VehicleParams
from vehicle_io.can_codec import CanCodec

TX_MESSAGES = ("STEER_CMD", "ACCEL_CMD")
HARD_MAX_SW_ANGLE_RAD = math.radians(480.0)
HARD_MAX_SW_RATE_RADPS = math.radians(500.0)
HARD_RATE_SPEEDS_MPS = (0.0, 10.0, 40.0)
HARD_RATE_LIMITS_RADPS = (HARD_MAX_SW_RATE_RADPS, HARD_MAX_SW_RATE_RADPS, 0.3 * HARD_MAX_SW_RATE_RADPS)
HARD_ANGLE_MARGIN_RAD = 0.002
"""Two DBC quantization steps of ANGLE_REQ_RAD (0.001 rad)."""


def _interp(xs: tuple[float, ...], ys: tuple[float, ...], v: float) -> float:
    """Linear in between, held beyond the ends; a non-finite ``v`` gets the smallest value."""
    if not math.isfinite(v):
        return min(ys)
    if v <= xs[0]:
        return ys[0]
    for x0, y0, x1, y1 in zip(xs, ys, xs[1:], ys[1:], strict=False):
        if v <= x1:
            return y0 + (y1 - y0) * (v - x0) / (x1 - x0)
    return ys[-1]


def _cap(value: float, hard: float) -> float:
    """min(value, hard) for a limit: NaN counts as ``hard``, a negative limit as 0 (blocks)."""
    if value < 0.0:
        return 0.0
    return value if value <= hard else hard


def hard_rate_at(v_mps: float) -> float:
    """The hard steering-wheel rate bound at ``v_mps`` [rad/s]."""
    return _interp(HARD_RATE_SPEEDS_MPS, HARD_RATE_LIMITS_RADPS, v_mps)


@dataclass(frozen=True)
class GateLimits:
    max_angle_rad: float
    rate_speeds_mps: tuple[float, ...]
    rate_limits_radps: tuple[float, ...]
    """Maximum steering-wheel rate at each speed, linearly interpolated, held beyond the ends."""
    max_accel_mps2: float
    max_decel_mps2: float
    angle_margin_rad: float = HARD_ANGLE_MARGIN_RAD
    """Two DBC quantization steps (0.001 rad)."""
    follow_tolerance_rad: float = 0.05
    min_interval_fraction: float = 0.5

    @classmethod
    def for_vehicle(cls, p: VehicleParams) -> GateLimits:
        """The vehicle's limits, each capped by its hard bound."""
        r = _cap(p.max_steering_wheel_rate_radps, HARD_MAX_SW_RATE_RADPS)
        # Same schedule as the loop's (full rate to 10 m/s, 30 % from 40 m/s), written as a table here.
        return cls(_cap(p.max_steering_wheel_angle_rad, HARD_MAX_SW_ANGLE_RAD), (0.0, 10.0, 40.0),
                   (r, r, 0.3 * r), p.max_accel_mps2, p.max_decel_mps2)

    def rate_at(self, v_mps: float) -> float:
        return _interp(self.rate_speeds_mps, self.rate_limits_radps, v_mps)


@dataclass
class GateContext:
    """What the gate knows of the car when a frame goes out (from the loop's inputs)."""

    t_s: float
    engaged: bool
    measured_angle_rad: float
    speed_mps: float
    """From the wheel speeds on CAN, not the pose (vehicle_io.loop.rear_wheel_speed_mps); NaN: the lowest rate."""


@dataclass
class SafetyGate:
    codec: CanCodec
    limits: GateLimits
    latch_s: float = 1.0
    output_angle_bound_rad: float = math.inf
    """The car's own steering message's bound on the angle (a port's output, vehicle_io.port): one
    more hard bound, so a port can narrow the angle bound, never widen it."""
    violations: Counter = field(default_factory=Counter)
    passed: int = 0
    last_violation: str | None = None
    _fault_until: float = -math.inf
    _last_tx: dict[int, float] = field(default_factory=dict)
    _last_angle: tuple[float, float] | None = None
    _last_enabled: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        self._allowed = {self.codec.spec(n).frame_id: n for n in TX_MESSAGES}
        self._cycle = {self.codec.spec(n).frame_id: self.codec.spec(n).cycle_time_s for n in TX_MESSAGES}
        lo, hi = self.codec.signal_range("STEER_CMD", "ANGLE_REQ_RAD")
        lim = self.limits
        car = self.output_angle_bound_rad if self.output_angle_bound_rad >= 0.0 else 0.0  # NaN, negative: blocks
        self.max_angle_rad = _cap(lim.max_angle_rad, min(HARD_MAX_SW_ANGLE_RAD, -lo, hi, car))
        """The angle bound the gate applies: the vehicle's, the hard one and the DBC's (and a car
        output's), the smallest."""
        self.angle_margin_rad = _cap(lim.angle_margin_rad, HARD_ANGLE_MARGIN_RAD)
        a_lo, a_hi = self.codec.signal_range("ACCEL_CMD", "ACCEL_REQ_MPS2")
        self.max_accel_mps2, self.max_decel_mps2 = _cap(lim.max_accel_mps2, a_hi), _cap(lim.max_decel_mps2, -a_lo)

    def rate_at(self, v_mps: float) -> float:
        """The rate bound the gate applies at ``v_mps``: the vehicle's table capped by the hard one [rad/s]."""
        return _cap(self.limits.rate_at(v_mps), hard_rate_at(v_mps))

    def fault_active(self, t_s: float) -> bool:
        return t_s < self._fault_until

    def check(self, msg: can.Message, ctx: GateContext) -> str | None:
        """None if ``msg`` may be sent; otherwise the violation (the frame must be dropped)."""
        reason = self._judge(msg, ctx)
        if reason is None:
            self.passed += 1
            self._last_tx[msg.arbitration_id] = ctx.t_s
            return None
        self.violations[reason.split(":")[0]] += 1
        self.last_violation = reason
        if math.isfinite(ctx.t_s):
            self._fault_until = ctx.t_s + self.latch_s
        return reason

    def _judge(self, msg: can.Message, ctx: GateContext) -> str | None:
        fid = msg.arbitration_id
        name = self._allowed.get(fid) if not msg.is_extended_id else None
        if name is None:
            return f"whitelist: id 0x{fid:X} is not a stack command"
        if not math.isfinite(ctx.t_s):
            return f"context: {name} judged at time {ctx.t_s}"
        last = self._last_tx.get(fid)
        if last is not None and not ctx.t_s - last >= self.limits.min_interval_fraction * self._cycle[fid]:
            return f"rate_cap: {name} {1e3 * (ctx.t_s - last):.1f} ms after the previous one"
        frame = self.codec.decode(msg)
        if not frame.valid:
            return f"malformed: {name} {frame.reason}"
        sig = frame.signals
        enable = int(sig["ENABLE"]) == 1
        if enable and not ctx.engaged:
            return f"engaged_only: {name} enabled while not engaged"
        if name == "ACCEL_CMD":
            a = float(sig["ACCEL_REQ_MPS2"])
            if not -self.max_decel_mps2 - 1e-6 <= a <= self.max_accel_mps2 + 1e-6:
                return f"accel: request {a:.3f} m/s^2 outside [-{self.max_decel_mps2}, {self.max_accel_mps2}]"
            return None
        angle = float(sig["ANGLE_REQ_RAD"])
        if not abs(angle) <= self.max_angle_rad + self.angle_margin_rad:
            return f"angle: {angle:.3f} rad beyond +-{self.max_angle_rad:.3f}"
        if not ctx.engaged and not abs(angle - ctx.measured_angle_rad) <= self.limits.follow_tolerance_rad:
            return f"follow: {angle:.3f} rad while the wheel is at {ctx.measured_angle_rad:.3f} (not engaged)"
        if enable:
            rate = self.rate_at(ctx.speed_mps)
            for ref in (self._last_angle, self._last_enabled):
                if ref is None:
                    continue
                t0, a0 = ref
                dt = max(ctx.t_s - t0, 0.0)
                if not abs(angle - a0) <= rate * dt + self.angle_margin_rad:
                    return f"rate: {abs(angle - a0) / max(dt, 1e-9):.2f} rad/s above {rate:.2f}"
            self._last_enabled = (ctx.t_s, angle)
        self._last_angle = (ctx.t_s, angle)
        return None
