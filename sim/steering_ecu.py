"""The simulated vehicle's actuator ECUs as pure state machines: steering (EPS) and powertrain (PT).

They stand where the real ECUs stand in §5.1.1 / §6.1: the stack sends a steering-wheel angle and an
acceleration request at 20 Hz and "dedicated digital positioning controllers" execute them. What the
ECUs add is the gatekeeping every production actuator does before obeying a remote request. No bus
and no clock here: the caller hands in each accepted command frame and the time (``sim.sim_node``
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
  the ENABLE=1 of a stack that comes back is its consent.
- During a fault or a driver override frames keep the stream alive but their values and ENABLE are
  ignored.

Outputs when not ACTIVE:
- EPS: the steering-wheel angle reference is the angle at the moment the ECU stopped being active
  (or its first update), i.e. the wheel stays where it is; re-reading the current angle every tick
  would let the self-aligning torque walk the wheel back towards centre.
- PT: a moving car brakes gently (``release_decel_mps2``, 1 m/s^2) to standstill and is then held;
  an ECU that drops out at speed must neither keep the last request nor coast on unattended.
"""

from __future__ import annotations

import math
from enum import IntEnum

DEFAULT_COMMAND_TIMEOUT_S = 0.2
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
        self.commands_ignored = 0

    def _blocked(self, t_s: float) -> bool:
        return self._fault

    def on_command(self, t_s: float, value: float, enable: bool) -> bool:
        """An accepted command frame received at ``t_s``; returns whether its values were used."""
        self.now_s = max(self.now_s, float(t_s))
        self._last_rx_s = float(t_s)
        if self._blocked(t_s):
            self.commands_ignored += 1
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

    @property
    def armed(self) -> bool:
        return self._armed

    def alive(self, t_s: float) -> bool:
        return t_s - self._last_rx_s <= self.command_timeout_s + _TIME_EPS_S

    def engaged(self, t_s: float) -> bool:
        """Alive, ENABLE=1 and armed (before the ECU-specific blocking states)."""
        return self.alive(t_s) and self._enable and self._armed


class SteeringEcu(_CommandGate):
    """EPS gatekeeper in front of the angle PD of §5.1.1: ``on_command`` per accepted STEER_CMD,
    ``update`` once per tick returns the angle reference the PD tracks."""

    def __init__(self, command_timeout_s: float = DEFAULT_COMMAND_TIMEOUT_S) -> None:
        super().__init__(command_timeout_s)
        self._override_until_s = -math.inf
        self._hold_rad: float | None = None
        self._mode = SteerMode.MANUAL

    def _blocked(self, t_s: float) -> bool:
        return self._fault or t_s < self._override_until_s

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
        if self._fault:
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
        if mode == SteerMode.ACTIVE:
            self._hold_rad = None
            ref = self._value
        else:
            if self._hold_rad is None:
                self._hold_rad = float(sw_angle_rad)
            ref = self._hold_rad
        self._mode = mode
        return ref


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
