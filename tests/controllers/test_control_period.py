"""One control period (controllers.sampling.CONTROL_PERIOD_S): both loops refuse a controller
discretised for another one, in one line, before anything runs."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.registry import get_setup, make_controller
from controllers.sampling import CONTROL_PERIOD_S
from controllers.vehicle_params import default_vehicle
from reference.trajectories import get_trajectory
from sim.closed_loop import Group, simulate_groups
from sim.vehicle import VehicleVariants
from vehicle_io.loop import ControlLoop, LoopConfig

VEH = default_vehicle()


def _loop(controller, config: LoopConfig) -> ControlLoop:
    """ControlLoop's constructor with placeholders for the I/O: the period check comes first."""
    io = {k: object() for k in ("bus", "codec", "store", "gnss", "localization", "path", "plan", "clock")}
    return ControlLoop(**io, vehicle=VEH, setup=get_setup("pid-1"), controller=controller, config=config)


def test_the_defaults_are_the_one_period():
    assert LoopConfig().period_s == CONTROL_PERIOD_S == 0.05  # 20 Hz, §5.1.3 / §6.1
    assert make_controller(get_setup("lqr-1"), VEH).dt_s == CONTROL_PERIOD_S


@pytest.mark.parametrize("name", ["pid-1", "lqr-1", "mfc-1", "nlmpc-1", "p-1"])
@pytest.mark.parametrize("ctl_dt,loop_dt", [(0.04, CONTROL_PERIOD_S), (CONTROL_PERIOD_S, 0.1)])
def test_the_car_loop_refuses_another_period(name, ctl_dt, loop_dt):
    ctl = make_controller(get_setup(name), VEH, 1, ctl_dt)
    with pytest.raises(ValueError) as exc:
        _loop(ctl, LoopConfig(period_s=loop_dt))
    msg = str(exc.value)
    assert "\n" not in msg and msg == (f"controller {name!r} is discretised for T_s = {ctl_dt:g} s, the loop runs "
                                       f"at {loop_dt:g} s: build it for the loop's period")


def test_the_lockstep_refuses_another_period():
    """A pre-built controller (as the tuner passes them) of another period: refused before the run."""
    ctl = make_controller(get_setup("mfc-1"), VEH, 2, 0.1)
    group = Group(get_setup("mfc-1"), VehicleVariants.nominal(VEH, 2), ctl)
    with pytest.raises(ValueError, match=r"^controller 'mfc-1' is discretised for T_s = 0.1 s, the loop runs at "
                                         r"0.05 s"):
        simulate_groups(get_trajectory("T1"), [group], vehicle=VEH, t_max_s=1.0)


def test_a_period_equal_to_rounding_is_accepted():
    """The check compares to 1e-9 relative: a period computed as 1 / 20 Hz is the same period."""
    ctl = make_controller(get_setup("pid-1"), VEH, 1, 1.0 / 20.0 * (1 + 1e-12))
    res = simulate_groups(get_trajectory("T1"), [Group(get_setup("pid-1"), VehicleVariants.nominal(VEH, 1), ctl)],
                          vehicle=VEH, t_max_s=0.5)
    assert np.all(np.isfinite(res.u_fb))


@pytest.mark.parametrize("dt", [0.0, -0.05, float("nan"), float("inf")])
def test_a_controller_needs_a_positive_sample_time(dt):
    with pytest.raises(ValueError, match=r"^controller 'pid-1': sample time must be a finite number > 0 s"):
        make_controller(get_setup("pid-1"), VEH, 1, dt)
