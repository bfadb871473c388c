"""The 15 Table 3 setups in the closed-loop simulation: initial offset on a straight, and T1-T6.

Known failures, kept visible as strict xfails: NLMPC-1 (horizon of 11 samples = 0.55 s, control
horizon 3, only e_y weighted, no terminal cost) from a 1 m offset while accelerating from
standstill (it swings to -1.2 m and +1.7 m) and on T4 at 33 m/s (a 1.2 Hz oscillation that
grows until |e_y| > 3 m). With the steering PD's derivative on the measurement only (a 0.28 s
actuator lag Eq. 7 does not model) NLMPC-1 and NLMPC-2 failed on every trajectory; with the
PD on the error (sim/vehicle.py) every other case passes.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from sim.closed_loop import Group, simulate_groups
from sim.sensors import SensorConfig
from sim.trajectories import SpeedLimits, Straight, Trajectory, build_path, get_trajectory, speed_profile
from sim.vehicle import VehicleVariants

NAMES = [f"{kind}-{i}" for kind in ("lqr", "mfc", "samfc", "pid", "nlmpc") for i in (1, 2, 3)]
# iPDs with K_p = 0: e'' = -K_d e' leaves a constant offset
NO_PROPORTIONAL = {"mfc-1", "mfc-2", "mfc-3", "samfc-1"}
# (case, setup) pairs that fail here: see the module docstring.
UNSTABLE_HERE = {("offset", "nlmpc-1"), ("T4", "nlmpc-1")}
TRAJECTORIES = ("T1", "T2", "T3", "T4", "T5", "T6")
VEH = default_vehicle()


def _param(case: str, name: str, *values: str):
    """``values`` (default ``name``) as a test parameter, a strict xfail if ``(case, name)`` fails here."""
    marks = ()
    if (case, name) in UNSTABLE_HERE:
        reason = "NLMPC-1's 0.55 s horizon without terminal cost (module docstring)"
        marks = pytest.mark.xfail(strict=True, reason=reason)
    return pytest.param(*(values or (name,)), marks=marks, id="-".join(values or (name,)))


def _run(traj: Trajectory, **kw):
    groups = [Group(get_setup(n), VehicleVariants.nominal(VEH, 1)) for n in NAMES]
    return simulate_groups(traj, groups, vehicle=VEH, **kw)


@pytest.fixture(scope="module")
def offset_run():
    length = 700.0
    path = build_path([Straight(length)], length)
    limits = SpeedLimits(15.0, 2.0, 2.0, 4.0)
    traj = Trajectory("straight", "1 m offset", path, speed_profile(path, limits), limits)
    return _run(traj, initial_offset_m=1.0, sensors=SensorConfig(enabled=False))


@pytest.mark.parametrize("name", [_param("offset", n) for n in NAMES])
def test_initial_offset_never_grows_and_converges(offset_run, name: str) -> None:
    i = NAMES.index(name)
    live = offset_run.active[:, i]
    e = np.abs(offset_run.e_y_cog_m[live, i])
    assert offset_run.success[i]
    assert e[0] == pytest.approx(1.0, abs=1e-6)
    assert e.max() <= 1.0 + 1e-3  # never larger than the initial offset
    last = e[-100:]  # the last 5 s
    if name in NO_PROPORTIONAL:
        assert last.min() > 0.9  # the offset stays: no proportional or integral action
    else:
        # below 10 % of the offset after ~45 s; SAMFC-3 is the slowest: its iPD's closed loop
        # y'' + K_d y' + K_p y = 0 has a pole at -0.06 1/s (K_p = 0.125, K_d = 2.141)
        assert last.max() < 0.1
        assert last.max() < 0.5 * e[len(e) // 2 :].max() + 1e-3  # still shrinking or settled


@pytest.fixture(scope="module")
def benchmark_runs():
    """All 15 setups on one trajectory per batch, run on first use."""
    runs: dict[str, object] = {}

    def get(traj: str):
        if traj not in runs:
            runs[traj] = _run(get_trajectory(traj), record=False)
        return runs[traj]

    return get


@pytest.mark.slow
@pytest.mark.parametrize(("traj", "name"), [_param(t, n, t, n) for t in TRAJECTORIES for n in NAMES])
def test_benchmark_trajectories_meet_the_success_criterion(benchmark_runs, traj: str, name: str) -> None:
    res = benchmark_runs(traj)
    i = NAMES.index(name)
    assert res.end_reached[i], f"{name} on {traj}: end not reached"
    assert res.max_abs_e_y_m[i] < 3.0, f"{name} on {traj}: |e_y| reached {res.max_abs_e_y_m[i]:.2f} m"
