"""Monte Carlo robustness (§5.3): the variants' distributions, 0 % / 100 % extremes, resume."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from controllers.interface import Setup
from sim.campaign import Executor, derive_seed, read_csv
from sim.robustness import RobustnessJob, job_variants, run_robustness_job, run_setups

N = 20_000


@pytest.fixture(scope="module")
def traj(short_trajectory_csv) -> str:
    """The trajectory every robustness run here drives (by path, as a campaign job names it)."""
    return short_trajectory_csv


STABLE = Setup("p-stable", "p", {"kp": 0.12}, 2.0, 0.7)  # the p-1 baseline
UNSTABLE = Setup("p-unstable", "p", {"kp": -0.2}, 2.0, 0.7)  # positive feedback: steers away from the path


def test_variants_have_the_stated_distributions():
    v = job_variants(RobustnessJob((0,), (STABLE,), "T5", N, seed=11))
    se = 1.0 / np.sqrt(N)
    for x, mean, sd in ((v.mass_kg, 1372.0, 137.2), (v.yaw_inertia_kgm2, 1990.0, 199.0),
                        (v.peak_cornering_stiffness_npr, 80157.0, 16031.0)):
        assert abs(x.mean() - mean) < 4 * sd * se  # sampling error of the mean
        assert abs(x.std(ddof=1) - sd) < 4 * sd * se / np.sqrt(2)  # ... and of the standard deviation
        assert scipy.stats.kstest(x, "norm", args=(mean, sd)).pvalue > 1e-3
    mu = v.friction
    assert mu.min() >= 0.5 and mu.max() <= 1.17
    assert mu.min() < 0.5 + 1e-3 and mu.max() > 1.17 - 1e-3  # the whole interval is used
    assert abs(mu.mean() - 0.835) < 4 * (0.67 / np.sqrt(12)) * se
    assert scipy.stats.kstest(mu, "uniform", args=(0.5, 0.67)).pvalue > 1e-3
    # the four parameters are drawn independently
    c = np.corrcoef(np.vstack([v.mass_kg, v.yaw_inertia_kgm2, mu, v.peak_cornering_stiffness_npr]))
    assert np.all(np.abs(c[np.triu_indices(4, 1)]) < 4 * se)


def test_every_setup_meets_the_same_vehicles_and_noise_is_not_the_variant_stream():
    a = job_variants(RobustnessJob((0,), (STABLE,), "T5", 50, seed=4))
    b = job_variants(RobustnessJob((7, 8), (UNSTABLE, STABLE), "T1", 50, seed=4))
    assert np.array_equal(a.mass_kg, b.mass_kg) and np.array_equal(a.friction, b.friction)
    assert derive_seed(4, "robustness-noise") != 4


def test_unstable_scores_zero_stable_scores_all_and_resume(traj, tmp_path):
    setups = [(0, STABLE, {"setup": "stable"}), (1, UNSTABLE, {"setup": "unstable"})]
    landed = []

    def stop(row):
        landed.append(row)
        raise KeyboardInterrupt("simulated interruption")

    with Executor(workers=1) as ex:
        with pytest.raises(KeyboardInterrupt):
            run_setups(setups, tmp_path / "robustness.csv", n_variants=6, trajectory=traj, seed=2, group=1,
                       executor=ex, show_progress=False, on_result=stop)
        assert len(read_csv(tmp_path / "robustness.csv")) == 1
        res = run_setups(setups, tmp_path / "robustness.csv", n_variants=6, trajectory=traj, seed=2, group=1,
                         executor=ex, show_progress=False)
    assert res.computed == 1 and res.runs_computed == 6
    by = {r["setup"]: r for r in res.rows}
    assert by["stable"]["success_rate"] == 1.0 and by["stable"]["n_success"] == 6
    assert by["unstable"]["success_rate"] == 0.0 and by["unstable"]["n_end_reached"] == 0
    # the resumed row is the one computed before the interruption
    assert by[landed[0]["setup"]]["n_success"] == landed[0]["n_success"]
    # a single job run directly agrees with the campaign (same variants, same noise)
    (direct,) = run_robustness_job(RobustnessJob((1,), (UNSTABLE,), traj, 6, 2))
    assert direct["n_success"] == by["unstable"]["n_success"]
    assert direct["median_max_abs_e_y_m"] == by["unstable"]["median_max_abs_e_y_m"] >= 3.0
    with pytest.raises(ValueError, match="other arguments"):
        run_setups(setups, tmp_path / "robustness.csv", n_variants=5, trajectory=traj, seed=2, group=1,
                   executor=Executor(workers=1), show_progress=False)
    with pytest.raises(ValueError, match="--group"):
        run_setups(setups, tmp_path / "robustness.csv", n_variants=6, trajectory=traj, seed=2, group=2,
                   executor=Executor(workers=1), show_progress=False)


def test_grouped_batch_keeps_each_setups_slice(traj, tmp_path):
    # both setups in one vehicle batch: the slices must not mix (0 % and 100 % again)
    res = run_setups([(5, UNSTABLE, {}), (9, STABLE, {})], tmp_path / "r.csv", n_variants=4, trajectory=traj, seed=1,
                     group=2, executor=Executor(workers=1), show_progress=False)
    assert [(r["point"], r["success_rate"], r["group_size"]) for r in res.rows] == [(5, 0.0, 2), (9, 1.0, 2)]
