"""The bench predicts the CAN demo: the lockstep simulation (sim.closed_loop, what bench, tune and
robustness run) and the one-process CAN demo (the stack's ControlLoop against the simulator node,
over CAN frames and NMEA; latctl.virtual_time runs it in virtual time, deterministically) give the
same drive.

Both run the same pipeline (controllers.lateral_step), the same localization
(vehicle_io.localization) and the same vehicle model; they are driven by the same sensor stream
here by turning the sensor noise off (the node samples its sensors every 10 ms tick, the lockstep
every 50 ms cycle, so with noise on their draws differ and only seed averages could agree). What
remains different, and why the bounds are not zero:
- CAN quantisation: STEER_CMD's angle has a 1 mrad resolution, the wheel speeds 0.01 m/s, the IMU's
  yaw rate 1e-4 rad/s (dbc/latctl.dbc); NMEA positions are rounded to 1e-9 deg (0.1 mm);
- timing: a command computed at cycle time t reaches the EPS at the node's next 10 ms tick (the
  lockstep applies it at once), and the stack reads the latest 10/20 ms CAN frames (the lockstep
  samples its sensors at the cycle time);
- the start: the stack engages after its inputs are valid (0.55 s), the lockstep steers from t = 0,
  so the commands are compared at equal arc length, not equal time.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.virtual_time import run_virtual_time
from reference.metrics import iae_m, mle_m
from reference.trajectories import get_trajectory
from sim.closed_loop import simulate
from sim.sensors import SensorConfig

pytestmark = pytest.mark.slow  # a CAN drive of T1 in virtual time: 8-20 s each

METRIC_REL_TOL = 0.05
"""Issue #13: truth IAE and MLE of the two runners within 5 %."""
CMD_MEDIAN_TOL_RAD = 0.002
"""Median |command difference| at equal arc length: two STEER_CMD resolution steps (1 mrad each:
the CAN run's quantisation and one 10 ms actuation delay's worth of command change on T1)."""


@pytest.mark.parametrize("setup_name", ["pid-1", "lqr-1", "samfc-1", "nlmpc-3"])
def test_lockstep_and_can_demo_drive_alike(setup_name):
    traj, setup, vehicle = get_trajectory("T1"), get_setup(setup_name), default_vehicle()
    can_run = run_virtual_time(traj, setup, vehicle, noise=False)
    lock = simulate(traj, setup, vehicle=vehicle, sensors=SensorConfig(enabled=False))
    assert can_run.drive.end_reached and not can_run.drive.disengagements, can_run.drive.disengagements
    assert bool(lock.success[0])

    truth = can_run.truth
    during = (truth.t_s <= can_run.drive.t_s[-1]) & np.isfinite(truth.e_y_m)
    can_iae, can_mle = float(iae_m(truth.e_y_m[during], truth.t_s[during])), float(mle_m(truth.e_y_m[during]))
    row = lock.metrics()[0]
    assert can_iae == pytest.approx(row["iae_m"], rel=METRIC_REL_TOL), (can_iae, row["iae_m"])
    assert can_mle == pytest.approx(row["mle_m"], rel=METRIC_REL_TOL), (can_mle, row["mle_m"])

    # Commands at equal arc length, once both steer (the CAN run from its engagement on).
    eng = can_run.drive.engaged & np.isfinite(can_run.drive.s_m)
    s_lock, cmd_lock = lock.series("s_m", 0), lock.series("sw_angle_ref_rad", 0)
    keep = np.concatenate([[True], np.diff(s_lock) > 0])  # strictly increasing for the interpolation
    s_can = can_run.drive.s_m[eng]
    inside = (s_can > s_lock[keep][0] + 5.0) & (s_can < s_lock[keep][-1])
    ref = np.interp(s_can[inside], s_lock[keep], cmd_lock[keep])
    diff = np.abs(can_run.drive.sw_angle_cmd_rad[eng][inside] - ref)
    assert float(np.median(diff)) <= CMD_MEDIAN_TOL_RAD, np.percentile(diff, [50, 90, 100])
