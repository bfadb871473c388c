"""The 15 Table 3 setups in the closed-loop simulation: initial offset on a straight, and T1-T6.

Known failures, kept visible as strict xfails: NLMPC-1 and NLMPC-2 (horizons of 0.55 s and 0.65 s,
no terminal cost) oscillate with growing amplitude in this simulator. Their Eq. 7 predictions
match the simulated car given the actual steering angle; the loop is destabilised by the
steering actuator's 0.28 s lag (the PD of §5.1.1), which Eq. 7 does not model, together with the
short horizons: NLMPC-1's weight with a horizon of 16 or 22 samples is stable on T1 and T2, and
with a 4x faster actuator NLMPC-1/2 pass T2. NLMPC-3 (21 samples) is stable everywhere.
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
UNSTABLE_HERE = {"nlmpc-1", "nlmpc-2"}
VEH = default_vehicle()


# NLMPC-3 from a 1 m offset at standstill: lightly damped while accelerating (2-13 m/s), it swings
# to -0.98 m at 3.5 s and +1.01 m at 5.1 s, then settles below 5 cm after 13 s. It converges, but
# the error does grow past the initial offset once.
UNDERDAMPED_START = {"nlmpc-3"}


def _param(name: str, also: frozenset[str] = frozenset()):
    if name in UNSTABLE_HERE:
        reason = "short-horizon MPC vs. the unmodeled 0.28 s steering lag (module docstring)"
        return pytest.param(name, marks=pytest.mark.xfail(strict=True, reason=reason))
    if name in also:
        reason = "NLMPC-3 swings +-1 m from standstill before settling (see UNDERDAMPED_START)"
        return pytest.param(name, marks=pytest.mark.xfail(strict=True, reason=reason))
    return name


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


@pytest.mark.parametrize("name", [_param(n, frozenset(UNDERDAMPED_START)) for n in NAMES])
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


@pytest.fixture(scope="module", params=["T1", "T2", "T3", "T4", "T5", "T6"])
def benchmark_run(request):
    return request.param, _run(get_trajectory(request.param), record=False)


@pytest.mark.slow
@pytest.mark.parametrize("name", [_param(n) for n in NAMES])
def test_benchmark_trajectories_meet_the_success_criterion(benchmark_run, name: str) -> None:
    traj, res = benchmark_run
    i = NAMES.index(name)
    assert res.end_reached[i], f"{name} on {traj}: end not reached"
    assert res.max_abs_e_y_m[i] < 3.0, f"{name} on {traj}: |e_y| reached {res.max_abs_e_y_m[i]:.2f} m"
