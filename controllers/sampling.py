"""How the controllers sample the world: the one control period and the curvature profile's length.

Every controller is discretised for one sample time (the ZOH models of LQR and MPC, the filters of
Eqs. 10, 15 and 19); a loop that runs at another period would run them wrong without any error, so
each loop checks its period against the controller's with ``check_period``.
"""

from __future__ import annotations

import math

CONTROL_PERIOD_S = 0.05
"""T_s, the control period of the lockstep simulation and the car: 20 Hz (§5.1.3, §6.1) [s]."""

AHEAD_SAMPLES = 32
"""Curvature samples ahead in an Observation, one per control period of travel (>= the longest MPC
horizon of Table 3, 21, plus one)."""


def check_period(controller_name: str, controller_dt_s: float, loop_period_s: float) -> None:
    """One-line ValueError when a loop's period is not the one the controller was discretised for."""
    if not math.isclose(controller_dt_s, loop_period_s, rel_tol=1e-9, abs_tol=0.0):
        raise ValueError(f"controller {controller_name!r} is discretised for T_s = {controller_dt_s:g} s, "
                         f"the loop runs at {loop_period_s:g} s: build it for the loop's period")
