"""The shared Observation builder (tests.support.observation): what it fills, what it refuses."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from controllers.interface import Observation
from tests.support.observation import DEFAULTS, observation


def test_every_field_has_a_default_and_overrides_land_where_named():
    """A field Observation gains without a line in DEFAULTS fails here first (and in every builder call)."""
    assert {f.name for f in fields(Observation)} - {"dt_s"} == set(DEFAULTS)
    obs = observation(3, k_ahead=7, dt_s=0.1, e_y_preview_m=0.5, v_x_mps=np.array([1.0, 2.0, 3.0]))
    assert obs.n == 3 and obs.dt_s == 0.1 and obs.kappa_ahead_1pm.shape == (3, 7)
    np.testing.assert_array_equal(obs.e_y_preview_m, [0.5, 0.5, 0.5])
    np.testing.assert_array_equal(obs.v_x_mps, [1.0, 2.0, 3.0])
    for name, value in DEFAULTS.items():
        if name not in ("e_y_preview_m", "v_x_mps"):
            assert np.all(getattr(obs, name) == value), name


def test_an_unknown_field_or_a_wrong_shape_is_refused():
    with pytest.raises(TypeError, match="no field e_y_m"):
        observation(e_y_m=1.0)
    with pytest.raises(ValueError, match="v_x_mps: shape"):
        observation(2, v_x_mps=np.ones(3))
    with pytest.raises(ValueError, match="kappa_ahead_1pm: shape"):
        observation(2, kappa_ahead_1pm=np.zeros(2))
