"""An independent safety gate between the control loop and the CAN writer.

Every frame the stack sends passes ``SafetyGate.check`` on its encoded bytes, decoded here again;
the gate shares no code with the controller's own limiting (controllers.command_limits): limits are
checked twice, as openpilot's panda does. Rules:

- transmit whitelist: only the DBC's command messages of the stack (STEER_CMD, ACCEL_CMD);
- per-message rate cap: frames of one id no closer than ``min_interval_fraction`` of its cycle time;
- STEER_CMD: |angle| <= delta_max; ENABLE only while engaged; while engaged the angle changes at
  most the speed-dependent maximum rate (own table, plus a quantization margin) since the last frame;
  while not engaged the command equals the measured angle within ``follow_tolerance_rad``;
- ACCEL_CMD: ENABLE only while engaged, the request within the powertrain's limits.

A violation blocks the frame (it is not sent), is counted with its reason, and latches a fault for
``latch_s`` that the loop turns into a disengagement (vehicle_io.loop).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import can

from controllers.vehicle_params import VehicleParams
from vehicle_io.can_codec import CanCodec

TX_MESSAGES = ("STEER_CMD", "ACCEL_CMD")


@dataclass(frozen=True)
class GateLimits:
    max_angle_rad: float
    rate_speeds_mps: tuple[float, ...]
    rate_limits_radps: tuple[float, ...]
    """Maximum steering-wheel rate at each speed, linearly interpolated, held beyond the ends."""
    max_accel_mps2: float
    max_decel_mps2: float
    angle_margin_rad: float = 0.002
    """Two DBC quantization steps (0.001 rad)."""
    follow_tolerance_rad: float = 0.05
    min_interval_fraction: float = 0.5

    @classmethod
    def for_vehicle(cls, p: VehicleParams) -> GateLimits:
        r = p.max_steering_wheel_rate_radps
        # Same schedule as the loop's (full rate to 10 m/s, 30 % from 40 m/s), written as a table here.
        return cls(p.max_steering_wheel_angle_rad, (0.0, 10.0, 40.0), (r, r, 0.3 * r),
                   p.max_accel_mps2, p.max_decel_mps2)

    def rate_at(self, v_mps: float) -> float:
        xs, ys = self.rate_speeds_mps, self.rate_limits_radps
        if not math.isfinite(v_mps) or v_mps <= xs[0]:
            return ys[0]
        for (x0, y0), (x1, y1) in zip(zip(xs, ys, strict=True), zip(xs[1:], ys[1:], strict=True), strict=False):
            if v_mps <= x1:
                return y0 + (y1 - y0) * (v_mps - x0) / (x1 - x0)
        return ys[-1]


@dataclass
class GateContext:
    """What the gate knows of the car when a frame goes out (from the loop's inputs)."""

    t_s: float
    engaged: bool
    measured_angle_rad: float
    speed_mps: float


@dataclass
class SafetyGate:
    codec: CanCodec
    limits: GateLimits
    latch_s: float = 1.0
    violations: Counter = field(default_factory=Counter)
    passed: int = 0
    last_violation: str | None = None
    _fault_until: float = -math.inf
    _last_tx: dict[int, float] = field(default_factory=dict)
    _last_angle: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        self._allowed = {self.codec.spec(n).frame_id: n for n in TX_MESSAGES}
        self._cycle = {self.codec.spec(n).frame_id: self.codec.spec(n).cycle_time_s for n in TX_MESSAGES}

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
        self._fault_until = ctx.t_s + self.latch_s
        return reason

    def _judge(self, msg: can.Message, ctx: GateContext) -> str | None:
        fid = msg.arbitration_id
        name = self._allowed.get(fid) if not msg.is_extended_id else None
        if name is None:
            return f"whitelist: id 0x{fid:X} is not a stack command"
        last = self._last_tx.get(fid)
        if last is not None and ctx.t_s - last < self.limits.min_interval_fraction * self._cycle[fid]:
            return f"rate_cap: {name} {1e3 * (ctx.t_s - last):.1f} ms after the previous one"
        frame = self.codec.decode(msg)
        if not frame.valid:
            return f"malformed: {name} {frame.reason}"
        sig = frame.signals
        enable = int(sig["ENABLE"]) == 1
        if enable and not ctx.engaged:
            return f"engaged_only: {name} enabled while not engaged"
        lim = self.limits
        if name == "ACCEL_CMD":
            a = float(sig["ACCEL_REQ_MPS2"])
            if not -lim.max_decel_mps2 - 1e-6 <= a <= lim.max_accel_mps2 + 1e-6:
                return f"accel: request {a:.3f} m/s^2 outside [-{lim.max_decel_mps2}, {lim.max_accel_mps2}]"
            return None
        angle = float(sig["ANGLE_REQ_RAD"])
        if abs(angle) > lim.max_angle_rad + lim.angle_margin_rad:
            return f"angle: {angle:.3f} rad beyond +-{lim.max_angle_rad:.3f}"
        if not ctx.engaged and abs(angle - ctx.measured_angle_rad) > lim.follow_tolerance_rad:
            return f"follow: {angle:.3f} rad while the wheel is at {ctx.measured_angle_rad:.3f} (not engaged)"
        if enable and self._last_angle is not None:
            t0, a0 = self._last_angle
            dt = max(ctx.t_s - t0, 0.0)
            allowed = lim.rate_at(ctx.speed_mps) * dt + lim.angle_margin_rad
            if abs(angle - a0) > allowed:
                return f"rate: {abs(angle - a0) / max(dt, 1e-9):.2f} rad/s above {lim.rate_at(ctx.speed_mps):.2f}"
        self._last_angle = (ctx.t_s, angle)
        return None
