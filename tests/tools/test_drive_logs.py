"""Drive logs of simulated drives, decoded by the tools: the metrics from the log alone equal the
run's own to 1e-9."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.stack import drive_summary
from reference.trajectories import get_trajectory
from sim.closed_loop import simulate
from sim.sim_log import write_sim_log

ROOT = Path(__file__).resolve().parents[2]
KEYS = ("iae_m", "mle_m", "m_eps", "m_zeta")


def _log_metrics(path: Path) -> dict:
    out = subprocess.run([sys.executable, str(ROOT / "tools" / "log_metrics.py"), str(path), "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.slow
def test_lockstep_log_metrics_equal_the_run(tmp_path):
    traj, setup = get_trajectory("T3"), get_setup("lqr-1")
    res = simulate(traj, setup, seed=5)
    own = res.metrics()[0]
    path = write_sim_log(tmp_path / "sim.mcap", res, traj, setup, default_vehicle()).path
    got = _log_metrics(Path(path))
    for k in KEYS:
        assert got[k] == pytest.approx(own[k], abs=1e-9), k


@pytest.mark.realtime
@pytest.mark.slow
def test_realtime_log_metrics_equal_the_loop(realtime_t3):
    """The log of a real-time drive of T3 (tests/conftest.py's realtime_t3)."""
    traj = get_trajectory("T3")
    own = drive_summary(realtime_t3.demo.result, traj, get_setup(realtime_t3.setup))
    got = _log_metrics(realtime_t3.log)
    for k in KEYS:
        assert got[k] == pytest.approx(own[k], abs=1e-9), k
