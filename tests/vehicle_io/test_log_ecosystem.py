"""Drive logs as Foxglove and can-utils expect them (issue #15, deliverable 3).

One real drive (the stack and the simulator node in one process, ``--speedup 2``, a CAN silence
fault late enough to come after the engagement on a loaded machine, so that there are events and
a disengagement) and one lockstep simulation log are written
once; the tests read them as the ecosystem does: the upstream Foxglove JSON schemas, the python
``mcap`` reader in file order, python-can's ``LogReader`` on the candump export, the field names
that docs/mcap_log.md promises, and the panels plot_drive draws.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import time
from collections import defaultdict
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from reference.trajectories import get_trajectory
from sim.faults import parse_fault
from tests.support.foxglove_schemas import upstream_schemas
from vehicle_io import log_schema as ls
from vehicle_io.clock import ScaledClock
from vehicle_io.mcap_log import CAN_REORDER_HOLD_S, DriveLogger, LogClock, bus_label
from vehicle_io.mcap_read import DriveLog, can_frames, export_can

ROOT = Path(__file__).resolve().parents[2]
SPEEDUP = 2.0
DRIVE_S = 16.0
PERIOD_S = 0.05
CHANNEL = "latctl-demo-test15ab"  # 20 characters, like the demo's own virtual channels


def _messages(path: Path) -> list[tuple[str, str, int, int, dict]]:
    """(topic, schema name, log_time, publish_time, JSON) of every message, in file order."""
    out = []
    with open(path, "rb") as f:
        for schema, channel, m in make_reader(f).iter_messages(log_time_order=False):
            out.append((channel.topic, schema.name, m.log_time, m.publish_time, json.loads(m.data)))
    return out


def _by_topic(msgs) -> dict[str, list]:
    d = defaultdict(list)
    for m in msgs:
        d[m[0]].append(m)
    return d


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    from latctl.demo_runs import run_virtual_demo

    path = tmp_path_factory.mktemp("eco") / "drive.mcap"
    demo = run_virtual_demo(get_trajectory("T1"), get_setup("pid-1"), default_vehicle(), speedup=SPEEDUP,
                            seed=2, log_path=path, t_max_s=DRIVE_S, channel=CHANNEL,
                            faults=[parse_fault("can_silence@12+0.5")])
    return path, demo


@pytest.fixture(scope="module")
def drive_msgs(drive):
    return _by_topic(_messages(drive[0]))


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory):
    from sim.closed_loop import simulate
    from sim.sim_log import write_sim_log

    traj, setup = get_trajectory("T3"), get_setup("pid-1")
    path = tmp_path_factory.mktemp("eco") / "sim.mcap"
    write_sim_log(path, simulate(traj, setup, seed=1), traj, setup, default_vehicle())
    return path


# ---------------------------------------------------------------------- Foxglove schemas


@pytest.mark.realtime
@pytest.mark.slow
def test_every_foxglove_message_validates_against_the_upstream_schemas(drive, lockstep_log):
    """Every JSON message of every ``foxglove.*`` channel of both logs is valid under the JSON
    schema of the same name from @foxglove/schemas (tests/support/foxglove_schemas.py: upstream, not our
    copy); the Log and FrameTransform channels are among them. A wrong level proves the validator
    bites."""
    jsonschema = pytest.importorskip("jsonschema", reason="jsonschema is in the dev extras: pip install -e .[dev]")
    schemas, why = upstream_schemas()
    if schemas is None:
        pytest.skip(why)
    checked: dict[str, int] = defaultdict(int)
    for path in (drive[0], lockstep_log):
        for topic, name, _, _, msg in _messages(path):
            if not name.startswith("foxglove."):
                continue
            assert name in schemas, f"{topic}: {name} is not an upstream Foxglove schema"
            cls = jsonschema.validators.validator_for(schemas[name], default=jsonschema.Draft7Validator)
            errors = list(cls(schemas[name]).iter_errors(msg))
            assert not errors, f"{topic} ({name}): {errors[0].message} in {msg}"
            checked[topic] += 1
    assert {ls.TOPIC_LOG, ls.TOPIC_TF, ls.TOPIC_POSE, ls.TOPIC_FIX, ls.TOPIC_REFERENCE_PATH} <= set(checked)
    assert all(n > 0 for n in checked.values())
    log_line = next(m for t, _, _, _, m in _messages(drive[0]) if t == ls.TOPIC_LOG)
    cls = jsonschema.validators.validator_for(schemas["foxglove.Log"], default=jsonschema.Draft7Validator)
    assert list(cls(schemas["foxglove.Log"]).iter_errors({**log_line, "level": 7}))


@pytest.mark.realtime
@pytest.mark.slow
def test_events_and_engage_transitions_are_foxglove_log_lines(drive_msgs):
    """One /log line per /events message and per /control/engage transition, at the same log time,
    with the documented name, message and level (severity -> LogLevel; a disengagement the driver
    did not ask for is a WARNING). The drive has the fault's start/end events and an engagement
    followed by the silence's disengagement."""
    logs = {(m[2], m[4]["message"]): m[4] for m in drive_msgs[ls.TOPIC_LOG]}
    events, engage = drive_msgs[ls.TOPIC_EVENTS], drive_msgs[ls.TOPIC_ENGAGE]
    assert events and len(engage) >= 2
    assert len(logs) == len(drive_msgs[ls.TOPIC_LOG]) == len(events) + len(engage)
    for _, _, t, _, ev in events:
        line = logs[(t, f"{ev['kind']}: {ev['message']}")]
        assert line["name"] == ls.LOG_NAME_EVENTS and line["level"] == ls.LOG_LEVELS[ev["severity"]]
        assert line["timestamp"] == {"sec": t // 10**9, "nsec": t % 10**9}
    levels = []
    for _, _, t, _, tr in engage:
        line = logs[(t, f"{tr['from']} -> {tr['to']}: {tr['reason']}")]
        assert line["name"] == ls.LOG_NAME_ENGAGE
        levels.append((tr["to"], line["level"]))
    assert ("engaged", ls.LOG_LEVELS["info"]) in levels
    assert ("disengaged", ls.LOG_LEVELS["warning"]) in levels  # the CAN silence, not the driver


@pytest.mark.realtime
@pytest.mark.slow
def test_one_frame_transform_per_pose(drive_msgs):
    """/tf holds map -> vehicle for every /pose at the same log time: translation = the pose's
    position, rotation = its orientation (the yaw quaternion, unit norm). A valid pose on at least a
    quarter of the cycles (localization settles in a few seconds, more on a loaded machine)."""
    poses, tfs = drive_msgs[ls.TOPIC_POSE], drive_msgs[ls.TOPIC_TF]
    assert len(poses) > 0.25 * DRIVE_S / PERIOD_S and len(tfs) == len(poses)
    for p, tf in zip(poses, tfs, strict=True):
        assert p[2] == tf[2]
        pose, t = p[4]["pose"], tf[4]
        assert (t["parent_frame_id"], t["child_frame_id"]) == ("map", "vehicle")
        assert t["translation"] == pose["position"] and t["rotation"] == pose["orientation"]
        q = t["rotation"]
        assert q["x"] == q["y"] == 0.0 and math.isclose(math.hypot(q["z"], q["w"]), 1.0, abs_tol=1e-12)


# ---------------------------------------------------------------------- time


@pytest.mark.realtime
@pytest.mark.slow
def test_log_time_runs_on_the_drive_clock(drive_msgs):
    """With --speedup 2 the cycle topic is at 20 Hz in log time (median step = the 50 ms period,
    within 5 %) and spans the drive's own t_s; publish_time (wall clock) spans about 1/SPEEDUP of
    it (< 1/SPEEDUP + 0.25, far from 1), and each cycle is logged at its own t_s.
    Received frames, stamped by python-can in wall
    time, lie mostly within the cycles' log time and go on to the last cycle (unmapped wall stamps
    would cover its first quarter): the wall stamps are mapped onto the same axis."""
    cyc = drive_msgs[ls.TOPIC_CYCLE]
    t_log = np.array([m[2] for m in cyc]) / 1e9
    t_pub = np.array([m[3] for m in cyc]) / 1e9
    t_s = np.array([m[4]["t_s"] for m in cyc])
    assert np.median(np.diff(t_log)) == pytest.approx(PERIOD_S, rel=0.05)
    assert t_log[-1] - t_log[0] == pytest.approx(t_s[-1] - t_s[0], abs=2 * PERIOD_S)
    assert (t_pub[-1] - t_pub[0]) < (1 / SPEEDUP + 0.25) * (t_s[-1] - t_s[0])
    # a cycle's log time is its own t_s on the log axis (LogClock: zero + t_s), to the float's ns
    assert np.ptp(t_log - t_s) < 1e-6
    rx = np.array([m[2] for m in drive_msgs[ls.TOPIC_CAN_RAW] if m[4]["direction"] == "rx"]) / 1e9
    inside = (rx >= t_log[0]) & (rx <= t_log[-1])
    assert inside.mean() > 0.8  # the node also sends before the first and after the last cycle
    assert rx[-1] > t_log[-1] - 0.5  # unmapped, the last would be half the drive earlier


def test_log_clock_maps_wall_stamps_onto_the_drive_clock():
    """LogClock: log time = zero + drive time; a wall stamp dt after zero is dt*rate of drive time;
    LogClock.of a ScaledClock agrees with it now (to a few ms of scheduling, times the rate)."""
    c = LogClock(lambda: 2.5, rate=4.0, zero_ns=10**18)
    assert c.now_ns() == 10**18 + 2_500_000_000
    assert c.from_wall_ns(10**18 + 10**9) == 10**18 + 4 * 10**9
    lc = LogClock.of(ScaledClock(4.0))
    assert abs(lc.from_wall_ns(time.time_ns()) - lc.now_ns()) < 4 * 20e6


# ---------------------------------------------------------------------- /can/raw


@pytest.mark.realtime
@pytest.mark.slow
def test_can_raw_is_in_log_time_order(drive, drive_msgs):
    """Read in file order (as a checker does), /can/raw and every /can/decoded topic never go back
    in log time; timestamp_ns equals the log time except for frames counted late (the loop's
    threads here never lag 0.25 s, so there may be none); sent and received frames interleave."""
    late = int(DriveLog(drive[0]).metadata[ls.METADATA_LOG_STATS]["can_late_frames"])
    for topic, msgs in drive_msgs.items():
        if topic == ls.TOPIC_CAN_RAW or topic.startswith(ls.TOPIC_CAN_DECODED_PREFIX):
            t = np.array([m[2] for m in msgs])
            assert np.all(np.diff(t) >= 0), topic
    raw = drive_msgs[ls.TOPIC_CAN_RAW]
    assert sum(m[4]["timestamp_ns"] != m[2] for m in raw) == late
    dirs = [m[4]["direction"] for m in raw]
    assert dirs.count("tx") > 0 and dirs.count("rx") > dirs.count("tx")


def _frame(t_s: float, i: int) -> can.Message:
    return can.Message(timestamp=t_s, arbitration_id=0x100 + i, data=bytes([i]), is_extended_id=False)


def test_frames_out_of_thread_order_are_written_sorted(tmp_path):
    """A received frame stamped 10 ms before a sent one but logged after it (the Notifier thread
    behind the control thread) is written first; both wait out the hold. A frame later than the
    hold behind written ones gets the last log time, keeps its own timestamp_ns and is counted."""
    now = [100.0]
    clock = LogClock(lambda: now[0], rate=1.0, zero_ns=0)
    path = tmp_path / "order.mcap"
    with DriveLogger(path, clock=clock, bus_name="vcan0") as lg:
        lg.log_can_tx(can.Message(arbitration_id=0x200, data=b"\x01"))       # t = 100.000 s (clock)
        lg.log_can_rx(_frame(99.990, 1))                                      # stamped earlier
        lg.log_can_rx(_frame(99.995, 2))
        time.sleep(0.1)
        now[0] = 100.0 + 2 * CAN_REORDER_HOLD_S  # the hold has passed: the three are written
        deadline = time.monotonic() + 5
        while lg.status().written_messages < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        lg.log_can_rx(_frame(99.0, 3))  # 1 s late
    raw = [m for m in _messages(path) if m[0] == ls.TOPIC_CAN_RAW]
    assert [m[4]["id"] for m in raw] == [0x101, 0x102, 0x200, 0x103]
    assert [m[2] for m in raw] == [99_990_000_000, 99_995_000_000, 100_000_000_000, 100_000_000_000]
    assert raw[-1][4]["timestamp_ns"] == 99_000_000_000
    assert DriveLog(path).metadata[ls.METADATA_LOG_STATS]["can_late_frames"] == "1"


def test_bus_label_rule():
    """Names can-utils takes (< 16 characters, interface-name characters) are kept; integers are
    can<n>; longer or odd names become vcan-<8 hex of SHA-1>: stable, distinct per channel."""
    assert bus_label("vcan0") == "vcan0" and bus_label("can1") == "can1" and bus_label(2) == "can2"
    assert bus_label("239.74.163.2") == "239.74.163.2" and bus_label(None) == "can0"
    assert bus_label("x" * 15) == "x" * 15
    long = "x" * 16
    assert bus_label(long) == "vcan-" + hashlib.sha1(long.encode()).hexdigest()[:8]
    assert bus_label(CHANNEL) == bus_label(CHANNEL) != bus_label(CHANNEL[:-1] + "c")
    assert re.fullmatch(r"vcan-[0-9a-f]{8}", bus_label(CHANNEL)) and bus_label("a b").startswith("vcan-")


@pytest.mark.realtime
@pytest.mark.slow
def test_every_frame_carries_its_bus_name(drive_msgs):
    """All raw and decoded frames of the drive, sent and received, carry one name: the label of
    the virtual channel the stack ran on (13 characters, so candump/canplayer accept it)."""
    label = bus_label(CHANNEL)
    for topic, msgs in drive_msgs.items():
        if topic == ls.TOPIC_CAN_RAW or topic.startswith(ls.TOPIC_CAN_DECODED_PREFIX):
            assert {m[4]["bus"] for m in msgs} == {label}, topic
    assert {m[4]["direction"] for m in drive_msgs[ls.TOPIC_CAN_RAW]} == {"rx", "tx"}
    assert len(label) < 16


@pytest.mark.realtime
@pytest.mark.slow
def test_candump_export_reads_back_with_python_can(drive, tmp_path):
    """The candump .log export read by can.LogReader gives the same frames: count, order, id, id
    format, payload, interface name and direction, and time to the format's microsecond."""
    frames = can_frames(DriveLog(drive[0]))
    out = tmp_path / "drive.log"
    assert export_can(frames, out) == len(frames) > 100
    back = list(can.LogReader(str(out)))
    assert len(back) == len(frames)
    for i, m in enumerate(back):
        assert (m.arbitration_id, m.is_extended_id, bytes(m.data)) == \
               (int(frames.id[i]), bool(frames.is_extended[i]), frames.data[i])
        assert m.channel == frames.bus[i] == bus_label(CHANNEL)
        assert m.is_rx == (frames.direction[i] == "rx")
        assert abs(m.timestamp - int(frames.t_ns[i]) / 1e9) <= 1e-6


# ---------------------------------------------------------------------- documented fields


def _doc_section(title: str) -> str:
    text = (ROOT / "docs" / "mcap_log.md").read_text()
    start = text.index(title)
    end = text.find("\n#", start + len(title))
    return text[start:end if end > 0 else None]


def _names(text: str) -> set[str]:
    return {n for n in re.findall(r"`([a-z][a-z0-9_]*)`", text)}


@pytest.mark.realtime
@pytest.mark.slow
def test_documented_fields_match_the_logs(drive_msgs, lockstep_log):
    """docs/mcap_log.md names exactly the schema's /control/cycle and /can/raw fields, and they
    are the logs' fields: every key a real drive or a lockstep log writes is documented (mpc_*
    diagnostics excepted, documented as a family), and every documented cycle field appears in one
    of the two logs except gate_violation (only on a cycle the gate blocked), the MPC fields
    (the drive runs pid-1) and sw_excite_rad (only a trajectory with a planned excitation has it).
    The /can/raw table lists every key a frame has (the flags only on remote and error frames)."""
    cycle_doc = _names(_doc_section("### `/control/cycle`").split("\n", 1)[1])
    assert cycle_doc == set(ls.CONTROL_CYCLE["properties"])
    real = {k for m in drive_msgs[ls.TOPIC_CYCLE] for k in m[4]}
    sim = {k for m in _messages(lockstep_log) if m[0] == ls.TOPIC_CYCLE for k in m[4]}
    for keys in (real, sim):
        assert {k for k in keys if not k.startswith("mpc_")} <= cycle_doc
    assert cycle_doc - real - sim == {"gate_violation", "mpc_status", "mpc_iterations", "sw_excite_rad"}

    table = _doc_section("### `/can/raw`")
    raw_doc = {n for row in re.findall(r"^\| (`[^|]+)\|", table, re.M) for n in _names(row)}
    assert raw_doc == set(ls.CAN_FRAME["properties"])
    keys = {k for m in drive_msgs[ls.TOPIC_CAN_RAW] for k in m[4]}
    assert keys == raw_doc - {"is_remote_frame", "is_error_frame"}

    ev_doc = _names(_doc_section("### `/control/engage`, `/events`"))
    assert set(ls.EVENT["properties"]) | set(ls.ENGAGE_TRANSITION["properties"]) - {"from", "to"} <= ev_doc
    for m in drive_msgs[ls.TOPIC_ENGAGE]:
        assert set(m[4]) == set(ls.ENGAGE_TRANSITION["properties"])


@pytest.mark.realtime
@pytest.mark.slow
def test_plot_drive_draws_the_logged_steering(drive_msgs):
    """Every series plot_drive draws is a field the drive's /control/cycle has (the steering panel
    looked for delta_*_rad, which no log has), and the steering panel has both angles."""
    from latctl.logtools import plot_drive as mod  # tools/plot_drive.py is a wrapper over it

    real = {k for m in drive_msgs[ls.TOPIC_CYCLE] for k in m[4]}
    fields = {f for _, series in mod.PANELS for f, _ in series}
    assert fields <= real
    assert {"sw_angle_cmd_rad", "sw_angle_meas_rad"} <= fields
