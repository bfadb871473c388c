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
set of §5.3) as numpy arrays: there is no Python loop over vehicles.

Integration: Heun (RK2) for the body states at ``substep_s`` (default 10 ms, see ``DEFAULT_SUBSTEP_S``)
and an exact zero-order-hold solution for the linear steering system (Eq. 6 with the PD), whose
fast pole (~(K_lld+B_u)/J_s, thousands of 1/s) would otherwise dictate a tiny step. Below
``kinematic_blend_low_mps`` the model is kinematic (slip angles are singular at standstill), above
``kinematic_blend_high_mps`` fully dynamic, linearly blended in between.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from scipy.linalg import expm

from controllers.vehicle_params import GRAVITY_MPS2, VehicleParams

# The fastest body eigenvalue kept by the dynamic model above the blend speed is
# (2C_f+2C_r)/(m v_x) ~ 106/v_x 1/s, i.e. ~35 1/s at 3 m/s: Heun at 10 ms gives lambda*dt ~ 0.35,
# well inside its stability region (2). Against a 1 ms reference, a 10-s slalom ends 1.6 mm apart
# laterally and 1.7 mrad in heading (tests/sim/test_vehicle.py), far below the GNSS noise, at half the
# cost of 5 ms.
DEFAULT_SUBSTEP_S = 0.01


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


@dataclass(frozen=True)
class VehicleVariants:
    """Per-vehicle parameters varied by the Monte Carlo of §5.3 (each shape (N,))."""

    mass_kg: np.ndarray
    yaw_inertia_kgm2: np.ndarray
    friction: np.ndarray
    peak_cornering_stiffness_npr: np.ndarray
    noise_stream: np.ndarray = None  # type: ignore[assignment]  # None: 0 .. n-1 (__post_init__)
    """Each vehicle's sensor-noise stream key (sim.sensors): it travels with the vehicle through
    ``take`` and ``concat``, so Monte Carlo vehicle j meets the same noise wherever it sits in a batch."""

    def __post_init__(self) -> None:
        if self.noise_stream is None:
            object.__setattr__(self, "noise_stream", np.arange(len(self.mass_kg)))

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


@dataclass
class TyreForces:
    """Diagnostic output of the last step (per axle, N)."""

    fy_front_n: np.ndarray
    fy_rear_n: np.ndarray
    fz_front_n: np.ndarray
    fz_rear_n: np.ndarray


def pacejka_lateral(slip_rad, fz_n, friction, a3_npr, a4_n, shape_c: float, curvature_e: float):
    """Per-tyre lateral force, magic formula: D sin(C atan(B a - E (B a - atan(B a)))).

    D = mu*F_z (friction scales the peak), B*C*D = a3*sin(2*atan(F_z/a4)) (cornering stiffness and
    its load dependence; a3 is its maximum over load).
    """
    fz = np.maximum(fz_n, 0.0)
    d = friction * fz
    bcd = a3_npr * np.sin(2.0 * np.arctan(fz / a4_n))
    b = bcd / np.maximum(shape_c * d, 1e-6)
    ba = b * slip_rad
    return d * np.sin(shape_c * np.arctan(ba - curvature_e * (ba - np.arctan(ba))))


class BatchVehicle:
    """N simulated vehicles advanced together; see the module docstring for the model."""

    def __init__(
        self,
        params: VehicleParams,
        variants: VehicleVariants | int = 1,
        substep_s: float = DEFAULT_SUBSTEP_S,
    ) -> None:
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
        self.last_forces: TyreForces | None = None

    def reset(self, state: VehicleState) -> None:
        if state.x_m.shape != (self.n,):
            raise ValueError(f"state must have shape ({self.n},)")
        self.state = state.copy()

    # -- model ----------------------------------------------------------------------------------

    def _derivatives(self, st: VehicleState, road_angle: np.ndarray, want_forces: bool = False):
        p, var = self.params, self.variants
        m, iz = var.mass_kg, var.yaw_inertia_kgm2
        lf, lr, wb = p.cog_to_front_m, p.cog_to_rear_m, p.wheelbase_m
        vx, vy, r = st.v_x_mps, st.v_y_mps, st.yaw_rate_radps
        ax = st.accel_applied_mps2
        # Longitudinal load transfer from the applied acceleration (per axle).
        fzf = m * (GRAVITY_MPS2 * lr - ax * p.cog_height_m) / wb
        fzr = m * (GRAVITY_MPS2 * lf + ax * p.cog_height_m) / wb
        vxs = np.maximum(vx, p.kinematic_blend_low_mps)
        alpha_f = road_angle - np.arctan2(vy + lf * r, vxs)  # Eq. 4's slip
        alpha_r = -np.arctan2(vy - lr * r, vxs)  # Eq. 5's slip (with the yaw RATE)
        fyf = 2.0 * pacejka_lateral(alpha_f, 0.5 * fzf, var.friction, var.peak_cornering_stiffness_npr,
                                    self._a4_front, p.shape_c, p.curvature_e)
        fyr = 2.0 * pacejka_lateral(alpha_r, 0.5 * fzr, var.friction, var.peak_cornering_stiffness_npr,
                                    self._a4_rear, p.shape_c, p.curvature_e)
        f_total = m * ax
        brake_front = p.front_brake_share
        drive_front = p.front_drive_share
        fxf = np.where(f_total >= 0.0, drive_front, brake_front) * f_total
        fxr = f_total - fxf
        resist = (0.5 * p.air_density_kgpm3 * p.drag_coefficient * p.frontal_area_m2 * vx * vx
                  + p.rolling_resistance * m * GRAVITY_MPS2 * np.tanh(vx / 0.2))
        sd, cd = np.sin(road_angle), np.cos(road_angle)
        dvy_dyn = (fxf * sd + fyf * cd + fyr) / m - vx * r  # Eq. 1
        dr_dyn = (lf * fxf * sd + lf * fyf * cd - lr * fyr) / iz  # Eq. 2
        dvx_dyn = (fxf * cd - fyf * sd + fxr - resist) / m + vy * r  # Eq. 3
        # Kinematic single-track at low speed: v_y, r relax to their kinematic values.
        tan_d = np.tan(road_angle)
        r_kin = vx * tan_d / wb
        vy_kin = vx * lr * tan_d / wb
        tau = p.kinematic_relaxation_s
        w = np.clip((vx - p.kinematic_blend_low_mps) / (p.kinematic_blend_high_mps - p.kinematic_blend_low_mps),
                    0.0, 1.0)
        dvy = w * dvy_dyn + (1.0 - w) * (vy_kin - vy) / tau
        dr = w * dr_dyn + (1.0 - w) * (r_kin - r) / tau
        dvx = w * dvx_dyn + (1.0 - w) * (f_total - resist) / m
        # No reversing: brakes and resistances hold the car at standstill.
        dvx = np.where((vx <= 0.0) & (dvx < 0.0), 0.0, dvx)
        c, s = np.cos(st.psi_rad), np.sin(st.psi_rad)
        deriv = (vx * c - vy * s, vx * s + vy * c, r, dvx, dvy, dr)
        if want_forces:
            return deriv, TyreForces(fyf, fyr, fzf, fzr)
        return deriv

    def step(self, sw_angle_ref_rad: np.ndarray | float, accel_request_mps2: np.ndarray | float, duration_s: float,
             sw_rate_ref_radps: np.ndarray | float = 0.0) -> VehicleState:
        """Advance all vehicles by ``duration_s`` (a whole number of substeps) with inputs held (ZOH).

        ``sw_rate_ref_radps``: the PD's reference derivative over this step (module docstring).
        """
        n_sub = max(1, round(duration_s / self.substep_s))
        if abs(n_sub * self.substep_s - duration_s) > 1e-9:
            raise ValueError(f"duration {duration_s} s is not a multiple of the substep {self.substep_s} s")
        p = self.params
        ref = np.clip(np.broadcast_to(np.asarray(sw_angle_ref_rad, dtype=float), (self.n,)),
                      -p.max_steering_wheel_angle_rad, p.max_steering_wheel_angle_rad)
        ref_rate = np.broadcast_to(np.asarray(sw_rate_ref_radps, dtype=float), (self.n,))
        a_req = np.clip(np.broadcast_to(np.asarray(accel_request_mps2, dtype=float), (self.n,)),
                        -p.max_decel_mps2, p.max_accel_mps2)
        h = self.substep_s
        st = self.state
        lag = 1.0 - np.exp(-h / p.powertrain_time_constant_s)
        phi, gam = self._steer_phi, self._steer_gamma
        rate_max, ang_max = p.max_steering_wheel_rate_radps, p.max_steering_wheel_angle_rad
        for _ in range(n_sub):
            road = st.sw_angle_rad / p.steering_ratio
            (k1, forces) = self._derivatives(st, road, want_forces=True)
            x0 = (st.x_m, st.y_m, st.psi_rad, st.v_x_mps, st.v_y_mps, st.yaw_rate_radps)
            # type: ignore: mypy cannot count a starred iterable (6 kinematic states + the 3 below).
            pred = VehicleState(*(a + h * d for a, d in zip(x0, k1, strict=True)),  # type: ignore[call-arg]
                                st.sw_angle_rad, st.sw_rate_radps, st.accel_applied_mps2)
            k2 = self._derivatives(pred, road)
            new = [a + 0.5 * h * (d1 + d2) for a, d1, d2 in zip(x0, k1, k2, strict=True)]
            new[3] = np.maximum(new[3], 0.0)
            # Steering: exact ZOH step of Eq. 6 + PD, self-aligning torque held over the substep.
            t_sa = p.trail_m * forces.fy_front_n / p.steering_ratio
            d0, w0 = st.sw_angle_rad, st.sw_rate_radps
            d1 = phi[0, 0] * d0 + phi[0, 1] * w0 + gam[0, 0] * ref + gam[0, 1] * ref_rate + gam[0, 2] * t_sa
            w1 = phi[1, 0] * d0 + phi[1, 1] * w0 + gam[1, 0] * ref + gam[1, 1] * ref_rate + gam[1, 2] * t_sa
            # Actuator limits: rate first, then the end stops.
            d1 = d0 + np.clip(d1 - d0, -rate_max * h, rate_max * h)
            w1 = np.clip(w1, -rate_max, rate_max)
            at_stop = np.abs(d1) >= ang_max
            d1 = np.clip(d1, -ang_max, ang_max)
            w1 = np.where(at_stop & (np.sign(w1) == np.sign(d1)), 0.0, w1)
            acc = st.accel_applied_mps2 + lag * (a_req - st.accel_applied_mps2)
            st = VehicleState(*new, d1, w1, acc)  # type: ignore[call-arg]  # 6 in new (see pred above)
            self.last_forces = forces
        self.state = st
        return st
