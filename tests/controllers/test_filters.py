"""Eqs. 10, 15 and 19 as difference equations against python-control's discrete transfer functions."""

from __future__ import annotations

import control
import numpy as np
import pytest

from controllers.filters import DiscretePID, FilteredDerivative, RepeatedDerivative, lqr_derivative

TS = 0.05
K = 120
T = np.arange(K) * TS
SIGNALS = {
    "step": np.ones(K),
    "ramp": 0.7 * T,
    "mixed": np.where(T > 1.0, 2.0, 0.0) - 0.3 * T + 0.2 * np.sin(3.0 * T),
}


def _reference(sys: control.TransferFunction, u: np.ndarray) -> np.ndarray:
    return np.asarray(control.forced_response(sys, T, u).outputs).ravel()


def _derivative_tf(c: float) -> control.TransferFunction:
    # (1/T_s)(1 - z^-1)/(C + (1 - C) z^-1) = (z - 1) / (T_s (C z + 1 - C))
    return control.tf([1.0, -1.0], [TS * c, TS * (1.0 - c)], TS)


def _run(filt, u: np.ndarray, index: int = -1) -> np.ndarray:
    out = []
    for x in u:
        y = filt.step(np.array([x]))
        out.append(float((y[index] if isinstance(y, list) else y)[0]))
    return np.array(out)


@pytest.mark.parametrize("signal", sorted(SIGNALS))
@pytest.mark.parametrize("c", [1.0, 1.5, 6.158, 9.543])
def test_eq15_and_eq10_equal_transfer_function(signal: str, c: float) -> None:
    u = SIGNALS[signal]
    ref = _reference(_derivative_tf(c), u)
    got = _run(FilteredDerivative(c, TS, prime=False), u)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)
    got_lqr = _run(lqr_derivative(c, TS, prime=False), u)
    np.testing.assert_allclose(got_lqr, ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("signal", sorted(SIGNALS))
def test_eq15_twice_equals_squared_transfer_function(signal: str) -> None:
    u = SIGNALS[signal]
    d = _derivative_tf(1.5)
    rep = RepeatedDerivative(2, 1.5, TS, prime=False)
    got1, got2 = [], []
    for x in u:
        y1, y2 = rep.step(np.array([x]))
        got1.append(float(y1[0]))
        got2.append(float(y2[0]))
    np.testing.assert_allclose(got1, _reference(d, u), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got2, _reference(d * d, u), rtol=1e-9, atol=1e-9)


def test_filtered_derivative_of_ramp_converges_to_slope() -> None:
    got = _run(FilteredDerivative(6.158, TS), 0.7 * T)
    assert got[0] == 0.0  # primed: no kick on the first sample
    assert got[-1] == pytest.approx(0.7, rel=1e-6)


def _pid_tf(kp: float, ki: float, kd: float, n: float) -> control.TransferFunction:
    # K_p + K_i T_s z^-1/(1 - z^-1) + K_d N / (1 + N T_s z^-1/(1 - z^-1))
    p = control.tf([kp], [1.0], TS)
    i = control.tf([ki * TS], [1.0, -1.0], TS)
    d = control.tf([kd * n, -kd * n], [1.0, n * TS - 1.0], TS)
    return p + i + d


@pytest.mark.parametrize("signal", sorted(SIGNALS))
@pytest.mark.parametrize(
    "gains", [(0.16, 0.0, 0.03, 8.0), (0.153, 0.0, 0.065, 20.0), (0.1, 0.05, 0.027, 3.0)]
)
def test_eq19_equals_transfer_function(signal: str, gains: tuple[float, float, float, float]) -> None:
    u = SIGNALS[signal]
    ref = _reference(_pid_tf(*gains), u)
    got = _run(DiscretePID(*gains, dt_s=TS, prime=False), u)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)


def test_pid_integrator_clamped_while_saturated() -> None:
    pid = DiscretePID(kp=0.0, ki=2.0, kd=0.0, n=10.0, dt_s=TS, prime=False)
    offset = np.array([0.9])
    outs = [float(pid.step(np.array([1.0]), u_offset=offset)[0]) for _ in range(5)]
    # u[k] = K_i I[k]; I grows by T_s*e until offset + u reaches 1, then stays: 0, 0.1, 0.1, ...
    np.testing.assert_allclose(outs, [0.0, 0.1, 0.1, 0.1, 0.1], atol=1e-15)
    # an error of the opposite sign unwinds it at once
    assert float(pid.step(np.array([-1.0]), u_offset=offset)[0]) == pytest.approx(0.1)
    assert float(pid.step(np.array([-1.0]), u_offset=offset)[0]) == pytest.approx(0.0)


def test_batched_filters_equal_per_vehicle_runs() -> None:
    rng = np.random.default_rng(3)
    u = rng.normal(size=(K, 3))
    batched = FilteredDerivative(1.5, TS, shape=3)
    pid = DiscretePID(0.2, 0.1, 0.05, 8.0, TS, shape=3)
    out_d = np.array([batched.step(row).copy() for row in u])
    out_p = np.array([pid.step(row).copy() for row in u])
    for j in range(3):
        np.testing.assert_allclose(out_d[:, j], _run(FilteredDerivative(1.5, TS), u[:, j]), rtol=1e-13)
        np.testing.assert_allclose(
            out_p[:, j], _run(DiscretePID(0.2, 0.1, 0.05, 8.0, TS), u[:, j]), rtol=1e-13
        )


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="C > 0.5"):
        FilteredDerivative(0.4, TS)
    with pytest.raises(ValueError, match="N\\*T_s"):
        DiscretePID(0.1, 0.0, 0.1, 50.0, TS)
