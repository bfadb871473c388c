"""The vehicle model's compiled kernels (sim.vehicle holds the model's description and its API).

One substep of one vehicle is written once, on floats: the tyre (``pacejka``), the body derivatives
(Eqs. 1-3 blended into the kinematic model at low speed) and the Heun step with the exact ZOH step
of the steering (Eq. 6 with the PD of §5.1.1). ``step_batch`` runs it per vehicle for N = 1 (the
simulator node) and N = 800 (a Monte Carlo batch) alike; the arithmetic is that of the former numpy
expressions, term for term, so results agree with them to rounding of the transcendental functions.

The real-car effects (controllers.plant_params) are branches taken only when their effect is on, so
the ideal plant runs the paper's arithmetic unchanged: the steering offset and the column's play
between the EPS's angle and the road wheels, the request's transport delay (a ring buffer of
substeps), the PD's torque limit (the saturated substep in ``N_MICRO``-th steps, exact ZOH of the
linear PD or of the open-loop column with the torque held, the linear PD's in runs of ``N_RUN``),
the road's bank (-g sin(phi) in Eq. 1, phi from the distance driven), the crosswind's side force and
yaw moment, the road roughness's lateral force and yaw moment, and the tyres' first-order force lag
(relaxation length). The effects' magnitudes that a Monte Carlo draws per vehicle (sim.variants: the
offset, the delay, the crossfall, the relaxation length) are rows of ``pv``, one column per vehicle;
the rest are shared scalars.

Kernels call kernels of this module only (controllers.elementwise: the disk cache's staleness check).
"""

from __future__ import annotations

import math

import numpy as np

from controllers.elementwise import kernel

# Indices of the shared scalar parameters in ``params`` (sim.vehicle.BatchVehicle._kernel_params).
LF, LR, WB, H_COG, G, KIN_LOW, KIN_HIGH, KIN_TAU, A4_FRONT, A4_REAR, SHAPE_C, CURV_E, BRAKE_FRONT, DRIVE_FRONT, \
    DRAG, ROLLING, STEER_RATIO, TRAIL, RATE_MAX, ANGLE_MAX, DECEL_MAX, ACCEL_MAX, LAG, \
    TORQUE_MAX, PD_KP, PD_KD, PLAY_HALF, BANK_ON, BANK_PERIOD, WIND_ON, WIND_COEF, WIND_CP, ROUGH_ON, \
    N_MICRO, N_RUN = range(35)
N_PARAMS = 35
# Rows of the per-vehicle plant parameters ``pv`` (sim.vehicle.BatchVehicle): the steering offset
# [rad at the wheel], the delay line's length [substeps], the crossfall [tan], the bank's cap [tan],
# the relaxation length [m] (0: no force lag).
PV_OFFSET, PV_DELAY_N, PV_CROSSFALL, PV_BANK_CAP, PV_RELAX = range(5)
N_PV = 5
# Rows of the plant's own state (sim.vehicle.BatchVehicle): distance driven, the axles' lagged
# lateral forces, the rack's angle (in steering-wheel radians) behind the column's play.
DIST, FY_FRONT, FY_REAR, RACK = range(4)
N_PLANT_STATES = 4


@kernel
def tyre_coefficients(fz_n: float, friction: float, a3_npr: float, a4_n: float, shape_c: float):
    """The magic formula's peak D = mu F_z and stiffness factor B (``pacejka``) of one tyre: they
    depend on its load only, which a substep holds (the load transfer follows the applied
    acceleration), so the Heun step's two evaluations share them."""
    fz = max(fz_n, 0.0)
    d = friction * fz
    bcd = a3_npr * math.sin(2.0 * math.atan(fz / a4_n))
    return d, bcd / max(shape_c * d, 1e-6)


@kernel
def tyre_force(slip_rad: float, d: float, b: float, shape_c: float, curvature_e: float) -> float:
    """One tyre's lateral force from its ``tyre_coefficients``: D sin(C atan(B a - E (B a - atan(B a))))."""
    ba = b * slip_rad
    return d * math.sin(shape_c * math.atan(ba - curvature_e * (ba - math.atan(ba))))


@kernel
def pacejka(slip_rad: float, fz_n: float, friction: float, a3_npr: float, a4_n: float, shape_c: float,
            curvature_e: float) -> float:
    """One tyre's lateral force, magic formula D sin(C atan(B a - E (B a - atan(B a)))): D = mu F_z,
    B C D = a3 sin(2 atan(F_z / a4)) (cornering stiffness and its load dependence)."""
    d, b = tyre_coefficients(fz_n, friction, a3_npr, a4_n, shape_c)
    return tyre_force(slip_rad, d, b, shape_c, curvature_e)


@kernel
def pacejka_batch(slip_rad, fz_n, friction, a3_npr, a4_n, shape_c: float, curvature_e: float):
    out = np.empty(slip_rad.shape[0])
    for i in range(slip_rad.shape[0]):
        out[i] = pacejka(slip_rad[i], fz_n[i], friction[i], a3_npr[i], a4_n[i], shape_c, curvature_e)
    return out


@kernel
def interp(xs, ys, x: float, hint: int):
    """Linear interpolation in a strictly increasing table, clamped at its ends, and the segment k
    it used (xs[k] < x <= xs[k + 1], as np.searchsorted(xs, x) - 1), found by a walk from ``hint``
    (the last substep's k: the road's table is walked ~0.3 m a substep) or, with ``hint`` < 0, by
    bisection."""
    n = xs.shape[0]
    if x <= xs[0]:
        return ys[0], hint
    if x >= xs[n - 1]:
        return ys[n - 1], hint
    if hint >= 0:
        k = min(hint, n - 2)
        while k < n - 2 and xs[k + 1] < x:
            k += 1
        while k > 0 and xs[k] >= x:
            k -= 1
    else:
        k = int(np.searchsorted(xs, x)) - 1
    f = (x - xs[k]) / (xs[k + 1] - xs[k])
    return ys[k] + f * (ys[k + 1] - ys[k]), k


@kernel
def bank_angle(crossfall: float, cap: float, superelevation: float) -> float:
    """The road's bank angle phi [rad]: tan phi = clip(crossfall - superelevation, -cap, cap)
    (controllers.plant_params.RoadBank; ``superelevation`` = e_max R_min kappa, sim.road)."""
    return math.atan(min(max(crossfall - superelevation, -cap), cap))


@kernel
def bank_sine(crossfall: float, cap: float, superelevation: float) -> float:
    """sin of ``bank_angle``, as t / sqrt(1 + t^2) of its tangent t (sin(atan t), without either:
    the vehicle's substep needs the sine alone, g sin(phi) in Eq. 1)."""
    t = min(max(crossfall - superelevation, -cap), cap)
    return t / math.sqrt(1.0 + t * t)


@kernel
def bank_angle_batch(crossfall: float, cap: float, superelevation):
    out = np.empty(superelevation.shape[0])
    for i in range(superelevation.shape[0]):
        out[i] = bank_angle(crossfall, cap, superelevation[i])
    return out


_TANH_ONE = 22.0
"""|x| beyond which tanh(x) rounds to +-1 in double precision (libm returns exactly that there)."""


@kernel
def rolling_tanh(x: float) -> float:
    """math.tanh, its saturated values without the call (the rolling resistance's sign at speed)."""
    if x >= _TANH_ONE:
        return 1.0
    if x <= -_TANH_ONE:
        return -1.0
    return math.tanh(x)


@kernel
def substep_constants(ax: float, road: float, m: float, mu: float, a3: float, p, sin_bank: float):
    """What both of a Heun substep's ``derivatives`` share (its inputs held over it): the axle loads
    (F_zf, F_zr), the tyres' ``tyre_coefficients`` (per axle, half the load each), sin, cos and tan
    of the road wheels' angle and the bank's gravity g sin(phi) (0 with the bank off; ``sin_bank``:
    ``bank_sine``)."""
    lf, lr, wb = p[LF], p[LR], p[WB]
    # Longitudinal load transfer from the applied acceleration (per axle).
    fzf = m * (p[G] * lr - ax * p[H_COG]) / wb
    fzr = m * (p[G] * lf + ax * p[H_COG]) / wb
    df, bf = tyre_coefficients(0.5 * fzf, mu, a3, p[A4_FRONT], p[SHAPE_C])
    dr, br = tyre_coefficients(0.5 * fzr, mu, a3, p[A4_REAR], p[SHAPE_C])
    g_bank = p[G] * sin_bank if p[BANK_ON] > 0.0 else 0.0
    return fzf, fzr, df, bf, dr, br, math.sin(road), math.cos(road), math.tan(road), g_bank


@kernel
def derivatives(vx: float, vy: float, r: float, psi: float, ax: float, road: float, m: float, iz: float,
                p, sc, wind_e: float, wind_n: float, fyf_lag: float, fyr_lag: float, relax_m: float,
                f_rough: float, m_rough: float):
    """d/dt of (x, y, psi, v_x, v_y, r), the axle forces (F_yf, F_yr, F_zf, F_zr) of one vehicle and
    d/dt of the lagged forces (F_yf, F_yr: 0 without relaxation, ``relax_m`` = 0). ``sc``: the
    substep's ``substep_constants`` (the loads, the tyres, the road wheels' angle ``road`` and the
    road's bank, positive falling to the right); ``wind_e``, ``wind_n``: the wind's world-frame
    velocity; ``f_rough``, ``m_rough``: the road roughness's lateral force and yaw moment."""
    lf, lr, wb = p[LF], p[LR], p[WB]
    fzf, fzr, d_f, b_f, d_r, b_r, sd, cd, tan_d, g_bank = sc
    vxs = max(vx, p[KIN_LOW])
    alpha_f = road - math.atan2(vy + lf * r, vxs)  # Eq. 4's slip
    alpha_r = -math.atan2(vy - lr * r, vxs)  # Eq. 5's slip (with the yaw RATE)
    fyf = 2.0 * tyre_force(alpha_f, d_f, b_f, p[SHAPE_C], p[CURV_E])
    fyr = 2.0 * tyre_force(alpha_r, d_r, b_r, p[SHAPE_C], p[CURV_E])
    dfyf = 0.0
    dfyr = 0.0
    if relax_m > 0.0:  # first-order lag of each axle's force, time constant sigma / v_x
        rate = vxs / relax_m
        dfyf = (fyf - fyf_lag) * rate
        dfyr = (fyr - fyr_lag) * rate
        fyf, fyr = fyf_lag, fyr_lag
    f_total = m * ax
    fxf = (p[DRIVE_FRONT] if f_total >= 0.0 else p[BRAKE_FRONT]) * f_total
    fxr = f_total - fxf
    resist = p[DRAG] * vx * vx + p[ROLLING] * m * p[G] * rolling_tanh(vx / 0.2)
    dvy_dyn = (fxf * sd + fyf * cd + fyr) / m - vx * r  # Eq. 1
    dr_dyn = (lf * fxf * sd + lf * fyf * cd - lr * fyr) / iz  # Eq. 2
    dvx_dyn = (fxf * cd - fyf * sd + fxr - resist) / m + vy * r  # Eq. 3
    c, s = math.cos(psi), math.sin(psi)
    if p[BANK_ON] > 0.0:  # gravity's component in the road plane
        dvy_dyn -= g_bank
    if p[WIND_ON] > 0.0:  # side force of the air's velocity relative to the car, at the pressure centre
        ux = vx - (wind_e * c + wind_n * s)
        uy = -wind_e * s + wind_n * c
        f_side = p[WIND_COEF] * (ux * ux + uy * uy) * math.atan2(uy, ux)
        dvy_dyn += f_side / m
        dr_dyn += p[WIND_CP] * f_side / iz
    if p[ROUGH_ON] > 0.0:  # the axles' loads normal to the road's local cross slope
        dvy_dyn += f_rough / m
        dr_dyn += m_rough / iz
    # Kinematic single-track at low speed: v_y, r relax to their kinematic values.
    r_kin = vx * tan_d / wb
    vy_kin = vx * lr * tan_d / wb
    tau = p[KIN_TAU]
    w = min(max((vx - p[KIN_LOW]) / (p[KIN_HIGH] - p[KIN_LOW]), 0.0), 1.0)
    dvy = w * dvy_dyn + (1.0 - w) * (vy_kin - vy) / tau
    dr = w * dr_dyn + (1.0 - w) * (r_kin - r) / tau
    dvx = w * dvx_dyn + (1.0 - w) * (f_total - resist) / m
    if vx <= 0.0 and dvx < 0.0:  # no reversing: brakes and resistances hold the car at standstill
        dvx = 0.0
    return vx * c - vy * s, vx * s + vy * c, r, dvx, dvy, dr, fyf, fyr, fzf, fzr, dfyf, dfyr


@kernel
def steer_substep(sw: float, sw_rate: float, ref: float, ref_rate: float, t_sa: float, phi, gam, sat, p):
    """One substep of Eq. 6 with the PD (exact ZOH); with the PD's torque beyond the limit, the
    substep in N_MICRO parts, each the exact ZOH of the linear PD (torque within the limit at the
    part's start) or of the open-loop column with the limited torque held (``sat``: those parts'
    [phi | gam] of the PD, of the column with input T_c - T_sa, and of a run of N_RUN parts of the
    PD). Where the torque is within the limit, N_RUN parts are one step when the torque at the run's
    end is within it too (else one part): after the torque-limited parts (at most ~30 of 230 in a
    campaign) the rest of the substep takes ~15 steps, not ~200."""
    torque = p[PD_KP] * (ref - sw) + p[PD_KD] * (ref_rate - sw_rate)
    if not abs(torque) > p[TORQUE_MAX]:  # (a NaN request takes the paper's path too)
        d1 = phi[0, 0] * sw + phi[0, 1] * sw_rate + gam[0, 0] * ref + gam[0, 1] * ref_rate + gam[0, 2] * t_sa
        w1 = phi[1, 0] * sw + phi[1, 1] * sw_rate + gam[1, 0] * ref + gam[1, 1] * ref_rate + gam[1, 2] * t_sa
        return d1, w1
    d, w = sw, sw_rate
    parts, run = int(p[N_MICRO]), int(p[N_RUN])
    k = 0
    while k < parts:
        torque = p[PD_KP] * (ref - d) + p[PD_KD] * (ref_rate - w)
        if abs(torque) <= p[TORQUE_MAX]:
            if run > 1 and k + run <= parts:
                dr = sat[3, 0, 0] * d + sat[3, 0, 1] * w + sat[4, 0, 0] * ref + sat[4, 0, 1] * ref_rate \
                    + sat[4, 0, 2] * t_sa
                wr = sat[3, 1, 0] * d + sat[3, 1, 1] * w + sat[4, 1, 0] * ref + sat[4, 1, 1] * ref_rate \
                    + sat[4, 1, 2] * t_sa
                if abs(p[PD_KP] * (ref - dr) + p[PD_KD] * (ref_rate - wr)) <= p[TORQUE_MAX]:
                    d, w = dr, wr
                    k += run
                    continue
            d, w = (sat[0, 0, 0] * d + sat[0, 0, 1] * w + sat[1, 0, 0] * ref + sat[1, 0, 1] * ref_rate
                    + sat[1, 0, 2] * t_sa,
                    sat[0, 1, 0] * d + sat[0, 1, 1] * w + sat[1, 1, 0] * ref + sat[1, 1, 1] * ref_rate
                    + sat[1, 1, 2] * t_sa)
        else:
            u = (p[TORQUE_MAX] if torque > 0.0 else -p[TORQUE_MAX]) - t_sa
            d, w = sat[2, 0, 0] * d + sat[2, 0, 1] * w + sat[2, 0, 2] * u, sat[2, 1, 0] * d + sat[2, 1, 1] * w \
                + sat[2, 1, 2] * u
        k += 1
    return d, w


@kernel
def step_batch(state, ref_in, ref_rate, a_req_in, mass, iz, mu, a3, p, pv, phi, gam, h: float, n_sub: int,
               plant, delay_buf, disturb, bank_s, bank_v, sat, k0: int):
    """``n_sub`` substeps of every vehicle with its inputs held (ZOH). ``state``: (9, N) rows x, y,
    psi, v_x, v_y, r, delta_sw, delta_sw', a_applied; returns the new state and (4, N) forces of the
    last substep (F_yf, F_yr, F_zf, F_zr). The plant's effects: ``plant`` (N_PLANT_STATES, N) and
    ``delay_buf`` (max(PV_DELAY_N), 1), 2, N) of requests and their rates (both updated in place;
    vehicle i's ring is its first PV_DELAY_N rows), ``pv`` (N_PV, N) the per-vehicle magnitudes,
    ``disturb`` (n_sub, 4, N) East and North wind, the roughness's lateral force and yaw moment per
    substep, the superelevation table over the distance driven (``bank_s``, ``bank_v``: sim.road),
    ``sat`` (steer_substep) and ``k0``, the substeps done so far (the delay's ring index)."""
    n = state.shape[1]
    out = state.copy()
    forces = np.zeros((4, n))
    rate_max, ang_max = p[RATE_MAX], p[ANGLE_MAX]
    half_play = p[PLAY_HALF]
    for i in range(n):
        n_delay, offset, relax = int(pv[PV_DELAY_N, i]), pv[PV_OFFSET, i], pv[PV_RELAX, i]
        x, y, psi, vx, vy, r = out[0, i], out[1, i], out[2, i], out[3, i], out[4, i], out[5, i]
        sw, sw_rate, acc = out[6, i], out[7, i], out[8, i]
        dist, fl_f, fl_r, rack = plant[DIST, i], plant[FY_FRONT, i], plant[FY_REAR, i], plant[RACK, i]
        ref_now = min(max(ref_in[i], -ang_max), ang_max)
        a_req = min(max(a_req_in[i], -p[DECEL_MAX]), p[ACCEL_MAX])
        k_bank = -1  # the road's table segment of the last substep (interp)
        for j in range(n_sub):
            ref, rref = ref_now, ref_rate[i]
            if n_delay > 0:  # the request of n_delay substeps ago reaches the PD
                slot = (k0 + j) % n_delay
                ref, rref = delay_buf[slot, 0, i], delay_buf[slot, 1, i]
                delay_buf[slot, 0, i], delay_buf[slot, 1, i] = ref_now, ref_rate[i]
            wheel = sw
            if half_play > 0.0:
                wheel = rack
            if offset != 0.0:
                wheel = wheel + offset
            road = wheel / p[STEER_RATIO]
            sin_bank = 0.0
            if p[BANK_ON] > 0.0:
                along = dist % p[BANK_PERIOD] if p[BANK_PERIOD] > 0.0 else dist
                superelevation, k_bank = interp(bank_s, bank_v, along, k_bank)
                sin_bank = bank_sine(pv[PV_CROSSFALL, i], pv[PV_BANK_CAP, i], superelevation)
            we, wn, fr, mr = disturb[j, 0, i], disturb[j, 1, i], disturb[j, 2, i], disturb[j, 3, i]
            sc = substep_constants(acc, road, mass[i], mu[i], a3[i], p, sin_bank)
            k1 = derivatives(vx, vy, r, psi, acc, road, mass[i], iz[i], p, sc, we, wn, fl_f, fl_r, relax, fr, mr)
            k2 = derivatives(vx + h * k1[3], vy + h * k1[4], r + h * k1[5], psi + h * k1[2], acc, road,
                             mass[i], iz[i], p, sc, we, wn, fl_f + h * k1[10], fl_r + h * k1[11], relax, fr, mr)
            hh = 0.5 * h
            x = x + hh * (k1[0] + k2[0])
            y = y + hh * (k1[1] + k2[1])
            psi = psi + hh * (k1[2] + k2[2])
            vx_new = max(vx + hh * (k1[3] + k2[3]), 0.0)
            dist = dist + hh * (vx + vx_new)
            vx = vx_new
            vy = vy + hh * (k1[4] + k2[4])
            r = r + hh * (k1[5] + k2[5])
            if relax > 0.0:
                fl_f = fl_f + hh * (k1[10] + k2[10])
                fl_r = fl_r + hh * (k1[11] + k2[11])
            # Steering: exact ZOH step of Eq. 6 + PD, self-aligning torque held over the substep.
            t_sa = p[TRAIL] * k1[6] / p[STEER_RATIO]
            d1, w1 = steer_substep(sw, sw_rate, ref, rref, t_sa, phi, gam, sat, p)
            # Actuator limits: rate first, then the end stops.
            d1 = sw + min(max(d1 - sw, -rate_max * h), rate_max * h)
            w1 = min(max(w1, -rate_max), rate_max)
            at_stop = abs(d1) >= ang_max
            d1 = min(max(d1, -ang_max), ang_max)
            if at_stop and np.sign(w1) == np.sign(d1):
                w1 = 0.0
            acc = acc + p[LAG] * (a_req - acc)
            sw, sw_rate = d1, w1
            if half_play > 0.0:  # the rack moves only when the column takes up the play
                rack = min(max(rack, sw - half_play), sw + half_play)
            forces[0, i], forces[1, i], forces[2, i], forces[3, i] = k1[6], k1[7], k1[8], k1[9]
        out[0, i], out[1, i], out[2, i], out[3, i], out[4, i], out[5, i] = x, y, psi, vx, vy, r
        out[6, i], out[7, i], out[8, i] = sw, sw_rate, acc
        plant[DIST, i], plant[FY_FRONT, i], plant[FY_REAR, i], plant[RACK, i] = dist, fl_f, fl_r, rack
    return out, forces
