"""The candump export replays on a real SocketCAN bus with can-utils (run inside ../shared/vcan-vm).

can-utils is not installed on the development machines and the VM has no network. Get it from
the Debian archive and unpack it without root, on the host (the VM sees the host's filesystem)::

    apt-get download can-utils && dpkg -x can-utils_*.deb /tmp/can-utils
    CAN_UTILS=/tmp/can-utils ../shared/vcan-vm/run --timeout 900 -- \\
        env PYTHONPATH=$PWD .venv/bin/python -m pytest -q -m socketcan tests/vehicle_io/test_candump_socketcan.py

``CAN_UTILS`` is the directory ``dpkg -x`` filled (``usr/bin/canplayer`` inside it); without it
``candump`` and ``canplayer`` are looked up on the PATH. The test skips, saying so, when vcan0
(tests/conftest.py) or can-utils is missing.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import can
import pytest

from vehicle_io.mcap_log import DriveLogger, bus_label
from vehicle_io.mcap_read import DriveLog, can_frames, export_can

CHANNEL = "latctl-demo-vmtest01"  # a virtual bus's 20-character channel: exported as vcan-<8 hex>
N_FRAMES = 240
SPAN_S = 1.2


def _tool(name: str) -> str | None:
    root = os.environ.get("CAN_UTILS")
    if root:
        p = Path(root) / "usr" / "bin" / name
        return str(p) if p.is_file() else None
    return shutil.which(name)


def _frames() -> list[can.Message]:
    """Sent and received frames, 11- and 29-bit ids, 0..8 data bytes, over SPAN_S seconds."""
    out = []
    for i in range(N_FRAMES):
        ext = i % 7 == 3
        out.append(can.Message(timestamp=1_700_000_000.0 + i * SPAN_S / N_FRAMES,
                               arbitration_id=(0x18FF0000 + i) if ext else 0x100 + (i % 0x600),
                               is_extended_id=ext, data=bytes((i + k) % 256 for k in range(i % 9)),
                               is_rx=i % 5 != 0))
    return out


@pytest.mark.socketcan
def test_canplayer_replays_the_export_and_candump_captures_the_same_frames(tmp_path, vcan0):
    """A drive log's candump export (a virtual bus's name, sent and received frames) is replayed
    onto vcan0 by canplayer (``vcan0=<name>`` maps the log's interface) and captured by
    ``candump -L``: the capture holds the same frames (id, id format, payload) in the same order."""
    candump, canplayer = _tool("candump"), _tool("canplayer")
    if candump is None or canplayer is None:
        pytest.skip("can-utils missing: apt-get download can-utils && dpkg -x can-utils_*.deb DIR, "
                    "then CAN_UTILS=DIR (see this file's docstring)")
    path = tmp_path / "drive.mcap"
    with DriveLogger(path, bus_name=CHANNEL, lossless=True) as lg:
        for m in _frames():
            (lg.log_can_rx if m.is_rx else lg.log_can_tx)(m)
    frames = can_frames(DriveLog(path))
    export = tmp_path / "drive.log"
    assert export_can(frames, export) == N_FRAMES
    name = bus_label(CHANNEL)
    assert set(frames.bus) == {name} and len(name) < 16

    capture = tmp_path / "capture.log"
    with open(capture, "w") as out:
        dump = subprocess.Popen([candump, "-L", vcan0], stdout=out, stderr=subprocess.PIPE, text=True)
        try:
            time.sleep(1.0)  # candump bound before the first frame
            play = subprocess.run([canplayer, "-I", str(export), f"{vcan0}={name}"],
                                  capture_output=True, text=True, timeout=120)
            assert play.returncode == 0, play.stderr
            time.sleep(1.0)
        finally:
            dump.terminate()
            _, err = dump.communicate(timeout=30)
    got = [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in can.LogReader(str(capture))]
    want = [(int(frames.id[i]), bool(frames.is_extended[i]), frames.data[i]) for i in range(len(frames))]
    assert got == want, f"{len(got)} frames captured of {len(want)}; candump: {err.strip()[:200]}"
