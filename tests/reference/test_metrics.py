"""Metrics of §5.1.3 on synthetic signals, checked against analytic values and scipy references."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from reference.metrics import (
    M_EPS,
    M_ZETA,
    evaluate,
    evaluate_drive,
    highpass_sos,
    iae_m,
    m_eps,
    m_zeta,
    mle_m,
    section_scores,
    section_starts,
)

FS = 20.0
T = np.arange(0.0, 60.0, 1.0 / FS)  # 1200 samples
ALL = np.ones(T.size, dtype=bool)


def sine(freq_hz: float, amp: float, t: np.ndarray = T) -> np.ndarray:
    return amp * np.sin(2 * np.pi * freq_hz * t)


def gain(cutoff_hz: float, freq_hz: float) -> float:
    """Magnitude of the Butterworth order-4 high-pass from its bilinear-transform closed form."""
    w, wc = np.tan(np.pi * freq_hz / FS), np.tan(np.pi * cutoff_hz / FS)
    return float(1.0 / np.sqrt(1.0 + (wc / w) ** 8))


def steady_score(metric, freq_hz: float, amp: float) -> float:
    """Score of one section holding a steady bin-aligned sine: Hann + 'spectrum' scaling read A^2/2."""
    p = (gain(metric.highpass_cutoff_hz, freq_hz) * amp) ** 2 / 2
    return metric.scale * max(0.0, 10 * np.log10(p) + metric.threshold_db)


@pytest.mark.parametrize("cutoff_hz", [0.5, 4.0])
def test_highpass_cutoff_is_minus_3db(cutoff_hz):
    sos = highpass_sos(cutoff_hz, FS)
    freqs = np.array([cutoff_hz, cutoff_hz / 2, 2 * cutoff_hz, 9.0])
    _, h = scipy.signal.sosfreqz(sos, worN=freqs, fs=FS)
    assert 20 * np.log10(abs(h[0])) == pytest.approx(-10 * np.log10(2), abs=1e-6)
    np.testing.assert_allclose(abs(h), [gain(cutoff_hz, f) for f in freqs], rtol=1e-9)


def test_two_hz_sine_rises_m_eps_and_leaves_m_zeta_zero():
    # M_zeta = 0 claim: the 4-Hz high-pass leaves |H(2 Hz)| = -28.0 dB (digital Butterworth), so even
    # if all of the sine's power landed in the zeta band it would stay under lambda for
    # A < sqrt(2e-8)/|H(2 Hz)| = 3.5e-3. In fact the Hann window keeps a bin-aligned steady sine out of
    # the band entirely; only the start-up transient of the causal filter reaches it, at
    # 20*log10(A) + 7.7 dB in the first section, so the claim holds for A < 0.41.
    amps = [1e-3, 1e-2, 1e-1]
    eps = [m_eps(sine(2.0, a), ALL) for a in amps]
    assert eps[0] > 0 and np.all(np.diff(eps) > 0)
    assert [m_zeta(sine(2.0, a), ALL) for a in amps] == [0.0, 0.0, 0.0]
    assert np.sqrt(2e-8) / gain(4.0, 2.0) == pytest.approx(3.54e-3, rel=1e-2)
    assert m_zeta(sine(2.0, 1.0), ALL) > 0  # beyond the range: the start transient shows
    assert m_zeta(sine(2.0, 1.0), T >= 5.0) == 0.0  # and it is only the transient


def test_m_eps_matches_analytic_spectrum_of_a_sine():
    lead_in = T >= 10.0  # skip the filter start-up transient
    for amp in (1e-3, 1e-2):
        assert m_eps(sine(2.0, amp), lead_in) == pytest.approx(steady_score(M_EPS, 2.0, amp), abs=1e-6)
        assert m_eps(sine(3.0, amp), lead_in) == pytest.approx(steady_score(M_EPS, 3.0, amp), abs=1e-6)


def test_six_hz_sine_gives_m_zeta():
    assert m_zeta(sine(6.0, 1e-2), ALL) > 0
    assert m_zeta(sine(6.0, 1e-2), T >= 10.0) == pytest.approx(steady_score(M_ZETA, 6.0, 1e-2), abs=1e-6)


def test_tiny_noise_floor_gives_zero():
    u = 1e-7 * np.random.default_rng(0).standard_normal(T.size)
    assert m_eps(u, ALL) == 0.0
    assert m_zeta(u, ALL) == 0.0


def test_power_times_ten_adds_exactly_ten_db():
    rng = np.random.default_rng(1)
    u = 1e-2 * rng.standard_normal(T.size) + sine(2.0, 3e-3) + sine(7.0, 2e-3)
    for metric, fn in ((M_EPS, m_eps), (M_ZETA, m_zeta)):
        assert np.all(section_scores(u, ALL, metric) > 0)  # every section above threshold
        assert fn(np.sqrt(10) * u, ALL) - fn(u, ALL) == pytest.approx(metric.scale * 10, abs=1e-9)


def test_m_zeta_takes_the_worst_section_and_m_eps_the_mean():
    burst = (T >= 20.0) & (T < 35.0)
    u = np.where(burst, sine(6.0, 1e-2), 0.0) + np.where(burst, sine(2.0, 1e-2), 0.0)
    scores_eps = section_scores(u, ALL, M_EPS)
    assert m_zeta(u, ALL) == pytest.approx(section_scores(u, ALL, M_ZETA).max())
    assert m_eps(u, ALL) == pytest.approx(scores_eps.mean())
    assert m_eps(u, ALL) < scores_eps.max()  # quiet sections pull the mean down
    assert m_zeta(u, ALL) == pytest.approx(steady_score(M_ZETA, 6.0, 1e-2), abs=1e-3)


def test_curve_sections_are_excluded():
    curve = (T >= 20.0) & (T < 30.0)
    quiet = 1e-7 * np.random.default_rng(2).standard_normal(T.size)
    for freq_hz, fn in ((2.0, m_eps), (6.0, m_zeta)):
        u = quiet + np.where(curve, sine(freq_hz, 1e-2), 0.0)
        assert fn(u, ALL) > 0
        assert fn(u, ~curve) == 0.0
    assert m_eps(sine(2.0, 1e-2), np.zeros(T.size, dtype=bool)) == 0.0


def test_straight_shorter_than_a_section_is_ignored():
    u = sine(2.0, 1e-2) + sine(6.0, 1e-2)
    short = np.zeros(T.size, dtype=bool)
    short[300:399] = True  # 99 samples = 4.95 s
    assert m_eps(u, short) == 0.0 and m_zeta(u, short) == 0.0
    short[399] = True  # 100 samples = 5 s: one section
    assert m_eps(u, short) > 0 and m_zeta(u, short) > 0


def test_section_starts_cover_each_run():
    mask = np.zeros(600, dtype=bool)
    mask[7:237] = True  # 230 samples: grid 7, 57, 107 plus a last section ending at 237
    mask[300:400] = True  # exactly one section
    mask[420:519] = True  # too short
    mask[400 + 120 : 600] = True  # 80 samples, too short
    assert section_starts(mask, 100, 50).tolist() == [7, 57, 107, 137, 300]
    run = np.ones(200, dtype=bool)
    assert section_starts(run, 100, 50).tolist() == [0, 50, 100]


def test_iae_and_mle_hand_computed():
    e = np.array([0.0, 1.0, -1.0, 2.0])
    assert iae_m(e) == pytest.approx(1.0)
    # trapezoids over t = 0, 1, 2, 4 of |e| = 0, 1, 1, 2: (0.5 + 1 + 3) / 4 s
    assert iae_m(e, np.array([0.0, 1.0, 2.0, 4.0])) == pytest.approx(1.125)
    assert mle_m(e) == 2.0
    assert mle_m(-e) == 2.0


def test_iae_uneven_time_stamps():
    rng = np.random.default_rng(3)
    # dense early, sparse late, like a log with a slow stretch
    t = np.sort(np.concatenate(([0.0, 10.0], rng.uniform(0.0, 5.0, 250), rng.uniform(5.0, 10.0, 50))))
    e = 0.3 * t - 1.0  # |e| is piecewise linear with its kink at t = 10/3
    exact = (0.5 * (10 / 3) * 1.0 + 0.5 * (20 / 3) * 2.0) / 10.0
    t_kinked = np.sort(np.append(t, 10 / 3))
    assert iae_m(0.3 * t_kinked - 1.0, t_kinked) == pytest.approx(exact, rel=1e-12)
    assert iae_m(e, t) == pytest.approx(exact, rel=1e-3)
    assert iae_m(e) != pytest.approx(exact, rel=1e-2)  # the plain mean is wrong for uneven stamps


def test_batched_matches_single_runs_and_isolates_nan():
    rng = np.random.default_rng(4)
    u = np.stack([sine(2.0, 1e-2), sine(6.0, 3e-2), 1e-2 * rng.standard_normal(T.size)], axis=1)
    e = np.stack([0.1 * np.cos(T), 0.2 * np.sin(T), rng.standard_normal(T.size)], axis=1)
    u[100, 2] = np.nan
    mask = T < 45.0
    out = evaluate(T, e, u, mask)
    for j in range(3):
        single = evaluate(T, e[:, j], u[:, j], mask)
        for key, value in single.items():
            assert isinstance(value, float)
            np.testing.assert_allclose(out[key][j], value, rtol=1e-12)
    assert np.isnan(out["m_eps"][2]) and np.isfinite(out["m_eps"][:2]).all()
    per_variant = np.stack([mask, ALL, mask], axis=1)
    np.testing.assert_allclose(m_eps(u, per_variant)[1], m_eps(u[:, 1], ALL), rtol=1e-12)


@pytest.mark.parametrize(
    "call",
    [
        lambda: m_eps(np.zeros(100), np.ones(99, dtype=bool)),
        lambda: m_eps(np.zeros(100), np.full(100, 0.5)),
        lambda: iae_m(np.zeros(3), np.array([0.0, 2.0, 1.0])),
        lambda: evaluate(np.arange(100) * 0.1, np.zeros(100), np.zeros(100), np.ones(100, dtype=bool)),
        lambda: evaluate(T, np.zeros(T.size), np.zeros(T.size - 1), ALL),
        lambda: mle_m(np.zeros(0)),
    ],
)
def test_bad_input_raises_value_error(call):
    with pytest.raises(ValueError):
        call()


def test_a_drive_not_sampled_at_the_period_keeps_iae_and_mle_and_has_no_spectra():
    """A short engaged span with deadline misses (steps 50, 100, 100 ms: median 100 ms) gives the
    time-weighted IAE and the MLE, and NaN spectra instead of an error (the summary must print)."""
    t = np.array([0.0, 0.05, 0.15, 0.25])
    e = np.array([0.1, -0.2, 0.3, 0.1])
    row = evaluate_drive(t, e, np.zeros(4), np.ones(4, dtype=bool), np.ones(4, dtype=bool))
    assert row["iae_m"] == pytest.approx(np.trapezoid(np.abs(e), t) / 0.25)
    assert row["mle_m"] == pytest.approx(0.3)
    assert np.isnan(row["m_eps"]) and np.isnan(row["m_zeta"])
    regular = evaluate_drive(np.arange(40) * 0.05, np.zeros(40), np.zeros(40), np.ones(40, dtype=bool),
                             np.ones(40, dtype=bool))
    assert np.isfinite(regular["m_eps"]) and np.isfinite(regular["m_zeta"])
