"""The simulated vehicle: a batched nonlinear single-track (Eqs. 1-3) with Pacejka lateral tyres,
longitudinal load transfer, a first-order powertrain/brake, and the steering system of Eq. 6 driven
by the low-level PD of §5.1.1.

The PD (K_llp, K_lld of §5.1.1) acts on the angle error, derivative included, as a textbook PD on
the error does: T_c = K_llp (delta_ref - delta) + K_lld (delta_ref' - delta'). The reference is
sampled (one STEER_CMD every command period), so its derivative is the backward difference of
the references over one period, held for that period; ``step`` takes it as ``sw_rate_ref_radps``
(0 leaves a derivative on the measurement only). With K_lld/K_llp = 0.28 s, the error-derivative
reading makes the actuator reach a new reference within about one command period; a derivative
on the measurement alone would add a 0.28 s lag that the controllers' model (Eq. 7) lacks and
under which NLMPC-1/2 (Table 3) oscillate on every trajectory, although the paper selected them
after its own robustness test.

One call advances N vehicles with their own mass, I_z, friction mu and Pacejka a3 (the Monte Carlo
set of §5.3) and, where a Monte Carlo draws them (sim.variants), their own steering offset, EPS
delay, crossfall, mean wind and relaxation length; the arithmetic is one compiled kernel per
vehicle and substep (sim.vehicle_kernels), looped over the batch in compiled code, for the simulator
node's one car and a batch of 800 alike.

Integration: Heun (RK2) for the body states at ``substep_s`` (default 10 ms, see ``DEFAULT_SUBSTEP_S``)
and an exact zero-order-hold solution for the linear steering system (Eq. 6 with the PD), whose
fast pole (~(K_lld+B_u)/J_s, thousands of 1/s) would otherwise dictate a tiny step. Below
``kinematic_blend_low_mps`` the model is kinematic (slip angles are singular at standstill), above
``kinematic_blend_high_mps`` fully dynamic, linearly blended in between.

The real-car effects of ``params.plant`` (controllers.plant_params, docs/plant.md) act in the same
kernel: the steering offset, the request's delay, the PD's torque limit, the column's play, the
road's bank (from ``path``'s curvature at the distance driven: sim.road), the crosswind (drawn per
vehicle from ``seed`` and its noise-stream key: sim.disturbances) and the tyres' relaxation. Their
own states (distance, lagged forces, rack angle, delay line) live beside ``state``; the model's
clock (``t_s``, set by ``reset``) indexes the wind and the delay line, so the node (10 ms ticks
from t = 0) and the lockstep (50 ms steps from its pre-roll's end) meet the same wind.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, fields

import numpy as np
from scipy.linalg import expm

from controllers.elementwise import column, columns
from controllers.geometry import Path
from controllers.plant_params import PlantParams
from controllers.vehicle_params import GRAVITY_MPS2, VehicleParams
from sim import vehicle_kernels as vk
from sim.disturbances import CrosswindField, RoughnessField
from sim.road import crossfall_and_cap, superelevation
from sim.sensors import ScaleErrors

# The fastest body eigenvalue kept by the dynamic model above the blend speed is
# (2C_f+2C_r)/(m v_x) ~ 106/v_x 1/s, i.e. ~35 1/s at 3 m/s: Heun at 10 ms gives lambda*dt ~ 0.35,
# well inside its stability region (2). Against a 1 ms reference, a 10-s slalom ends 1.6 mm apart
# laterally and 1.7 mrad in heading (tests/sim/test_vehicle.py), far below the GNSS noise, at half the
# cost of 5 ms.
DEFAULT_SUBSTEP_S = 0.01
PARTS_PER_FAST_TIME_CONSTANT = 4
"""Resolution of a substep in which the PD's torque is beyond its limit (sim.vehicle_kernels.steer_substep):
each part holds the limited torque or runs the linear PD, decided at its start, so a part must be
short against the PD's fast time constant J_s / (K_lld + B_u) (0.17 ms for the shipped car): the
limited torque then overshoots the point where the PD's demand re-enters the limit by at most a
quarter of that time. With 1 ms parts the decision chattered between +-T_max every part (the
demand swings by K_lld * T_max / J_s * 1 ms, 340 N m, per part), and a wheel held after a release
drifted off its hold at ~0.1 rad/s (tests/sim/test_eps_release.py)."""
TORQUE_LIMIT_PARTS_MIN = 10
PD_RUN_PARTS = 4 * PARTS_PER_FAST_TIME_CONSTANT
"""Parts of the linear PD taken in one step in a torque-limited substep when the torque is within
the limit at both ends (sim.vehicle_kernels.steer_substep): four fast time constants (0.7 ms for
the shipped car). A demand that left the limit and came back within such a run goes unseen; after
a torque-limited start (the usual case: a new request through the delay line) the PD's torque
relaxes with its slow time constant (K_lld + B_u) / K_llp, about a quarter second for the shipped car."""


def torque_limit_parts(params: VehicleParams, substep_s: float) -> int:
    """Parts of a torque-limited substep: at least PARTS_PER_FAST_TIME_CONSTANT per J_s / (K_lld + B_u)."""
    fast_s = params.column_inertia_kgm2 / (params.pd_kd_nms_per_rad + params.column_damping_nmspr)
    return max(TORQUE_LIMIT_PARTS_MIN, math.ceil(PARTS_PER_FAST_TIME_CONSTANT * substep_s / fast_s - 1e-9))


@dataclass
class VehicleState:
    """Batched vehicle state (every field shape (N,)). Pose is at the CoG in the local ENU frame."""

    x_m: np.ndarray
    y_m: np.ndarray
    psi_rad: np.ndarray
    v_x_mps: np.ndarray
    v_y_mps: np.ndarray
    yaw_rate_radps: np.ndarray
    sw_angle_rad: np.ndarray
    """Steering-wheel angle delta_d (road-wheel angle times R_S)."""
    sw_rate_radps: np.ndarray
    accel_applied_mps2: np.ndarray
    """Powertrain/brake output as force/mass (first-order lag of the request)."""

    def copy(self) -> VehicleState:
        return VehicleState(**{f.name: getattr(self, f.name).copy() for f in fields(self)})

    def as_array(self) -> np.ndarray:
        return np.stack([getattr(self, f.name) for f in fields(self)])

    @classmethod
    def zeros(cls, n: int) -> VehicleState:
        return cls(**{f.name: np.zeros(n) for f in fields(cls)})


_STATE_FIELDS = tuple(f.name for f in fields(VehicleState))
_STATE_ROWS = operator.attrgetter(*_STATE_FIELDS)
"""A state's fields as a tuple, in one call."""


@dataclass(frozen=True)
class VehicleVariants:
    """Per-vehicle parameters varied by the Monte Carlo (each shape (N,)): the paper's four (§5.3),
    the noise stream, and the real-car effects' magnitudes that a fleet varies (``PLANT_DRAWS``,
    sim.variants), NaN where the vehicle has its TOML's value. An effect switched off in the
    vehicle's ``[plant.*]`` (or ``--ideal``) stays off whatever is drawn for it."""

    mass_kg: np.ndarray
    yaw_inertia_kgm2: np.ndarray
    friction: np.ndarray
    peak_cornering_stiffness_npr: np.ndarray
    noise_stream: np.ndarray = None  # type: ignore[assignment]  # None: 0 .. n-1 (__post_init__)
    """Each vehicle's sensor-noise stream key (sim.sensors): it travels with the vehicle through
    ``take`` and ``concat``, so Monte Carlo vehicle j meets the same noise wherever it sits in a batch."""
    sw_offset_deg: np.ndarray = None  # type: ignore[assignment]  # None: NaN, the TOML's (__post_init__)
    """plant.steering_offset.sw_offset_deg [deg]."""
    eps_delay_s: np.ndarray = None  # type: ignore[assignment]
    """plant.eps_delay.delay_s [s], whole substeps."""
    crossfall_pct: np.ndarray = None  # type: ignore[assignment]
    """plant.road_bank.crossfall_pct [%]."""
    wind_speed_mps: np.ndarray = None  # type: ignore[assignment]
    """plant.crosswind.mean_speed_mps [m/s]."""
    wind_from_deg: np.ndarray = None  # type: ignore[assignment]
    """plant.crosswind.mean_from_deg [compass deg]."""
    gust_sigma_mps: np.ndarray = None  # type: ignore[assignment]
    """plant.crosswind.gust_sigma_mps [m/s]."""
    relaxation_length_m: np.ndarray = None  # type: ignore[assignment]
    """plant.tyre_relaxation.length_m [m]."""
    # the sensor effects' per-vehicle magnitudes (sim.sensors applies them)
    wheel_speed_scale_pct: np.ndarray = None  # type: ignore[assignment]
    """plant.wheel_speed_scale.scale_error_pct [%]."""
    gyro_scale_error_pct: np.ndarray = None  # type: ignore[assignment]
    """plant.imu_errors.gyro_scale_error_pct [%]."""
    accel_scale_error_pct: np.ndarray = None  # type: ignore[assignment]
    """plant.imu_errors.accel_scale_error_pct [%]."""

    def __post_init__(self) -> None:
        if self.noise_stream is None:
            object.__setattr__(self, "noise_stream", np.arange(len(self.mass_kg)))
        for name in PLANT_DRAWS:
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(len(self.mass_kg), np.nan))
            elif len(getattr(self, name)) != len(self.mass_kg):
                raise ValueError(f"VehicleVariants.{name}: {len(getattr(self, name))} values for "
                                 f"{len(self.mass_kg)} vehicles")

    @property
    def has_plant_draws(self) -> bool:
        """Some vehicle has a drawn real-car effect (not only the paper's four parameters)."""
        return any(np.isfinite(getattr(self, name)).any() for name in PLANT_DRAWS)

    def drawn(self, name: str, nominal: float) -> np.ndarray:
        """Each vehicle's value of the drawn magnitude ``name``, ``nominal`` where none is drawn."""
        values = getattr(self, name)
        return np.where(np.isnan(values), nominal, values)

    def sensor_scale_errors(self, plant: PlantParams) -> ScaleErrors:
        """Each vehicle's sensor scale errors for sim.sensors: drawn, or ``plant``'s where none is."""
        return ScaleErrors(self.drawn("wheel_speed_scale_pct", plant.wheel_speed_scale.scale_error_pct),
                           self.drawn("gyro_scale_error_pct", plant.imu_errors.gyro_scale_error_pct),
                           self.drawn("accel_scale_error_pct", plant.imu_errors.accel_scale_error_pct))

    def ran_with(self, name: str, plant: PlantParams) -> np.ndarray:
        """Each vehicle's value of the drawn magnitude ``name`` in ``plant``: drawn, or the plant's
        (the vehicle TOML's) where none is drawn; NaN for every vehicle when its effect is off."""
        effect, key = PLANT_DRAWS[name]
        section = plant.effect(effect)
        return self.drawn(name, getattr(section, key)) if section.enabled else np.full(self.n, np.nan)

    @classmethod
    def nominal(cls, params: VehicleParams, n: int) -> VehicleVariants:
        return cls(
            np.full(n, params.mass_kg),
            np.full(n, params.yaw_inertia_kgm2),
            np.full(n, params.friction),
            np.full(n, params.peak_cornering_stiffness_npr),
        )

    @property
    def n(self) -> int:
        return len(self.mass_kg)

    def take(self, idx) -> VehicleVariants:
        return VehicleVariants(*(np.atleast_1d(getattr(self, f.name)[idx]) for f in fields(self)))

    @classmethod
    def concat(cls, parts: list[VehicleVariants]) -> VehicleVariants:
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))


PLANT_DRAWS: dict[str, tuple[str, str]] = {
    "sw_offset_deg": ("steering_offset", "sw_offset_deg"), "eps_delay_s": ("eps_delay", "delay_s"),
    "crossfall_pct": ("road_bank", "crossfall_pct"), "wind_speed_mps": ("crosswind", "mean_speed_mps"),
    "wind_from_deg": ("crosswind", "mean_from_deg"), "gust_sigma_mps": ("crosswind", "gust_sigma_mps"),
    "relaxation_length_m": ("tyre_relaxation", "length_m"),
    # sensor effects
    "wheel_speed_scale_pct": ("wheel_speed_scale", "scale_error_pct"),
    "gyro_scale_error_pct": ("imu_errors", "gyro_scale_error_pct"),
    "accel_scale_error_pct": ("imu_errors", "accel_scale_error_pct"),
}
"""The real-car magnitudes that VehicleVariants carries per vehicle (sim.variants draws them), each
with the ``[plant.<effect>]`` section and key it stands for."""


@dataclass
class TyreForces:
    """Diagnostic output of the last step (per axle, N)."""

    fy_front_n: np.ndarray
    fy_rear_n: np.ndarray
    fz_front_n: np.ndarray
    fz_rear_n: np.ndarray


def pacejka_lateral(slip_rad, fz_n, friction, a3_npr, a4_n, shape_c: float, curvature_e: float) -> np.ndarray:
    """Per-tyre lateral force, magic formula: D sin(C atan(B a - E (B a - atan(B a)))), elementwise
    over broadcast inputs (sim.vehicle_kernels.pacejka, the model's one tyre).

    D = mu*F_z (friction scales the peak), B*C*D = a3*sin(2*atan(F_z/a4)) (cornering stiffness and
    its load dependence; a3 is its maximum over load).
    """
    (slip, fz, mu, a3, a4), shape = columns(slip_rad, fz_n, friction, a3_npr, a4_n)
    return vk.pacejka_batch(slip, fz, mu, a3, a4, float(shape_c), float(curvature_e)).reshape(shape)


class BatchVehicle:
    """N simulated vehicles advanced together; see the module docstring for the model."""

    def __init__(
        self,
        params: VehicleParams,
        variants: VehicleVariants | int = 1,
        substep_s: float = DEFAULT_SUBSTEP_S,
        path: Path | None = None,
        seed: int | None = 0,
        command_latency_s: float = 0.0,
    ) -> None:
        """``path``: the road (its bank; None: a level road); ``seed``: the crosswind's seed;
        ``command_latency_s``: what the runner's own command path already delays the request by
        (the simulator node's: a command reaches the EPS at the next 10 ms tick), counted towards
        the plant's EPS delay, so that every runner's requests are late by that delay in all."""
        self.params = params
        self.variants = VehicleVariants.nominal(params, variants) if isinstance(variants, int) else variants
        self.n = self.variants.n
        self.substep_s = substep_s
        self.state = VehicleState.zeros(self.n)
        p = params
        self._a4_front, self._a4_rear = p.tyre_load_factor_n()
        # Steering (Eq. 6 with T_c = K_llp (delta_ref - delta) + K_lld (delta_ref' - delta')), states
        # [delta, rate]:  J delta'' = K_llp (delta_ref - delta) + K_lld delta_ref' - (K_lld + B_u) delta' - T_sa
        j, kp, kd = p.column_inertia_kgm2, p.pd_kp_nm_per_rad, p.pd_kd_nms_per_rad
        a = np.array([[0.0, 1.0], [-kp / j, -(kd + p.column_damping_nmspr) / j]])
        b = np.array([[0.0, 0.0, 0.0], [kp / j, kd / j, -1.0 / j]])  # inputs [delta_ref, delta_ref', T_sa]
        m = np.zeros((5, 5))
        m[:2, :2], m[:2, 2:] = a, b
        em = expm(m * substep_s)
        self._steer_phi, self._steer_gamma = em[:2, :2], em[:2, 2:]
        # The torque-limited substep's parts: the PD's ZOH and the open-loop column's (input T_c - T_sa).
        # And a run of PD_RUN_PARTS of the PD's parts in one step (steer_substep).
        sat = np.zeros((5, 2, 3))
        self._torque_parts = torque_limit_parts(p, substep_s)
        em_part = expm(m * substep_s / self._torque_parts)
        sat[0, :, :2], sat[1] = em_part[:2, :2], em_part[:2, 2:]
        em_run = expm(m * substep_s * PD_RUN_PARTS / self._torque_parts)
        sat[3, :, :2], sat[4] = em_run[:2, :2], em_run[:2, 2:]
        mo = np.zeros((3, 3))
        mo[0, 1], mo[1, 1], mo[1, 2] = 1.0, -p.column_damping_nmspr / j, 1.0 / j
        eo = expm(mo * substep_s / self._torque_parts)
        sat[2, :, :2], sat[2, :, 2] = eo[:2, :2], eo[:2, 2]
        self._sat = sat
        plant = p.plant
        var = self.variants
        delay_s = var.drawn("eps_delay_s", plant.eps_delay.delay_s) if plant.eps_delay.enabled else np.zeros(self.n)
        delay_steps = delay_s / substep_s
        off_grid = (np.abs(np.round(delay_steps) - delay_steps) > 1e-6) | (delay_s < 0.0)
        if off_grid.any():
            raise ValueError(f"plant.eps_delay.delay_s = {delay_s[off_grid][0]:g} s is not a whole number of the "
                             f"vehicle model's {substep_s:g} s substeps")
        self._delay_n = np.maximum(np.round(delay_steps - command_latency_s / substep_s), 0.0)
        self._bank_on = path is not None and plant.road_bank.enabled
        cross, cap = crossfall_and_cap(plant.road_bank, var.drawn("crossfall_pct", plant.road_bank.crossfall_pct))
        if self._bank_on:
            assert path is not None
            self._bank_s, self._bank_v = path.s_m, superelevation(plant.road_bank, path.kappa_1pm)
            self._bank_period = path.length_m if path.closed else 0.0
        else:
            self._bank_s, self._bank_v, self._bank_period = np.array([0.0, 1.0]), np.zeros(2), 0.0
        relax = var.drawn("relaxation_length_m", plant.tyre_relaxation.length_m)
        if np.any(relax < 0.0):
            raise ValueError(f"tyre relaxation length {relax.min():g} m is negative")
        self._per_vehicle_plant = np.zeros((vk.N_PV, self.n))
        pv = self._per_vehicle_plant
        pv[vk.PV_DELAY_N], pv[vk.PV_CROSSFALL], pv[vk.PV_BANK_CAP] = self._delay_n, cross, cap
        pv[vk.PV_RELAX] = relax if plant.tyre_relaxation.enabled else 0.0
        self._seed = seed
        self.last_forces: TyreForces | None = None
        self._rows: tuple[VehicleState, np.ndarray, tuple[np.ndarray, ...]] | None = None
        """(state, the kernel's (9, N) array it was made of, its rows): the next step's input as it is,
        while ``state`` and its fields are still those rows (a caller may write into them in place)."""
        self._kernel_params = np.empty(0)
        self._kernel_params_of: VehicleParams | None = None
        self._start_plant(0.0)

    def _start_plant(self, t_s: float) -> None:
        """The effects' own states at the start: rack where the wheel is, the delay line full of the
        wheel's angle (a request of no rate), the wind's recursion from t = 0."""
        st = self.state
        self._t0_s = float(t_s)
        self._substeps = 0
        self._plant_state = np.zeros((vk.N_PLANT_STATES, self.n))
        self._plant_state[vk.RACK] = st.sw_angle_rad
        self._delay = np.zeros((max(int(self._delay_n.max(initial=0)), 1), 2, self.n))
        self._delay[:, 0, :] = st.sw_angle_rad
        p, var = self.params, self.variants
        wind, keys = p.plant.crosswind, var.noise_stream.tolist()
        self._wind = CrosswindField(wind, self._seed, keys, var.drawn("wind_speed_mps", wind.mean_speed_mps),
                                    var.drawn("wind_from_deg", wind.mean_from_deg),
                                    var.drawn("gust_sigma_mps", wind.gust_sigma_mps)) if wind.enabled else None
        rough = p.plant.road_roughness
        self._roughness = RoughnessField(rough, self._seed, keys, var.mass_kg, p.cog_to_front_m,
                                         p.cog_to_rear_m) if rough.enabled else None

    def reset(self, state: VehicleState, t_s: float = 0.0) -> None:
        """Start from ``state`` at the time ``t_s`` (the clock the wind is indexed by)."""
        if state.x_m.shape != (self.n,):
            raise ValueError(f"state must have shape ({self.n},)")
        self.state = state.copy()
        self._start_plant(t_s)

    @property
    def t_s(self) -> float:
        """The model's clock [s]: the time of ``state``."""
        return self._t0_s + self._substeps * self.substep_s

    @property
    def road_wheel_angle_rad(self) -> np.ndarray:
        """The road wheels' angle: the rack's (behind the column's play) plus the offset, over R_S [rad]."""
        k = self._params_array()
        wheel = self._plant_state[vk.RACK] if k[vk.PLAY_HALF] > 0.0 else self.state.sw_angle_rad
        return (wheel + self._per_vehicle_plant[vk.PV_OFFSET]) / k[vk.STEER_RATIO]

    @property
    def distance_m(self) -> np.ndarray:
        """Distance each vehicle drove since ``reset`` (what the road's bank is looked up by) [m]."""
        return self._plant_state[vk.DIST].copy()

    def _params_array(self) -> np.ndarray:
        """The kernel's shared scalars (sim.vehicle_kernels' indices) and the per-vehicle steering
        offset, rebuilt when ``params`` is replaced (the simulator node's saturation fault does)."""
        if self._kernel_params_of is not self.params:
            p = self.params
            k = np.empty(vk.N_PARAMS)
            k[vk.LF], k[vk.LR], k[vk.WB], k[vk.H_COG] = p.cog_to_front_m, p.cog_to_rear_m, p.wheelbase_m, p.cog_height_m
            k[vk.G], k[vk.KIN_LOW], k[vk.KIN_HIGH] = GRAVITY_MPS2, p.kinematic_blend_low_mps, p.kinematic_blend_high_mps
            k[vk.KIN_TAU], k[vk.A4_FRONT], k[vk.A4_REAR] = p.kinematic_relaxation_s, self._a4_front, self._a4_rear
            k[vk.SHAPE_C], k[vk.CURV_E] = p.shape_c, p.curvature_e
            k[vk.BRAKE_FRONT], k[vk.DRIVE_FRONT] = p.front_brake_share, p.front_drive_share
            k[vk.DRAG] = 0.5 * p.air_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2
            k[vk.ROLLING], k[vk.STEER_RATIO], k[vk.TRAIL] = p.rolling_resistance, p.steering_ratio, p.trail_m
            k[vk.RATE_MAX], k[vk.ANGLE_MAX] = p.max_steering_wheel_rate_radps, p.max_steering_wheel_angle_rad
            k[vk.DECEL_MAX], k[vk.ACCEL_MAX] = p.max_decel_mps2, p.max_accel_mps2
            k[vk.LAG] = 1.0 - np.exp(-self.substep_s / p.powertrain_time_constant_s)
            plant = p.plant
            offset = plant.steering_offset
            self._per_vehicle_plant[vk.PV_OFFSET] = np.radians(self.variants.drawn(
                "sw_offset_deg", offset.sw_offset_deg)) if offset.enabled else 0.0
            k[vk.TORQUE_MAX], k[vk.PD_KP], k[vk.PD_KD] = plant.eps_torque_limit.effective_nm, p.pd_kp_nm_per_rad, \
                p.pd_kd_nms_per_rad
            k[vk.PLAY_HALF] = 0.5 * plant.column_backlash.width_rad
            k[vk.BANK_ON], k[vk.BANK_PERIOD] = float(self._bank_on), self._bank_period
            wind = plant.crosswind
            k[vk.WIND_ON] = float(wind.enabled)
            k[vk.WIND_COEF] = 0.5 * p.air_density_kgpm3 * p.frontal_area_m2 * wind.side_force_slope_per_rad
            k[vk.WIND_CP] = wind.pressure_centre_ahead_m
            k[vk.ROUGH_ON], k[vk.N_MICRO] = float(plant.road_roughness.enabled), self._torque_parts
            k[vk.N_RUN] = PD_RUN_PARTS
            self._kernel_params, self._kernel_params_of = k, p
        return self._kernel_params

    def step(self, sw_angle_ref_rad: np.ndarray | float, accel_request_mps2: np.ndarray | float, duration_s: float,
             sw_rate_ref_radps: np.ndarray | float = 0.0) -> VehicleState:
        """Advance all vehicles by ``duration_s`` (a whole number of substeps) with inputs held (ZOH).

        ``sw_rate_ref_radps``: the PD's reference derivative over this step (module docstring).
        """
        n_sub = max(1, round(duration_s / self.substep_s))
        if abs(n_sub * self.substep_s - duration_s) > 1e-9:
            raise ValueError(f"duration {duration_s} s is not a multiple of the substep {self.substep_s} s")
        var = self.variants
        h = self.substep_s
        disturb = np.zeros((n_sub, 4, self.n))
        t_s = self.t_s
        if self._wind is not None:
            self._wind.over(t_s, n_sub, h, disturb[:, :2])
        if self._roughness is not None:
            self._roughness.over(t_s, n_sub, h, disturb[:, 2:])
        k = self._params_array()
        state, forces = vk.step_batch(self._state_array(), column(sw_angle_ref_rad, self.n),
                                      column(sw_rate_ref_radps, self.n), column(accel_request_mps2, self.n),
                                      column(var.mass_kg), column(var.yaw_inertia_kgm2), column(var.friction),
                                      column(var.peak_cornering_stiffness_npr), k, self._per_vehicle_plant,
                                      self._steer_phi, self._steer_gamma, float(h), int(n_sub),
                                      self._plant_state, self._delay, disturb, self._bank_s, self._bank_v, self._sat,
                                      int(self._substeps))
        self._substeps += n_sub
        rows = tuple(state)
        st = VehicleState(*rows)
        self.last_forces = TyreForces(*forces)
        self.state = st
        self._rows = (st, state, rows)
        return st

    def _state_array(self) -> np.ndarray:
        """``state`` as the kernel's (9, N) array: the last step's own array while ``state`` still
        holds its rows (the kernel copies its input), else stacked anew (np.stack: a few us a step,
        most of the N = 1 node's overhead around the kernel)."""
        if self._rows is not None:
            st, array, rows = self._rows
            if st is self.state and all(map(operator.is_, _STATE_ROWS(st), rows)):
                return array
        return self.state.as_array()
