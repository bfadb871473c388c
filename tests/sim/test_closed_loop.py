"""The lockstep closed-loop simulation with the foundation's proportional baseline."""

import numpy as np
import pytest

from controllers.interface import Setup
from reference.trajectories import get_trajectory
from sim.closed_loop import Group, simulate, simulate_groups
from sim.sensors import SensorConfig
from sim.variants import sample_variants
from tests.support.trajectories import straight_trajectory

P1 = Setup("p-test", "p", {"kp": 0.12}, preview_distance_m=2.0, preview_time_s=0.7)


@pytest.fixture(scope="module")
def t3():
    return get_trajectory("T3")


def test_completes_and_reports_success(t3):
    r = simulate(t3, P1)
    assert r.success.all() and r.end_reached.all()
    e = r.series("e_y_cog_m", 0)
    assert np.abs(e).max() == pytest.approx(r.max_abs_e_y_m[0]) and r.max_abs_e_y_m[0] < 3.0
    assert abs(r.duration_s[0] - t3.duration_s) < 3.0
    assert r.series("s_m", 0)[-1] >= t3.length_m - 1.0


def test_initial_offset_decays():
    r = simulate(straight_trajectory(), P1, initial_offset_m=1.0, sensors=SensorConfig(enabled=False))
    e = r.series("e_y_cog_m", 0)
    assert e[0] == pytest.approx(1.0, abs=1e-9)
    assert np.abs(e[200:]).max() < 0.05  # after 10 s


def test_unstable_gain_fails_the_criterion(t3):
    bad = Setup("p-bad", "p", {"kp": -0.3}, 2.0, 0.4)
    r = simulate(t3, bad)
    assert not r.success[0]
    assert r.max_abs_e_y_m[0] >= 3.0


def test_groups_equal_separate_runs(t3):
    """Setups sharing one batch behave exactly as when run alone (sensor noise off: the noise
    generator's draws depend on the batch size)."""
    var = sample_variants(3, seed=4)
    other = Setup("p-2", "p", {"kp": 0.05}, 1.0, 1.0)
    quiet = SensorConfig(enabled=False)
    both = simulate_groups(t3, [Group(P1, var.take([0, 1])), Group(other, var.take([2]))], sensors=quiet)
    alone_a = simulate(t3, P1, variants=var.take([0, 1]), sensors=quiet)
    alone_b = simulate(t3, other, variants=var.take([2]), sensors=quiet)
    t = min(len(alone_a.t_s), len(both.t_s))
    np.testing.assert_allclose(both.e_y_cog_m[:t, :2], alone_a.e_y_cog_m[:t], rtol=1e-12, atol=1e-12)
    tb = min(len(alone_b.t_s), len(both.t_s))
    np.testing.assert_allclose(both.e_y_cog_m[:tb, 2], alone_b.e_y_cog_m[:tb, 0], rtol=1e-12, atol=1e-12)
    assert both.setups == ["p-test", "p-test", "p-2"]


def test_seeded_noise_is_reproducible(t3):
    a, b = simulate(t3, P1, seed=7), simulate(t3, P1, seed=7)
    np.testing.assert_array_equal(a.u_fb, b.u_fb)
    c = simulate(t3, P1, seed=8)
    assert not np.array_equal(a.u_fb[: len(c.t_s)], c.u_fb[: len(a.t_s)])


def test_metrics_keys(t3):
    row = simulate(t3, P1).metrics()[0]
    assert {"trajectory", "controller", "iae_m", "mle_m", "m_eps", "m_zeta", "duration_s", "success"} <= set(row)
    assert row["iae_m"] > 0 and row["mle_m"] >= row["iae_m"]
