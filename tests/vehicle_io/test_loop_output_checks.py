"""The loop's check of the controller's and the feedforward's output (vehicle_io.loop.ControlLoop._control)
and the limiter's step time (command_dt): a non-finite or out-of-range u_fb or u_ff (Eq. 24/25 keep
both in [-1, 1]), a non-finite delta_t, or a controller that raises is a reason, never an exception;
the command then stays the previous one (the caller sends the disengaged frame)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.vehicle_params import default_vehicle
from vehicle_io.loop import ControlLoop, command_dt

P = default_vehicle()


class _Stub:
    name = "stub"
    diagnostics: dict = {}

    def __init__(self, out) -> None:
        self.out = out

    def step(self, obs):
        if isinstance(self.out, Exception):
            raise self.out
        return np.array([self.out])


def _loop(out) -> ControlLoop:
    loop = ControlLoop.__new__(ControlLoop)  # only what _control reads
    loop.ctrl, loop.p, loop._limits_p, loop._cmd_prev = _Stub(out), P, P, 0.25
    return loop


@pytest.mark.parametrize("u_fb, u_ff, words", [
    (math.nan, 0.0, "u_fb nan"),
    (math.inf, 0.0, "u_fb inf outside [-1, 1]"),
    (1.5, 0.0, "u_fb 1.5 outside [-1, 1]"),
    (0.1, math.nan, "u_ff nan"),
    (0.1, -1.2, "u_ff -1.2 outside [-1, 1]"),
])
def test_a_bad_output_is_a_reason_and_the_command_is_held(u_fb, u_ff, words):
    u, cmd, bad = _loop(u_fb)._control(None, u_ff, {"v_mps": 5.0}, 0.05)
    assert bad == words and cmd == 0.25


def test_a_controller_that_raises_is_a_reason():
    _, cmd, bad = _loop(FloatingPointError("overflow"))._control(None, 0.0, {"v_mps": 5.0}, 0.05)
    assert bad == "stub raised FloatingPointError: overflow" and cmd == 0.25


def test_a_good_output_is_limited_and_passes():
    u, cmd, bad = _loop(1.0)._control(None, 1.0, {"v_mps": 5.0}, 0.05)
    assert bad is None and u == 1.0
    assert cmd == pytest.approx(0.25 + P.max_steering_wheel_rate_radps * 0.05)  # rate-limited towards 2 delta_max


def test_command_dt_is_the_time_since_the_last_command_within_two_periods():
    assert command_dt(1.0, None, 0.05) == 0.05
    assert command_dt(1.052, 1.0, 0.05) == pytest.approx(0.052)
    assert command_dt(1.0, 1.0, 0.05) == 0.0 and command_dt(0.9, 1.0, 0.05) == 0.0
    assert command_dt(2.0, 1.0, 0.05) == pytest.approx(0.1)
