"""Points at known lateral offsets from a path (the tests' independent reference for projections)."""

from __future__ import annotations

import numpy as np


def points_off_path(path, s_m: np.ndarray, offset_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, path heading) of the points offset_m to the left of the path at arc lengths s_m."""
    x0, y0, psi, _ = path.evaluate(s_m)
    return x0 - offset_m * np.sin(psi), y0 + offset_m * np.cos(psi), psi
