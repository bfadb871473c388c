"""Drive logs as the command line writes them: an existing file is not overwritten without --force,
two writers of one path cannot interleave (the file is locked), a log that cannot be written is one
error line and a non-zero status after the whole summary, and SIGTERM on ``demo`` or ``soak`` ends the
run with its summary and a complete log. Each run is a subprocess (``python -m latctl``), as a user
or a supervisor starts it; the real-time ones are a few seconds long.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vehicle_io.mcap_log import DriveLogger, LogPathError, remove_log
from vehicle_io.mcap_read import DriveLog

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
ENV.pop("CAN_INTERFACE", None)


LIVE_LINE = re.compile(r"^(DEBUG|INFO|WARNING) [\w.]+: ")


def latctl(*args: object, cwd: Path, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "latctl", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=ENV, timeout=timeout)


def start(*args: object, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "latctl", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd, env=ENV)


def one_error_line(p: subprocess.CompletedProcess | tuple[int, str], rc: int) -> str:
    code, err = (p.returncode, p.stderr) if isinstance(p, subprocess.CompletedProcess) else p
    assert code == rc, (code, err)
    # the drive's own log lines (latctl.live: engage changes, deadline misses) are not the error
    lines = [ln for ln in err.splitlines() if ln.strip() and not LIVE_LINE.match(ln)]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def wait_for_file(path: Path, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not (path.exists() and path.stat().st_size > 0):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run did not start its log"
        time.sleep(0.1)


def test_logger_locks_its_file_and_refuses_an_existing_one(tmp_path):
    """The library contract the CLI relies on: a second writer of a path fails, with or without
    overwrite, while the first holds it; remove_log refuses a held file; an existing file is only
    overwritten on request, and only once its writer is done."""
    path = tmp_path / "a.mcap"
    first = DriveLogger(path)
    try:
        with pytest.raises(LogPathError, match="locked"):
            DriveLogger(path, overwrite=True)
        with pytest.raises(LogPathError, match="exists"):
            DriveLogger(path)
        with pytest.raises(LogPathError, match="locked"):
            remove_log(path)
    finally:
        first.close()
    assert DriveLog(path).complete  # untouched by the refused writers
    with DriveLogger(path, overwrite=True) as again:
        again.log_event("x", "second run")
    assert DriveLog(path).columns("/events")["kind"].tolist() == ["x"]
    remove_log(path)
    assert not path.exists()


@pytest.mark.realtime
@pytest.mark.slow
def test_existing_log_needs_force_and_force_never_takes_a_file_being_written(tmp_path):
    """`simulate --log X` on an existing X: one line, status 2, X untouched; with --force a new log.
    Then a demo writes X while a second run asks for the same X with --force: it fails naming X, and
    the demo's log reads complete afterwards (one writer only; SIGTERM ends the demo)."""
    x = tmp_path / "x.mcap"
    x.write_bytes(b"precious")
    line = one_error_line(latctl("simulate", "-t", "T1", "--log", x, cwd=tmp_path), 2)
    assert str(x) in line and "--force" in line and x.read_bytes() == b"precious"
    forced = latctl("simulate", "-t", "T1", "--log", x, "--force", cwd=tmp_path)
    assert forced.returncode == 0, forced.stderr
    assert "--force" in DriveLog(x).run_info()["command_line"]

    x.unlink()
    demo = start("demo", "--max-time", "30", "--no-noise", "--log", x, cwd=tmp_path)
    try:
        wait_for_file(x, demo)
        second = latctl("simulate", "-t", "T1", "--log", x, "--force", cwd=tmp_path)
        assert demo.poll() is None  # the demo was still writing X all along
        line = one_error_line(second, 2)
        assert str(x) in line and "locked" in line
        demo.send_signal(signal.SIGTERM)
        out, err = demo.communicate(timeout=30)
    finally:
        if demo.poll() is None:
            demo.kill()
    assert demo.returncode == 0, err
    log = DriveLog(x)
    assert log.verify() and "demo" in log.run_info()["command_line"]


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
@pytest.mark.parametrize("command", [
    ["simulate", "-t", "T1"],
    pytest.param(["demo", "--max-time", "1", "--speedup", "4", "--no-noise"], marks=pytest.mark.realtime),
])
@pytest.mark.slow
def test_unwritable_log_keeps_the_summary_and_fails_in_one_line(tmp_path, command):
    """/dev/full takes the open and refuses every write (ENOSPC): the run's whole summary still
    prints (text and --json), then one error line naming the log and the error, and status 1."""
    text = latctl(*command, "--log", "/dev/full", cwd=tmp_path)
    line = one_error_line(text, 1)
    assert "/dev/full" in line and "No space left" in line
    assert ("IAE" in text.stdout or "success" in text.stdout) and "NOT WRITTEN" in text.stdout
    as_json = latctl(*command, "--log", "/dev/full", "--json", cwd=tmp_path)
    one_error_line(as_json, 1)
    row = json.loads(as_json.stdout.splitlines()[0])
    assert row["log"] == "/dev/full" and "No space left" in row["log_error"] and "iae_m" in row


def _terminate(proc: subprocess.Popen, log: Path, after_s: float) -> tuple[str, str]:
    wait_for_file(log, proc)
    time.sleep(after_s)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.realtime
def test_sigterm_on_demo_stops_with_summary_and_a_complete_log(tmp_path):
    """SIGTERM 2 s into a 30 s demo: the run stops at its next cycle (status 0: a supervisor's stop),
    prints its summary saying so, and the log has its footer and summary with every cycle the
    summary counts (the logger drops nothing at this rate: its queue holds minutes)."""
    log = tmp_path / "demo.mcap"
    t0 = time.monotonic()
    proc = start("demo", "--max-time", "30", "--no-noise", "--log", log, cwd=tmp_path)
    out, err = _terminate(proc, log, 2.0)
    assert proc.returncode == 0, err
    assert time.monotonic() - t0 < 30  # stopped by the signal, not by --max-time
    assert "stopped by SIGTERM" in out and "IAE" in out and "log: " in out, out
    cycles = int(out.split(" cycles")[0].rsplit(" ", 1)[1])
    read = DriveLog(log, validate_crcs=True)
    assert read.verify(), read.problem()
    assert read.columns("/control/cycle")["log_time_ns"].size == cycles > 20


@pytest.mark.realtime
def test_sigterm_on_soak_stops_with_summary_and_a_complete_log(tmp_path):
    """The same for `soak` (--json): the result names the signal and its own log check (footer,
    counts equal to the loop's) holds on the shortened run."""
    log = tmp_path / "soak.mcap"
    proc = start("soak", "--hours", "0.01", "--rate", "1", "--sample-every", "1", "--warmup", "0",
                 "--log", log, "--json", cwd=tmp_path)
    out, err = _terminate(proc, log, 3.0)
    assert proc.returncode in (0, 1), err  # the soak's checks decide, not the signal
    row = json.loads(out.strip().splitlines()[-1])
    assert row["stopped_by"] == "SIGTERM" and row["stopped_early"]
    assert 0 < row["cycles"] * 0.05 < 36.0 * 0.5  # well before the 36 s the soak was asked for
    assert row["log"]["complete"] and row["log"]["counts_match"], row["log"]
    assert DriveLog(log).verify()
