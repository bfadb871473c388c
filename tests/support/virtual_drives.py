"""Virtual-time CAN drives (latctl.virtual_time) that more than one test module checks: each
(trajectory, setup, seed, noise) of the default vehicle is driven once per test process. Its tests
read the VirtualRun, none changes it."""

from __future__ import annotations

from functools import cache

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.virtual_time import VirtualRun, run_virtual_time
from reference.trajectories import get_trajectory


@cache
def virtual_drive(trajectory: str, setup: str, seed: int = 0, noise: bool = True) -> VirtualRun:
    """T1 with nlmpc-3, seed 0, noise on is both runner_equivalence's and port_drive's reference."""
    return run_virtual_time(get_trajectory(trajectory), get_setup(setup), default_vehicle(), seed=seed, noise=noise)
