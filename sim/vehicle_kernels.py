"""The vehicle model's compiled kernels (sim.vehicle holds the model's description and its API).

One substep of one vehicle is written once, on floats: the tyre (``pacejka``), the body derivatives
(Eqs. 1-3 blended into the kinematic model at low speed) and the Heun step with the exact ZOH step
of the steering (Eq. 6 with the PD of §5.1.1). ``step_batch`` runs it per vehicle for N = 1 (the
simulator node) and N = 800 (a Monte Carlo batch) alike; the arithmetic is that of the former numpy
expressions, term for term, so results agree with them to rounding of the transcendental functions.

Kernels call kernels of this module only (controllers.elementwise: the disk cache's staleness check).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.elementwise import kernel

# Indices of the shared scalar parameters in ``params`` (sim.vehicle.BatchVehicle._kernel_params).
LF, LR, WB, H_COG, G, KIN_LOW, KIN_HIGH, KIN_TAU, A4_FRONT, A4_REAR, SHAPE_C, CURV_E, BRAKE_FRONT, DRIVE_FRONT, \
    DRAG, ROLLING, STEER_RATIO, TRAIL, RATE_MAX, ANGLE_MAX, DECEL_MAX, ACCEL_MAX, LAG = range(23)
N_PARAMS = 23


@kernel
def pacejka(slip_rad: float, fz_n: float, friction: float, a3_npr: float, a4_n: float, shape_c: float,
            curvature_e: float) -> float:
    """One tyre's lateral force, magic formula D sin(C atan(B a - E (B a - atan(B a)))): D = mu F_z,
    B C D = a3 sin(2 atan(F_z / a4)) (cornering stiffness and its load dependence)."""
    fz = max(fz_n, 0.0)
    d = friction * fz
    bcd = a3_npr * math.sin(2.0 * math.atan(fz / a4_n))
    b = bcd / max(shape_c * d, 1e-6)
    ba = b * slip_rad
    return d * math.sin(shape_c * math.atan(ba - curvature_e * (ba - math.atan(ba))))


@kernel
def pacejka_batch(slip_rad, fz_n, friction, a3_npr, a4_n, shape_c: float, curvature_e: float):
    out = np.empty(slip_rad.shape[0])
    for i in range(slip_rad.shape[0]):
        out[i] = pacejka(slip_rad[i], fz_n[i], friction[i], a3_npr[i], a4_n[i], shape_c, curvature_e)
    return out


@kernel
def derivatives(vx: float, vy: float, r: float, psi: float, ax: float, road: float, m: float, iz: float,
                mu: float, a3: float, p):
    """d/dt of (x, y, psi, v_x, v_y, r) and the axle forces (F_yf, F_yr, F_zf, F_zr) of one vehicle."""
    lf, lr, wb = p[LF], p[LR], p[WB]
    # Longitudinal load transfer from the applied acceleration (per axle).
    fzf = m * (p[G] * lr - ax * p[H_COG]) / wb
    fzr = m * (p[G] * lf + ax * p[H_COG]) / wb
    vxs = max(vx, p[KIN_LOW])
    alpha_f = road - math.atan2(vy + lf * r, vxs)  # Eq. 4's slip
    alpha_r = -math.atan2(vy - lr * r, vxs)  # Eq. 5's slip (with the yaw RATE)
    fyf = 2.0 * pacejka(alpha_f, 0.5 * fzf, mu, a3, p[A4_FRONT], p[SHAPE_C], p[CURV_E])
    fyr = 2.0 * pacejka(alpha_r, 0.5 * fzr, mu, a3, p[A4_REAR], p[SHAPE_C], p[CURV_E])
    f_total = m * ax
    fxf = (p[DRIVE_FRONT] if f_total >= 0.0 else p[BRAKE_FRONT]) * f_total
    fxr = f_total - fxf
    resist = p[DRAG] * vx * vx + p[ROLLING] * m * p[G] * math.tanh(vx / 0.2)
    sd, cd = math.sin(road), math.cos(road)
    dvy_dyn = (fxf * sd + fyf * cd + fyr) / m - vx * r  # Eq. 1
    dr_dyn = (lf * fxf * sd + lf * fyf * cd - lr * fyr) / iz  # Eq. 2
    dvx_dyn = (fxf * cd - fyf * sd + fxr - resist) / m + vy * r  # Eq. 3
    # Kinematic single-track at low speed: v_y, r relax to their kinematic values.
    tan_d = math.tan(road)
    r_kin = vx * tan_d / wb
    vy_kin = vx * lr * tan_d / wb
    tau = p[KIN_TAU]
    w = min(max((vx - p[KIN_LOW]) / (p[KIN_HIGH] - p[KIN_LOW]), 0.0), 1.0)
    dvy = w * dvy_dyn + (1.0 - w) * (vy_kin - vy) / tau
    dr = w * dr_dyn + (1.0 - w) * (r_kin - r) / tau
    dvx = w * dvx_dyn + (1.0 - w) * (f_total - resist) / m
    if vx <= 0.0 and dvx < 0.0:  # no reversing: brakes and resistances hold the car at standstill
        dvx = 0.0
    c, s = math.cos(psi), math.sin(psi)
    return vx * c - vy * s, vx * s + vy * c, r, dvx, dvy, dr, fyf, fyr, fzf, fzr


@kernel
def step_batch(state, ref_in, ref_rate, a_req_in, mass, iz, mu, a3, p, phi, gam, h: float, n_sub: int):
    """``n_sub`` substeps of every vehicle with its inputs held (ZOH). ``state``: (9, N) rows x, y,
    psi, v_x, v_y, r, delta_sw, delta_sw', a_applied; returns the new state and (4, N) forces of the
    last substep (F_yf, F_yr, F_zf, F_zr)."""
    n = state.shape[1]
    out = state.copy()
    forces = np.zeros((4, n))
    rate_max, ang_max = p[RATE_MAX], p[ANGLE_MAX]
    for i in range(n):
        x, y, psi, vx, vy, r = out[0, i], out[1, i], out[2, i], out[3, i], out[4, i], out[5, i]
        sw, sw_rate, acc = out[6, i], out[7, i], out[8, i]
        ref = min(max(ref_in[i], -ang_max), ang_max)
        a_req = min(max(a_req_in[i], -p[DECEL_MAX]), p[ACCEL_MAX])
        for _ in range(n_sub):
            road = sw / p[STEER_RATIO]
            k1 = derivatives(vx, vy, r, psi, acc, road, mass[i], iz[i], mu[i], a3[i], p)
            k2 = derivatives(vx + h * k1[3], vy + h * k1[4], r + h * k1[5], psi + h * k1[2], acc, road,
                             mass[i], iz[i], mu[i], a3[i], p)
            hh = 0.5 * h
            x = x + hh * (k1[0] + k2[0])
            y = y + hh * (k1[1] + k2[1])
            psi = psi + hh * (k1[2] + k2[2])
            vx = max(vx + hh * (k1[3] + k2[3]), 0.0)
            vy = vy + hh * (k1[4] + k2[4])
            r = r + hh * (k1[5] + k2[5])
            # Steering: exact ZOH step of Eq. 6 + PD, self-aligning torque held over the substep.
            t_sa = p[TRAIL] * k1[6] / p[STEER_RATIO]
            d1 = phi[0, 0] * sw + phi[0, 1] * sw_rate + gam[0, 0] * ref + gam[0, 1] * ref_rate[i] + gam[0, 2] * t_sa
            w1 = phi[1, 0] * sw + phi[1, 1] * sw_rate + gam[1, 0] * ref + gam[1, 1] * ref_rate[i] + gam[1, 2] * t_sa
            # Actuator limits: rate first, then the end stops.
            d1 = sw + min(max(d1 - sw, -rate_max * h), rate_max * h)
            w1 = min(max(w1, -rate_max), rate_max)
            at_stop = abs(d1) >= ang_max
            d1 = min(max(d1, -ang_max), ang_max)
            if at_stop and np.sign(w1) == np.sign(d1):
                w1 = 0.0
            acc = acc + p[LAG] * (a_req - acc)
            sw, sw_rate = d1, w1
            forces[0, i], forces[1, i], forces[2, i], forces[3, i] = k1[6], k1[7], k1[8], k1[9]
        out[0, i], out[1, i], out[2, i], out[3, i], out[4, i], out[5, i] = x, y, psi, vx, vy, r
        out[6, i], out[7, i], out[8, i] = sw, sw_rate, acc
    return out, forces
