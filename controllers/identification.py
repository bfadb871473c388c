"""Vehicle identification from a drive's signals (issue #14 item 4): arrays in, parameters out.

Three independent fits, each a ``scipy.optimize.least_squares`` output-error fit whose 1-sigma
uncertainties come from the Jacobian, sigma^2 (J^T J)^-1, with sigma^2 the residual variance times
the residuals' integrated autocorrelation time (free-run residuals are coloured, so the white-noise
formula alone would claim too much):

- the EPS: commanded to measured steering-wheel angle as a transport delay and a first-order
  lead-lag, the PD of §5.1.1 on Eq. 6's column (``eps_response``), fitted in the time domain on a
  drive with the identification chirp (``EPS_BAND_HZ``). A delay with a plain first-order lag, the
  model before, cannot be this EPS: the PD's derivative of the 20 Hz request makes the column
  follow a ramp between commands, half a period late below ~0.6 Hz (its lag's corner, K_llp/K_lld)
  and a whole period late above, so on a slalom a 30 ms delay came out as 11 ms and a 30 ms lag;
- the lateral dynamics: the linear single-track model (Eq. 7's rows 2 and 4, written in body
  coordinates v_y, r: the same matrices, ``linear_model.generator_terms``) driven by the measured
  steering-wheel angle minus a constant offset, divided by the steering ratio, and the measured
  speed, fitted to the IMU's yaw rate and lateral acceleration: C_f, C_r, the offset and (when
  ``fit_ratio``) the steering ratio; mass, yaw inertia and l_f, l_r stay as given (a weighbridge
  measures them; with them fixed C_f and C_r are what sets both the understeer gradient and the
  yaw damping, so they are the parameters the controllers' model needs); the tyres' forces lag
  over a fitted relaxation length, and a planned steering excitation (the chirp) is left out;
- the GNSS latency: the time shift that best lays the GNSS fixes onto the dead-reckoned track of
  wheel speed, yaw rate and the fitted model's side slip, at the antenna's lever arm.

``predict_path_errors`` is the held-out check: Eq. 7 (``linear_model.discretize``) run free from the
logged state, driven by the logged steering, speed and path curvature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.integrate
import scipy.linalg
import scipy.optimize
import scipy.signal

from controllers.elementwise import kernel
from controllers.linear_model import discretize, generator
from controllers.plant_params import EpsDelay, SteeringOffset
from controllers.vehicle_params import PLAUSIBLE_RANGES, VehicleParams

EPS_GRID_S = 0.001
"""Time step on which the EPS model is simulated: the delay resolves to a fraction of it."""


class ExcitationError(ValueError):
    """The signals do not excite what a fit needs (the message says what to drive)."""


@dataclass(frozen=True)
class Estimate:
    """One fitted parameter: value and 1-sigma uncertainty, in the unit its name states."""

    name: str
    value: float
    sigma: float


@dataclass(frozen=True)
class FitResult:
    estimates: tuple[Estimate, ...]
    rms: dict[str, float]
    """Fit residual RMS per output channel, in the channel's unit."""

    def value(self, name: str) -> float:
        return next(e.value for e in self.estimates if e.name == name)


def _covariance_sigmas(jac: np.ndarray, resid: np.ndarray, n_channels: int = 1) -> np.ndarray:
    """1-sigma of each parameter: residual variance, inflated by the residuals' integrated
    autocorrelation time (per channel, residuals concatenated channel by channel), times (J^T J)^-1."""
    n = resid.size
    dof = max(n - jac.shape[1], 1)
    s2 = float(resid @ resid) / dof
    tau = 1.0
    for part in np.array_split(resid, n_channels):
        tau = max(tau, _autocorrelation_time(part))
    cov = np.linalg.pinv(jac.T @ jac) * s2 * tau
    return np.sqrt(np.maximum(np.diag(cov), 0.0))


def _autocorrelation_time(x: np.ndarray) -> float:
    """1 + 2 sum of the autocorrelation up to its first non-positive lag (the number of samples one
    independent sample is worth)."""
    x = x - x.mean()
    var = float(x @ x)
    if x.size < 4 or var == 0.0:
        return 1.0
    f = np.fft.rfft(x, 2 * x.size)
    acf = np.fft.irfft(f * np.conj(f))[: x.size] / var
    neg = np.flatnonzero(acf[1:] <= 0.0)
    k = int(neg[0]) + 1 if neg.size else x.size
    return float(1.0 + 2.0 * acf[1:k].sum())


# ------------------------------------------------------------------ EPS


EPS_BAND_HZ = (1.5, 5.0)
"""Where the EPS fit needs the command to move: above ~1.5 Hz a delay and a lag of tens of ms differ
in phase and amplitude by more than the noise (below, both are a phase shift of omega times their
sum); 5 Hz is half the command's Nyquist rate."""
EPS_MIN_BAND_RMS_RAD = 0.01
"""The least RMS [rad] of the command in ``EPS_BAND_HZ`` over the best ``EPS_BAND_WINDOW_S`` window:
the identification chirp gives ~0.05 there, a slalom or a T-trajectory ~0.002 (measured)."""
EPS_BAND_WINDOW_S = 2.0


def eps_response(t_cmd_s: np.ndarray, cmd_rad: np.ndarray, t_out_s: np.ndarray, delay_s: float,
                 time_constant_s: float, rate_gain: float, period_s: float) -> np.ndarray:
    """The EPS model at t_out: a transport delay ``delay_s``, then the column's first-order PD lead-lag
    (the §5.1.1 PD behind Eq. 6 with the column's inertia neglected, its pole at 0.2 ms):

        tau theta' = (ref - theta) + rate_gain tau ref',   i.e.  theta / ref = (1 + rate_gain tau s) / (1 + tau s),

    with ``ref`` each command held from its time (zero-order hold) and ``ref'`` its backward
    difference over the command period ``period_s``, held for one period (what a PD with a
    derivative on its reference gets from a 20 Hz angle request). tau = (K_lld + B_u) / K_llp and
    rate_gain = K_lld / (K_lld + B_u) for the simulated column; rate_gain 0 is a plain first-order
    lag, 1 a PD whose reference derivative cancels its lag. The state starts at the first command."""
    grid = np.arange(t_cmd_s[0], t_out_s[-1] + EPS_GRID_S, EPS_GRID_S)
    idx = np.clip(np.searchsorted(t_cmd_s, grid, side="right") - 1, 0, len(cmd_rad) - 1)
    held = cmd_rad[idx]
    rate = np.diff(cmd_rad, prepend=cmd_rad[0]) / period_s
    u = held + rate_gain * time_constant_s * np.where(grid - t_cmd_s[idx] < period_s - 1e-9, rate[idx], 0.0)
    a = math.exp(-EPS_GRID_S / max(time_constant_s, 1e-6))
    # exact ZOH: the input held over [g_n, g_n+1] sets the state at g_n+1 (b = [0, 1 - a]; a b = [1 - a]
    # would run a grid step early, a delay bias of 1 ms), from rest at the first command
    y, _ = scipy.signal.lfilter([0.0, 1.0 - a], [1.0, -a], u, zi=[held[0]])
    return np.interp(t_out_s - delay_s, grid, y)


def band_rms(t_s: np.ndarray, x: np.ndarray, band_hz: tuple[float, float] = EPS_BAND_HZ,
             window_s: float = EPS_BAND_WINDOW_S) -> float:
    """The largest RMS of ``x`` (uniformly sampled at ``t_s``) band-passed to ``band_hz``, over a
    window of ``window_s`` [x's unit]: how much a drive moved the steering where the EPS fit needs it."""
    dt = float(np.median(np.diff(t_s)))
    n = int(round(window_s / dt))
    if x.size < max(n, 30) or not dt > 0.0:
        return 0.0
    nyq = 0.5 / dt
    sos = scipy.signal.butter(2, [band_hz[0] / nyq, min(band_hz[1] / nyq, 0.99)], btype="band", output="sos")
    y = scipy.signal.sosfiltfilt(sos, x - x.mean())
    power = np.convolve(y * y, np.ones(n) / n, mode="valid")
    return float(np.sqrt(power.max()))


def fit_eps(t_cmd_s: np.ndarray, cmd_rad: np.ndarray, t_meas_s: np.ndarray, meas_rad: np.ndarray,
            use: np.ndarray, min_excitation_rad: float = 0.02) -> FitResult:
    """Transport delay [s], time constant [s] and rate gain of ``eps_response`` from the commanded to
    the measured steering-wheel angle, on the samples ``use`` (the EPS following the command:
    engaged), in the time domain (output error). The command must move in ``EPS_BAND_HZ``
    (ExcitationError otherwise): below it the delay and the lag trade against each other."""
    if not use.any() or np.ptp(meas_rad[use]) < min_excitation_rad:
        raise ExcitationError(f"no engaged steering motion above {min_excitation_rad} rad (the EPS response "
                              "needs the stack steering): drive a chirp/curves engaged")
    t_use = t_meas_s[use]
    cmd_on = (t_cmd_s >= t_use[0]) & (t_cmd_s <= t_use[-1])
    band = band_rms(t_cmd_s[cmd_on], cmd_rad[cmd_on])
    if band < EPS_MIN_BAND_RMS_RAD:
        lo, hi = EPS_BAND_HZ
        raise ExcitationError(f"the engaged steering commands have {band:.3g} rad RMS between {lo:g} and {hi:g} Hz "
                              f"(at least {EPS_MIN_BAND_RMS_RAD:g} needed to tell the EPS's delay from its lag): "
                              "drive a chirp/curves: the identification manoeuvre's chirp "
                              "(latctl identify --manoeuvre)")
    period = float(np.median(np.diff(t_cmd_s)))

    def resid(p: np.ndarray) -> np.ndarray:
        return (eps_response(t_cmd_s, cmd_rad, t_meas_s, p[0], p[1], p[2], period) - meas_rad)[use]

    best = min(((d, tc, g) for d in (0.005, 0.02, 0.05, 0.1) for tc in (0.005, 0.03, 0.1, 0.3) for g in (0.0, 1.0)),
               key=lambda p: float(np.sum(resid(np.array(p)) ** 2)))
    sol = scipy.optimize.least_squares(resid, np.array(best), bounds=([0.0, 1e-4, 0.0], [0.5, 2.0, 1.5]),
                                       diff_step=1e-3, x_scale=[0.01, 0.01, 0.1])
    sig = _covariance_sigmas(sol.jac, sol.fun)
    return FitResult((Estimate("eps_delay_s", float(sol.x[0]), float(sig[0])),
                      Estimate("eps_time_constant_s", float(sol.x[1]), float(sig[1])),
                      Estimate("eps_rate_gain", float(sol.x[2]), float(sig[2]))),
                     {"sw_angle_rad": float(np.sqrt(np.mean(sol.fun ** 2)))})


# ------------------------------------------------------------------ lateral dynamics


@kernel
def _gauss_jordan(aug: np.ndarray) -> None:
    """Reduce ``aug`` = [M | R] (n x n+k) in place to [I | M^-1 R], partial pivoting (no allocation:
    LAPACK's call overhead per 10 ms sample was most of a fit's time)."""
    n = aug.shape[0]
    for col in range(n):
        piv = col
        for i in range(col + 1, n):
            if abs(aug[i, col]) > abs(aug[piv, col]):
                piv = i
        if piv != col:
            for j in range(aug.shape[1]):
                aug[col, j], aug[piv, j] = aug[piv, j], aug[col, j]
        inv = 1.0 / aug[col, col]
        for j in range(aug.shape[1]):
            aug[col, j] *= inv
        for i in range(n):
            if i != col and aug[i, col] != 0.0:
                f = aug[i, col]
                for j in range(aug.shape[1]):
                    aug[i, j] -= f * aug[col, j]


@kernel
def _simulate_body(dt: np.ndarray, v: np.ndarray, delta: np.ndarray, r0: np.ndarray, start: np.ndarray,
                   p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Body-frame single track (v_y, r) with each axle's lateral force lagging its linear value over
    the tyres' relaxation length sigma (dF/dt = (F_ss - F) v / sigma, as sim.vehicle_kernels'
    tyre_relaxation), trapezoidal steps (substeps of at most half the force's time constant); state
    reset to (0, r0, forces at rest) where ``start``. p = [2 C_f / m, 2 C_r / m, l_f, l_r, m / I_z,
    sigma [m], g_bank]: Eq. 7's single track (``linear_model.generator_terms``: at sigma = 0 its
    matrices) on a road whose lateral gravity is g_bank = g sin(phi) (the bank, positive where the
    road falls to the right: sim.road's sign). Returns v_y, r and a_y, the accelerometer's: the
    tyres' lateral force over the mass (dv_y/dt + v r + g_bank)."""
    n = v.size
    vy = np.zeros(n)
    r = np.zeros(n)
    ay = np.zeros(n)
    kf, kr, lf, lr, m_iz, sigma, bank = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    s1, s2 = kf * lf - kr * lr, kf * lf * lf + kr * lr * lr
    ff, fr = 0.0, 0.0  # the axles' forces over the mass [m/s^2]
    aug = np.zeros((4, 9))  # [I - h/2 A | I + h/2 A | h c]
    x = np.zeros(4)
    for k in range(n):
        if start[k]:
            vy[k], r[k] = 0.0, r0[k]
            ff = kf * (delta[k] - lf * r0[k] / v[k])
            fr = kr * lr * r0[k] / v[k]
        elif sigma > 0.0:  # x = [v_y, r, F_f/m, F_r/m]; dx/dt = A x + c
            vm = 0.5 * (v[k] + v[k - 1])
            u = 0.5 * (delta[k] + delta[k - 1])
            w = vm / sigma
            n_sub = max(1, int(math.ceil(dt[k] * w / 0.5)))
            hh = 0.5 * dt[k] / n_sub
            aug[:, :] = 0.0
            ent = ((0, 1, -vm), (0, 2, 1.0), (0, 3, 1.0), (1, 2, m_iz * lf), (1, 3, -m_iz * lr),
                   (2, 0, -w * kf / vm), (2, 1, -w * kf * lf / vm), (2, 2, -w),
                   (3, 0, -w * kr / vm), (3, 1, w * kr * lr / vm), (3, 3, -w))
            for i, j, val in ent:
                aug[i, j] = -hh * val
                aug[i, 4 + j] = hh * val
            for i in range(4):
                aug[i, i] += 1.0
                aug[i, 4 + i] += 1.0
            aug[0, 8], aug[2, 8] = -2.0 * hh * bank, 2.0 * hh * w * kf * u
            _gauss_jordan(aug)
            x[0], x[1], x[2], x[3] = vy[k - 1], r[k - 1], ff, fr
            for _ in range(n_sub):
                x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
                for i in range(4):
                    x[i] = aug[i, 4] * x0 + aug[i, 5] * x1 + aug[i, 6] * x2 + aug[i, 7] * x3 + aug[i, 8]
            vy[k], r[k], ff, fr = x[0], x[1], x[2], x[3]
        else:  # forces algebraic: (I - h/2 A) x1 = (I + h/2 A) x0 + h b u, A of Eq. 7 at the mean speed
            h = dt[k]
            vm = 0.5 * (v[k] + v[k - 1])
            a11, a12 = -(kf + kr) / vm, -s1 / vm - vm
            a21, a22 = -m_iz * s1 / vm, -m_iz * s2 / vm
            u = 0.5 * (delta[k] + delta[k - 1])
            rhs0 = vy[k - 1] + 0.5 * h * (a11 * vy[k - 1] + a12 * r[k - 1]) + h * (kf * u - bank)
            rhs1 = r[k - 1] + 0.5 * h * (a21 * vy[k - 1] + a22 * r[k - 1]) + h * m_iz * lf * kf * u
            m00, m01, m10, m11 = 1.0 - 0.5 * h * a11, -0.5 * h * a12, -0.5 * h * a21, 1.0 - 0.5 * h * a22
            det = m00 * m11 - m01 * m10
            vy[k] = (m11 * rhs0 - m01 * rhs1) / det
            r[k] = (m00 * rhs1 - m10 * rhs0) / det
            ff = kf * (delta[k] - (vy[k] + lf * r[k]) / v[k])
            fr = -kr * (vy[k] - lr * r[k]) / v[k]
        ay[k] = ff + fr
    return vy, r, ay


def _body_terms(vehicle: VehicleParams) -> np.ndarray:
    """[2 C_f / m, 2 C_r / m, l_f, l_r, m / I_z]: the single track of Eq. 7 (``generator_terms``' axle
    stiffnesses: 2 tyres each)."""
    m = vehicle.mass_kg
    return np.array([2.0 * vehicle.cornering_stiffness_front_npr / m, 2.0 * vehicle.cornering_stiffness_rear_npr / m,
                     vehicle.cog_to_front_m, vehicle.cog_to_rear_m, m / vehicle.yaw_inertia_kgm2])


@dataclass(frozen=True)
class LateralSignals:
    """The lateral fit's inputs on one time grid (the IMU's): time [s], speed [m/s], measured
    steering-wheel angle [rad], yaw rate [rad/s], lateral acceleration [m/s^2], and ``use``: the
    samples to fit (speed above the model's floor)."""

    t_s: np.ndarray
    v_mps: np.ndarray
    sw_angle_rad: np.ndarray
    yaw_rate_radps: np.ndarray
    accel_lat_mps2: np.ndarray
    use: np.ndarray

    def part(self, mask: np.ndarray) -> LateralSignals:
        return LateralSignals(self.t_s, self.v_mps, self.sw_angle_rad, self.yaw_rate_radps,
                              self.accel_lat_mps2, self.use & mask)


def simulate_lateral(sig: LateralSignals, vehicle: VehicleParams, offset_rad: float, delay_s: float = 0.0,
                     bank_mps2: float = 0.0, relaxation_m: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Free run of the body-frame model over ``sig.use`` (restarted at each span's start from the
    measured yaw rate), the measured angle plus ``offset_rad`` (the road wheels stand at (measured +
    offset) / R_S: [plant.steering_offset]'s convention) reaching the tyres ``delay_s`` later, the
    tyres' forces lagging over ``relaxation_m``, on a road whose bank pulls with ``bank_mps2`` = g
    sin(phi) to the right: v_y [m/s], r [rad/s], a_y [m/s^2] (NaN outside ``use``)."""
    use = sig.use
    start = use & ~np.concatenate(([False], use[:-1]))
    dt = np.diff(sig.t_s, prepend=sig.t_s[0])
    v = np.where(use, sig.v_mps, 1.0)
    sw = np.interp(sig.t_s - delay_s, sig.t_s, sig.sw_angle_rad) if delay_s else sig.sw_angle_rad
    delta = (sw + offset_rad) / vehicle.steering_ratio
    vy, r, ay = _simulate_body(dt, v, delta, sig.yaw_rate_radps, start,
                               np.append(_body_terms(vehicle), [relaxation_m, bank_mps2]))
    nan = np.where(use, 1.0, np.nan)
    return vy * nan, r * nan, ay * nan


LATERAL_PARAMS = ("cornering_stiffness_front_npr", "cornering_stiffness_rear_npr", "steering_offset_rad",
                  "yaw_rate_bias_radps", "steering_delay_s", "bank_accel_mps2", "relaxation_length_m", "steering_ratio")
"""In this order; the steering ratio last (it is optional). The road's constant lateral gravity
(crossfall, g sin(phi)) is fitted beside the steering offset: both hold the car on a straight with
the wheels off centre, but an offset makes no lateral force and a crossfall does (the accelerometer
sees the tyres' force against it): left out, a 2 % crossfall was taken for a -31 mrad offset and
+15-19 % on C_f, C_r and the ratio. The gyro's bias is fitted beside the
steering offset because a yaw-rate bias alone would show as an offset (r = v delta / (L + K v^2));
the lateral acceleration, which the bias does not touch, tells the two apart. The delay from the
measured angle to the tyres' force (sensor timing, tyre relaxation) is fitted because a lag the
model lacks is otherwise taken for softer tyres: 5 ms unmodelled cost 3-5 % of C_f and C_r in
tests (the simulator holds the steering over its 10 ms step). The tyres' relaxation length is
fitted beside it (a lag of sigma / v, so the two speeds of the slalom tell it from a delay): left
out, the realistic plant's 0.5 m (50 ms at 10 m/s) cost up to -8 % on the ratio and -13 % on C_f."""


def fit_lateral(sig: LateralSignals, vehicle: VehicleParams, fit_ratio: bool = True,
                min_sw_excitation_rad: float = 0.02, min_speed_mps: float = 5.0) -> tuple[FitResult, VehicleParams]:
    """C_f, C_r [N/rad per tyre], the steering-wheel angle offset [rad], the gyro's bias [rad/s], the
    steering-to-tyre delay [s], the road's lateral gravity [m/s^2], the tyres' relaxation length [m]
    and (``fit_ratio``) the steering ratio, from the IMU's yaw rate and
    lateral acceleration; ``vehicle`` gives everything else and the start. Each channel is weighted
    by its residual RMS (a second pass), so neither dominates by its unit. Returns the fit and
    ``vehicle`` with the fitted values."""
    use = sig.use
    if use.sum() < 200 or np.ptp(sig.sw_angle_rad[use]) < min_sw_excitation_rad \
            or np.percentile(np.abs(sig.yaw_rate_radps[use]), 90) < 0.02:
        raise ExcitationError(f"no steering excitation above {min_sw_excitation_rad} rad at speeds above "
                              f"{min_speed_mps:g} m/s: drive a chirp/curves")
    names = LATERAL_PARAMS if fit_ratio else LATERAL_PARAMS[:7]
    scale = np.array([vehicle.cornering_stiffness_front_npr, vehicle.cornering_stiffness_rear_npr, 0.01, 0.001,
                      0.01, 0.1, 0.1, vehicle.steering_ratio])[: len(names)]

    def car(p: np.ndarray) -> VehicleParams:
        ch = {"cornering_stiffness_front_npr": p[0] * scale[0], "cornering_stiffness_rear_npr": p[1] * scale[1]}
        if fit_ratio:
            ch["steering_ratio"] = p[7] * scale[7]
        return vehicle.with_(**ch)

    w = np.array([1.0 / 0.01, 1.0 / 0.1])  # first pass: 0.01 rad/s against 0.1 m/s^2

    def resid(p: np.ndarray) -> np.ndarray:
        _, r, ay = simulate_lateral(sig, car(p), p[2] * scale[2], p[4] * scale[4], p[5] * scale[5],
                                    p[6] * scale[6])
        r_meas = sig.yaw_rate_radps - p[3] * scale[3]
        return np.concatenate(((r - r_meas)[use] * w[0], (ay - sig.accel_lat_mps2)[use] * w[1]))

    p0 = np.ones(len(names))
    p0[2:4] = 0.0
    p0[4] = 0.5
    p0[5] = 0.0
    p0[6] = 3.0  # 0.3 m
    lo = np.array([0.2, 0.2, -10.0, -10.0, 0.0, -10.0, 0.2, 0.5])[: len(names)]  # sigma from 0.02 m
    hi = np.array([5.0, 5.0, 10.0, 10.0, 10.0, 10.0, 20.0, 2.0])[: len(names)]
    sol = scipy.optimize.least_squares(resid, p0, bounds=(lo, hi), x_scale=1.0)
    n = int(use.sum())
    w = w / np.array([np.sqrt(np.mean(sol.fun[:n] ** 2)), np.sqrt(np.mean(sol.fun[n:] ** 2))])
    sol = scipy.optimize.least_squares(resid, sol.x, bounds=(lo, hi), x_scale=1.0)
    sigmas = _covariance_sigmas(sol.jac, sol.fun, n_channels=2) * scale
    values = sol.x * scale
    fitted = car(sol.x)
    rms = {"yaw_rate_radps": float(np.sqrt(np.mean((sol.fun[:n] / w[0]) ** 2))),
           "accel_lat_mps2": float(np.sqrt(np.mean((sol.fun[n:] / w[1]) ** 2)))}
    return FitResult(tuple(Estimate(nm, float(v), float(s)) for nm, v, s in zip(names, values, sigmas, strict=True)),
                     rms), fitted


# ------------------------------------------------------------------ GNSS latency


def fit_gnss_latency(t_fix_s: np.ndarray, x_fix_m: np.ndarray, y_fix_m: np.ndarray, sig: LateralSignals,
                     side_slip_mps: np.ndarray, min_speed_mps: float = 5.0,
                     lever_arm_m: tuple[float, float] = (0.0, 0.0)) -> FitResult:
    """The GNSS latency [s]: fixes received at t carry the position of t - latency. The track is
    dead-reckoned from speed, yaw rate (with a constant gyro bias) and the model's side slip on the
    IMU grid, and moved to the antenna (``lever_arm_m``: forward, left of the CoG, as the vehicle
    TOML's [plant.gnss_lever_arm] tells the stack; an antenna 0.5 m behind the CoG left out read as
    +4..+10 ms); the fit lays it on the fixes received while the car moved, with one rotation and
    translation, the bias and a wheel-speed scale as nuisance parameters."""
    t = sig.t_s
    moving = np.interp(t_fix_s, t, sig.v_mps) > min_speed_mps
    if moving.sum() < 40:
        raise ExcitationError(f"fewer than 40 GNSS fixes at speeds above {min_speed_mps:g} m/s: "
                              "the GNSS latency needs a drive, not a standstill")
    vy = np.nan_to_num(side_slip_mps)

    def track(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        latency, theta0, x0, y0, bias, k = p
        psi = theta0 + _integral(sig.yaw_rate_radps - bias, t)
        vx = k * sig.v_mps
        fwd, left = lever_arm_m
        xe = x0 + _integral(vx * np.cos(psi) - vy * np.sin(psi), t) + fwd * np.cos(psi) - left * np.sin(psi)
        ye = y0 + _integral(vx * np.sin(psi) + vy * np.cos(psi), t) + fwd * np.sin(psi) + left * np.cos(psi)
        tq = t_fix_s[moving] - latency
        return np.interp(tq, t, xe), np.interp(tq, t, ye)

    def resid(p: np.ndarray) -> np.ndarray:
        xe, ye = track(p)
        return np.concatenate((xe - x_fix_m[moving], ye - y_fix_m[moving]))

    # start: the heading and position the first moving fixes give, latency 0
    i = np.flatnonzero(moving)[:10]
    heading = math.atan2(y_fix_m[i[-1]] - y_fix_m[i[0]], x_fix_m[i[-1]] - x_fix_m[i[0]])
    k0 = int(np.searchsorted(t, t_fix_s[i[0]]))
    psi_rel = float(_integral(sig.yaw_rate_radps, t)[min(k0, t.size - 1)])
    p = np.array([0.0, heading - psi_rel, 0.0, 0.0, 0.0, 1.0])
    xe, ye = track(p)
    p[2], p[3] = x_fix_m[i[0]] - xe[0], y_fix_m[i[0]] - ye[0]
    sol = scipy.optimize.least_squares(resid, p, x_scale=[0.01, 0.01, 1.0, 1.0, 0.001, 0.01])
    sig_p = _covariance_sigmas(sol.jac, sol.fun, n_channels=2)
    return FitResult((Estimate("gnss_latency_s", float(sol.x[0]), float(sig_p[0])),
                      Estimate("wheel_speed_scale", float(sol.x[5]), float(sig_p[5]))),
                     {"position_m": float(np.sqrt(np.mean(sol.fun ** 2)))})


def _integral(y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Trapezoidal running integral from t[0] (a rectangle rule would lead by half a sample, which
    the latency would absorb)."""
    return scipy.integrate.cumulative_trapezoid(y, t, initial=0.0)


# ------------------------------------------------------------------ held-out prediction


def predict_path_errors(vehicle: VehicleParams, offset_rad: float, v_mps: np.ndarray, sw_angle_rad: np.ndarray,
                        kappa_1pm: np.ndarray, x0: np.ndarray, dt_s: float, bank_mps2: float = 0.0) -> np.ndarray:
    """Eq. 7 run free over control cycles of ``dt_s`` from the state x0 = [e_y, e_y', e_psi, e_psi'],
    each cycle's measured steering (plus the offset, over the ratio), curvature and the road's
    lateral gravity ``bank_mps2`` (-g sin(phi) on e_y'') held (ZOH): the states (N, 4). The yaw
    rate is e_psi' + v kappa."""
    v = np.maximum(v_mps, 1.0)
    model = discretize(vehicle, v, dt_s)
    delta = (sw_angle_rad + offset_rad) / vehicle.steering_ratio
    bank = np.zeros((v.size, 4))
    if bank_mps2:
        g = np.zeros((v.size, 7, 7))
        g[:, :6, :6] = generator(vehicle, v)
        g[:, 1, 6] = -bank_mps2
        bank = scipy.linalg.expm(g * dt_s)[:, :4, 6]
    x = np.zeros((v.size, 4))
    x[0] = x0
    for k in range(v.size - 1):
        x[k + 1] = (model.a[k] @ x[k] + model.b[k] * delta[k] + model.e[k] * kappa_1pm[k] + bank[k]
                    + model.jump[k] * (kappa_1pm[k + 1] - kappa_1pm[k]))
    return x


# ------------------------------------------------------------------ the whole identification


@dataclass(frozen=True)
class DriveSignals:
    """What identification reads from a drive, times in seconds on the drive's clock.

    eps_*: STEER_CMD (time, commanded angle [rad], ENABLE) and STEER_STATUS (time, measured angle);
    lateral: on the IMU grid; fix_*: GNSS fixes (reception time, local ENU x, y [m]); cycle_*: the
    control cycles (time, speed [m/s], measured steering-wheel angle [rad], path curvature [1/m],
    state [e_y, e_y', e_psi, e_psi'] as the car estimated it, the planned excitation)."""

    cmd_t_s: np.ndarray
    cmd_rad: np.ndarray
    cmd_enabled: np.ndarray
    meas_t_s: np.ndarray
    meas_rad: np.ndarray
    lateral: LateralSignals
    fix_t_s: np.ndarray
    fix_x_m: np.ndarray
    fix_y_m: np.ndarray
    cycle_t_s: np.ndarray
    cycle_v_mps: np.ndarray
    cycle_sw_angle_rad: np.ndarray
    cycle_kappa_1pm: np.ndarray
    cycle_state: np.ndarray
    cycle_excite_rad: np.ndarray | None = None
    """The planned steering excitation added to each cycle's command [rad] (None: none)."""


@dataclass(frozen=True)
class Identification:
    vehicle: VehicleParams
    """The given vehicle with the fitted C_f, C_r (and steering ratio)."""
    offset_rad: float
    estimates: tuple[Estimate, ...]
    fit_rms: dict[str, float]
    holdout_rms: dict[str, float]
    """Free-run prediction error on the held-out part: yaw rate [rad/s], lateral error [m]."""
    holdout_start_s: float
    ratio_fitted: bool


def identify(s: DriveSignals, vehicle: VehicleParams, holdout_fraction: float = 0.3,
             fit_ratio: bool = True, min_speed_mps: float = 5.0) -> Identification:
    """Fit the EPS, the lateral dynamics and the GNSS latency on the first (1 - holdout_fraction) of
    the drive's moving time, and predict the rest free-running (``predict_path_errors``)."""
    lat = s.lateral
    moving_t = lat.t_s[lat.use]
    if moving_t.size < 2:
        raise ExcitationError(f"the car never drove above {min_speed_mps:g} m/s: drive a chirp/curves")
    t_split = float(moving_t[0] + (1.0 - holdout_fraction) * (moving_t[-1] - moving_t[0]))
    engaged = s.cmd_enabled[np.clip(np.searchsorted(s.cmd_t_s, s.meas_t_s, side="right") - 1, 0, None)] > 0.5
    eps = fit_eps(s.cmd_t_s, s.cmd_rad, s.meas_t_s, s.meas_rad, engaged & (s.meas_t_s < t_split))
    lat_fit, car = fit_lateral(lat.part((lat.t_s < t_split) & ~_excited(s, lat.t_s)), vehicle, fit_ratio,
                               min_speed_mps=min_speed_mps)
    offset = lat_fit.value("steering_offset_rad")
    # the car's steering zero as [plant.steering_offset] (the simulator's convention; the controllers never see it)
    car = car.with_plant(replace(car.plant, steering_offset=SteeringOffset(True, math.degrees(offset))))
    car = with_eps(car, eps)
    bank = lat_fit.value("bank_accel_mps2")
    vy, _, _ = simulate_lateral(lat, car, offset, lat_fit.value("steering_delay_s"), bank,
                                lat_fit.value("relaxation_length_m"))
    gnss = fit_gnss_latency(s.fix_t_s, s.fix_x_m, s.fix_y_m, lat, vy, min_speed_mps,
                            vehicle.plant.gnss_lever_arm.effective_m)
    holdout = _holdout_errors(s, car, offset, lat_fit.value("yaw_rate_bias_radps"), t_split, min_speed_mps, bank)
    return Identification(car, offset, eps.estimates + lat_fit.estimates + gnss.estimates,
                          {**eps.rms, **lat_fit.rms, **gnss.rms}, holdout, t_split, fit_ratio)


EXCITATION_SETTLE_S = 1.0
"""After a planned excitation the lateral fit waits this long [s] (the tyres' and yaw's transients)."""


def _excited(s: DriveSignals, t_s: np.ndarray) -> np.ndarray:
    """The times ``t_s`` within a planned steering excitation (or ``EXCITATION_SETTLE_S`` after it).
    The lateral fit leaves them out: the chirp probes the EPS at small angles and up to 3 Hz, where
    what the linear single-track model lacks (the column's play, half of it ~10 % of a 5 deg chirp
    by 0.25 deg; the tyres' relaxation, 0.5 m: 43 deg of phase at 3 Hz and 10 m/s) dominates (on 10
    hidden cars it moved C_f by +5..+11 %)."""
    if s.cycle_excite_rad is None or not np.any(s.cycle_excite_rad):
        return np.zeros(t_s.size, dtype=bool)
    on = s.cycle_t_s[s.cycle_excite_rad != 0.0]  # sorted: the cycles' times
    dt = float(np.median(np.diff(s.cycle_t_s)))
    # an excited cycle in [t - settle, t + one cycle]: the cycle's command holds until the next one
    return np.searchsorted(on, t_s + dt, side="right") > np.searchsorted(on, t_s - EXCITATION_SETTLE_S, side="left")


def with_eps(vehicle: VehicleParams, eps: FitResult) -> VehicleParams:
    """``vehicle`` with the fitted EPS in the simulator's terms: [plant.eps_delay] on with the delay
    on the model's substep grid (EpsDelay.STEP_S), and the column's PD (Eq. 6) with K_llp kept,
    K_lld + B_u = tau K_llp and K_lld = rate_gain tau K_llp (``eps_response``: J_s neglected)."""
    step = EpsDelay.STEP_S
    delay = step * round(eps.value("eps_delay_s") / step)
    tau_kp = eps.value("eps_time_constant_s") * vehicle.pd_kp_nm_per_deg  # N m s per degree
    gain = min(max(eps.value("eps_rate_gain"), 0.0), 1.0)
    pd = {"pd_kd_nms_per_deg": gain * tau_kp, "column_damping_nmspr": math.degrees((1.0 - gain) * tau_kp)}
    # a PD beyond what a vehicle TOML accepts (e.g. a plain lag of a damping-dominated column) stays as given
    car = vehicle.with_(**pd) if all(lo <= pd[k] <= hi for k, (lo, hi) in
                                     ((k, PLAUSIBLE_RANGES[k]) for k in pd)) else vehicle
    return car.with_plant(replace(car.plant, eps_delay=EpsDelay(True, delay)))


def _holdout_errors(s: DriveSignals, car: VehicleParams, offset_rad: float, gyro_bias_radps: float, t_split_s: float,
                    min_speed_mps: float, bank_mps2: float = 0.0) -> dict[str, float]:
    k = np.flatnonzero((s.cycle_t_s >= t_split_s) & (s.cycle_v_mps > min_speed_mps)
                       & np.all(np.isfinite(s.cycle_state), axis=1))
    if k.size < 10:
        return {"yaw_rate_radps": math.nan, "e_y_m": math.nan}
    k = np.arange(k[0], k[-1] + 1)
    dt = float(np.median(np.diff(s.cycle_t_s)))
    x = predict_path_errors(car, offset_rad, s.cycle_v_mps[k], s.cycle_sw_angle_rad[k], s.cycle_kappa_1pm[k],
                            s.cycle_state[k[0]], dt, bank_mps2)
    r_pred = x[:, 3] + s.cycle_v_mps[k] * s.cycle_kappa_1pm[k]
    r_meas = np.interp(s.cycle_t_s[k], s.lateral.t_s, s.lateral.yaw_rate_radps) - gyro_bias_radps
    ok = np.isfinite(s.cycle_state[k, 0])
    return {"yaw_rate_radps": float(np.sqrt(np.mean((r_pred - r_meas) ** 2))),
            "e_y_m": float(np.sqrt(np.mean((x[ok, 0] - s.cycle_state[k[ok], 0]) ** 2)))}
