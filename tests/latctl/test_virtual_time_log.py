"""A drive in virtual time writes the log ``latctl demo`` writes (latctl.virtual_time, ``log_path``):
the same channels, stamped with the virtual clock, with the node's truth and fault events, so a
deterministic logged drive takes a second (the identification and validation tools read such logs)."""

from __future__ import annotations

import numpy as np

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.stack import drive_summary
from latctl.virtual_time import run_virtual_time
from reference.metrics import evaluate_drive
from reference.trajectories import get_trajectory
from sim.faults import parse_fault
from vehicle_io.log_schema import TOPIC_CYCLE
from vehicle_io.mcap_read import DriveLog


def test_a_virtual_time_drive_logs_what_a_demo_logs(tmp_path):
    path = tmp_path / "vt.mcap"
    traj, setup = get_trajectory("T1"), get_setup("pid-1")
    run = run_virtual_time(traj, setup, default_vehicle(), seed=3, t_max_s=10.0, log_path=path,
                           faults=[parse_fault("actuator_fault@5s+0.5s")])
    log = DriveLog(path)
    assert log.complete and log.verify()
    t_cycle, _, cycles = log.messages(TOPIC_CYCLE)
    assert len(cycles) == len(run.drive.t_s)
    np.testing.assert_array_equal([c["t_s"] for c in cycles], run.drive.t_s)
    # log time is the virtual clock: cycle k at k * 50 ms after the first, CAN frames within that span
    t_cycle = (np.asarray(t_cycle) - t_cycle[0]) / 1e9
    np.testing.assert_allclose(t_cycle, run.drive.t_s - run.drive.t_s[0], atol=1e-6)
    t_can = np.asarray(log.messages("/can/raw")[0])
    assert np.all(np.diff(t_can) >= 0) and len(t_can) > 10 * len(cycles)  # ~18 a cycle
    _, _, events = log.messages("/events")
    faults = [(e["phase"], e["t_s"]) for e in events if e["kind"] == "sim_fault"]
    assert faults == [("start", 5.0), ("end", 5.5)]
    assert len(log.messages("/sim/truth")[2]) > 50
    # the metrics from the log alone equal the drive's own
    c = log.columns(TOPIC_CYCLE)
    from_log = evaluate_drive(c["t_s"], c["e_y_cog_m"], c["u_fb"], np.asarray(c["straight"], bool),
                              np.asarray(c["engaged"], bool))
    own = drive_summary(run.drive, traj, setup)
    for k in ("iae_m", "mle_m"):
        assert from_log[k] == own[k]
