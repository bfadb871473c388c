"""Drive logging to MCAP: a synthetic drive written and read back, exports, crash safety, never blocking.

References are independent of the code under test: the in-memory arrays the drive was made from,
cantools decoding, python-can's log readers, mcap's own reader with CRC checks, reference.metrics.
"""

from __future__ import annotations

import errno
import io
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.stream_reader import CRCValidationError, StreamReader

from controllers.vehicle_params import default_vehicle
from vehicle_io.mcap_log import DriveLogger, run_metadata
from vehicle_io.mcap_read import (
    DamagedLogError,
    DriveLog,
    LogError,
    TruncatedLogError,
    can_frames,
    channel_stats,
    export_can,
    recover,
)

REPO = Path(__file__).resolve().parents[2]
DBC = REPO / "dbc" / "latctl.dbc"
T0_NS = 1_700_000_000_000_000_000
TICK_NS = 10_000_000
SECONDS = 40
ORIGIN = (40.3129, -3.4834, 612.0)


def _frame(db, name, values, counter):
    m = db.get_message_by_name(name)
    full = {s.name: 0 for s in m.signals} | values | {"COUNTER": counter % 16}
    return can.Message(arbitration_id=m.frame_id, data=m.encode(full), is_extended_id=False, channel="vcan0")


class Drive:
    """In-memory truth of a synthetic drive and the log written from it."""

    def __init__(self, path: Path) -> None:
        db = cantools.database.load_file(str(DBC))
        rng = np.random.default_rng(7)
        self.frames: list[tuple[int, int, bool, int, bytes, str, bool]] = []  # t_ns, id, ext, dlc, data, dir, rtr
        self.cycles: list[dict] = []
        self.cycle_t_ns: list[int] = []
        self.nmea: list[str] = []
        self.fixes: list[tuple[float, float, float]] = []
        self.poses: list[tuple[float, float, float]] = []
        self.path_xy = (np.linspace(0.0, 600.0, 61), 5.0 * np.sin(np.linspace(0.0, 3.0, 61)))
        self.meta = run_metadata(vehicle=default_vehicle(), trajectory="T1", argv=["latctl", "drive", "-x"])
        # chunks of 256 kB: written faster than real time, the 1 s timer alone would make few chunks
        with DriveLogger(path, dbc_path=DBC, metadata=self.meta, lossless=True, chunk_size_bytes=256_000) as lg:
            lg.log_reference_path_enu(*self.path_xy, ORIGIN, t_ns=T0_NS)
            lg.log_engage("ready", "engaged", "driver request", 0.0, t_ns=T0_NS)
            for k in range(SECONDS * 100):
                t_ns = T0_NS + k * TICK_NS
                t = k * 0.01
                rx = [
                    _frame(db, "STEER_STATUS", {"ANGLE_RAD": 0.3 * math.sin(0.5 * t), "MODE": 2}, k),
                    _frame(db, "IMU", {"YAW_RATE_RADPS": 0.1 * math.cos(0.5 * t)}, k),
                ]
                if k % 2 == 0:
                    rx.append(_frame(db, "WHEEL_SPEEDS", {w: 15.0 + 0.01 * (k % 7) for w in
                                                          ("FL_MPS", "FR_MPS", "RL_MPS", "RR_MPS")}, k))
                    rx.append(_frame(db, "POWERTRAIN_STATUS", {"SPEED_MPS": 15.0, "MODE": 2}, k))
                if k % 10 == 3:  # a non-DBC extended frame
                    rx.append(can.Message(arbitration_id=0x18FF1234, data=bytes([k % 256, 1, 2]),
                                          is_extended_id=True, channel="vcan0"))
                if k == 777:
                    rx.append(can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=2, channel="vcan0"))
                for m in rx:
                    m.timestamp = t_ns / 1e9
                    lg.log_can_rx(m)
                    self._keep(m, "rx")
                if k % 5 == 0:
                    j = k // 5
                    straight = (t % 20.0) < 10.0
                    cyc = {
                        "t_s": t, "s_m": 15.0 * t,
                        "e_y_cog_m": 0.1 * math.sin(0.9 * t) + 0.01 * rng.standard_normal(),
                        "e_y_preview_m": np.float64(0.2 * math.sin(0.9 * t)),
                        "e_psi_rad": 0.01 * rng.standard_normal(), "kappa_1pm": 0.0 if straight else 0.02,
                        "u_ff": 0.0 if straight else 0.05,
                        "u_fb": np.array([0.02 * math.sin(2 * math.pi * (2.0 if straight else 6.0) * t)
                                          + 1e-3 * rng.standard_normal()]),
                        "sw_angle_cmd_rad": 0.3 * math.sin(0.5 * t), "sw_angle_meas_rad": 0.29 * math.sin(0.5 * t),
                        "v_mps": 15.0, "compute_ms": 0.5, "jitter_ms": 0.1 * (j % 3),
                        "deadline_miss": j % 97 == 0, "engaged": True, "straight": straight,
                        "mpc_iterations": np.int64(j % 11), "diag_nan": float("nan") if j % 4 == 0 else 1.0,
                    }
                    lg.log_cycle(cyc, t_ns=t_ns)
                    self.cycles.append(cyc)
                    self.cycle_t_ns.append(t_ns)
                    tx = _frame(db, "STEER_CMD", {"ANGLE_REQ_RAD": 0.3 * math.sin(0.5 * t), "ENABLE": 1}, j)
                    tx.timestamp = t_ns / 1e9
                    lg.log_can_tx(tx)
                    self._keep(tx, "tx")
                    x, y, yaw = 15.0 * t, 0.1 * math.sin(0.9 * t), 0.05 * math.sin(0.3 * t)
                    lg.log_pose(x, y, yaw, t_ns=t_ns)
                    self.poses.append((x, y, yaw))
                if k % 10 == 0:
                    s = f"$GNGGA,{k:06d}.00,4018.77400,N,00329.00400,W,4,14,0.7,612.0,M,51.0,M,1.0,0000*5C"
                    lg.log_nmea(s + "\r\n", t_ns=t_ns)
                    self.nmea.append(s)
                    fix = (ORIGIN[0] + 1e-6 * k, ORIGIN[1], ORIGIN[2])
                    lg.log_fix(*fix, covariance_m2=[0.01, 0.02, 0.05], t_ns=t_ns)
                    self.fixes.append(fix)
            lg.log_event("drive_end", "synthetic drive finished", t_s=SECONDS, t_ns=T0_NS + SECONDS * 10**9)
        self.status = lg.status()
        self.path = path
        self.db = db

    def _keep(self, m: can.Message, direction: str) -> None:
        self.frames.append((int(round(m.timestamp * 1e9)), m.arbitration_id, m.is_extended_id, m.dlc,
                            bytes(m.data), direction, m.is_remote_frame))

    def column(self, key: str) -> np.ndarray:
        return np.array([np.asarray(c[key]).item() for c in self.cycles])


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Drive:
    return Drive(tmp_path_factory.mktemp("drive") / "drive.mcap")


@pytest.fixture(scope="module")
def log(drive) -> DriveLog:
    return DriveLog(drive.path)


def test_logger_reports_clean_close(drive):
    st = drive.status
    assert st.closed and st.error is None and st.dropped_total == 0 and st.encode_errors == 0
    assert st.decode_errors == 0


def test_cycle_fields_read_back_exactly(drive, log):
    c = log.columns("/control/cycle")
    np.testing.assert_array_equal(c["log_time_ns"], drive.cycle_t_ns)
    for key in ("t_s", "s_m", "e_y_cog_m", "e_y_preview_m", "e_psi_rad", "kappa_1pm", "u_ff", "u_fb",
                "sw_angle_cmd_rad", "sw_angle_meas_rad", "v_mps", "compute_ms", "jitter_ms"):
        assert c[key].dtype == np.float64, key
        np.testing.assert_array_equal(c[key], drive.column(key), err_msg=key)  # exact: JSON repr round trip
    for key in ("deadline_miss", "engaged", "straight"):
        assert c[key].dtype == bool
        np.testing.assert_array_equal(c[key], drive.column(key))
    np.testing.assert_array_equal(c["mpc_iterations"], drive.column("mpc_iterations"))
    # NaN is logged as JSON null (Foxglove parses strict JSON) and read back as NaN
    np.testing.assert_array_equal(np.isnan(c["diag_nan"]), np.isnan(drive.column("diag_nan")))


def test_messages_are_strict_json_with_named_schemas(drive):
    def no_constants(name):
        raise ValueError(f"non-JSON constant {name}")

    with open(drive.path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        names = {summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert {"foxglove.LocationFix", "foxglove.PoseInFrame", "foxglove.GeoJSON", "latctl.CanFrame",
                "latctl.ControlCycle", "latctl.can.STEER_STATUS"} <= names
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        for _, _, msg in reader.iter_messages(topics=["/control/cycle"]):
            json.loads(msg.data, parse_constant=no_constants)


def test_crc_validated_read_with_mcap_library(drive):
    with open(drive.path, "rb") as f:
        n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    with open(drive.path, "rb") as f:
        n_stream = sum(1 for r in StreamReader(f, validate_crcs=True).records if type(r).__name__ == "Message")
    with open(drive.path, "rb") as f:
        stats = make_reader(f).get_summary().statistics
    expected = 2 * len(drive.frames) - sum(1 for fr in drive.frames if fr[1] in (0x18FF1234, 0x7FF))
    # cycle+pose+tf, nmea+fix, path+engage+event, and the /log lines of the engage and the event
    expected += len(drive.cycles) * 3 + len(drive.nmea) * 2 + 3 + 2
    assert n == n_stream == stats.message_count == expected == drive.status.written_messages


@pytest.mark.realtime
def test_chunks_close_about_every_second_of_wall_time(tmp_path):
    path = tmp_path / "chunks.mcap"
    with DriveLogger(path, flush_interval_s=0.2) as lg:
        for k in range(12):
            lg.log_cycle({"t_s": k * 0.1})
            time.sleep(0.1)
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert 4 <= len(chunks) <= 8  # 1.2 s of logging flushed every 0.2 s (timer, not size)


def test_raw_can_frames_and_decoded_signals(drive, log):
    fr = can_frames(log)
    exp = drive.frames
    assert len(fr) == len(exp)
    np.testing.assert_array_equal(fr.t_ns, [e[0] for e in exp])
    np.testing.assert_array_equal(fr.id, [e[1] for e in exp])
    np.testing.assert_array_equal(fr.is_extended, [e[2] for e in exp])
    np.testing.assert_array_equal(fr.dlc, [e[3] for e in exp])
    assert fr.data == [e[4] for e in exp]
    assert list(fr.direction) == [e[5] for e in exp]
    np.testing.assert_array_equal(fr.is_remote, [e[6] for e in exp])
    assert set(fr.bus) == {"vcan0"}
    # every DBC frame re-decodes (cantools) to exactly the logged /can/decoded/<NAME> message
    for m in drive.db.messages:
        sel = [i for i, e in enumerate(exp) if e[1] == m.frame_id and not e[6]]
        dec = log.columns(f"/can/decoded/{m.name}")
        assert dec["log_time_ns"].size == len(sel), m.name
        np.testing.assert_array_equal(dec["timestamp_ns"], [exp[i][0] for i in sel])
        assert list(dec["direction"]) == [exp[i][5] for i in sel]
        for sig in m.signals:
            ref = [m.decode(exp[i][4], decode_choices=False)[sig.name] for i in sel]
            np.testing.assert_array_equal(dec[sig.name], ref, err_msg=f"{m.name}.{sig.name}")


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_can_exports_read_back_by_python_can(drive, log, tmp_path, suffix):
    out = tmp_path / f"drive{suffix}"
    assert export_can(can_frames(log), out) == len(drive.frames)
    got = list(can.LogReader(str(out)))
    exp = drive.frames
    assert len(got) == len(exp)
    assert [m.arbitration_id for m in got] == [e[1] for e in exp]
    assert [m.is_extended_id for m in got] == [e[2] for e in exp]
    # candump's "123#R" has no length: the DLC of remote frames is a format limitation of .log
    lossy = suffix == ".log"
    assert [m.dlc for m in got if not (lossy and m.is_remote_frame)] == [e[3] for e in exp
                                                                         if not (lossy and e[6])]
    assert [m.is_remote_frame for m in got] == [e[6] for e in exp]
    assert [bytes(m.data) for m in got if not m.is_remote_frame] == [e[4] for e in exp if not e[6]]
    t = np.array([m.timestamp for m in got])
    t_exp = np.array([e[0] for e in exp]) / 1e9
    if suffix == ".asc":  # ASC stores times relative to the first frame, 1 us resolution
        t, t_exp = t - t[0], t_exp - t_exp[0]
    np.testing.assert_allclose(t, t_exp, rtol=0, atol=2e-6)
    if suffix in (".log", ".asc"):
        assert [m.is_rx for m in got] == [e[5] == "rx" for e in exp]


def test_candump_log_readable_by_cantools(drive, log, tmp_path):
    out = tmp_path / "drive.log"
    export_can(can_frames(log), out)
    parsed = [f for _, f in cantools.logreader.Parser(io.StringIO(out.read_text())).iterlines() if f]
    assert [(f.frame_id, bytes(f.data)) for f in parsed] == [(e[1], e[4]) for e in drive.frames]


def test_nmea_fix_pose_and_reference_path(drive, log):
    import pymap3d

    _, _, nmea = log.messages("/gnss/nmea")
    assert [m["sentence"] for m in nmea] == drive.nmea  # CR LF stripped
    fix = log.columns("/gnss/fix")
    np.testing.assert_array_equal(fix["latitude"], [f[0] for f in drive.fixes])
    assert set(fix["position_covariance_type"]) == {2}
    assert fix["position_covariance"][0] == [0.01, 0, 0, 0, 0.02, 0, 0, 0, 0.05]
    sec, nsec = fix["timestamp.sec"], fix["timestamp.nsec"]
    np.testing.assert_array_equal(sec * 10**9 + nsec, fix["log_time_ns"])
    pose = log.columns("/pose")
    np.testing.assert_array_equal(pose["pose.position.x"], [p[0] for p in drive.poses])
    yaw = 2.0 * np.arctan2(pose["pose.orientation.z"], pose["pose.orientation.w"])
    np.testing.assert_allclose(yaw, [p[2] for p in drive.poses], atol=1e-12)
    _, _, paths = log.messages("/path/reference")
    feature = json.loads(paths[0]["geojson"])["features"][0]
    assert feature["geometry"]["type"] == "LineString"
    lon, lat = np.array(feature["geometry"]["coordinates"]).T
    x, y, _ = pymap3d.geodetic2enu(lat, lon, ORIGIN[2], *ORIGIN)
    np.testing.assert_allclose(x, drive.path_xy[0], atol=1e-6)
    np.testing.assert_allclose(y, drive.path_xy[1], atol=1e-6)
    _, _, engage = log.messages("/control/engage")
    assert engage == [{"t_s": 0.0, "from": "ready", "to": "engaged", "reason": "driver request"}]


def test_run_metadata_and_dbc_attachment(drive, log):
    run = log.run_info()
    assert run["command_line"] == "latctl drive -x" and run["trajectory"] == "T1"
    assert run["version"] and run["version"] != ""
    vehicle = json.loads(run["vehicle"])
    assert vehicle["mass_kg"] == default_vehicle().mass_kg == 1372.0
    assert log.attachment("latctl.dbc") == DBC.read_bytes()


def test_sequence_numbers_per_channel_without_gaps(log):
    raw = log.raw()
    for cid, c in log.channels.items():
        seq = [s for ch, s in zip(raw.channel_id, raw.sequence, strict=True) if ch == cid]
        assert sorted(seq) == list(range(len(seq))), c.topic
    assert all(s.dropped == 0 and s.gaps == 0 for s in channel_stats(log) if s.count > 1)


def test_metrics_from_log_equal_metrics_of_the_arrays(drive):
    from reference.metrics import evaluate

    out = subprocess.run([sys.executable, str(REPO / "tools" / "log_metrics.py"), str(drive.path), "--json"],
                         capture_output=True, text=True, check=True)
    got = json.loads(out.stdout)
    ref = evaluate(drive.column("t_s"), drive.column("e_y_cog_m"), drive.column("u_fb"),
                   drive.column("straight").astype(bool))
    assert ref["m_eps"] > 0 and ref["m_zeta"] > 0  # the synthetic drive exercises both bands
    for k in ("iae_m", "mle_m", "m_eps", "m_zeta"):
        assert got[k] == pytest.approx(float(ref[k]), rel=0, abs=1e-9), k


# ---------------------------------------------------------------------- never blocking, write errors


class _StallingFile(io.BytesIO):
    """A file whose writes block (a hung disk) once ``stall`` is set, until ``release`` is set."""

    def __init__(self) -> None:
        super().__init__()
        self.stall = threading.Event()
        self.release = threading.Event()

    def write(self, b):  # type: ignore[override]
        if self.stall.is_set():
            self.release.wait(30)
        return super().write(b)


@pytest.mark.realtime
def test_stalled_writer_never_blocks_and_counts_drops(tmp_path):
    f = _StallingFile()
    lg = DriveLogger(f, queue_size=100, flush_interval_s=0.05)
    lg.log_cycle({"t_s": -1.0})
    time.sleep(0.2)  # header and the first message are written before the disk hangs
    f.stall.set()
    time.sleep(0.2)  # the writer is now stuck in write()
    n = 5000
    t = time.perf_counter()
    for k in range(n):
        lg.log_cycle({"t_s": 0.05 * k, "e_y_cog_m": 0.0})
    elapsed = time.perf_counter() - t
    st = lg.status()
    # a blocking call would have waited for the 30 s release; all 5000 calls took a fraction of that
    assert elapsed < 2.0
    assert st.dropped_by_topic["/control/cycle"] >= n - 100 - 1 and st.error is None
    f.release.set()
    time.sleep(0.3)  # the disk is back: the queue drains
    lg.log_cycle({"t_s": 1e3})
    st = lg.close()
    assert st.closed and st.error is None and st.dropped_total == st.dropped_by_topic["/control/cycle"]
    path = tmp_path / "stalled.mcap"
    path.write_bytes(f.getvalue())
    log = DriveLog(path)
    c = log.columns("/control/cycle")
    assert c["t_s"][-1] == 1e3 and c["t_s"].size + st.dropped_total == n + 2
    seq = c["sequence"]
    assert int(np.sum(np.diff(seq) - 1)) == st.dropped_total  # the sequence numbers show the drops
    assert json.loads(log.metadata["latctl.log_stats"]["dropped_by_topic"]) == st.dropped_by_topic
    cyc = [s for s in channel_stats(log) if s.topic == "/control/cycle"][0]
    assert cyc.dropped == st.dropped_total


@pytest.mark.realtime
def test_drops_at_the_end_are_reported_from_the_closing_record(tmp_path):
    f = _StallingFile()
    lg = DriveLogger(f, queue_size=1, flush_interval_s=0.05)
    lg.log_cycle({"t_s": 0.0})
    time.sleep(0.2)
    f.stall.set()
    time.sleep(0.2)
    for k in range(1, 9):  # 1 fits in the queue, 7 are dropped, and nothing follows them
        lg.log_cycle({"t_s": float(k)})
    f.release.set()
    assert lg.close().dropped_total == 7
    (tmp_path / "tail.mcap").write_bytes(f.getvalue())
    log = DriveLog(tmp_path / "tail.mcap")
    np.testing.assert_array_equal(log.columns("/control/cycle")["sequence"], [0, 1])  # no gap to see
    cyc = [s for s in channel_stats(log) if s.topic == "/control/cycle"][0]
    assert cyc.count == 2 and cyc.dropped == 7


class _FullDisk(io.BytesIO):
    def __init__(self, limit: int) -> None:
        super().__init__()
        self.limit = limit

    def write(self, b):  # type: ignore[override]
        if self.tell() + len(b) > self.limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(b)


def test_write_error_keeps_caller_running_and_is_reported():
    lg = DriveLogger(_FullDisk(limit=20_000), flush_interval_s=0.05)
    for k in range(4000):  # ~150 kB of cycles: the disk fills up on the way
        lg.log_cycle({"t_s": 0.05 * k, "e_y_cog_m": 0.123456789 * k, "u_fb": -0.5})
        if k % 200 == 0:
            time.sleep(0.06)
    st = lg.close()
    assert not st.running and not st.closed
    assert "No space left on device" in st.error
    assert st.dropped_total > 0
    lg.log_cycle({"t_s": 1.0})  # still harmless after the failure and the close
    assert lg.status().dropped_total == st.dropped_total + 1


def test_unserializable_value_is_skipped_and_counted(tmp_path):
    with DriveLogger(tmp_path / "x.mcap") as lg:
        lg.log_cycle({"t_s": 0.0, "bad": object()})
        lg.log_cycle({"t_s": 0.05})
    st = lg.status()
    assert st.encode_errors == 1 and "object" in st.encode_error and st.closed
    assert DriveLog(tmp_path / "x.mcap").columns("/control/cycle")["t_s"].tolist() == [0.05]


# ---------------------------------------------------------------------- crash safety

_CHILD = """
import sys, time, can
from vehicle_io.mcap_log import DriveLogger, install_signal_handlers
lg = DriveLogger(sys.argv[1], dbc_path=sys.argv[2])
install_signal_handlers(lg)
with lg:
    print("started", flush=True)
    k, t0 = 0, time.perf_counter()
    while True:
        lg.log_can_rx(can.Message(arbitration_id=0x200, data=bytes(8), timestamp=time.time(), channel="vcan0"))
        if k % 5 == 0:
            lg.log_cycle({"t_s": k * 0.01, "e_y_cog_m": 0.0})
        k += 1
        time.sleep(max(0.0, t0 + k * 0.01 - time.perf_counter()))
"""


def _start_child(tmp_path: Path) -> tuple[subprocess.Popen, Path]:
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    path = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, str(script), str(path), str(DBC)], stdout=subprocess.PIPE,
                            text=True, env=env, cwd=REPO)
    assert proc.stdout.readline().strip() == "started"
    return proc, path


@pytest.mark.realtime
def test_sigkill_loses_at_most_about_a_second_and_recovers(tmp_path):
    proc, path = _start_child(tmp_path)
    time.sleep(3.0)
    t_kill = time.time_ns()
    proc.kill()
    proc.wait(10)
    info = subprocess.run([sys.executable, str(REPO / "tools" / "mcap_info.py"), str(path), "--json"],
                          capture_output=True, text=True, check=True)
    assert json.loads(info.stdout)["complete"] is False
    with pytest.raises(TruncatedLogError, match="recover"):
        DriveLog(path)
    out = tmp_path / "recovered.mcap"
    rec = subprocess.run([sys.executable, str(REPO / "tools" / "recover.py"), str(path), str(out)],
                         capture_output=True, text=True)
    assert rec.returncode == 0, rec.stderr
    assert "last complete message" in rec.stdout
    log = DriveLog(out, validate_crcs=True)
    assert log.complete and log.attachment("latctl.dbc") == DBC.read_bytes()
    with open(out, "rb") as f:  # the mcap library reads the recovered file with CRC checks too
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == log.message_count
    c = log.columns("/control/cycle")
    assert c["log_time_ns"].size > 20
    assert c["log_time_ns"][-1] > t_kill - 1.5e9  # at most ~1 s (one chunk) lost
    np.testing.assert_array_equal(c["sequence"], np.arange(c["sequence"].size))  # a clean prefix
    rep = recover(path, tmp_path / "again.mcap")
    assert not rep.source_complete and rep.messages == log.message_count and rep.dropped_bytes >= 0


@pytest.mark.realtime
def test_sigterm_finishes_the_file_cleanly(tmp_path):
    proc, path = _start_child(tmp_path)
    time.sleep(1.5)
    t_term = time.time_ns()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(20) == 128 + signal.SIGTERM
    log = DriveLog(path, validate_crcs=True)  # complete: summary and footer written
    t = log.columns("/control/cycle")["log_time_ns"]
    assert t[-1] > t_term - 0.2e9  # nothing queued was lost


def test_bad_files_raise_one_line_errors(tmp_path, drive):
    with pytest.raises(LogError, match="no such file"):
        DriveLog(tmp_path / "missing.mcap")
    (tmp_path / "text.mcap").write_text("hello, not mcap\n")
    with pytest.raises(LogError, match="not an MCAP file"):
        DriveLog(tmp_path / "text.mcap")
    data = drive.path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(TruncatedLogError) as exc:
        DriveLog(tmp_path / "cut.mcap")
    assert "\n" not in str(exc.value)
    half = DriveLog(tmp_path / "cut.mcap", allow_truncated=True)
    assert 0 < half.message_count < DriveLog(drive.path).message_count
    with pytest.raises(LogError, match="no topic"):
        DriveLog(drive.path).columns("/nope")


def test_listener_logs_frames_received_through_a_notifier(tmp_path):
    path = tmp_path / "notifier.mcap"
    with can.Bus(interface="virtual", channel="vt0") as rx_bus, can.Bus(interface="virtual", channel="vt0") as tx:
        with DriveLogger(path, dbc_path=DBC) as lg:
            notifier = can.Notifier(rx_bus, [lg.as_listener()], timeout=0.05)
            sent = [can.Message(arbitration_id=0x200, data=bytes([k, 0, 0, 0, 0, 0, 0, 0]), is_extended_id=False)
                    for k in range(20)]
            for m in sent:
                tx.send(m)
            deadline = time.monotonic() + 5.0
            while lg.status().queue_depth or lg.status().written_messages < 40:  # raw + decoded
                assert time.monotonic() < deadline
                time.sleep(0.01)
            notifier.stop()
    fr = can_frames(DriveLog(path))
    assert fr.data == [bytes(m.data) for m in sent] and set(fr.direction) == {"rx"} and set(fr.bus) == {"vt0"}


def test_corrupt_chunk_is_an_error_not_silent_data_loss(drive, tmp_path):
    with open(drive.path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(drive.path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF  # inside the compressed records
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    # the mcap library's own checks as reference: zstd or the chunk CRC must object
    with open(bad, "rb") as f, pytest.raises((zstandard.ZstdError, CRCValidationError)):
        sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    with pytest.raises(LogError, match="corrupt chunk"):
        DriveLog(bad, validate_crcs=True).columns("/control/cycle")


def test_files_without_message_indexes_read_the_same(drive, log, tmp_path):
    from mcap.writer import IndexType, Writer

    plain = tmp_path / "no_index.mcap"
    with open(drive.path, "rb") as src, open(plain, "wb") as dst:  # rewritten by the mcap library alone
        reader = make_reader(src)
        summary = reader.get_summary()
        w = Writer(dst, index_types=IndexType.CHUNK, chunk_size=200_000)
        w.start()
        ids = {}
        for s in summary.schemas.values():
            ids[s.id] = w.register_schema(s.name, s.encoding, s.data)
        chans = {c.id: w.register_channel(c.topic, c.message_encoding, ids[c.schema_id])
                 for c in summary.channels.values()}
        for _, ch, m in reader.iter_messages(log_time_order=False):
            w.add_message(chans[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    other = DriveLog(plain)
    for topic in ("/control/cycle", "/can/raw", "/can/decoded/IMU"):
        a, b = log.columns(topic), other.columns(topic)
        assert list(a) == list(b)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{topic} {k}")


# ---------------------------------------------------------------------- damage inside a file

OVERWRITE_BYTES = 4096


def _chunk_messages(path: Path):
    """Reference, from the mcap library alone: the summary and, per chunk in file order, (start offset,
    end of the chunk record, its messages as (topic, sequence)), CRCs checked."""
    from mcap.records import Message
    from mcap.stream_reader import breakup_chunk

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        chunks = []
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset)
            chunk = next(StreamReader(f, skip_magic=True, emit_chunks=True).records)
            msgs = [(summary.channels[r.channel_id].topic, r.sequence)
                    for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message)]
            chunks.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, msgs))
    return summary, chunks


def _messages_of(path: Path) -> set[tuple[str, int]]:
    with open(path, "rb") as f:
        return {(ch.topic, m.sequence) for _, ch, m in make_reader(f, validate_crcs=True).iter_messages()}


def _overwrite(src: Path, dst: Path, at: int, seed: int = 17) -> None:
    data = bytearray(src.read_bytes())
    data[at : at + OVERWRITE_BYTES] = np.random.default_rng(seed).bytes(OVERWRITE_BYTES)
    dst.write_bytes(bytes(data))


def _where(chunks, where: str) -> int:
    """Offset of the overwrite: inside the largest chunk's compressed data (the first one, which holds
    the channel definitions, and the last one aside; the first: the orphaned-messages test), or
    over the message indexes that follow it from their first record header on (the headers the
    walker steps through: the case that went silent). Chunk boundaries follow the logger's 1 s flush
    timer, which a loaded machine delays or advances (a middle chunk of 2.8 kB was seen), so both
    are located in this run's file."""
    k = max(range(1, len(chunks) - 1), key=lambda i: chunks[i][1] - chunks[i][0])
    start, end, _ = chunks[k]
    assert end - start > 2 * OVERWRITE_BYTES  # the overwrite fits inside one chunk record
    if where == "chunk":
        return (start + end) // 2 - OVERWRITE_BYTES // 2
    assert chunks[k + 1][0] - end > OVERWRITE_BYTES  # ... and inside the indexes (16 B per message)
    return end


@pytest.mark.slow
@pytest.mark.parametrize("where", ["chunk", "message_indexes"])
def test_overwritten_4kib_is_damaged_with_counts_and_recover_salvages_the_rest(drive, tmp_path, where):
    """4 KiB of random bytes overwritten in the middle of a complete log. Reference (mcap library): a
    chunk whose record the overwrite touches is lost (zstd or its CRC objects), every other message
    is intact. The reader must say "damaged" with the per-topic counts read against the summary's
    (never "complete"), refuse a lost topic with one line, read the untouched topics whole, and
    recover must keep exactly the messages of the untouched chunks."""
    summary, chunks = _chunk_messages(drive.path)
    at = _where(chunks, where)
    bad = tmp_path / "overwritten.mcap"
    _overwrite(drive.path, bad, at)
    everything = {m for _, _, msgs in chunks for m in msgs}
    lost = {m for s, e, msgs in chunks if s < at + OVERWRITE_BYTES and at < e for m in msgs}
    assert (len(lost) > 0) == (where == "chunk")
    lost_by_topic: dict[str, int] = {}
    for topic, _ in lost:
        lost_by_topic[topic] = lost_by_topic.get(topic, 0) + 1
    expected_by_topic = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}

    info = subprocess.run([sys.executable, str(REPO / "tools" / "mcap_info.py"), str(bad), "--json"],
                          capture_output=True, text=True, check=True)
    rep = json.loads(info.stdout)
    assert rep["complete"] is False and rep["damage"], rep["problem"]
    assert rep["damage"][0]["offset"] <= at + OVERWRITE_BYTES
    assert rep["messages"] == len(everything) - len(lost) and rep["messages_in_summary"] == len(everything)
    assert {m["topic"]: (m["expected"], m["read"]) for m in rep["count_mismatches"]} == {
        t: (expected_by_topic[t], expected_by_topic[t] - n) for t, n in lost_by_topic.items()}
    text = subprocess.run([sys.executable, str(REPO / "tools" / "mcap_info.py"), str(bad)],
                          capture_output=True, text=True, check=True).stdout
    assert "DAMAGED" in text.splitlines()[0] and "complete" not in text.splitlines()[0].split(",")[1]

    log = DriveLog(bad)  # the summary is intact: opens; reads are checked against its counts
    for topic in ("/control/cycle", "/can/raw", "/gnss/fix", "/path/reference"):
        if topic in lost_by_topic:
            with pytest.raises(DamagedLogError) as exc:
                log.columns(topic)
            assert "\n" not in str(exc.value) and "recover" in str(exc.value)
            assert f"{topic} {expected_by_topic[topic] - lost_by_topic[topic]} of {expected_by_topic[topic]}" \
                in str(exc.value)
        else:
            assert list(log.columns(topic)["sequence"]) == list(DriveLog(drive.path).columns(topic)["sequence"])

    out = tmp_path / "salvaged.mcap"
    r = recover(bad, out)
    assert not r.source_complete and r.lost_exact and r.damage
    assert r.lost_by_topic == lost_by_topic and r.messages == len(everything) - len(lost)
    assert _messages_of(out) == everything - lost  # the mcap library reads the result, CRCs checked
    assert DriveLog(out, validate_crcs=True).verify()


@pytest.mark.slow
def test_recover_goes_on_past_a_bad_chunk_of_a_file_without_summary(drive, tmp_path):
    """A writer killed (no summary) in a file with a damaged middle chunk: recover skips that chunk and
    keeps every chunk after it up to the cut, instead of stopping at the first bad one. Lost counts
    are then the missing sequence numbers between the first and last kept message of each topic."""
    _, chunks = _chunk_messages(drive.path)
    at = _where(chunks, "chunk")
    bad = tmp_path / "damaged.mcap"
    _overwrite(drive.path, bad, at)
    cut_chunk = chunks[-3]
    cut = cut_chunk[0] + (cut_chunk[1] - cut_chunk[0]) // 2  # inside a later chunk: no footer, no summary
    bad.write_bytes(bad.read_bytes()[:cut])
    kept = {m for s, e, msgs in chunks if e <= cut and not (s < at + OVERWRITE_BYTES and at < e) for m in msgs}
    lost_middle = {m for s, e, msgs in chunks if s < at + OVERWRITE_BYTES and at < e for m in msgs}
    with pytest.raises(TruncatedLogError):
        DriveLog(bad)
    out = tmp_path / "salvaged.mcap"
    r = recover(bad, out)
    assert not r.source_complete and not r.lost_exact and r.dropped_bytes > 0 and len(r.damage) == 1
    assert _messages_of(out) == kept
    gaps: dict[str, int] = {}
    for topic, seq in lost_middle:
        seqs = [q for t, q in kept if t == topic]
        if seqs and min(seqs) < seq < max(seqs):
            gaps[topic] = gaps.get(topic, 0) + 1
    assert r.lost_by_topic == gaps and gaps
    cli = subprocess.run([sys.executable, str(REPO / "tools" / "recover.py"), str(bad), str(tmp_path / "cli.mcap")],
                         capture_output=True, text=True)
    assert cli.returncode == 0 and "1 damaged region" in cli.stdout and "missing sequence numbers" in cli.stdout


def test_verify_answers_for_a_damaged_file_without_raising(drive, tmp_path):
    """verify() is the question "is every message there?": False for a damaged file, also when the
    log was opened to refuse damage (as the soak's log check opens it), True for the intact one."""
    _, chunks = _chunk_messages(drive.path)
    bad = tmp_path / "overwritten.mcap"
    _overwrite(drive.path, bad, _where(chunks, "chunk"))
    strict = DriveLog(bad)
    assert strict.verify() is False and strict.mismatches and "damaged" in strict.problem()
    assert DriveLog(drive.path).verify() is True


def test_recover_drops_messages_whose_channel_definition_was_lost(drive, tmp_path):
    """A file without summary whose first chunk (where the writer records every channel first used)
    is damaged: the later chunks' messages of channels defined there have no topic; recover keeps
    what it can rewrite, reports the others as orphaned, and never fails on them (it raised
    KeyError)."""
    _, chunks = _chunk_messages(drive.path)
    start, end, _ = chunks[0]
    bad = tmp_path / "first_chunk.mcap"
    _overwrite(drive.path, bad, (start + end) // 2 - OVERWRITE_BYTES // 2 if end - start > 2 * OVERWRITE_BYTES
               else start + 8)
    cut_chunk = chunks[-3]
    bad.write_bytes(bad.read_bytes()[:cut_chunk[0] + (cut_chunk[1] - cut_chunk[0]) // 2])
    r = recover(bad, tmp_path / "out.mcap")
    assert not r.source_complete and r.damage
    assert r.messages == len(_messages_of(tmp_path / "out.mcap"))
    assert r.messages + r.orphaned > 0
