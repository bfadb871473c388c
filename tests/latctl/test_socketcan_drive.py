"""A full T1 drive with ``latctl sim`` and ``latctl drive`` as two processes on vcan0.

Needs a kernel with SocketCAN (run inside ../shared/vcan-vm/run; skipped elsewhere). Python runs
~14x slower in that emulated VM, so both processes run on a clock at RATE of real time there: the
control loop, the simulator and every timeout keep their sim-time meaning. ``drive`` engages only on
a request: the simulator's safety driver presses the DRIVER_INPUT engage button every
``PRESS_EVERY_S`` until the stack steers (the drive's start-up in the VM takes a variable time).
"""

import json
import os
import subprocess
import sys

import pytest

RATE = 0.1 if os.environ.get("VCAN_VM") else 1.0
PRESS_EVERY_S = 0.5


@pytest.mark.socketcan
def test_two_process_t1_drive_on_vcan0(vcan0, tmp_path):
    base = [sys.executable, "-m", "latctl.cli"]
    sim = subprocess.Popen([*base, "sim", "-i", "socketcan", "-c", vcan0, "--trajectory", "T1", "--seed", "3",
                            "--rate", str(RATE), "--reengage-after", str(PRESS_EVERY_S)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = sim.stdout.readline().strip()
        assert first.startswith("GNSS pty:"), (first, sim.stderr.read() if sim.poll() is not None else "")
        pty = first.split(":", 1)[1].strip()
        drive = subprocess.run(
            [*base, "drive", "-i", "socketcan", "-c", vcan0, "--gnss", pty, "--trajectory", "T1",
             "--controller", "pid-1", "--rate", str(RATE), "--json", "--log", str(tmp_path / "drive.mcap")],
            capture_output=True, text=True, timeout=2700)
        assert drive.returncode == 0, drive.stderr[-2000:]
        row = json.loads(drive.stdout.strip().splitlines()[-1])
        assert row["success"], json.dumps(row)[:3000] + "\n" + drive.stderr[-2000:]
        assert row["disengagements"] == [], row
        assert row["engaged_fraction"] > 0.9
        assert row["iae_m"] < 0.35  # the paper's work zone on IAE
        assert (tmp_path / "drive.mcap").stat().st_size > 10_000
        sim.wait(120)
        assert sim.returncode == 0, sim.stderr.read()[-2000:]
    finally:
        if sim.poll() is None:
            sim.kill()
