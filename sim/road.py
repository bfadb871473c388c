"""The road under the simulated car: its bank angle along the path (crossfall and superelevation).

Sign convention (the vehicle model's, sim.vehicle_kernels): the bank angle phi is positive where the
road surface falls towards the car's right (ISO y points left), so gravity adds -g sin(phi) to the
lateral acceleration of Eq. 1. A right-hand lane's crossfall falls to the right (phi > 0); a left
curve (kappa > 0) is superelevated falling to the inside, the left (phi < 0).
"""

from __future__ import annotations

import numpy as np

from controllers.plant_params import RoadBank
from controllers.vehicle_params import GRAVITY_MPS2


def bank_angle_rad(bank: RoadBank, kappa_1pm: np.ndarray) -> np.ndarray:
    """phi at path curvature kappa (controllers.plant_params.RoadBank: the crossfall rotated into the
    AASHTO method-1 superelevation e = e_max R_min |kappa|, capped at e_max); zeros when off."""
    kappa = np.asarray(kappa_1pm, dtype=float)
    if not bank.enabled:
        return np.zeros_like(kappa)
    e_max = bank.superelevation_max_pct / 100.0
    v_d = bank.design_speed_kmph / 3.6
    r_min = v_d * v_d / (GRAVITY_MPS2 * (e_max + bank.side_friction_max))
    cross = bank.crossfall_pct / 100.0
    cap = max(e_max, abs(cross))  # a crossfall steeper than e_max stays what it is on straights
    return np.arctan(np.clip(cross - e_max * r_min * kappa, -cap, cap))
