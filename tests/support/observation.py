"""An Observation builder for controller tests: every field at a neutral default, any overridden by keyword.

A field Observation gains is one line in DEFAULTS; until then the builder says which field lacks one.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from controllers.interface import Observation

DT_S = 0.05
"""The 20 Hz control period of the bench and the car [s]."""

# On a straight path, on it, at 10 m/s, no feedforward (units in the field names).
DEFAULTS: dict[str, float] = {
    "e_y_cog_m": 0.0,
    "e_y_preview_m": 0.0,
    "e_psi_rad": 0.0,
    "e_y_rate_mps": 0.0,
    "e_psi_rate_radps": 0.0,
    "v_x_mps": 10.0,
    "v_y_mps": 0.0,
    "yaw_rate_radps": 0.0,
    "kappa_1pm": 0.0,
    "kappa_preview_1pm": 0.0,
    "kappa_ahead_1pm": 0.0,
    "u_ff": 0.0,
    "u_applied_prev": 0.0,
}
AHEAD_SAMPLES = 4
"""Default length of the curvature profile ahead (enough for the profile-free families)."""


def observation(n: int = 1, *, k_ahead: int = AHEAD_SAMPLES, dt_s: float = DT_S, **overrides) -> Observation:
    """An Observation of ``n`` vehicles: DEFAULTS, then ``overrides`` by field name. A scalar fills the
    field (shape (n,), or (n, k_ahead) for kappa_ahead_1pm); an array is taken as it is and must have
    the field's number of dimensions and n rows."""
    names = {f.name for f in fields(Observation)} - {"dt_s"}
    unknown = set(overrides) - names
    if unknown:
        raise TypeError(f"Observation has no field {', '.join(sorted(unknown))}")
    values = {}
    for name in sorted(names):
        if name not in overrides and name not in DEFAULTS:
            raise TypeError(f"Observation.{name} has no default in tests/support/observation.py: add one to DEFAULTS")
        value = overrides.get(name, DEFAULTS.get(name))
        shape = (n, k_ahead) if name == "kappa_ahead_1pm" else (n,)
        if np.ndim(value) == 0:
            values[name] = np.full(shape, float(value))
        else:
            arr = np.asarray(value, dtype=float)
            if arr.ndim != len(shape) or arr.shape[0] != n:
                raise ValueError(f"{name}: shape {arr.shape}, expected {len(shape)} dimensions and {n} rows")
            values[name] = arr
    return Observation(**values, dt_s=dt_s)
