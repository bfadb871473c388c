"""Bad input on the command line: every case exits with status 2 and one line on stderr, never a
traceback. Each case runs ``python -m latctl.cli ...`` in a subprocess (as a user would); they run
concurrently, a handful per command.
"""

from __future__ import annotations

import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CASE_TIMEOUT_S = 120.0


def _bad_files(d: Path) -> dict[str, str]:
    bad_csv = d / "bad.csv"
    bad_csv.write_text("s,x,y,psi,kappa,v\n0,0,0,0,0,1\n1,1,0,0,0,nan\n")
    bad_toml = d / "vehicle.toml"
    text = resources.files("controllers").joinpath("data/vehicle.toml").read_text()
    bad_toml.write_text(text.replace("mass_kg = 1372.0", "mass_kg = [1, 2]"))
    bad_faults = d / "faults.toml"
    bad_faults.write_text('[[fault]]\nkind = "can_loss"\nstart = "soon"\n')
    existing = d / "old.mcap"
    existing.write_bytes(b"an earlier drive")
    return {"csv": str(bad_csv), "toml": str(bad_toml), "faults": str(bad_faults), "dir": str(d),
            "existing": str(existing)}


# (command line, words expected in the error line); argparse-level cases separately.
CASES = {
    "simulate-controller": (["simulate", "--controller", "nope"], "unknown controller setup"),
    "simulate-trajectory": (["simulate", "-t", "T9"], "unknown trajectory"),
    "simulate-bad-csv": (["simulate", "-t", "{csv}"], "speeds must be finite"),
    "simulate-variants": (["simulate", "--variants", "0"], "--variants"),
    "simulate-vehicle": (["simulate", "--vehicle", "{toml}"], "mass_kg must be a number"),
    "sim-fault": (["sim", "-i", "virtual", "-c", "x", "--fault", "bogus@1s"], "unknown kind"),
    "sim-faults-file": (["sim", "-i", "virtual", "-c", "x", "--faults", "{faults}"], "START"),
    "sim-rate": (["sim", "-i", "virtual", "-c", "x", "--rate", "-1"], "--rate"),
    "demo-fault": (["demo", "--fault", "can_loss:p=200@1s"], "0..100"),
    "demo-speedup": (["demo", "--speedup", "0"], "--speedup"),
    "demo-max-time": (["demo", "--max-time", "-5", "--no-log"], "--max-time"),
    "demo-can-channel": (["demo", "-i", "socketcan", "-c", "nonexistent0", "--no-log"], "cannot open CAN bus"),
    "bench-setups": (["bench", "--setups", "nope", "--trajectories", "T1", "--out", "{dir}/b", "--quiet"], "nope"),
    "tune-trajectory": (["tune", "--controller", "pid", "--trajectories", "T9", "--budget", "10", "--out",
                         "{dir}/t", "--no-progress"], "unknown trajectory"),
    "select-front": (["select", "--front", "{dir}/nofront"], "nofront"),
    "soak-hours": (["soak", "--hours", "0"], "--hours"),
    "soak-open-path": (["soak", "-t", "T1", "--no-log"], "closed circuit"),
}
CASES.update({
    "sim-rate-word": (["sim", "--rate", "abc"], "invalid float value"),
    "simulate-missing-csv": (["simulate", "-t", "{dir}/missing.csv"], "missing.csv"),
    "trajectories-export": (["trajectories", "--export", "/dev/null/x"], "/dev/null/x"),
    "drive-gnss": (["drive", "-i", "virtual", "-c", "x", "--gnss", "/dev/nonexistent-gnss"], "cannot open GNSS"),
    # a drive log is never overwritten silently (tests/test_cli_logs.py: --force, the lock)
    "demo-log-exists": (["demo", "--log", "{existing}"], "exists; --force overwrites it"),
    "soak-log-exists": (["soak", "--log", "{existing}"], "exists; --force"),
    "simulate-log-exists": (["simulate", "--log", "{existing}"], "exists; --force"),
    "drive-log-exists": (["drive", "-i", "virtual", "-c", "x", "--gnss", "/dev/null", "--log", "{existing}"],
                         "exists; --force"),
    "demo-log-dir": (["demo", "--log", "{dir}"], "is a directory"),
})


def _argv(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "latctl.cli", *args]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    files = _bad_files(tmp_path_factory.mktemp("cli"))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    env.pop("CAN_INTERFACE", None)  # python-can's config must not pick an interface for the cases
    cases = CASES

    def run(item):
        name, (args, _) = item
        argv = _argv([a.format(**files) for a in args])
        try:
            p = subprocess.run(argv, capture_output=True, text=True, timeout=CASE_TIMEOUT_S, cwd=files["dir"], env=env)
            return name, (p.returncode, p.stdout, p.stderr)
        except subprocess.TimeoutExpired:
            return name, (None, "", f"timed out after {CASE_TIMEOUT_S} s")

    with ThreadPoolExecutor(max_workers=8) as pool:
        return dict(pool.map(run, cases.items()))


def _check(result, words):
    rc, out, err = result
    assert "Traceback" not in err and "Traceback" not in out, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, (rc, err)
    assert len(lines) == 1, err
    assert lines[0].startswith("latctl ") and ": error: " in lines[0] and words in lines[0], lines[0]


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_exits_2_with_one_line(results, name):
    _check(results[name], CASES[name][1])
