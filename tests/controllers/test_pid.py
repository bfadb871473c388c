"""PID controller of §4.4 against python-control's transfer function of Eq. 19 on e = -y1."""

from __future__ import annotations

import control
import numpy as np
import pytest

from controllers.interface import Observation, Setup
from controllers.pid import PIDController

TS = 0.05
K = 100
T = np.arange(K) * TS


def _obs(y1: float, u_ff: float = 0.0) -> Observation:
    a = lambda x: np.array([float(x)])  # noqa: E731
    return Observation(
        e_y_cog_m=a(-3.0), e_y_preview_m=a(y1), e_psi_rad=a(0.0), e_y_rate_mps=a(0.0), e_psi_rate_radps=a(0.0),
        v_x_mps=a(10.0), v_y_mps=a(0.0), yaw_rate_radps=a(0.0), kappa_1pm=a(0.0), kappa_preview_1pm=a(0.0),
        kappa_ahead_1pm=np.zeros((1, 4)), u_ff=a(u_ff), u_applied_prev=a(0.0), dt_s=TS,
    )  # fmt: skip


def _eq19(kp: float, ki: float, kd: float, n: float) -> control.TransferFunction:
    z = control.tf([1.0, 0.0], [1.0], TS)
    zi = 1 / z
    return kp + ki * TS * zi / (1 - zi) + kd * n / (1 + n * TS * zi / (1 - zi))


# Inputs start at zero so the controller's primed first sample equals the zero initial state.
SIGNALS = {"step": np.where(np.arange(K) >= 5, 0.4, 0.0), "ramp": 0.02 * np.arange(K)}


@pytest.mark.parametrize("signal", sorted(SIGNALS))
@pytest.mark.parametrize(
    "gains", [(0.16, 0.0, 0.03, 8.0), (0.153, 0.0, 0.065, 20.0), (0.071, 0.0, 0.027, 3.0), (0.1, 0.08, 0.03, 8.0)]
)
def test_pid_equals_eq19_transfer_function(signal: str, gains: tuple[float, float, float, float]) -> None:
    kp, ki, kd, n = gains
    y1 = SIGNALS[signal]
    ctl = PIDController(Setup("pid-t", "pid", {"kp": kp, "ki": ki, "kd": kd, "n_pid": n}), n=1, dt_s=TS)
    got = np.array([ctl.step(_obs(y))[0] for y in y1])
    ref = np.asarray(control.forced_response(_eq19(kp, ki, kd, n), T, -y1).outputs).ravel()
    assert np.max(np.abs(ref)) < 1.0  # unsaturated, so the clip is inactive
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)


def test_left_of_path_steers_right_and_output_is_clipped() -> None:
    ctl = PIDController(Setup("pid-t", "pid", {"kp": 0.16, "ki": 0.0, "kd": 0.03, "n_pid": 8.0}), n=1)
    assert ctl.step(_obs(1.0))[0] == pytest.approx(-0.16)
    ctl.reset()
    assert ctl.step(_obs(-50.0))[0] == 1.0


def test_integrator_frozen_while_total_command_saturates() -> None:
    ctl = PIDController(Setup("pid-t", "pid", {"kp": 0.0, "ki": 1.0, "kd": 0.0, "n_pid": 8.0}), n=1, dt_s=TS)
    # y1 = -1 m (right of the path): e = +1, integral grows by T_s per step until u_ff + u_fb hits 1
    outs = [ctl.step(_obs(-1.0, u_ff=0.88))[0] for _ in range(6)]
    np.testing.assert_allclose(outs, [0.0, 0.05, 0.10, 0.15, 0.15, 0.15], atol=1e-12)
