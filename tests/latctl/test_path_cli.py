"""``latctl path fit`` and a recorded path CSV on ``-t``: the happy path, as a user runs them.
(Bad input, one line and exit 2: tests/latctl/test_cli_errors.py, cases path-fit-*.)"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reference.path_fit import DEFAULT_POSITION_SIGMA_M, MAX_DEVIATION_SIGMAS
from reference.trajectories import Trajectory
from tests.support.trajectories import short_trajectory

ROOT = Path(__file__).resolve().parents[2]


def _latctl(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "latctl.cli", *args], capture_output=True, text=True, timeout=120,
                          cwd=cwd, env=env)


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """S1 (130 m) as a receiver records it: x, y, v every 0.5 m with 0.02 m of noise, no header line."""
    d = tmp_path_factory.mktemp("pathcli")
    tr = short_trajectory()
    s = np.arange(0.0, tr.length_m, 0.5)
    x, y, _, _ = tr.path.evaluate(s)
    rng = np.random.default_rng(7)
    x, y = x + rng.normal(0, 0.02, len(s)), y + rng.normal(0, 0.02, len(s))
    v = np.interp(s, tr.path.s_m, tr.speed_mps)
    f = d / "rec.csv"
    f.write_text("x,y,v\n" + "\n".join(f"{a:.4f},{b:.4f},{c:.4f}" for a, b, c in zip(x, y, v, strict=True)) + "\n")
    return f


def test_path_fit_writes_the_fitted_path_and_the_plot(recording):
    """exit 0; OUT.csv loads as given (smooth=1) and is the fit -t makes of IN.csv; the residual
    figures printed are the fit's, within its tolerance; --plot writes a PNG."""
    d = recording.parent
    r = _latctl("path", "fit", str(recording), "out.csv", "--plot", "fit.png", cwd=d)
    assert r.returncode == 0, r.stderr
    fitted = Trajectory.from_csv(recording, fit_sigma_m=DEFAULT_POSITION_SIGMA_M)
    assert fitted.fit is not None and fitted.fit.summary() in r.stdout
    assert fitted.fit.max_deviation_m < MAX_DEVIATION_SIGMAS * DEFAULT_POSITION_SIGMA_M
    out = Trajectory.from_csv(d / "out.csv", fit_sigma_m=DEFAULT_POSITION_SIGMA_M)
    assert out.fit is None  # smooth=1: not fitted again
    assert np.abs(out.path.kappa_1pm - fitted.path.kappa_1pm).max() < 1e-9
    assert np.abs(out.path.x_m - fitted.path.x_m).max() < 1e-9 and out.length_m == pytest.approx(fitted.length_m)
    assert (d / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_fits_a_recorded_path_and_reports_it(recording):
    """simulate -t REC.csv: the fit's line on stderr (sigma as --path-sigma-m says), the run succeeds."""
    r = _latctl("simulate", "-t", str(recording), "--path-sigma-m", "0.03", cwd=recording.parent)
    assert r.returncode == 0, r.stderr
    assert "rec: path fit: 260 points, sigma 0.03 m: residual RMS" in r.stderr
    assert "yes" in r.stdout.splitlines()[-1]


def test_simulate_path_noise_measures_against_the_true_path(short_trajectory_csv, tmp_path):
    """simulate --path-noise-m 0.1: the car follows the recording (Trajectory.recorded, same seed),
    and its errors against the true path differ from those against the recording by at most the
    recording's offset from the true path (triangle inequality: |e_true - e_rec| <= offset, up to
    the two projections' foot points being a few cm apart: 0.01 m allowed)."""
    import json

    from reference.path_fit import path_difference
    from reference.trajectories import get_trajectory

    r = _latctl("simulate", "-t", short_trajectory_csv, "--path-noise-m", "0.1", "--seed", "3", "--json",
                cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    row = json.loads(r.stdout)
    truth = get_trajectory(short_trajectory_csv)
    offset = path_difference(truth.recorded(0.1, 3).path, truth.path).offset_max_m
    assert 0.05 < offset < 0.5  # 0.1 m of noise leaves a recording a few cm off the road
    assert abs(row["mle_true_path_m"] - row["mle_m"]) <= offset + 0.01
    assert abs(row["iae_true_path_m"] - row["iae_m"]) <= offset + 0.01
    assert row["iae_true_path_m"] != row["iae_m"]
