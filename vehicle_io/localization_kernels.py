"""The localization filter's steps on one vehicle, compiled (numba), and their loops over N vehicles.

The state of N vehicles is one structured array (``STATE_DTYPE``, shape (N,)) plus a ring buffer of
dead-reckoning history (N, capacity, 4); each step reads and writes vehicle i's record, and a batch
entry point loops over i. The car (N = 1) and the lockstep simulation (N up to 800) run these same
functions: ``vehicle_io.localization`` holds the model, the rules and the Python API around them.
Why compiled: its module docstring (Batched core).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from controllers.elementwise import tolerate_corrupt_cache_files

R_OK, R_NOT_INITIALISED, R_ODOMETRY_TIMEOUT, R_FIX_QUALITY, R_GNSS_TIMEOUT, R_GNSS_STUCK, R_GNSS_TIME_BACK, \
    R_GNSS_INCONSISTENT = range(8)
"""Pose reasons as codes (localization.Reason, in this order); also the latch's value (0: none)."""

REINIT_WHY = ("time_back", "inconsistent", "outage", "rejections")
"""Re-initialisation reasons counted in the stats (index + 1 is the code; 0: the first one, "init")."""
_INIT, _TIME_BACK, _INCONSISTENT, _OUTAGE, _REJECTIONS = range(5)

COUNTERS = ("fixes_received", "fixes_fused", "headings_fused", "rejected_quality", "rejected_jump",
            "rejected_no_utc", "rejected_utc_repeated", "rejected_utc_stale", "rejected_utc_backwards",
            "rejected_heading", "rejected_stale", "waiting_heading", "reinitialisations", "reinit_deferred")
"""The integer fields of localization.LocalizationStats, kept per vehicle in the state."""

KEY_FIELDS = 5
"""A fix's content compared by the epoch check: (lat or x, lon or y, altitude, quality, satellites);
NaN equals NaN (a field absent in both)."""

STATE_DTYPE = np.dtype([
    # raw dead reckoning: the latest sample and inputs (psi unwrapped); the history is beside the state
    ("has_odo", "?"), ("odo_t", "f8"), ("raw_x", "f8"), ("raw_y", "f8"), ("raw_psi", "f8"),
    ("v", "f8"), ("r", "f8"), ("hist_start", "i8"), ("hist_len", "i8"),
    # raw -> estimate transform (rotation theta with its cos and sin, translation b), the filter at
    # the last update
    ("theta", "f8"), ("cos_theta", "f8"), ("sin_theta", "f8"), ("bx", "f8"), ("by", "f8"),
    ("initialised", "?"), ("t_k", "f8"),
    ("pk_x", "f8"), ("pk_y", "f8"), ("P", "f8", (3, 3)),
    ("consecutive_rejections", "i8"), ("last_fix_rx", "f8"), ("last_heading_rx", "f8"),
    ("latest_quality", "i8"), ("latest_quality_ok", "?"), ("latest_quality_t", "f8"), ("engaged", "?"),
    # epoch check: the last fix's UTC (seconds of the day) and content, when that UTC was first seen
    ("has_utc", "?"), ("utc_s", "f8"), ("fix_key", "f8", (KEY_FIELDS,)), ("utc_first_rx", "f8"),
    ("epoch_rejected_rx", "f8"),
    # stuck receiver (UTC of the held epoch, how long held) and the latch (a reason code) with its numbers:
    # time_back: (UTC of the fix, seconds back); inconsistent: (distance, fixes in a row, gate radius)
    ("stuck", "?"), ("stuck_utc_s", "f8"), ("stuck_held_s", "f8"),
    ("latch", "i8"), ("latch_a", "f8"), ("latch_b", "f8"), ("latch_c", "f8"),
    *[(name, "i8") for name in COUNTERS], ("nis_max", "f8"), *[("reinit_" + w, "i8") for w in REINIT_WHY],
])

GNSS_DTYPE = np.dtype([
    ("fix", "?"),  # a GGA this cycle
    ("fix_rx_s", "f8"),  # its arrival time (loop clock): repeats of one rx time are ignored
    ("fix_t_meas_s", "f8"),  # its measurement time (rx - latency on the car), where it is fused
    ("has_utc", "?"), ("utc_s", "f8"),  # its UTC time of day [s]
    ("key", "f8", (KEY_FIELDS,)),  # its content (KEY_FIELDS)
    ("quality", "i8"), ("has_position", "?"), ("x_m", "f8"), ("y_m", "f8"),  # local ENU antenna position
    ("std_e_m", "f8"), ("std_n_m", "f8"),  # GST std devs of the epoch; NaN: none (pos_std_m)
    ("heading", "?"), ("heading_rx_s", "f8"), ("heading_t_meas_s", "f8"), ("heading_psi_rad", "f8"),  # HDT
    ("course", "?"), ("course_rx_s", "f8"), ("speed_mps", "f8"), ("course_psi_rad", "f8"),  # a valid RMC
])
"""One cycle's GNSS solution per vehicle, the core's input (the car's adapter and the simulated
sensors fill it)."""


CONFIG_FIELDS = ("max_dead_reckoning_s", "max_odometry_age_s", "gate_m", "gate_heading_rad",
                 "reinit_after_outage_s", "gate_chi2", "timing_std_s", "stuck_after_s", "antenna_forward_m",
                 "antenna_left_m", "pos_std_m", "min_pos_std_m", "heading_std_rad", "course_init_std_rad",
                 "course_init_min_speed_mps", "pairing_window_s", "pos_noise_m2ps", "speed_scale_std",
                 "sideslip_per_yaw_rate_m", "sideslip_per_lat_accel_s2pm", "yaw_noise_rad2ps", "history_s")
"""The floats of localization.LocalizationConfig the steps read (same names)."""
CONFIG_DTYPE = np.dtype([(name, "f8") for name in CONFIG_FIELDS]
                        + [("reinit_after_rejections", "i8"), ("accepted_qualities", "i8")])
"""The config as the steps read it: accepted_qualities is a bit mask (bit q: quality q accepted)."""


def empty_gnss(n: int) -> np.ndarray:
    """(n,) GNSS inputs holding nothing (no fix, no heading, no course)."""
    g = np.zeros(n, GNSS_DTYPE)
    g["std_e_m"] = g["std_n_m"] = np.nan
    return g


def initial_state(n: int) -> np.ndarray:
    s = np.zeros(n, STATE_DTYPE)
    for name in ("t_k", "last_fix_rx", "last_heading_rx", "latest_quality_t", "utc_first_rx", "epoch_rejected_rx"):
        s[name] = -np.inf
    s["latest_quality"] = -1
    s["cos_theta"] = 1.0
    return s


tolerate_corrupt_cache_files()  # numba#10434 (controllers.elementwise)
_jit = numba.njit(cache=True)
_UTC_RESOLUTION_S = 0.01
"""GGA time resolution (hhmmss.ss): UTCs closer than half of it are one epoch."""
_DAY_S = 86400.0
_TWO_PI = 2.0 * math.pi


@_jit
def wrap_pi(a: float) -> float:
    """vehicle_io.nmea.wrap_pi compiled: a wrapped to (-pi, pi] with the exact IEEE remainder (numba
    has no math.remainder; fmod is exact, and the one correction step is exact by Sterbenz)."""
    r = np.fmod(a, _TWO_PI)
    h = 0.5 * _TWO_PI
    if abs(r) > h or (abs(r) == h and abs(np.fmod(a, 2.0 * _TWO_PI)) >= _TWO_PI):
        r -= math.copysign(_TWO_PI, r)
    return r + _TWO_PI if r <= -math.pi else r


@_jit
def _utc_step_s(last_s: float, now_s: float) -> float:
    """now - last for two UTC times of day [s], across midnight: in [-12 h, 12 h)."""
    return (now_s - last_s + _DAY_S / 2) % _DAY_S - _DAY_S / 2


# ---------------------------------------------------------------- matrices
@_jit
def propagate_cov(P, dx, dy, q_pos, q_psi, q_across, cos_psi, sin_psi, out):
    """out = F P F^T + diag(q_pos, q_pos, q_psi) + q_across n n^T with F = [[1, 0, -dy], [0, 1, dx],
    [0, 0, 1]] and n = (-sin psi, cos psi, 0), the normal to the heading psi (out may not be P)."""
    for j in range(3):
        out[0, j] = P[0, j] - dy * P[2, j]
        out[1, j] = P[1, j] + dx * P[2, j]
        out[2, j] = P[2, j]
    for i in range(3):
        out[i, 0] = out[i, 0] - dy * out[i, 2]
        out[i, 1] = out[i, 1] + dx * out[i, 2]
    nx, ny = -sin_psi, cos_psi
    qxy = q_across * nx * ny
    out[0, 0] = out[0, 0] + q_pos + q_across * nx * nx
    out[0, 1] = out[0, 1] + qxy
    out[1, 0] = out[1, 0] + qxy
    out[1, 1] = out[1, 1] + q_pos + q_across * ny * ny
    out[2, 2] = out[2, 2] + q_psi


@_jit
def kalman_update(x, P, H, innov, var):
    """Kalman measurement update with independent measurements (R diagonal), one at a time, in place.

    ``H[i]`` is H's row i, ``innov[i]`` its innovation against the prior ``x``, ``var[i]`` its
    variance. With R diagonal the sequential scalar updates equal the joint update; each innovation
    is corrected for what the earlier ones already moved (H linear). P symmetrised at the end.
    """
    x0, x1, x2 = x[0], x[1], x[2]
    for m in range(H.shape[0]):
        h0, h1, h2 = H[m, 0], H[m, 1], H[m, 2]
        ph0 = P[0, 0] * h0 + P[0, 1] * h1 + P[0, 2] * h2
        ph1 = P[1, 0] * h0 + P[1, 1] * h1 + P[1, 2] * h2
        ph2 = P[2, 0] * h0 + P[2, 1] * h1 + P[2, 2] * h2
        s = h0 * ph0 + h1 * ph1 + h2 * ph2 + var[m]
        nu = innov[m] - (h0 * (x[0] - x0) + h1 * (x[1] - x1) + h2 * (x[2] - x2))
        k0, k1, k2 = ph0 / s, ph1 / s, ph2 / s
        x[0] += k0 * nu
        x[1] += k1 * nu
        x[2] += k2 * nu
        for j, ph in enumerate((ph0, ph1, ph2)):
            P[0, j] -= k0 * ph
            P[1, j] -= k1 * ph
            P[2, j] -= k2 * ph
    for i in range(3):
        for j in range(i + 1, 3):
            P[i, j] = P[j, i] = 0.5 * (P[i, j] + P[j, i])


# ---------------------------------------------------------------- dead reckoning
@_jit
def _hist_push(st, h, t, x, y, psi):
    j = (st.hist_start + st.hist_len) & (h.shape[0] - 1)  # the capacity is a power of two
    h[j, 0], h[j, 1], h[j, 2], h[j, 3] = t, x, y, psi
    st.hist_len += 1


@_jit
def _odometry(st, h, c, t, v, r):
    if not st.has_odo:
        st.has_odo, st.odo_t, st.v, st.r = True, t, v, r
        _hist_push(st, h, t, 0.0, 0.0, 0.0)
        return st.hist_len
    dt = t - st.odo_t
    if dt <= 0.0:  # duplicate or out of order: keep the newest inputs only
        st.v, st.r = v, r
        return st.hist_len
    v_avg = 0.5 * (st.v + v)
    dpsi = 0.5 * (st.r + r) * dt
    psi_mid = st.raw_psi + 0.5 * dpsi
    st.raw_x += v_avg * dt * math.cos(psi_mid)
    st.raw_y += v_avg * dt * math.sin(psi_mid)
    st.raw_psi += dpsi
    st.odo_t, st.v, st.r = t, v, r
    _hist_push(st, h, t, st.raw_x, st.raw_y, st.raw_psi)
    mask, horizon = h.shape[0] - 1, t - c.history_s
    while st.hist_len > 2 and h[(st.hist_start + 1) & mask, 0] < horizon:
        st.hist_start = (st.hist_start + 1) & mask
        st.hist_len -= 1
    return st.hist_len


@_jit
def odometry_step(state, hist, cfg, i, t, v, r):
    """Wheel speed and IMU yaw rate of vehicle i sampled at t: integrates its dead reckoning
    (trapezoidal). Returns its history length: the caller grows the buffer once it is full."""
    return _odometry(state[i], hist[i], cfg[0], t, v, r)


@_jit
def _raw_at(st, h, t):
    """(ok, x, y, psi): the raw dead-reckoned pose at t, interpolated in the history, extrapolated
    past its end; ok False before the first odometry or before the history."""
    if not st.has_odo:
        return False, 0.0, 0.0, 0.0
    if t >= st.odo_t:
        dt = t - st.odo_t
        psi_mid = st.raw_psi + 0.5 * st.r * dt
        return (True, st.raw_x + st.v * dt * math.cos(psi_mid), st.raw_y + st.v * dt * math.sin(psi_mid),
                st.raw_psi + st.r * dt)
    mask, s0 = h.shape[0] - 1, st.hist_start
    if t < h[s0, 0]:
        return False, 0.0, 0.0, 0.0
    k = st.hist_len - 2
    while h[(s0 + k) & mask, 0] > t:  # late fixes are recent: scan from the newest end
        k -= 1
    a0, a1 = (s0 + k) & mask, (s0 + k + 1) & mask
    a = (t - h[a0, 0]) / (h[a1, 0] - h[a0, 0])
    return (True, h[a0, 1] + a * (h[a1, 1] - h[a0, 1]), h[a0, 2] + a * (h[a1, 2] - h[a0, 2]),
            h[a0, 3] + a * (h[a1, 3] - h[a0, 3]))


@_jit
def _estimate(st, rx, ry, rpsi):
    c, s = st.cos_theta, st.sin_theta
    return c * rx - s * ry + st.bx, s * rx + c * ry + st.by, rpsi + st.theta


@_jit
def _anchor(st, t, rx, ry, rpsi, x, P):
    """Make x = [x, y, psi] the estimate at t: new raw -> estimate transform, new filter anchor."""
    st.theta = x[2] - rpsi
    st.cos_theta, st.sin_theta = c, s = math.cos(st.theta), math.sin(st.theta)
    st.bx, st.by = x[0] - (c * rx - s * ry), x[1] - (s * rx + c * ry)
    st.t_k, st.pk_x, st.pk_y = t, x[0], x[1]
    st.P[:, :] = P


# ---------------------------------------------------------------- the filter
@_jit
def _propagate(st, c, t_m, ex, ey, cs, sn, out):
    """out = covariance of the estimate at t_m (position ex, ey; heading cos cs, sin sn) from the one
    at the last update (closed form over the gap)."""
    dt = t_m - st.t_k
    dx, dy = ex - st.pk_x, ey - st.pk_y
    # a heading error at t_k displaces the pose at t_m by the travelled vector turned by 90 deg
    q_pos = c.pos_noise_m2ps * dt + (c.speed_scale_std**2) * (dx * dx + dy * dy)
    v, r = abs(st.v), abs(st.r)
    vy_std = c.sideslip_per_yaw_rate_m * r + c.sideslip_per_lat_accel_s2pm * v * v * r
    propagate_cov(st.P, dx, dy, q_pos, c.yaw_noise_rad2ps * dt, (vy_std * dt) ** 2, cs, sn, out)


@_jit
def _gate(st, c, P, nux, nuy, a, b, var_e, var_n, cs, sn):
    """d^2 = nu^T S^-1 nu of an antenna-position innovation.

    S = H P H^T + R + R_t with H = [[1, 0, a], [0, 1, b]] (a, b: the lever arm's d/dpsi),
    R = diag(var_e, var_n) and R_t = (v timing_std_s)^2 u u^T, u = (cs, sn) the heading."""
    vt2 = (st.v * c.timing_std_s) ** 2
    s11 = P[0, 0] + 2.0 * a * P[0, 2] + a * a * P[2, 2] + var_e + vt2 * cs * cs
    s22 = P[1, 1] + 2.0 * b * P[1, 2] + b * b * P[2, 2] + var_n + vt2 * sn * sn
    s12 = P[0, 1] + b * P[0, 2] + a * P[1, 2] + a * b * P[2, 2] + vt2 * cs * sn
    det = s11 * s22 - s12 * s12
    return (s22 * nux * nux - 2.0 * s12 * nux * nuy + s11 * nuy * nuy) / det


@_jit
def _same_key(a, b):
    for j in range(KEY_FIELDS):
        if not (a[j] == b[j] or (math.isnan(a[j]) and math.isnan(b[j]))):
            return False
    return True


@_jit
def _epoch_advances(st, c, g):
    """The epoch check (gate 1): True if the fix's UTC is past the last fix's."""
    if not g.has_utc:
        st.rejected_no_utc += 1
        return False
    sec, rx = g.utc_s, g.fix_rx_s
    d = _utc_step_s(st.utc_s, sec) if st.has_utc else math.inf
    if d > _UTC_RESOLUTION_S / 2:  # a new epoch
        st.has_utc, st.utc_s, st.utc_first_rx, st.stuck = True, sec, rx, False
        st.fix_key[:] = g.key
        return True
    if d >= -_UTC_RESOLUTION_S / 2:  # the same epoch again
        if _same_key(g.key, st.fix_key):
            st.rejected_utc_repeated += 1
        else:
            st.rejected_utc_stale += 1
        held = rx - st.utc_first_rx
        if held >= c.stuck_after_s:
            st.stuck, st.stuck_utc_s, st.stuck_held_s = True, sec, held
        return False
    st.rejected_utc_backwards += 1
    st.latch, st.latch_a, st.latch_b = R_GNSS_TIME_BACK, sec, -d
    st.has_utc, st.utc_s, st.utc_first_rx, st.stuck = True, sec, rx, False  # the new time line
    st.fix_key[:] = g.key
    return False


@_jit
def _quality_ok(c, quality):
    return 0 <= quality < 63 and (c.accepted_qualities >> quality) & 1 == 1


@_jit
def _initialise(st, h, c, g, t_m, rx, ry, rpsi, std_e, std_n, has_hdg, hdg_psi, why, w):
    Pm, xv = w[0], w[4, 0]
    if has_hdg:
        psi, psi_var = hdg_psi, c.heading_std_rad**2
    elif (g.course and g.speed_mps >= c.course_init_min_speed_mps
          and abs(g.course_rx_s - st.last_fix_rx) <= c.pairing_window_s):
        psi, psi_var = g.course_psi_rad, c.course_init_std_rad**2
    elif st.initialised:  # re-initialisation: keep the dead-reckoned heading
        ex, ey, psi = _estimate(st, rx, ry, rpsi)
        _propagate(st, c, t_m, ex, ey, math.cos(psi), math.sin(psi), Pm)
        psi_var = Pm[2, 2]
    else:
        st.waiting_heading += 1  # no heading to start from yet: wait for HDT or motion
        return False
    lf, ll = c.antenna_forward_m, c.antenna_left_m
    cs, sn = math.cos(psi), math.sin(psi)
    xv[0], xv[1], xv[2] = g.x_m - (cs * lf - sn * ll), g.y_m - (sn * lf + cs * ll), psi
    Pm[:, :] = 0.0
    Pm[0, 0], Pm[1, 1], Pm[2, 2] = std_e**2, std_n**2, psi_var
    _anchor(st, t_m, rx, ry, rpsi, xv, Pm)
    st.initialised = True
    st.consecutive_rejections = 0
    st.latch = 0
    st.fixes_fused += 1
    if why == _TIME_BACK:
        st.reinit_time_back += 1
    elif why == _INCONSISTENT:
        st.reinit_inconsistent += 1
    elif why == _OUTAGE:
        st.reinit_outage += 1
    elif why == _REJECTIONS:
        st.reinit_rejections += 1
    if why != _INIT:
        st.reinitialisations += 1
    return True


@_jit
def _on_fix(st, h, c, g, w):
    """Gates 2-3 and the update (or a re-initialisation) for a fix of a new epoch."""
    t_m = g.fix_t_meas_s
    st.latest_quality, st.latest_quality_ok, st.latest_quality_t = g.quality, _quality_ok(c, g.quality), t_m
    if not (st.latest_quality_ok and g.has_position):
        st.rejected_quality += 1
        return False
    ok, rx, ry, rpsi = _raw_at(st, h, t_m)
    if not ok or t_m <= st.t_k:
        st.rejected_stale += 1
        return False
    std_e = max(g.std_e_m, c.min_pos_std_m) if math.isfinite(g.std_e_m) else c.pos_std_m
    std_n = max(g.std_n_m, c.min_pos_std_m) if math.isfinite(g.std_n_m) else c.pos_std_m
    has_hdg = g.heading and abs(g.heading_rx_s - g.fix_rx_s) <= c.pairing_window_s
    if has_hdg:
        st.last_heading_rx = max(st.last_heading_rx, g.heading_rx_s)

    why = -1
    if not st.initialised:
        why = _INIT
    elif st.engaged:  # never re-initialise under the controller: the latch disengages first
        if st.latch != 0:
            return False
    elif st.latch != 0:
        why = _TIME_BACK if st.latch == R_GNSS_TIME_BACK else _INCONSISTENT
    elif t_m - st.t_k > c.reinit_after_outage_s:
        why = _OUTAGE
    elif st.consecutive_rejections >= c.reinit_after_rejections:
        why = _REJECTIONS
    if why >= 0:
        return _initialise(st, h, c, g, t_m, rx, ry, rpsi, std_e, std_n, has_hdg, g.heading_psi_rad, why, w)

    # predict the estimate and its covariance to t_m
    Pm, H, innov, var, xv = w[0], w[1], w[2, 0], w[3, 0], w[4, 0]
    ex, ey, epsi = _estimate(st, rx, ry, rpsi)
    cs, sn = math.cos(epsi), math.sin(epsi)
    _propagate(st, c, t_m, ex, ey, cs, sn, Pm)
    lf, ll = c.antenna_forward_m, c.antenna_left_m
    nux, nuy = g.x_m - (ex + cs * lf - sn * ll), g.y_m - (ey + sn * lf + cs * ll)
    a, b = -sn * lf - cs * ll, cs * lf - sn * ll
    d2 = _gate(st, c, Pm, nux, nuy, a, b, std_e**2, std_n**2, cs, sn)
    across = cs * nuy - sn * nux
    if abs(across) > c.gate_m or d2 > c.gate_chi2:
        st.rejected_jump += 1
        st.consecutive_rejections += 1
        if st.engaged and st.consecutive_rejections >= c.reinit_after_rejections:
            st.reinit_deferred += 1
            dist = math.hypot(nux, nuy)
            # the gate's radius along nu: the chi-square bound's, or gate_m's across the heading
            radius = math.sqrt(c.gate_chi2 * (nux * nux + nuy * nuy) / d2) if d2 > 0.0 else math.inf
            st.latch, st.latch_a, st.latch_b = R_GNSS_INCONSISTENT, dist, st.consecutive_rejections
            st.latch_c = min(radius, c.gate_m * dist / max(abs(across), 1e-9))
        return False
    st.consecutive_rejections = 0
    st.nis_max = max(st.nis_max, d2)
    H[:, :] = 0.0
    H[0, 0], H[0, 2], H[1, 1], H[1, 2] = 1.0, a, 1.0, b
    innov[0], innov[1], var[0], var[1] = nux, nuy, std_e**2, std_n**2
    m = 2
    if has_hdg:  # the epoch's HDT in the same update
        nu_psi = wrap_pi(g.heading_psi_rad - epsi)
        if abs(nu_psi) <= c.gate_heading_rad:
            H[2, 2], innov[2], var[2] = 1.0, nu_psi, c.heading_std_rad**2
            m = 3
            st.headings_fused += 1
        else:
            st.rejected_heading += 1
    xv[0], xv[1], xv[2] = ex, ey, epsi
    kalman_update(xv, Pm, H[:m], innov[:m], var[:m])
    _anchor(st, t_m, rx, ry, rpsi, xv, Pm)
    st.fixes_fused += 1
    return True


@_jit
def _fuse_heading(st, h, c, t_m, psi_meas, w):
    """A heading alone (HDT of an epoch fused earlier or without its fix), at its measurement time."""
    if t_m < st.t_k - c.pairing_window_s:
        st.rejected_stale += 1
        return
    t_m = max(t_m, st.t_k)
    ok, rx, ry, rpsi = _raw_at(st, h, t_m)
    if not ok:
        st.rejected_stale += 1
        return
    Pm, H, innov, var, xv = w[0], w[1], w[2, 0], w[3, 0], w[4, 0]
    ex, ey, epsi = _estimate(st, rx, ry, rpsi)
    if t_m > st.t_k:
        _propagate(st, c, t_m, ex, ey, math.cos(epsi), math.sin(epsi), Pm)
    else:
        Pm[:, :] = st.P
    nu = wrap_pi(psi_meas - epsi)
    if abs(nu) > c.gate_heading_rad:
        st.rejected_heading += 1
        return
    H[0, 0], H[0, 1], H[0, 2], innov[0], var[0] = 0.0, 0.0, 1.0, nu, c.heading_std_rad**2
    xv[0], xv[1], xv[2] = ex, ey, epsi
    kalman_update(xv, Pm, H[:1], innov[:1], var[:1])
    _anchor(st, t_m, rx, ry, rpsi, xv, Pm)
    st.headings_fused += 1


@_jit
def _gnss_one(st, h, c, g, w):
    """One vehicle's GNSS solution of the cycle: the fix (gates, update), then a heading of its own."""
    fused = False
    if g.fix and g.fix_rx_s > st.last_fix_rx:
        st.last_fix_rx = g.fix_rx_s
        st.fixes_received += 1
        if _epoch_advances(st, c, g):
            fused = _on_fix(st, h, c, g, w)
        else:
            st.epoch_rejected_rx = g.fix_rx_s
    if g.heading and g.heading_rx_s > st.last_heading_rx:
        if (abs(g.heading_rx_s - st.epoch_rejected_rx) <= c.pairing_window_s
                or st.stuck or st.latch != 0):
            st.last_heading_rx = g.heading_rx_s  # dropped with its epoch / while the GNSS is suspect
        elif st.initialised:
            st.last_heading_rx = g.heading_rx_s
            _fuse_heading(st, h, c, g.heading_t_meas_s, g.heading_psi_rad, w)
        elif g.fix and abs(g.heading_rx_s - g.fix_rx_s) <= c.pairing_window_s:
            # the fix came a cycle before its epoch's HDT: start from both now
            st.last_heading_rx = g.heading_rx_s
            fused = _on_fix(st, h, c, g, w)
    return fused


# ---------------------------------------------------------------- batch entry points
@_jit
def odometry_batch(state, hist, cfg, t, v, r):
    """odometry_step for every vehicle; returns the longest history."""
    longest, c = 0, cfg[0]
    for i in range(state.shape[0]):
        longest = max(longest, _odometry(state[i], hist[i], c, t[i], v[i], r[i]))
    return longest


@_jit
def gnss_batch(state, hist, cfg, gnss, fused):
    """Each vehicle's GNSS solution of the cycle; fused[i] True where a fix was fused."""
    w = np.empty((5, 3, 3))  # scratch: prior P, H, innovations, variances, the state vector
    c = cfg[0]
    for i in range(state.shape[0]):
        fused[i] = _gnss_one(state[i], hist[i], c, gnss[i], w)


@_jit
def _fill_gnss(g, row):
    """g (a GNSS_DTYPE record) from ``row``: its fields in order as floats (the key's KEY_FIELDS
    in place; flags 0/1, the quality integral)."""
    g.fix, g.fix_rx_s, g.fix_t_meas_s, g.has_utc, g.utc_s = row[0] != 0.0, row[1], row[2], row[3] != 0.0, row[4]
    for j in range(KEY_FIELDS):
        g.key[j] = row[5 + j]
    k = 5 + KEY_FIELDS
    g.quality, g.has_position, g.x_m, g.y_m = np.int64(row[k]), row[k + 1] != 0.0, row[k + 2], row[k + 3]
    g.std_e_m, g.std_n_m = row[k + 4], row[k + 5]
    g.heading, g.heading_rx_s, g.heading_t_meas_s, g.heading_psi_rad = (row[k + 6] != 0.0, row[k + 7], row[k + 8],
                                                                        row[k + 9])
    g.course, g.course_rx_s, g.speed_mps, g.course_psi_rad = row[k + 10] != 0.0, row[k + 11], row[k + 12], row[k + 13]


@_jit
def gnss_step(state, hist, cfg, gnss, i, row):
    """Vehicle i's GNSS solution of the cycle: ``row`` (_fill_gnss's form; empty: gnss[i] as it
    stands) written into gnss[i] and kept, then fused as gnss_batch does; True if a fix was fused."""
    g = gnss[i]
    if row.shape[0] > 0:
        _fill_gnss(g, row)
    w = np.empty((5, 3, 3))  # scratch, as gnss_batch's
    return _gnss_one(state[i], hist[i], cfg[0], g, w)


@_jit
def cycle_step(state, hist, cfg, i, has_odometry, t_odo, v, r, engaged, gnss, row, t):
    """One cycle of vehicle i in one call (the car's N = 1 case: each compiled call from Python
    costs more than these steps' arithmetic): odometry_step (if ``has_odometry``), the engaged flag,
    the GNSS solution (``row``: _fill_gnss's form, written into gnss[i] and kept; empty: gnss[i] as
    it stands) fused as gnss_batch does, then pose_one at t. Returns (history length: the caller
    grows the buffer once it is full, fused, then pose_one's tuple)."""
    st, h, c = state[i], hist[i], cfg[0]
    longest = _odometry(st, h, c, t_odo, v, r) if has_odometry else st.hist_len
    st.engaged = engaged
    fused = gnss_step(state, hist, cfg, gnss, i, row)
    x, y, psi, v_est, r_est, reason, quality, age = _pose(st, h, c, t)
    return longest, fused, x, y, psi, v_est, r_est, reason, quality, age


@_jit
def _pose(st, h, c, t):
    ok, rx, ry, rpsi = _raw_at(st, h, t)
    if not st.initialised or not ok:
        return math.nan, math.nan, math.nan, st.v, st.r, R_NOT_INITIALISED, st.latest_quality, math.inf
    x, y, psi = _estimate(st, rx, ry, rpsi)
    age = t - st.t_k
    if t - st.odo_t > c.max_odometry_age_s:
        reason = R_ODOMETRY_TIMEOUT
    elif st.latch != 0:
        reason = st.latch
    elif st.stuck:
        reason = R_GNSS_STUCK
    elif not st.latest_quality_ok and t - st.latest_quality_t <= c.max_dead_reckoning_s:
        reason = R_FIX_QUALITY
    elif age > c.max_dead_reckoning_s:
        reason = R_GNSS_TIMEOUT
    else:
        reason = R_OK
    return x, y, wrap_pi(psi), st.v, st.r, reason, st.latest_quality, age


@_jit
def pose_one(state, hist, cfg, i, t):
    """Vehicle i's pose predicted to t: (x, y, psi, v, r, reason code, fix quality, age)."""
    return _pose(state[i], hist[i], cfg[0], t)


@_jit
def pose_batch(state, hist, cfg, t, out, reason, quality):
    """pose_one for every vehicle at t[i]: out[:, i] = (x, y, psi, v, r, age); reason, quality (N,)."""
    c = cfg[0]
    for i in range(state.shape[0]):
        x, y, psi, v, r, why, q, age = _pose(state[i], hist[i], c, t[i])
        out[0, i], out[1, i], out[2, i], out[3, i], out[4, i], out[5, i] = x, y, psi, v, r, age
        reason[i], quality[i] = why, q


def warm_up(cfg: np.ndarray) -> None:
    """Compile (or load from numba's cache) every entry point now, on a throwaway vehicle: numba
    compiles at the first call, which must not be a cycle of the loop."""
    state, hist, t = initial_state(1), np.zeros((1, 4, 4)), np.zeros(1)
    odometry_step(state, hist, cfg, 0, 0.0, 0.0, 0.0)
    odometry_batch(state, hist, cfg, t, t, t)
    gnss_batch(state, hist, cfg, empty_gnss(1), np.zeros(1, dtype=np.bool_))
    gnss_step(state, hist, cfg, empty_gnss(1), 0, np.zeros(0))
    cycle_step(state, hist, cfg, 0, True, 0.0, 0.0, 0.0, False, empty_gnss(1), np.zeros(0), 0.0)
    pose_one(state, hist, cfg, 0, 0.0)
    pose_batch(state, hist, cfg, t, np.empty((6, 1)), np.empty(1, np.int64), np.empty(1, np.int64))
