"""Shortcuts of the lockstep loop (sim.closed_loop) that must not change any result."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.interface import Observation
from controllers.observe import PROFILE_FREE_KINDS
from controllers.registry import get_setup, load_setups, make_controller
from controllers.vehicle_params import default_vehicle
from tests.support.observation import observation


def _obs(rng: np.random.Generator, n: int, k: int) -> Observation:
    f = lambda lo, hi: rng.uniform(lo, hi, n)  # noqa: E731
    return observation(
        n, e_y_cog_m=f(-1, 1), e_y_preview_m=f(-1, 1), e_psi_rad=f(-0.1, 0.1), e_y_rate_mps=f(-0.5, 0.5),
        e_psi_rate_radps=f(-0.1, 0.1), v_x_mps=f(2, 30), v_y_mps=f(-0.5, 0.5), yaw_rate_radps=f(-0.3, 0.3),
        kappa_1pm=f(-0.02, 0.02), kappa_preview_1pm=f(-0.02, 0.02), kappa_ahead_1pm=rng.uniform(-0.03, 0.03, (n, k)),
        u_ff=f(-0.2, 0.2), dt_s=0.05,
    )  # fmt: skip


@pytest.mark.parametrize("kind", sorted(PROFILE_FREE_KINDS))
def test_profile_free_families_ignore_the_curvature_ahead(kind: str) -> None:
    """Every setup of a family the loop feeds a one-sample profile: the same commands, bit for bit,
    as with the full 32-sample profile (of other values) over a sequence of steps."""
    setups = [s for s in load_setups().values() if s.kind == kind]
    assert setups
    veh = default_vehicle()
    for setup in setups:
        full, short = make_controller(setup, veh, 5, 0.05), make_controller(setup, veh, 5, 0.05)
        full.reset()
        short.reset()
        rng = np.random.default_rng(1)
        for _ in range(20):
            obs = _obs(rng, 5, 32)
            one = dataclasses.replace(obs, kappa_ahead_1pm=rng.uniform(-0.03, 0.03, (5, 1)))
            np.testing.assert_array_equal(full.step(obs), short.step(one))


def test_the_mpc_is_not_profile_free() -> None:
    """The MPC reads the profile: a different profile changes its command."""
    assert "nlmpc" not in PROFILE_FREE_KINDS
    veh = default_vehicle()
    setup = get_setup("nlmpc-3")
    a, b = make_controller(setup, veh, 5, 0.05), make_controller(setup, veh, 5, 0.05)
    obs = _obs(np.random.default_rng(2), 5, 32)
    other = dataclasses.replace(obs, kappa_ahead_1pm=obs.kappa_ahead_1pm + 0.01)
    assert np.any(a.step(obs) != b.step(other))
