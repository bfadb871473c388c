"""Evaluation metrics of §5.1.3: IAE, MLE, M_eps and M_zeta.

Pure functions of time series, so they apply to simulation results and to real drive logs alike.
Time runs along axis 0: a signal is (T,) for one run or (T, N) for N variants on the same trajectory;
scalar metrics come back as a float for (T,) input and as an (N,) array for (T, N) input.
Non-finite samples are not rejected: a diverged variant yields NaN for its metrics, the others are unaffected.

Spectral metrics (M_eps, M_zeta), choices the paper leaves open, made here:
- high-pass: Butterworth, order 4, -3 dB at the cut-off (0.5 Hz / 4 Hz), causal (``sosfilt``), applied
  once to the whole signal before sections are cut, so section starts carry no filter start-up transient;
  the state starts in steady state for the first sample (no step response to an initial offset). Only the
  very start of the signal sees a transient (e.g. an abruptly starting sine). The price of filtering first:
  oscillation just before a straight run bleeds into its first section through the filter memory
  (decay time ~ 1/(2*pi*f_c*0.38) s: 0.8 s at 0.5 Hz, 0.1 s at 4 Hz).
- sections: 5 s (100 samples at 20 Hz), 50 % overlap (hop 2.5 s), cut inside each contiguous run of the
  straight mask; runs too short for one whole section are dropped. If the regular grid does not end at
  the run end, one extra section ending exactly at the run end is added, so the whole run is covered
  (an oscillation in the last seconds of a straight counts for M_zeta).
- spectrum of a section: ``scipy.signal.periodogram`` with a periodic Hann window, no detrending (the
  high-pass already removed the mean), one-sided, ``scaling='spectrum'``: a sine of amplitude A on a bin
  reads P = A^2/2 (its mean square), independent of section length. Bin spacing is 0.2 Hz.
- band: bins with f_lo <= f <= f_hi, both ends included (eps 1.2..4.0 Hz on the 0.2-Hz grid, zeta
  4.0..10.0 Hz, 10 Hz = Nyquist at 20 Hz included).
- per section: s * max(0, max_band(10*log10(P)) + lambda); zero power reads as 0. With lambda = 80 dB the
  threshold is P = 1e-8, i.e. a sine of amplitude ~1.4e-4 (normalized steering action).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.signal

CONTROL_RATE_HZ = 20.0
"""Control frequency assumed by the paper (§5.1.3)."""
METRICS = ("iae_m", "mle_m", "m_eps", "m_zeta")
"""The keys of ``evaluate`` and ``evaluate_drive``, in the paper's order."""
METRIC_LABELS = {"iae_m": "IAE", "mle_m": "MLE", "m_eps": "M_eps", "m_zeta": "M_zeta"}
"""How tables and figures name them."""


@dataclass(frozen=True)
class SpectralMetric:
    """Parameters of one spectral metric of §5.1.3 (M_eps or M_zeta)."""

    name: str
    highpass_cutoff_hz: float
    """-3 dB cut-off of the high-pass applied to u_fb before the STFT [Hz]."""
    band_hz: tuple[float, float]
    """Frequency band whose peak power is scored, both ends included [Hz]."""
    scale: float
    """Scale factor s (dimensionless per dB)."""
    threshold_db: float
    """Threshold lambda added to 10*log10(P) [dB]."""
    reduce: Literal["mean", "max"]
    """How section scores combine: mean (M_eps) or maximum (M_zeta)."""
    section_s: float = 5.0
    """Length of one STFT section [s]."""
    overlap: float = 0.5
    """Fraction of a section shared with the next one."""
    filter_order: int = 4
    """Order of the Butterworth high-pass."""


M_EPS = SpectralMetric("m_eps", 0.5, (1.1, 4.0), 0.015, 80.0, "mean")
"""Low-frequency oscillation metric, eq. of M_eps in §5.1.3 (mean over sections)."""
M_ZETA = SpectralMetric("m_zeta", 4.0, (4.0, 10.0), 0.04, 80.0, "max")
"""High-frequency oscillation (discomfort) metric of §5.1.3 (maximum over sections)."""


def _as_series(x: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim not in (1, 2) or a.shape[0] == 0:
        raise ValueError(f"{name}: expected a non-empty (T,) or (T, N) array, got shape {a.shape}")
    return a


def _as_mask(mask: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    m = np.asarray(mask)
    if m.dtype != bool:
        if not np.issubdtype(m.dtype, np.integer) or not np.isin(m, (0, 1)).all():
            raise ValueError("straight_mask: expected booleans (or 0/1 integers)")
        m = m.astype(bool)
    if m.shape != shape[:1] and m.shape != shape:
        raise ValueError(f"straight_mask: shape {m.shape} does not match the signal's {shape}")
    return m


def iae_m(e_y_m: np.ndarray, t_s: np.ndarray | None = None) -> float | np.ndarray:
    """IAE of §5.1.3 as the time average of |e_y| [m] (the paper reports it in metres).

    ``e_y_m`` is the lateral error at the CoG (T,) or (T, N). With ``t_s`` (T,) the average is the
    trapezoid integral of |e_y| over the time span divided by the span (uneven samples allowed);
    without, the plain mean over samples (uniform sampling assumed).
    """
    e = np.abs(_as_series(e_y_m, "e_y_m"))
    if t_s is None:
        return _out(np.mean(e, axis=0))
    t = np.asarray(t_s, dtype=float)
    if t.shape != e.shape[:1]:
        raise ValueError(f"t_s: shape {t.shape} does not match e_y's {e.shape[:1]}")
    if t.size < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("t_s: needs at least 2 strictly increasing time stamps")
    return _out(np.trapezoid(e, t, axis=0) / (t[-1] - t[0]))


def mle_m(e_y_m: np.ndarray) -> float | np.ndarray:
    """Maximum lateral error max |e_y| [m] (MLE of Table 4)."""
    return _out(np.max(np.abs(_as_series(e_y_m, "e_y_m")), axis=0))


def _out(v: np.ndarray) -> float | np.ndarray:
    return float(v) if np.ndim(v) == 0 else np.asarray(v, dtype=float)


def highpass_sos(cutoff_hz: float, fs_hz: float = CONTROL_RATE_HZ, order: int = 4) -> np.ndarray:
    """Butterworth high-pass in second-order sections, -3 dB at ``cutoff_hz``."""
    if not 0.0 < cutoff_hz < fs_hz / 2:
        raise ValueError(f"high-pass cut-off {cutoff_hz} Hz must lie in (0, {fs_hz / 2}) Hz")
    return scipy.signal.butter(order, cutoff_hz, btype="highpass", fs=fs_hz, output="sos")


def section_starts(straight_mask: np.ndarray, section_len: int, hop: int) -> np.ndarray:
    """Start indices of the sections cut inside the True runs of a (T,) mask.

    Runs shorter than ``section_len`` samples are dropped; within a run sections start every ``hop``
    samples, plus one final section ending at the run end if the grid misses it.
    """
    m = np.asarray(straight_mask, dtype=bool)
    edges = np.diff(np.concatenate(([0], m.astype(np.int8), [0])))
    run_starts, run_ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    starts: list[np.ndarray] = []
    for a, b in zip(run_starts, run_ends, strict=True):
        if b - a < section_len:
            continue
        grid = np.arange(a, b - section_len + 1, hop)
        if grid[-1] + section_len < b:
            grid = np.append(grid, b - section_len)
        starts.append(grid)
    return np.concatenate(starts) if starts else np.zeros(0, dtype=int)


def section_scores(
    u_fb: np.ndarray, straight_mask: np.ndarray, metric: SpectralMetric, fs_hz: float = CONTROL_RATE_HZ
) -> np.ndarray:
    """Per-section scores s*max(0, max_band 10*log10(P) + lambda) for a (T,) or (T, N) u_fb.

    ``straight_mask`` is (T,), shared by all variants. Returns (S,) or (S, N) for S sections.
    """
    u = _as_series(u_fb, "u_fb")
    mask = _as_mask(straight_mask, u.shape)
    if mask.ndim != 1:
        raise ValueError("section_scores: straight_mask must be (T,); use spectral_metric for (T, N)")
    nperseg = int(round(metric.section_s * fs_hz))
    hop = max(1, int(round(nperseg * (1.0 - metric.overlap))))
    starts = section_starts(mask, nperseg, hop)
    if starts.size == 0:
        return np.zeros((0,) + u.shape[1:])

    sos = highpass_sos(metric.highpass_cutoff_hz, fs_hz, metric.filter_order)
    zi = scipy.signal.sosfilt_zi(sos)
    zi = zi * u[0] if u.ndim == 1 else zi[:, :, None] * u[0][None, None, :]
    u_hp, _ = scipy.signal.sosfilt(sos, u, axis=0, zi=zi)

    sections = u_hp[starts[:, None] + np.arange(nperseg)]  # (S, nperseg[, N])
    f_hz, p = scipy.signal.periodogram(
        sections, fs=fs_hz, window="hann", detrend=False, scaling="spectrum", axis=1
    )
    lo, hi = metric.band_hz
    in_band = (f_hz >= lo - 1e-9) & (f_hz <= hi + 1e-9)
    if not in_band.any():
        raise ValueError(f"{metric.name}: no frequency bin in {metric.band_hz} Hz at fs = {fs_hz} Hz")
    peak = np.max(p[:, in_band], axis=1)
    with np.errstate(divide="ignore"):
        level_db = 10.0 * np.log10(peak) + metric.threshold_db
    return metric.scale * np.maximum(level_db, 0.0)


def spectral_metric(
    u_fb: np.ndarray, straight_mask: np.ndarray, metric: SpectralMetric, fs_hz: float = CONTROL_RATE_HZ
) -> float | np.ndarray:
    """M_eps or M_zeta of §5.1.3: section scores combined by ``metric.reduce``.

    ``straight_mask`` (T,) or (T, N) is True where the planned path is straight (|kappa| < 0.01 1/m in a
    straight lasting > 5 s); only sections inside its runs count. With no qualifying section the
    metric is 0.0 (nothing to penalize).
    """
    u = _as_series(u_fb, "u_fb")
    mask = _as_mask(straight_mask, u.shape)
    if mask.ndim == 2:  # per-variant straights: sections differ per column
        return np.array([spectral_metric(u[:, j], mask[:, j], metric, fs_hz) for j in range(u.shape[1])])
    scores = section_scores(u, mask, metric, fs_hz)
    if scores.shape[0] == 0:
        return _out(np.zeros(u.shape[1:]))
    return _out(np.mean(scores, axis=0) if metric.reduce == "mean" else np.max(scores, axis=0))


def m_eps(u_fb: np.ndarray, straight_mask: np.ndarray, fs_hz: float = CONTROL_RATE_HZ) -> float | np.ndarray:
    """M_eps of §5.1.3: mean over straight 5-s sections of s_eps*max(0, peak dB in 1.1-4 Hz + 80).

    u_fb is high-passed at 0.5 Hz first; see the module docstring for every choice made. 0.0 when no
    straight run holds a whole section.
    """
    return spectral_metric(u_fb, straight_mask, M_EPS, fs_hz)


def m_zeta(u_fb: np.ndarray, straight_mask: np.ndarray, fs_hz: float = CONTROL_RATE_HZ) -> float | np.ndarray:
    """M_zeta of §5.1.3: maximum over straight 5-s sections of s_zeta*max(0, peak dB in 4-10 Hz + 80).

    u_fb is high-passed at 4 Hz first; see the module docstring for every choice made. 0.0 when no
    straight run holds a whole section.
    """
    return spectral_metric(u_fb, straight_mask, M_ZETA, fs_hz)


def evaluate(
    t_s: np.ndarray,
    e_y_cog_m: np.ndarray,
    u_fb: np.ndarray,
    straight_mask: np.ndarray,
    fs_hz: float = CONTROL_RATE_HZ,
) -> dict[str, float | np.ndarray]:
    """All four metrics of one run (T,) or of N variants (T, N): keys iae_m, mle_m, m_eps, m_zeta.

    Values are floats for (T,) input and (N,) arrays for (T, N) input. The spectral metrics assume
    samples at ``fs_hz``; a log whose median time step disagrees by more than 5 % is rejected.
    """
    t = np.asarray(t_s, dtype=float)
    e = _as_series(e_y_cog_m, "e_y_cog_m")
    u = _as_series(u_fb, "u_fb")
    if e.shape != u.shape:
        raise ValueError(f"e_y_cog_m {e.shape} and u_fb {u.shape} must have the same shape")
    if t.size >= 2 and abs(np.median(np.diff(t)) * fs_hz - 1.0) > 0.05:
        raise ValueError(f"t_s: median step {np.median(np.diff(t)):.4g} s does not match fs_hz = {fs_hz} Hz")
    return {
        "iae_m": iae_m(e, t),
        "mle_m": mle_m(e),
        "m_eps": m_eps(u, straight_mask, fs_hz),
        "m_zeta": m_zeta(u, straight_mask, fs_hz),
    }


def evaluate_drive(
    t_s: np.ndarray,
    e_y_cog_m: np.ndarray,
    u_fb: np.ndarray,
    straight_mask: np.ndarray,
    engaged: np.ndarray,
    fs_hz: float = CONTROL_RATE_HZ,
) -> dict[str, float]:
    """The metrics of a real-time drive, the same from the loop's memory and from its log.

    The span from the first to the last engaged cycle counts, without dropping cycles inside it (the
    spectra need the real time series); IAE and MLE skip cycles whose lateral error is unknown (pose
    invalid: NaN), with IAE time-weighted over the cycles that remain. No engaged cycle: all NaN; a
    span whose median step is not the period (within 5 %): M_eps and M_zeta NaN.
    """
    on = np.flatnonzero(np.asarray(engaged, dtype=bool))
    nan = {"iae_m": math.nan, "mle_m": math.nan, "m_eps": math.nan, "m_zeta": math.nan}
    if on.size < 2:
        return nan
    span = slice(on[0], on[-1] + 1)
    t = np.asarray(t_s, dtype=float)[span]
    e = np.asarray(e_y_cog_m, dtype=float)[span]
    u = np.nan_to_num(np.asarray(u_fb, dtype=float)[span])
    straight = np.asarray(straight_mask, dtype=bool)[span]
    known = np.isfinite(e)
    if known.sum() < 2:
        return nan
    out = {"iae_m": float(iae_m(e[known], t[known])), "mle_m": float(mle_m(e[known]))}
    # A drive whose engaged span is not sampled at fs_hz (a short span with a deadline miss in it, a
    # log at another rate) has no spectra at fs_hz: NaN, not an error that would lose the summary.
    regular = t.size < 2 or abs(np.median(np.diff(t)) * fs_hz - 1.0) <= 0.05
    out["m_eps"] = float(m_eps(u, straight, fs_hz)) if regular else math.nan
    out["m_zeta"] = float(m_zeta(u, straight, fs_hz)) if regular else math.nan
    return out
