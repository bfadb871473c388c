"""Parameter checks that the family registry (controllers.families, when a preset is loaded) and the
controllers themselves (when built directly) share: kept apart from both so that neither imports the
other (the registry imports the controller modules lazily, for their slow imports)."""

from __future__ import annotations

import math

from controllers.observe import AHEAD_SAMPLES

MAX_HP = AHEAD_SAMPLES - 1
"""Longest NLMPC prediction horizon [samples]: 31, 1.55 s at T_s = 0.05 s. The prediction reads the
curvature at steps 0..h_p, and an Observation carries AHEAD_SAMPLES = 32 of them: a longer horizon
would predict on a curvature held constant. Table 3's horizons are 11-21, the tuning space 8-30
(sim.tuning), and the paper's runtime grows with h_p (§6.2: 25.3 ms at h_p = 21 of the 50 ms period).
Unbounded, h_p = 100000 asked numpy for 74.5 GiB."""


def check_horizons(name: str, hp: int, hc: int) -> None:
    """NLMPC horizons: 1 <= h_c <= h_p <= MAX_HP (one-line ValueError otherwise)."""
    if not 1 <= hp <= MAX_HP:
        raise ValueError(f"setup {name!r}: hp must be in 1..{MAX_HP} samples (got {hp}): the Observation carries "
                         f"{AHEAD_SAMPLES} curvature samples ahead; Table 3 uses 11-21")
    if not 1 <= hc <= hp:
        raise ValueError(f"setup {name!r}: needs 1 <= hc <= hp (got hc={hc}, hp={hp})")


def check_lqr_weights(name: str, q) -> None:
    """Eq. 9's state weights: all finite, q1 > 0 and q2..q4 >= 0. Q = diag(q) must be positive
    semi-definite for the DARE, and with q1 = 0 the cost does not see the lateral error: the
    closed loop keeps a pole at z = 1 (any e_y offset stays) or the DARE has no solution at all."""
    for i, v in enumerate(q, start=1):
        low_ok = float(v) > 0.0 if i == 1 else float(v) >= 0.0
        if not (math.isfinite(float(v)) and low_ok):
            rule = "> 0 (the lateral error must be weighted)" if i == 1 else ">= 0"
            raise ValueError(f"setup {name!r}: q{i} must be finite and {rule} (got {v!r}): Q = diag(q1..q4), "
                             "Eq. 9")
