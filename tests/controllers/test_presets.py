"""The 15 Table 3 presets: they load, carry the paper's values, construct and step."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.interface import Controller, Setup
from controllers.registry import load_setups, make_controller
from controllers.vehicle_params import VehicleParams, default_vehicle
from tests.support.observation import observation

# Table 3 of the paper (d_p read as d_p0).
TABLE3 = {
    "lqr-1": ({"q1": 0.002, "q2": 0.0002, "q3": 0.001, "q4": 0.0002, "n_lqr": 6.158}, 0.0),
    "lqr-2": ({"q1": 0.002, "q2": 0.0002, "q3": 0.001, "q4": 0.0002, "n_lqr": 9.543}, 0.0),
    "lqr-3": ({"q1": 0.001, "q2": 0.0002, "q3": 0.001, "q4": 0.0001, "n_lqr": 7.911}, 0.0),
    "mfc-1": ({"kp": 0.0, "kd": 3.337, "alpha": 373.2}, 1.516),
    "mfc-2": ({"kp": 0.0, "kd": 3.603, "alpha": 502.4}, 1.149),
    "mfc-3": ({"kp": 0.0, "kd": 1.810, "alpha": 373.8}, 0.516),
    "samfc-1": ({"kp": 0.0, "kd": 4.266, "alpha0": 94.4, "vx0_mps": 2.68, "k_alpha": 10.0}, 1.0),
    "samfc-2": ({"kp": 0.75, "kd": 2.766, "alpha0": 93.6, "vx0_mps": 12.78, "k_alpha": 10.0}, 0.625),
    "samfc-3": ({"kp": 0.125, "kd": 2.141, "alpha0": 93.0, "vx0_mps": 10.66, "k_alpha": 10.0}, 0.0),
    "pid-1": ({"kp": 0.160, "kd": 0.030, "ki": 0.0, "n_pid": 8.0}, 1.763),
    "pid-2": ({"kp": 0.153, "kd": 0.065, "ki": 0.0, "n_pid": 20.0}, 0.059),
    "pid-3": ({"kp": 0.071, "kd": 0.027, "ki": 0.0, "n_pid": 3.0}, 2.346),
    # Table 3's w is MATLAB's weight, squared in MATLAB's cost: Eq. 23's weight is w^2
    "nlmpc-1": ({"hp": 11, "hc": 3, "w_du": 15.00**2}, 0.0),
    "nlmpc-2": ({"hp": 13, "hc": 4, "w_du": 26.08**2}, 0.234),
    "nlmpc-3": ({"hp": 21, "hc": 3, "w_du": 43.11**2}, 0.078),
}
VEH = default_vehicle()


def _obs(n: int, e_y: float):
    """On a straight path at 12 m/s, e_y left of it, a profile of 32 samples (the MPC's)."""
    return observation(n, k_ahead=32, e_y_cog_m=e_y, e_y_preview_m=e_y, v_x_mps=12.0)


def test_all_fifteen_presets_carry_table3() -> None:
    setups = load_setups()
    assert set(TABLE3) <= set(setups)
    for kind in ("lqr", "mfc", "samfc", "pid", "nlmpc"):  # one preview time per family (presets.toml)
        assert len({setups[n].preview_time_s for n in TABLE3 if n.startswith(kind + "-")}) == 1
    for name, (params, d_p0) in TABLE3.items():
        s = setups[name]
        assert s.kind == name.split("-")[0]
        assert s.params == pytest.approx(params)
        assert s.preview_distance_m == d_p0


@pytest.mark.parametrize("setup", sorted(TABLE3), indirect=True)
def test_preset_constructs_and_steps(setup: Setup, vehicle: VehicleParams) -> None:
    ctl = make_controller(setup, vehicle, n=3, dt_s=0.05)
    assert isinstance(ctl, Controller)
    ctl.reset()
    for _ in range(3):
        u = ctl.step(observation(3, e_y_cog_m=0.5, e_y_preview_m=0.5, v_x_mps=12.0, k_ahead=32))
        assert u.shape == (3,) and np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)
        for key, val in ctl.diagnostics.items():
            assert np.shape(val) == (3,), key
    if setup.name not in ("mfc-1", "mfc-2", "mfc-3", "samfc-1"):  # pure-derivative iPDs ignore a constant offset
        assert np.all(u < 0.0)  # left of the path -> steer right


def test_unknown_kind() -> None:
    with pytest.raises(ValueError, match="unknown controller kind"):
        make_controller(Setup("bad", "fuzzy", {}), VEH)
