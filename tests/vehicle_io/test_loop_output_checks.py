"""The loop's limiter step time (command_dt). The checks of the controller's and the feedforward's
output (a non-finite or out-of-range u_fb or u_ff, a non-finite delta_t, a controller that raises:
a reason, never an exception) are the lateral pipeline's and are tested with it
(tests/test_lateral_step.py); the loop's disengagement on them end to end in
tests/test_fault_reactions_engage.py."""

from __future__ import annotations

import pytest

from vehicle_io.loop import command_dt


def test_command_dt_is_the_time_since_the_last_command_within_two_periods():
    assert command_dt(1.0, None, 0.05) == 0.05
    assert command_dt(1.052, 1.0, 0.05) == pytest.approx(0.052)
    assert command_dt(1.0, 1.0, 0.05) == 0.0 and command_dt(0.9, 1.0, 0.05) == 0.0
    assert command_dt(2.0, 1.0, 0.05) == pytest.approx(0.1)
