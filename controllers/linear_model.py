"""Linear single-track model in path-error coordinates (Eq. 7, after Rajamani 2011, §2.5).

State x = [e_y, de_y/dt, e_psi, de_psi/dt] (m, m/s, rad, rad/s), input delta = road-wheel angle
[rad], disturbance kappa = path curvature [1/m] (desired yaw rate psi_dot_des = v_x*kappa):

    dx/dt = A(v_x) x + B delta + E(v_x) kappa

Signs follow controllers/interface.py (errors, angles and curvature positive to the left).
Table 1's C_f, C_r are per tyre, so each axle contributes 2*C.

Two entries of Eq. 7 as printed are dimensionally wrong and are corrected here (Rajamani eq. 2.45):
row 2, column 3 multiplies e_psi [rad] and must give m/s^2, so it is (2C_f+2C_r)/m (N/rad/kg),
not (2C_f+2C_r)/(m v_x); likewise row 4, column 3 is (2 l_f C_f - 2 l_r C_r)/I_z. The remaining
v_x-divided entries multiply rates and are right. tests/controllers/test_linear_model.py checks this against a
numerical linearisation of the single-track model (Eqs. 1, 2, 4, 5) and against the steady-state
cornering (understeer-gradient) formulas.

Curvature disturbance (Rajamani eq. 2.45 with psi_dot_des = v_x*kappa):
    row 2: -(2 l_f C_f - 2 l_r C_r)/m - v_x^2,    row 4: -(2 l_f^2 C_f + 2 l_r^2 C_r)/I_z.
Rajamani takes psi_dot_des constant. With kappa piecewise constant over samples (the MPC's
prediction) the physical yaw rate stays continuous while de_psi/dt = r - v_x*kappa jumps by
-v_x*(kappa[k+1] - kappa[k]) at the sample boundary: ``CURVATURE_JUMP`` (times v_x) adds that term.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from controllers.sampling import CONTROL_PERIOD_S
from controllers.vehicle_params import VehicleParams


@dataclass(frozen=True)
class DiscreteModel:
    """ZOH discretization of Eq. 7 at one sample time, batched over speeds (leading axis N).

    x[k+1] = a x[k] + b delta[k] + e kappa[k] + jump (kappa[k+1] - kappa[k]).
    """

    a: np.ndarray
    """(N, 4, 4) state transition."""
    b: np.ndarray
    """(N, 4) input column, per rad of road-wheel angle."""
    e: np.ndarray
    """(N, 4) curvature column, per 1/m of curvature held over the sample."""
    jump: np.ndarray
    """(N, 4) state jump per unit curvature step at a sample boundary ([0, 0, 0, -v_x])."""
    dt_s: float


def generator_terms(vehicle: VehicleParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed-independent parts of the ZOH generator [[A, B, E], [0, 0, 0]] (6 x 6) of Eq. 7.

    Every entry is affine in 1/v_x or in v_x^2: generator(v) = g0 + g_inv_v / v + g_v2 * v^2.
    """
    m = vehicle.mass_kg
    iz = vehicle.yaw_inertia_kgm2
    cf2 = 2.0 * vehicle.cornering_stiffness_front_npr  # axle = 2 tyres
    cr2 = 2.0 * vehicle.cornering_stiffness_rear_npr
    lf = vehicle.cog_to_front_m
    lr = vehicle.cog_to_rear_m
    s0 = cf2 + cr2  # N/rad
    s1 = lf * cf2 - lr * cr2  # N m/rad
    s2 = lf * lf * cf2 + lr * lr * cr2  # N m^2/rad
    g0 = np.zeros((6, 6))
    g0[0, 1] = 1.0
    g0[1, 2] = s0 / m
    g0[2, 3] = 1.0
    g0[3, 2] = s1 / iz
    g0[1, 4] = cf2 / m  # B
    g0[3, 4] = lf * cf2 / iz
    g0[1, 5] = -s1 / m  # E (plus -v_x^2 below)
    g0[3, 5] = -s2 / iz
    g_inv_v = np.zeros((6, 6))
    g_inv_v[1, 1] = -s0 / m
    g_inv_v[1, 3] = -s1 / m
    g_inv_v[3, 1] = -s1 / iz
    g_inv_v[3, 3] = -s2 / iz
    g_v2 = np.zeros((6, 6))
    g_v2[1, 5] = -1.0
    return g0, g_inv_v, g_v2


def generator(vehicle: VehicleParams, v_x_mps: np.ndarray | float, terms=None) -> np.ndarray:
    """[[A, B, E], [0, 0, 0]] at speeds v_x (shape (N,), > 0): shape (N, 6, 6)."""
    v = np.atleast_1d(np.asarray(v_x_mps, dtype=float))
    if np.any(v <= 0.0):
        raise ValueError("Eq. 7 needs v_x > 0 (its entries divide by v_x)")
    g0, g_inv_v, g_v2 = terms if terms is not None else generator_terms(vehicle)
    return g0 + g_inv_v * (1.0 / v)[:, None, None] + g_v2 * (v * v)[:, None, None]


def continuous_matrices(
    vehicle: VehicleParams, v_x_mps: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A (N, 4, 4), B (N, 4), E (N, 4) of Eq. 7 at speeds v_x (shape (N,), > 0)."""
    g = generator(vehicle, v_x_mps)
    return g[:, :4, :4].copy(), g[:, :4, 4].copy(), g[:, :4, 5].copy()


def discretize(vehicle: VehicleParams, v_x_mps: np.ndarray | float, dt_s: float = CONTROL_PERIOD_S) -> DiscreteModel:
    """Zero-order-hold discretization of Eq. 7 (and of its curvature column) at sample time dt_s.

    exp(dt * [[A, B, E], [0, 0, 0]]) = [[Ad, Bd, Ed], [0, I]]: the exact ZOH of both inputs.
    """
    v = np.atleast_1d(np.asarray(v_x_mps, dtype=float))
    phi = scipy.linalg.expm(generator(vehicle, v) * dt_s)
    jump = np.zeros((v.shape[0], 4))
    jump[:, 3] = -v
    return DiscreteModel(a=phi[:, :4, :4].copy(), b=phi[:, :4, 4].copy(), e=phi[:, :4, 5].copy(), jump=jump, dt_s=dt_s)


def steady_state_cornering(vehicle: VehicleParams, v_x_mps: float, kappa_1pm: float) -> tuple[float, float]:
    """Road-wheel angle and heading error [rad] that hold e_y = 0 on a circle of curvature kappa.

    Solves rows 2 and 4 of Eq. 7 with de_y/dt = de_psi/dt = 0 (used by tests and as a reference).
    """
    a, b, e = continuous_matrices(vehicle, v_x_mps)
    m2 = np.array([[a[0, 1, 2], b[0, 1]], [a[0, 3, 2], b[0, 3]]])
    rhs = -kappa_1pm * np.array([e[0, 1], e[0, 3]])
    e_psi, delta = np.linalg.solve(m2, rhs)
    return float(delta), float(e_psi)
