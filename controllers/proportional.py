"""Proportional feedback on the preview-point lateral error: the foundation's baseline controller."""

from __future__ import annotations

import numpy as np

from controllers.interface import Observation, Setup


class ProportionalController:
    """u_fb = -k_p * y1, y1 the lateral error at the preview point (Fig. 2)."""

    def __init__(self, setup: Setup, n: int = 1) -> None:
        self.name = setup.name
        self.kp = float(setup.params.get("kp", 0.1))
        self.n = n
        self.diagnostics: dict[str, np.ndarray] = {}

    def reset(self) -> None:
        self.diagnostics = {}

    def step(self, obs: Observation) -> np.ndarray:
        return np.clip(-self.kp * np.asarray(obs.e_y_preview_m, dtype=float), -1.0, 1.0)
