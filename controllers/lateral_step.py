"""The one per-cycle lateral pipeline: from the estimated pose of a cycle to its steering and speed
commands. The car's 20 Hz loop (vehicle_io.loop, N = 1) and the lockstep simulation (sim.closed_loop,
any N: the bench, the tuning, the Monte Carlo) run this code; neither re-implements a step of it.

Two phases a cycle, because the car decides whether it is engaged between them (its tracking check
needs this cycle's errors, its command needs the decision):

1. ``observe(PoseInput)``: the projection and preview errors, the feedforward of Eq. 25 and the
   controllers' Observation (controllers.observe), and the speed controller's acceleration request
   on the planned profile (controllers.speed_control), within the powertrain's limits. The speed
   loop runs on every vehicle with a valid pose, engaged or not (as in the car).
2. ``command(Tracking, CommandInput)``: the reset at the engage edge (controllers and speed
   integrator), u_fb of each setup on its own slice of the batch (several setups share one batch),
   delta_t = delta_max (u_ff + u_fb) (Eq. 24) plus the trajectory's planned steering excitation, if
   any (controllers.excitation: the identification manoeuvre's chirp), the shared command limits
   (controllers.command_limits) from the previous applied command over the command step time, and
   the output checks.

Faults are data, never exceptions. A controller that raises, a non-finite or out-of-range u_fb or
u_ff (both in [-1, 1] by Eq. 24/25) or a non-finite delta_t or command: that vehicle is not
commanded this cycle and gets the disengaged command (the measured steering-wheel angle, no
acceleration, u_fb 0), the reason in ``StepRecord.output_faults``. A non-finite acceleration request:
that vehicle's speed integrator is reset and it asks for 0, the reason in ``Tracking.speed_faults``.
What a fault means is the caller's: the car disengages, the lockstep ends that vehicle's run as failed.
A vehicle without a valid pose is never commanded (its errors are NaN); its caller owns that failure.

Values are (N,) arrays, or Python floats and bools when N = 1: the 20 Hz loop's case runs the same
formulas on floats (controllers.elementwise: a numpy call on a one-element array costs ten to twenty
times its arithmetic). The controllers see (1,) arrays either way.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.command_limits import limit_command
from controllers.excitation import SteeringExcitation
from controllers.geometry import FAST_WINDOW_M, Path
from controllers.interface import Controller, Observation, Setup
from controllers.observe import observe
from controllers.sampling import check_period
from controllers.speed_control import SpeedController, SpeedPlan
from controllers.vehicle_params import VehicleParams

MAX_NORMALIZED_ACTION = 1.0
"""u_fb (controllers.interface: clipped to [-1, 1]) and u_ff (Eq. 25: in [-1, 1]); beyond is a fault."""
_ACTION_TOLERANCE = 1e-9
_ERROR_KEYS = ("s_m", "e_y_cog_m", "e_y_preview_m", "e_psi_rad", "kappa_1pm", "v_mps")
"""Record keys that need a valid pose (``StepRecord.row`` leaves them out without one)."""
_COMMAND_KEYS = ("u_ff", "u_fb", "sw_angle_cmd_rad", "accel_req_mps2")


@dataclass(frozen=True)
class SetupSlice:
    """One setup's controller driving ``n`` consecutive vehicles of the batch."""

    setup: Setup
    controller: Controller
    n: int


# slots, not frozen: a frozen dataclass's __init__ costs ten times as much, and the 20 Hz loop builds
# four of these a cycle
@dataclass(slots=True)
class PoseInput:
    """The estimated pose at the cycle time: (N,) arrays, or floats (or (1,) arrays) for N = 1."""

    x_m: Any
    y_m: Any
    psi_rad: Any
    v_mps: Any
    """Longitudinal speed (negative readings count as 0) [m/s]."""
    yaw_rate_radps: Any
    valid: Any = True
    """Pose usable for control: a bool for all, or (N,) bools."""
    sw_angle_prev_rad: Any = 0.0
    """The steering-wheel command applied in the previous cycle [rad] (what was sent: the safety
    gate's substitution, the disengaged loop's following of the wheel): the controllers see it as
    Observation.u_applied_prev = it / delta_max."""


@dataclass(slots=True)
class CommandInput:
    """What the command phase needs besides this cycle's Tracking."""

    engaged: Any
    """Vehicles to command (bool or (N,) bools); the others get the disengaged command."""
    reset: Any
    """Vehicles at their engage edge: controller and speed integrator reset before this step."""
    sw_angle_meas_rad: Any
    """Measured steering-wheel angle: the disengaged command (following it, engaging makes no step)."""
    sw_angle_prev_rad: Any
    """The previous applied command (the limiter's rate step starts there)."""
    dt_s: float
    """The limiter's step time: the time since the previous command [s]."""


@dataclass(slots=True)
class Tracking:
    """Phase 1's result: errors (Fig. 2) at the cycle time, NaN where the pose is not valid."""

    valid: Any
    s_m: Any
    e_y_cog_m: Any
    e_y_preview_m: Any
    e_psi_rad: Any
    kappa_1pm: Any
    v_mps: Any
    """The speed used (clipped at 0) [m/s]."""
    u_ff: Any
    """Feedforward of Eq. 25 (0 without a valid pose)."""
    accel_req_mps2: Any
    """The speed controller's request within the powertrain's limits (0 without a valid pose) [m/s^2]."""
    speed_faults: dict[int, str]
    """Vehicle -> why its acceleration request was replaced by 0."""
    obs: Observation | None
    """The controllers' input (None when no vehicle has a valid pose)."""


@dataclass(slots=True)
class StepRecord:
    """One cycle of the pipeline: its errors, commands and faults."""

    tracking: Tracking
    engaged: Any
    """Commanded this cycle: engaged, valid pose and no output fault."""
    u_fb: Any
    """The controller's action where commanded, else 0."""
    sw_angle_cmd_rad: Any
    """Limited steering-wheel command where commanded, else the measured angle [rad]."""
    accel_req_mps2: Any
    """Acceleration request where commanded, else 0 [m/s^2]."""
    output_faults: dict[int, str] = field(default_factory=dict)
    """Vehicle -> what was wrong with its controller's output this cycle."""
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    """Controller internals of this step, (N,) arrays (NaN for vehicles of other setups; with one
    setup, the controller's own arrays: valid until its next step)."""
    step_time_s: tuple[float, ...] = ()
    """Each slice's controller step time (0 for a slice not stepped) [s]."""
    sw_excite_rad: Any = None
    """The planned steering excitation added before the limits (0 where not commanded) [rad]; None:
    the trajectory has none."""

    def row(self, i: int = 0) -> dict[str, Any]:
        """Vehicle i's record as plain Python values (the car's cycle-record keys)."""
        trk = self.tracking
        one = type(self.engaged) is bool  # N = 1: floats and bools already
        valid = trk.valid if one else bool(trk.valid[i])
        out: dict[str, Any] = {"pose_valid": valid}
        if valid:
            errs = (trk.s_m, trk.e_y_cog_m, trk.e_y_preview_m, trk.e_psi_rad, trk.kappa_1pm, trk.v_mps)
            out.update(zip(_ERROR_KEYS, errs if one else (float(a[i]) for a in errs), strict=True))
        for key, val in self.diagnostics.items():
            d = float(val[i])
            if d == d:  # NaN: a vehicle of another setup
                out[key] = d
        cmds = (trk.u_ff, self.u_fb, self.sw_angle_cmd_rad, self.accel_req_mps2)
        out["engaged"] = self.engaged if one else bool(self.engaged[i])
        out.update(zip(_COMMAND_KEYS, cmds if one else (float(a[i]) for a in cmds), strict=True))
        if self.sw_excite_rad is not None:
            out["sw_excite_rad"] = self.sw_excite_rad if one else float(self.sw_excite_rad[i])
        return out


class LateralStep:
    """The pipeline of a batch of N vehicles driving one path; each SetupSlice's controller owns
    its slice of the batch, in order."""

    def __init__(
        self,
        path: Path,
        plan: SpeedPlan,
        vehicle: VehicleParams,
        slices: Sequence[SetupSlice],
        dt_s: float,
        *,
        limits: VehicleParams | None = None,
        fast_window_m: float | None = FAST_WINDOW_M,
        s_start_m: float | None = None,
        excitation: SteeringExcitation | None = None,
    ) -> None:
        """``dt_s``: the control period T_s the controllers and the speed loop run at [s];
        ``limits``: the command limits' parameters (default ``vehicle``; the car caps them at its
        safety gate's); ``fast_window_m``: the projections' narrow first search
        (controllers.geometry.Path.nearest_sample); ``s_start_m``: the arc length the vehicles
        start at, if known (else the first projection searches the whole path); ``excitation``: the
        steering angle added to an engaged vehicle's delta_t at its arc length (None: nothing)."""
        if not slices or any(sl.n < 1 for sl in slices):
            raise ValueError("lateral step: at least one setup slice, each of at least one vehicle")
        self.path, self.plan, self.p, self.dt_s = path, plan, vehicle, dt_s
        self.limits = limits if limits is not None else vehicle
        self.fast_window_m = fast_window_m
        self.excitation = excitation
        self.slices = list(slices)
        self.n = sum(sl.n for sl in self.slices)
        self._one = self.n == 1
        self._ops = _FLOATS if self._one else _ARRAYS
        bounds, start = [], 0
        for sl in self.slices:
            bounds.append(slice(start, start + sl.n))
            start += sl.n
        self._bounds = bounds
        for sl in self.slices:  # a controller discretised for another period would run wrong, silently
            check_period(sl.controller.name, sl.controller.dt_s, dt_s)
        self._ahead = max(sl.controller.profile_samples for sl in self.slices)  # what the controllers read
        self._d_p0: Any
        self._t_p: Any
        if self._one:
            pv = self.slices[0].controller.preview
            self._d_p0, self._t_p = pv.d_p0_m, pv.t_p_s
        else:  # each controller's own preview point (§5.1.1)
            self._d_p0 = np.concatenate([np.full(sl.n, sl.controller.preview.d_p0_m) for sl in self.slices])
            self._t_p = np.concatenate([np.full(sl.n, sl.controller.preview.t_p_s) for sl in self.slices])
        self.speed = SpeedController(self.n)
        self._s_prev: Any = None if s_start_m is None else (
            float(s_start_m) if self._one else np.full(self.n, float(s_start_m)))

    def reset(self) -> None:
        """Every controller and the speed integrators back to their initial state."""
        for sl in self.slices:
            sl.controller.reset()
        self.speed.reset()

    # -- phase 1 ------------------------------------------------------------------------------------

    def observe(self, pose: PoseInput) -> Tracking:
        """Errors, Observation and acceleration request of this cycle's estimated pose."""
        ops, one = self._ops, self._one
        valid: Any
        x: Any
        y: Any
        psi: Any
        v: Any
        r: Any
        if one:
            valid = bool(_first(pose.valid))
            if not valid:
                nan = math.nan
                return Tracking(False, nan, nan, nan, nan, nan, nan, 0.0, 0.0, {}, None)
            x, y, psi = _first_float(pose.x_m), _first_float(pose.y_m), _first_float(pose.psi_rad)
            v, r = max(_first_float(pose.v_mps), 0.0), _first_float(pose.yaw_rate_radps)
            partial = False
        else:
            valid = np.broadcast_to(np.asarray(pose.valid, dtype=bool), (self.n,))
            if not valid.any():
                nans = np.full(self.n, np.nan)
                return Tracking(valid, nans, nans, nans, nans, nans, nans, np.zeros(self.n), np.zeros(self.n), {},
                                None)
            x, y, psi, v, r = (np.asarray(a, dtype=float) for a in (pose.x_m, pose.y_m, pose.psi_rad, pose.v_mps,
                                                                     pose.yaw_rate_radps))
            v = np.maximum(v, 0.0)
            partial = not valid.all()
        s_prev = self._s_prev
        if partial:  # a harmless pose on the path for the others: their results are masked out
            s_prev, x, y, psi, v, r = self._on_path(valid, x, y, psi, v, r)
        unknown = s_prev is None or (not one and bool(np.isnan(s_prev).any()))
        # The guess is the last projection moved on by one period.
        guess = None if unknown else s_prev + v * self.dt_s
        u_prev = (_first_float(pose.sw_angle_prev_rad) if one else pose.sw_angle_prev_rad) \
            / self.p.max_steering_wheel_angle_rad
        obs, err = observe(self.path, self.p, x, y, psi, v, r, self._d_p0 + v * self._t_p, guess, self.dt_s,
                           self._ahead, self.fast_window_m, u_applied_prev=u_prev)
        s: Any
        e_y: Any
        e_yp: Any
        e_psi: Any
        kappa: Any
        u_ff: Any
        if one:
            s, e_y, e_yp, e_psi = float(err.s_m[0]), float(err.e_y_cog_m[0]), float(err.e_y_preview_m[0]), \
                float(err.e_psi_rad[0])
            kappa, u_ff = float(err.kappa_1pm[0]), float(obs.u_ff[0])
        else:
            s, e_y, e_yp, e_psi, kappa, u_ff = (err.s_m, err.e_y_cog_m, err.e_y_preview_m, err.e_psi_rad,
                                                err.kappa_1pm, obs.u_ff)
        self._s_prev = np.where(valid, s, self._s_prev if self._s_prev is not None else np.nan) if partial else s
        integral_before = self.speed.integral.copy() if partial else self.speed.integral
        a_req = self.speed.track(self.plan, s, v, self.dt_s)
        speed_faults: dict[int, str] = {}
        bad = _not_finite(a_req, ops)
        if _any(bad):
            rows = _rows(bad & valid)
            speed_faults = {i: f"a_req {float(_at(a_req, i))}" for i in rows}
            self._reset_speed(bad)
            a_req = ops.where(bad, 0.0, a_req)
        a_req = ops.clip(a_req, -self.p.max_decel_mps2, self.p.max_accel_mps2)  # the powertrain's limits
        if partial:
            self.speed.integral = np.where(valid, self.speed.integral, integral_before)
            s, e_y, e_yp, e_psi, kappa, v = (np.where(valid, a, np.nan) for a in (s, e_y, e_yp, e_psi, kappa, v))
            u_ff, a_req = np.where(valid, u_ff, 0.0), np.where(valid, a_req, 0.0)
        return Tracking(valid, s, e_y, e_yp, e_psi, kappa, v, u_ff, a_req, speed_faults, obs)

    def _on_path(self, valid: np.ndarray, x, y, psi, v, r):
        """(s_prev, pose inputs) with each invalid row standing still on the path at its last
        projection (the path's start if it has none); s_prev NaN where a valid row has none."""
        s_prev = np.full(self.n, np.nan) if self._s_prev is None else self._s_prev
        s_sub = np.where(np.isnan(s_prev), float(self.path.s_m[0]), s_prev)
        px, py, ppsi, _ = self.path.evaluate(s_sub)
        zero = np.zeros(self.n)
        return (np.where(valid, s_prev, s_sub), np.where(valid, x, px), np.where(valid, y, py),
                np.where(valid, psi, ppsi), np.where(valid, v, zero), np.where(valid, r, zero))

    # -- phase 2 ------------------------------------------------------------------------------------

    def command(self, trk: Tracking, cmd_in: CommandInput) -> StepRecord:
        """Controllers, Eq. 24, command limits and output checks of this cycle."""
        ops, one = self._ops, self._one
        engaged: Any
        reset: Any
        if one:
            engaged, reset = bool(_first(cmd_in.engaged)), bool(_first(cmd_in.reset))
            sw_meas, sw_prev = _first_float(cmd_in.sw_angle_meas_rad), _first_float(cmd_in.sw_angle_prev_rad)
        else:
            engaged = np.broadcast_to(np.asarray(cmd_in.engaged, dtype=bool), (self.n,))
            reset = np.broadcast_to(np.asarray(cmd_in.reset, dtype=bool), (self.n,))
            sw_meas, sw_prev = cmd_in.sw_angle_meas_rad, cmd_in.sw_angle_prev_rad
        if _any(reset):
            self._reset(reset)
        stepped = engaged & trk.valid
        u_fb: Any = 0.0 if one else np.zeros(self.n)
        raised: dict[int, str] = {}
        diag: dict[str, np.ndarray] = {}
        step_time = [0.0] * len(self.slices)
        if _any(stepped):
            for j, (sl, rows) in enumerate(zip(self.slices, self._bounds, strict=True)):
                if one or stepped[rows].any():
                    assert trk.obs is not None  # a valid pose: observed
                    u_fb, step_time[j] = self._step(sl, rows, trk.obs, u_fb, raised, diag)
        delta_t = self.p.max_steering_wheel_angle_rad * (trk.u_ff + u_fb)  # Eq. 24
        excite: Any = None
        if self.excitation is not None:  # before the limits: they bound the sum
            excite = ops.where(stepped, self.excitation.at(trk.s_m), 0.0) if _any(stepped) else \
                (0.0 if one else np.zeros(self.n))
            delta_t = delta_t + excite
        cmd = limit_command(self.limits, delta_t, sw_prev, trk.v_mps, cmd_in.dt_s)
        # One expression for floats and arrays: NaN fails every comparison, inf fails < inf; a
        # controller that raised left u_fb NaN.
        lim = MAX_NORMALIZED_ACTION + _ACTION_TOLERANCE
        good = (abs(u_fb) <= lim) & (abs(trk.u_ff) <= lim) & (abs(delta_t) < math.inf) & (abs(cmd) < math.inf)
        fault = ops.where(good, False, stepped)
        faults: dict[int, str] = {}
        if _any(fault):
            for i in _rows(fault):
                faults[i] = raised.get(i) or _output_fault(_at(u_fb, i), _at(trk.u_ff, i), _at(delta_t, i),
                                                           _at(cmd, i))
        ok = stepped & good
        return StepRecord(trk, ok, ops.where(ok, u_fb, 0.0), ops.where(ok, cmd, sw_meas),
                          ops.where(ok, trk.accel_req_mps2, 0.0), faults, diag, tuple(step_time),
                          None if excite is None else ops.where(ok, excite, 0.0))

    def _step(self, sl: SetupSlice, rows: slice, obs: Observation, u_fb, raised: dict[int, str],
              diag: dict[str, np.ndarray]):
        """One slice's controller step into u_fb (a float for N = 1) and diag; (u_fb, step time)."""
        ctrl = sl.controller
        whole = len(self.slices) == 1
        t0 = time.perf_counter_ns()
        try:
            out = ctrl.step(obs if whole else obs.take(rows))
            dt = (time.perf_counter_ns() - t0) * 1e-9
            if self._one:
                u_fb = float(out[0])
            else:
                u_fb[rows] = out
            for key, val in ctrl.diagnostics.items():
                if whole:  # the controller's own array: read it before its next step
                    diag[key] = val
                else:
                    diag.setdefault(key, np.full(self.n, np.nan))[rows] = val
        except Exception as exc:  # noqa: BLE001 - any controller bug is a fault of its vehicles, not of the batch
            dt = (time.perf_counter_ns() - t0) * 1e-9
            why = f"{ctrl.name} raised {type(exc).__name__}: {exc}"
            raised.update((i, why) for i in range(rows.start, rows.stop))
            if self._one:
                u_fb = math.nan
            else:
                u_fb[rows] = np.nan
        return u_fb, dt

    def _reset(self, reset) -> None:
        """The controllers and speed integrators of the vehicles at their engage edge."""
        for sl, rows in zip(self.slices, self._bounds, strict=True):
            part = reset if self._one else reset[rows]
            if self._one or part.all():
                sl.controller.reset()
            elif part.any():
                raise ValueError(f"lateral step: {sl.setup.name}: a batched controller resets all its vehicles "
                                 "or none")
        self._reset_speed(reset)

    def _reset_speed(self, rows) -> None:
        if self._one or rows.all():
            self.speed.reset()
        else:
            self.speed.integral = np.where(rows, 0.0, self.speed.integral)


def _output_fault(u_fb: float, u_ff: float, delta_t: float, cmd: float) -> str:
    """The first thing wrong with one vehicle's output (the checks' order: u_fb, u_ff, delta_t)."""
    for name, u in (("u_fb", u_fb), ("u_ff", u_ff)):
        if not abs(u) <= MAX_NORMALIZED_ACTION + _ACTION_TOLERANCE:
            return f"{name} {u:.6g}" + ("" if math.isnan(u) else " outside [-1, 1]")
    return f"delta_t {delta_t:.6g}, command {cmd:.6g}"


class _Floats:
    """N = 1: the cycle's values are Python floats and bools (a numpy call on a one-element array
    costs ten to twenty times its arithmetic)."""

    @staticmethod
    def where(cond, a, b):
        return a if cond else b

    @staticmethod
    def clip(x, lo, hi):
        return min(max(x, lo), hi)


class _Arrays:
    """N > 1: (N,) arrays."""

    @staticmethod
    def where(cond, a, b):
        return np.where(cond, a, b)

    @staticmethod
    def clip(x, lo, hi):
        return np.minimum(np.maximum(x, lo), hi)  # np.clip is several times slower on small arrays


_FLOATS, _ARRAYS = _Floats(), _Arrays()


def _first_float(a) -> float:
    """One vehicle's value as a float: a float itself, or the element of a (1,) array."""
    return a if type(a) is float else float(np.ravel(a)[0])


def _not_finite(a, ops):
    # NaN and +-inf fail abs(a) < inf: the same test on floats and arrays
    return ops.where(abs(a) < math.inf, False, True)


def _any(mask) -> bool:
    return mask if type(mask) is bool else bool(mask.any())


def _rows(mask) -> list[int]:
    if type(mask) is bool:
        return [0] if mask else []
    return np.flatnonzero(mask).tolist()


def _at(a, i: int):
    return a[i] if isinstance(a, np.ndarray) else a




def _first(a):
    return a if type(a) is bool else np.ravel(a)[0]
