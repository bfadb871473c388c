"""What a running drive prints (issue #15, "while it runs"): engage, disengage with its reason,
faults and deadline misses on stderr through Python logging, a status line on a terminal only,
``-v/-q``, and a ``--json`` stdout that stays one JSON object. Also ``drive --gnss-baud`` and the
one spelling of progress options.

The demo subprocesses are short (``--max-time`` a few seconds, real time): the automatic request
engages about 0.9 s after the start (settle time after the first valid pose, tests/latctl/test_realtime.py).
"""

from __future__ import annotations

import json
import logging
import os
import pty
import re
import select
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

from latctl import live
from latctl.cli import build_parser
from vehicle_io.loop import ControlLoop

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
FAULT_AT_S = 2.5
DEMO = ["demo", "--no-log", "--max-time", "4", "--fault", f"actuator_fault@{FAULT_AT_S}s+0.5s"]


def _latctl(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "latctl", *args], capture_output=True, text=True, env=ENV,
                          timeout=60, cwd=ROOT, **kw)


@pytest.fixture(scope="module")
def json_demo():
    return _latctl(*DEMO, "--json")


@pytest.mark.realtime
@pytest.mark.slow
def test_json_stdout_is_one_object_while_stderr_has_the_events(json_demo):
    """stdout: exactly one JSON object (a consumer's json.loads of all of it works); stderr: the
    engagement, the injected fault's start and end (the simulator node), the disengagement with the
    actuator's reason, as they happened, and no status line (stderr is a pipe, not a terminal)."""
    r = json_demo
    assert r.returncode == 0, r.stderr
    row = json.loads(r.stdout)
    assert r.stdout.strip().count("\n") == 0 and isinstance(row, dict)
    err = r.stderr
    assert "vehicle_io.loop: t=" in err and ": engaged (" in err, err
    assert "fault start actuator_fault" in err and "fault end actuator_fault" in err, err
    dis = [ln for ln in err.splitlines() if ": disengaged: " in ln]
    assert dis and "actuator" in dis[0] and dis[0].startswith("WARNING"), err
    # the disengagement printed is the one the summary lists, at the same drive time: the line prints
    # it to 0.01 s, the summary to 0.001 s (so 2.545 there may be 2.55 here: both round the raw time)
    logged = re.search(r"t=(\d+\.\d+) s: disengaged", dis[0])
    assert row["disengagements"] and logged, dis[0]
    assert abs(float(logged.group(1)) - row["disengagements"][0]["t_s"]) <= 0.005 + 0.0005, dis[0]
    assert row["disengagements"][0]["t_s"] >= FAULT_AT_S
    assert "\x1b[K" not in err


@pytest.mark.realtime
@pytest.mark.slow
def test_quiet_keeps_warnings_only():
    """-q: the engagement (INFO) is not printed, the disengagement (WARNING) still is."""
    r = _latctl("-q", *DEMO, "--json")
    assert r.returncode == 0, r.stderr
    json.loads(r.stdout)
    assert ": engaged (" not in r.stderr and "fault start" not in r.stderr, r.stderr
    assert ": disengaged: " in r.stderr, r.stderr


def _run_on_a_terminal(*args: str) -> str:
    """stderr of ``latctl ARGS`` written to a pseudo-terminal (stdout to a pipe)."""
    master, slave = pty.openpty()
    p = subprocess.Popen([sys.executable, "-m", "latctl", *args], stdout=subprocess.PIPE, stderr=slave,
                         stdin=subprocess.DEVNULL, env=ENV, cwd=ROOT)
    os.close(slave)
    chunks = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.5)
        if ready:
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO: the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif p.poll() is not None:
            break
    p.wait(10)
    p.stdout.close()
    os.close(master)
    assert p.returncode == 0
    return b"".join(chunks).decode("utf-8", "replace")


@pytest.mark.realtime
@pytest.mark.slow
def test_status_line_on_a_terminal_only_and_not_with_q():
    """On a terminal: a redrawn status line (carriage return + erase) at 2 Hz with the state, speed,
    e_y, steering and misses: a 3 s drive redraws it about 6 times (at least 3 on a loaded machine);
    a log line clears it first, so the engage line starts at a line's start. With -q: none."""
    out = _run_on_a_terminal("demo", "--no-log", "--max-time", "3")
    draws = out.count("\r\x1b[K")
    assert draws >= 3, out
    assert "ENGAGED" in out and "m/s" in out and "e_y" in out and "steer cmd" in out and "misses" in out, out
    engage_line = next(part for part in out.split("\x1b[K") if ": engaged (" in part)
    assert engage_line.startswith("INFO "), engage_line
    quiet = _run_on_a_terminal("-q", "demo", "--no-log", "--max-time", "2")
    assert "\x1b[K" not in quiet and "ENGAGED" not in quiet, quiet


def test_status_text_in_human_units():
    rec = {"t_s": 12.34, "engaged": True, "pose_valid": True, "v_mps": 8.26, "e_y_cog_m": -0.043,
           "sw_angle_cmd_rad": 0.1, "sw_angle_meas_rad": -0.2}
    text = live.status_text(rec, 3)
    assert text == "t 12.3 s  ENGAGED  v 8.3 m/s  e_y -0.04 m  steer cmd +5.7 deg meas -11.5 deg  misses 3"
    text = live.status_text({"t_s": 1.0, "engaged": False, "pose_valid": False, "sw_angle_meas_rad": 0.0}, 0)
    assert "disengaged (no pose)" in text and "v - m/s" in text and "e_y - m" in text
    assert live.status_text(None, 0) == "waiting for the first cycle"


def test_deadline_misses_logged_when_the_count_grows_at_most_once_a_second(caplog):
    """One line when misses grow, none while they do not, and none more within 1 s of drive time
    (a run of misses on a loaded machine must not flood the terminal); the count is kept anyway."""
    loop = types.SimpleNamespace(deadline_misses=0, _miss_line_t=float("-inf"))
    caplog.set_level(logging.WARNING, logger="vehicle_io.loop")
    for t, misses in ((0.0, 0), (0.05, 1), (0.5, 2), (0.9, 2), (1.05, 3), (1.5, 3)):
        ControlLoop.note_misses(loop, t, misses)
    lines = [r.getMessage() for r in caplog.records if r.name == "vehicle_io.loop"]
    assert lines == ["t=0.05 s: deadline missed (1 in all so far)", "t=1.05 s: deadline missed (3 in all so far)"]
    assert loop.deadline_misses == 3


@pytest.mark.realtime
def test_logging_does_not_wait_for_a_slow_stderr(monkeypatch):
    """The loop's log call only queues the record: with a stderr that takes 0.3 s per write, a warning
    returns in well under a 50 ms cycle, and the record is written later by the writer thread."""
    class Slow:
        def __init__(self):
            self.text = []

        def write(self, s):
            time.sleep(0.3)
            self.text.append(s)

        def flush(self):
            pass

        def isatty(self):
            return False

    slow = Slow()
    monkeypatch.setattr(sys, "stderr", slow)
    live.start_logging(logging.INFO)
    try:
        t0 = time.perf_counter()
        logging.getLogger("vehicle_io.loop").warning("t=1.00 s: disengaged: test")
        elapsed = time.perf_counter() - t0
    finally:
        live.flush_logging()
    assert elapsed < 0.01, elapsed
    assert any("disengaged: test" in s for s in slow.text)


def test_verbosity_and_progress_spellings(capsys):
    """-v/-q count on the top-level parser; bench's old --quiet is --no-progress (warned about) and
    does not clobber the top-level -q; soak takes --no-progress too."""
    p = build_parser()
    a = p.parse_args(["-q", "bench", "-o", "out/x"])
    assert (a.quiet, a.no_progress, str(a.out)) == (1, False, "out/x")
    a = p.parse_args(["bench", "--quiet"])
    assert (a.quiet, a.no_progress) == (0, True)
    assert "--quiet is deprecated, use --no-progress" in capsys.readouterr().err
    a = p.parse_args(["-vv", "soak", "--no-progress"])
    assert (a.verbose, a.no_progress) == (2, True)
    for cmd in (["tune", "--controller", "pid"], ["robustness", "--front", "f"]):
        assert str(p.parse_args([*cmd, "-o", "d"]).out) == "d"


def test_gnss_baud_reaches_the_serial_port():
    """drive --gnss-baud: the reader opens the port at that rate (here the simulator's pty)."""
    from controllers.registry import get_setup
    from controllers.vehicle_params import default_vehicle
    from latctl.stack import build_stack
    from reference.trajectories import get_trajectory
    from sim.pty_port import PtyPort
    from vehicle_io.can_bus import open_bus
    from vehicle_io.clock import ScaledClock

    bus = open_bus("virtual", "latctl-test-baud")
    with PtyPort() as port:
        stack = build_stack(bus=bus, gnss_port=port.slave_path, trajectory=get_trajectory("T1"),
                            setup=get_setup("pid-1"), vehicle=default_vehicle(), clock=ScaledClock(1.0),
                            log_path=None, gnss_baud=9600)
        try:
            assert stack.gnss.baudrate == 9600 and stack.gnss._serial.baudrate == 9600
        finally:
            stack.close()
            bus.shutdown()
