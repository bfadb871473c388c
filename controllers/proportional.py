"""Proportional feedback on the preview-point lateral error: the foundation's baseline controller."""

from __future__ import annotations

import numpy as np

from controllers.family_params import PParams
from controllers.interface import ControllerBase, Observation, Setup
from controllers.sampling import CONTROL_PERIOD_S


class ProportionalController(ControllerBase):
    """u_fb = -k_p * y1, y1 the lateral error at the preview point (Fig. 2); parameters PParams.

    Memoryless, so any sample time suits it; ``dt_s`` is the loop's, stated for the period check."""

    def __init__(self, setup: Setup, n: int = 1, dt_s: float = CONTROL_PERIOD_S) -> None:
        super().__init__(setup, n, dt_s)
        self.kp = setup.params_of(PParams).kp

    def reset(self) -> None:
        self.diagnostics = {}

    def step(self, obs: Observation) -> np.ndarray:
        return np.clip(-self.kp * np.asarray(obs.e_y_preview_m, dtype=float), -1.0, 1.0)
