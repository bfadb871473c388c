"""T1 through each shipped car port: the simulated car speaks the car's bus, the stack reads it
through the port, and the drive is the latctl port's within the quantisation of the car's signals.

Bound on |IAE_port - IAE_latctl| and |MLE_port - MLE_latctl| (same seed, same noise: the two drives
differ only by how the car's bus rounds the sensor values). The measured steering angle enters the
command only while disengaged (controllers.lateral_step.CommandInput), so while engaged the steps
enter through the dead reckoning between GNSS fixes, and of those the yaw rate's moves the pose
sideways: a rounding bias of at most half the car's step plus half ours, held for the ~1 s the
filter takes to pull the heading back to GNSS, moves it by v_max * (q_car + q_ours) / 2 * (1 s)^2
(VW: 10 m/s * 1.9e-4 rad/s = 1.9 mm; Toyota, 0.244 deg/s steps: 2.2 cm); plus 1 mm for the
wheel-speed and angle steps. Measured (nlmpc-3, seed 0): VW |dIAE| 2.4e-4 m, |dMLE| 3.2e-4 m; Toyota
|dIAE| 2e-5 m, |dMLE| 3.2e-4 m (IAE 0.031 m, MLE 0.104 m).

The frames on the simulated car's bus decode with the car's DBC from opendbc, and their checksums
are right by opendbc's own implementations (not ours); the drive log of a short `latctl demo
--port` holds the car's frames, not ours (and, with a car steering output, the car's steering
frames the stack sent).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.stack import drive_summary
from latctl.virtual_time import run_virtual_time
from reference.trajectories import get_trajectory
from tests.support.virtual_drives import virtual_drive
from vehicle_io.can_codec import CanCodec
from vehicle_io.port import Port, load_port

opendbc = pytest.importorskip("opendbc", reason="the car ports need opendbc: pip install 'latctl[cars]'")

from opendbc.car.toyota.toyotacan import toyota_checksum  # noqa: E402
from opendbc.car.volkswagen.mqbcan import volkswagen_mqb_meb_checksum  # noqa: E402

pytestmark = pytest.mark.slow
SETUP = "nlmpc-3"
REFERENCE_CHECKSUM = {"autosar-crc8h2f": lambda fid, data: volkswagen_mqb_meb_checksum(fid, None, bytearray(data)),
                      "toyota-sum": lambda fid, data: toyota_checksum(fid, None, bytearray(data))}
"""opendbc's implementation of each scheme the shipped ports use (checksum at byte 0 / the last byte)."""


class _Frames(can.Listener):
    def __init__(self) -> None:
        self.frames: list[can.Message] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)


def _summary(port: Port | None, listener: can.Listener | None = None) -> dict:
    traj = get_trajectory("T1")
    run = run_virtual_time(traj, get_setup(SETUP), default_vehicle(), seed=0, noise=True, port=port,
                           raw_listener=listener)
    return drive_summary(run.drive, traj, get_setup(SETUP))


def _reference() -> dict:
    """The drive through latctl's own CAN contract (the same drive as test_runner_equivalence's T1)."""
    traj = get_trajectory("T1")
    return drive_summary(virtual_drive("T1", SETUP, seed=0, noise=True).drive, traj, get_setup(SETUP))


def _bound_m(port: Port) -> float:
    v_max = float(get_trajectory("T1").speed_mps.max())
    q_car = next(s.resolution for s in port.inputs["IMU"].signals if s.target == "YAW_RATE_RADPS")
    q_ours = CanCodec().db.get_message_by_name("IMU").get_signal_by_name("YAW_RATE_RADPS").scale
    return 1e-3 + v_max * (q_car + q_ours) / 2.0 * 1.0**2


def _check_car_frames(port: Port, frames: list[can.Message], expect: set[str]) -> None:
    """Every ``expect``ed car message is among ``frames``, and each frame of a port message decodes
    with the car's DBC and has opendbc's checksum."""
    assert port.car_db is not None
    by_id = {m.frame_id: m for m in port.messages.values()}
    seen = set()
    for f in frames:
        car = by_id.get(f.arbitration_id)
        if car is None:
            continue
        seen.add(car.name)
        port.car_db.decode_message(f.arbitration_id, f.data)  # raises if it does not decode
        if car.integrity.has_checksum:
            assert f.data[car.checksum_byte] == REFERENCE_CHECKSUM[car.integrity.scheme](f.arbitration_id, f.data)
    assert seen == expect


@pytest.mark.parametrize("name", ["vw-mqb", "toyota"])
def test_t1_through_the_car_port_drives_as_the_latctl_port(name: str) -> None:
    port = load_port(name)
    frames = _Frames()
    row, ref = _summary(port, frames), _reference()
    assert row["success"] and ref["success"]
    assert row["disengagements"] == []
    bound = _bound_m(port)
    assert abs(row["iae_m"] - ref["iae_m"]) <= bound
    assert abs(row["mle_m"] - ref["mle_m"]) <= bound
    _check_car_frames(port, frames.frames, {m for b in port.inputs.values() for m in b.sources})


@pytest.mark.realtime
@pytest.mark.parametrize("name", ["vw-mqb", "toyota"])
def test_demo_log_holds_the_cars_frames(tmp_path: Path, name: str) -> None:
    """A short real-time `latctl demo --port`: the log's received frames are the car's."""
    from vehicle_io.mcap_read import DriveLog

    log = tmp_path / "demo.mcap"
    res = subprocess.run([sys.executable, "-m", "latctl", "-qq", "demo", "--port", name, "--max-time", "4",
                          "--speedup", "2", "--log", str(log), "--json"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    port = load_port(name)
    rows = DriveLog(log).messages("/can/raw")[2]
    frames = {d: [can.Message(arbitration_id=r["id"], data=bytes.fromhex(r["data"])) for r in rows
                  if r["direction"] == d] for d in ("rx", "tx")}
    _check_car_frames(port, frames["rx"], {m for b in port.inputs.values() for m in b.sources})
    ours = {CanCodec().spec(n).frame_id for n in port.inputs}
    assert not any(f.arbitration_id in ours for f in frames["rx"])  # the canonical frames never reached the bus
    if port.output is not None:  # the car's steering message the stack sent, beside our STEER_CMD
        _check_car_frames(port, frames["tx"], {port.output.message})


@pytest.mark.parametrize(("name", "fault", "reason"), [
    ("toyota", "steer_hijack@2s", "foreign_sender"),  # a second STEERING_LTA sender, seen as STEER_CMD
    ("vw-mqb", "can_corrupt:msg=STEER_STATUS@2s", "can"),  # bad CRC-8H2F on LWI_01 and LH_EPS_03
])
@pytest.mark.realtime
def test_a_fault_on_the_cars_bus_disengages(name: str, fault: str, reason: str) -> None:
    """The one-sender and CAN checks work on the car's messages: the hijacker's frames arrive as
    the car's STEERING_LTA, the corrupted STEER_STATUS as LWI_01/LH_EPS_03 with bad checksums; each
    disengages within 0.3 s of its start (a second sender at its first frame; corruption once the
    store has rejected more than 2 of its last 10 frames, 30 ms of a 10 ms message, plus a cycle and
    the real-time demo's slack on a loaded machine)."""
    import json

    res = subprocess.run([sys.executable, "-m", "latctl", "-qq", "demo", "--port", name, "--max-time", "4",
                          "--fault", fault, "--no-log", "--json"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    dis = json.loads(res.stdout)["disengagements"]
    assert dis and dis[0]["reason"].startswith(reason) and 2.0 <= dis[0]["t_s"] <= 2.3, dis
