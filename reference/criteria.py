"""The paper's pass/fail limits, defined once for the bench, the tuning and real drives."""

from __future__ import annotations

import math

FAIL_LATERAL_ERROR_M = 3.0
"""§5.3: a run fails when |e_y| at the CoG reaches 3 m."""
END_TOLERANCE_M = 1.0
"""The car stops at the path's end: reaching within 1 m of it counts as the end reached."""
WORK_ZONE = {"iae_m": 0.35, "m_eps": 0.25, "m_zeta": 0.7}
"""Upper limits of the Pareto work zone of §5.2: IAE > 0.35 m is poor tracking in curves,
M_eps > 0.25 risks instability, M_zeta > 0.7 discomfort (IAE in m; M_eps, M_zeta dimensionless)."""


def check_initial_offset(offset_m: float, what: str = "initial_offset_m") -> None:
    """The start's lateral offset must be finite and below the failure threshold: a car starting at
    |e_y| >= 3 m has failed (§5.3) before the first step, and a run of no steps has no metrics."""
    if not (math.isfinite(offset_m) and abs(offset_m) < FAIL_LATERAL_ERROR_M):
        raise ValueError(f"{what} {offset_m:g} m: must be finite with |offset| < {FAIL_LATERAL_ERROR_M:g} m "
                         f"(a run fails at |e_y| >= {FAIL_LATERAL_ERROR_M:g} m, §5.3)")
