"""The simulator node over python-can's virtual bus, on a fast clock, against a fake stack."""

from __future__ import annotations

import argparse
import math
import re
import threading
import uuid
from dataclasses import dataclass, field
from datetime import datetime

import can
import numpy as np
import pytest
import serial

from sim.pty_port import PtyPort
from sim.sensors import SensorConfig
from sim.sim_node import DEFAULT_UTC_START, END_HOLD_S, SimulatorNode
from sim.steering_ecu import PowertrainMode, SteerMode
from sim.trajectories import SpeedLimits, Straight, Trajectory, build_path, get_trajectory, speed_profile
from vehicle_io.can_codec import CanCodec
from vehicle_io.can_store import CanStore
from vehicle_io.clock import ScaledClock
from vehicle_io.localization import LocalFrame
from vehicle_io.nmea import FixQuality, GnssAccuracy, GnssFix, GnssHeading, GnssVelocity, NmeaParser

RATE = 4.0
CODEC = CanCodec()


@dataclass
class FakeStack:
    """Sends STEER_CMD and ACCEL_CMD every 50 ms of the clock with the current settings."""

    bus: can.BusABC
    clock: ScaledClock
    angle_rad: float = 0.0
    enable: bool = True
    accel_mps2: float = 0.0
    sending: bool = False
    corrupt_next_angle: float | None = None
    """Send the next STEER_CMD with this angle and a wrong checksum (counter continues)."""
    last_sent_s: float = math.nan
    sent: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> FakeStack:
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()
        return self

    def _loop(self) -> None:
        t = self.clock.now()
        while not self._stop.is_set():
            if self.sending:
                angle, bad = self.angle_rad, False
                if self.corrupt_next_angle is not None:
                    angle, bad, self.corrupt_next_angle = self.corrupt_next_angle, True, None
                steer = CODEC.encode("STEER_CMD", {"ANGLE_REQ_RAD": angle, "ENABLE": int(self.enable)}, self.sent)
                if bad:
                    steer.data[7] ^= 0x5A
                accel = CODEC.encode("ACCEL_CMD", {"ACCEL_REQ_MPS2": self.accel_mps2, "ENABLE": int(self.enable)},
                                     self.sent)
                self.bus.send(steer)
                self.bus.send(accel)
                self.sent += 1
                self.last_sent_s = self.clock.now()
            t += 0.05
            self.clock.sleep_until(t)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


class Recorder(can.Listener):
    """Every frame the stack receives, with the clock at reception."""

    def __init__(self, clock: ScaledClock) -> None:
        self.clock = clock
        self.frames: list[tuple[float, can.Message]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((self.clock.now(), msg))

    def decoded(self, name: str) -> list[tuple[float, dict]]:
        fid = CODEC.spec(name).frame_id
        return [(t, CODEC.decode(m).signals) for t, m in self.frames if m.arbitration_id == fid]


class Rig:
    """A node and a fake stack on one virtual channel and one clock."""

    def __init__(self, trajectory: Trajectory | None = None, rate: float = RATE, gnss: bool = False,
                 sensors: SensorConfig | None = None, seed: int = 0) -> None:
        channel = f"sim-node-{uuid.uuid4().hex}"
        self.clock = ScaledClock(rate)
        self.node_bus = can.Bus(interface="virtual", channel=channel)
        self.stack_bus = can.Bus(interface="virtual", channel=channel)
        self.pty = PtyPort() if gnss else None
        self.traj = trajectory or get_trajectory("T1")
        self.node = SimulatorNode(self.node_bus, self.traj, clock=self.clock, gnss_port=self.pty,
                                  sensors=sensors, seed=seed)
        self.store = CanStore(CODEC, node="STACK", clock=self.clock.now)
        self.recorder = Recorder(self.clock)
        self.notifier = can.Notifier(self.stack_bus, [self.store, self.recorder], timeout=0.01)
        self.stack = FakeStack(self.stack_bus, self.clock).start()
        self.stop_event = threading.Event()

    def run(self, max_duration_s: float | None = None) -> Rig:
        self.node.start(self.stop_event, max_duration_s)
        return self

    def sleep(self, sim_s: float) -> float:
        """Sleep ``sim_s`` of node time; returns the clock afterwards."""
        self.clock.sleep_until(self.clock.now() + sim_s)
        return self.clock.now()

    def wait_until(self, predicate, timeout_sim_s: float) -> bool:
        t_end = self.clock.now() + timeout_sim_s
        while self.clock.now() < t_end:
            if predicate():
                return True
            self.sleep(0.05)
        return False

    def close(self) -> None:
        self.stop_event.set()
        self.stack.stop()
        try:
            if self.node._thread is not None:
                self.node.join(5.0)
        finally:
            self.notifier.stop()
            self.node_bus.shutdown()
            self.stack_bus.shutdown()
            if self.pty is not None:
                self.pty.close()


@pytest.fixture
def rig_factory():
    rigs: list[Rig] = []

    def make(**kw) -> Rig:
        rigs.append(Rig(**kw))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


def _engage(rig: Rig, angle: float = 0.0, accel: float = 0.0) -> None:
    rig.stack.angle_rad, rig.stack.accel_mps2, rig.stack.enable, rig.stack.sending = angle, accel, True, True
    assert rig.wait_until(lambda: rig.node.eps.mode == SteerMode.ACTIVE, 1.0), "EPS did not engage"


# --- sensor frames ----------------------------------------------------------------------------------


def test_every_sensor_message_at_its_cycle_time_with_valid_counters_and_checksums(rig_factory):
    rig = rig_factory().run(max_duration_s=4.0)
    rig.node.join(10.0)
    t0 = rig.node.truth().t_s[0]
    window = (t0 + 0.5, t0 + 3.5)
    for name in ("STEER_STATUS", "IMU", "WHEEL_SPEEDS", "POWERTRAIN_STATUS"):
        cycle = CODEC.spec(name).cycle_time_s
        times = np.array([t for t, _ in rig.recorder.decoded(name)])
        n = np.count_nonzero((times >= window[0]) & (times < window[1]))
        expected = (window[1] - window[0]) / cycle
        assert abs(n - expected) <= 0.1 * expected, (name, n, expected)
    # Every frame passed the stack's receiver rules (checksum, counter sequence, ranges).
    assert rig.store.rejected_counts() == {}
    accepted = rig.store.accepted_counts()
    for name, count in rig.node._tx_count.items():
        assert accepted[name] == count > 0
    # Nothing commanded: the EPS is manual, the powertrain not ready.
    assert {s["MODE"] for _, s in rig.recorder.decoded("STEER_STATUS")} == {SteerMode.MANUAL}
    assert {s["MODE"] for _, s in rig.recorder.decoded("POWERTRAIN_STATUS")} == {PowertrainMode.NOT_READY}
    # A car at rest: sensor values are noise around zero, no bias beyond the sensor model's.
    yaw = np.array([s["YAW_RATE_RADPS"] for _, s in rig.recorder.decoded("IMU")])
    assert np.all(np.abs(yaw) < 0.02)


def test_sensor_values_follow_the_moving_car(rig_factory):
    rig = rig_factory().run()
    _engage(rig, angle=1.0, accel=1.5)
    rig.sleep(3.0)
    tr = rig.node.truth()
    status = rig.recorder.decoded("STEER_STATUS")
    pt = rig.recorder.decoded("POWERTRAIN_STATUS")
    assert status[-1][1]["MODE"] == SteerMode.ACTIVE and pt[-1][1]["MODE"] == PowertrainMode.ACTIVE
    # Measured angle and speed are the truth plus the sensor noise (sigma 2 mm rad, 2 cm/s).
    assert abs(status[-1][1]["ANGLE_RAD"] - tr.sw_angle_rad[-1]) < 0.03
    assert abs(pt[-1][1]["SPEED_MPS"] - tr.v_mps[-1]) < 0.3
    assert tr.v_mps[-1] > 2.0
    # Turning left at ~3 m/s: positive yaw rate r = v*tan(delta/R_S)/L about, positive lateral accel.
    p = rig.node.params
    imu = rig.recorder.decoded("IMU")[-1][1]
    r_kin = tr.v_mps[-1] * math.tan(1.0 / p.steering_ratio) / p.wheelbase_m
    assert imu["YAW_RATE_RADPS"] == pytest.approx(r_kin, rel=0.25)
    assert imu["ACCEL_LAT_MPS2"] > 0.2


# --- GNSS -------------------------------------------------------------------------------------------


def _read_pty(path: str, clock: ScaledClock, stop: threading.Event, out: list) -> None:
    with serial.Serial(path, timeout=0.02) as port:
        while not stop.is_set():
            data = port.read(max(1, port.in_waiting))  # return on the first byte: rx time = arrival
            if data:
                out.append((clock.now(), data))


def test_gnss_sentences_on_the_pty_match_the_truth_within_rtk_noise(rig_factory):
    cfg = SensorConfig()
    rig = rig_factory(gnss=True, sensors=cfg)
    chunks: list = []
    stop = threading.Event()
    reader = threading.Thread(target=_read_pty, args=(rig.pty.slave_path, rig.clock, stop, chunks), daemon=True)
    reader.start()
    rig.run()
    _engage(rig, angle=0.8, accel=1.5)
    t_start = rig.clock.now()
    rig.sleep(4.0)
    t_stop = rig.clock.now()
    stop.set()
    reader.join(2.0)
    parser = NmeaParser()
    records = [rec for t, data in chunks for _, rec in parser.feed(data, t) if rec is not None]
    fixes = [r for r in records if isinstance(r, GnssFix) and t_start + 0.2 <= r.rx_time_s <= t_stop - 0.2]
    assert parser.stats.dropped == 0
    assert abs(len(fixes) - cfg.gnss_rate_hz * (t_stop - t_start - 0.4)) <= 0.1 * cfg.gnss_rate_hz * (t_stop - t_start)
    assert {f.quality for f in fixes} == {FixQuality.RTK_FIXED}
    for kind in (GnssVelocity, GnssHeading, GnssAccuracy):
        assert sum(isinstance(r, kind) for r in records) >= len(fixes)
    tr = rig.node.truth()
    assert tr.v_mps[-1] > 2.0  # the latency matters: 50 ms is > 10 cm at this speed
    frame = LocalFrame(rig.traj.origin_lat_deg, rig.traj.origin_lon_deg)
    day = DEFAULT_UTC_START.date()
    t_meas = np.array([(datetime.combine(day, f.utc_time, DEFAULT_UTC_START.tzinfo) - DEFAULT_UTC_START)
                       .total_seconds() for f in fixes])
    e, n, _ = frame.to_enu(np.array([f.lat_deg for f in fixes]), np.array([f.lon_deg for f in fixes]),
                           np.array([f.height_m for f in fixes]))
    # Truth at the measurement time the sentence carries (its UTC), on the node's 10 ms grid.
    dx = e - np.interp(t_meas, tr.t_s, tr.x_m)
    dy = n - np.interp(t_meas, tr.t_s, tr.y_m)
    sigma = math.hypot(cfg.gnss_position_sigma_m, cfg.gnss_position_jitter_m)
    assert np.max(np.abs(dx)) < 4.5 * sigma and np.max(np.abs(dy)) < 4.5 * sigma
    assert np.std(dx) > 0.1 * cfg.gnss_position_jitter_m  # noisy, not the truth itself
    # The solution arrives one latency after its measurement time (reader scheduling adds a little).
    delay = np.array([f.rx_time_s for f in fixes]) - t_meas
    assert cfg.gnss_latency_s - 0.011 <= np.median(delay) <= cfg.gnss_latency_s + 0.05
    # Against the truth at reception the error is the distance driven during the latency: larger.
    dx_rx = e - np.interp([f.rx_time_s for f in fixes], tr.t_s, tr.x_m)
    dy_rx = n - np.interp([f.rx_time_s for f in fixes], tr.t_s, tr.y_m)
    assert np.median(np.hypot(dx_rx, dy_rx)) > 2.0 * np.median(np.hypot(dx, dy))
    # Heading (HDT) against the truth yaw.
    hdg = [r for r in records if isinstance(r, GnssHeading)]
    psi_err = [math.remainder(h.psi_rad - np.interp(h.rx_time_s - cfg.gnss_latency_s, tr.t_s, tr.psi_rad),
                              2 * math.pi) for h in hdg if t_start + 0.2 <= h.rx_time_s <= t_stop - 0.2]
    assert np.max(np.abs(psi_err)) < 5.0 * cfg.gnss_heading_sigma_rad + 0.05 * 0.3  # + yaw over rx jitter


def test_gnss_without_noise_is_the_truth_at_its_utc_time(rig_factory):
    rig = rig_factory(gnss=True, sensors=SensorConfig(enabled=False))
    chunks: list = []
    stop = threading.Event()
    reader = threading.Thread(target=_read_pty, args=(rig.pty.slave_path, rig.clock, stop, chunks), daemon=True)
    reader.start()
    rig.run()
    _engage(rig, angle=0.0, accel=2.0)
    rig.sleep(2.5)
    stop.set()
    reader.join(2.0)
    parser = NmeaParser()
    fixes = [r for t, d in chunks for _, r in parser.feed(d, t) if isinstance(r, GnssFix)]
    tr = rig.node.truth()
    frame = LocalFrame(rig.traj.origin_lat_deg, rig.traj.origin_lon_deg)
    day = DEFAULT_UTC_START.date()
    t_meas = np.array([(datetime.combine(day, f.utc_time, DEFAULT_UTC_START.tzinfo) - DEFAULT_UTC_START)
                       .total_seconds() for f in fixes])
    e, n, _ = frame.to_enu(np.array([f.lat_deg for f in fixes]), np.array([f.lon_deg for f in fixes]))
    assert tr.v_mps[-1] > 2.0 and len(fixes) > 20
    # 7-decimal minutes: 0.2 mm of latitude; UTC with 10 ms resolution is exact on the node's grid.
    assert np.max(np.hypot(e - np.interp(t_meas, tr.t_s, tr.x_m), n - np.interp(t_meas, tr.t_s, tr.y_m))) < 2e-3


# --- commands ---------------------------------------------------------------------------------------


def test_stack_commands_engage_the_eps_and_the_wheel_follows(rig_factory):
    rig = rig_factory().run()
    rig.stack.enable, rig.stack.angle_rad, rig.stack.sending = False, 0.5, True
    assert rig.wait_until(lambda: rig.node.eps.mode == SteerMode.READY, 1.0)
    rig.sleep(0.3)
    assert abs(rig.node.truth().sw_angle_rad[-1]) < 1e-3  # ENABLE=0: the request is not followed
    rig.stack.enable = True
    assert rig.wait_until(lambda: rig.node.eps.mode == SteerMode.ACTIVE, 0.5)
    t_on = rig.clock.now()
    rig.sleep(1.5)
    tr = rig.node.truth()
    # The PD of §5.1.1 brings the wheel to the request (dominant lag K_lld/K_llp = 0.28 s).
    assert tr.sw_angle_rad[-1] == pytest.approx(0.5, abs=0.01)
    assert np.all(tr.sw_ref_rad[tr.t_s > t_on + 0.1] == pytest.approx(0.5, abs=1e-3))
    modes = [s["MODE"] for _, s in rig.recorder.decoded("STEER_STATUS")]
    assert SteerMode.READY in modes and modes[-1] == SteerMode.ACTIVE
    # The first active frame reports the PD's torque for a 0.5 rad step: K_llp*0.5 = 516 N m, beyond
    # the DBC range, so the frame carries the range limit (+320 N m, turning left).
    first_active = next(s for _, s in rig.recorder.decoded("STEER_STATUS") if s["MODE"] == SteerMode.ACTIVE)
    assert rig.node.params.pd_kp_nm_per_rad * 0.5 > 320.0
    assert first_active["TORQUE_NM"] == pytest.approx(320.0)


def test_a_command_with_a_bad_checksum_is_not_used(rig_factory):
    rig = rig_factory().run()
    _engage(rig, angle=0.4)
    rig.sleep(1.0)
    t_bad = rig.clock.now()
    rig.stack.corrupt_next_angle = -2.0
    rig.sleep(1.0)
    tr = rig.node.truth()
    after = tr.t_s > t_bad - 0.1
    assert np.all(tr.sw_ref_rad[after] > 0.3) and np.all(tr.sw_angle_rad[after] > 0.3)
    rejected = rig.node.store.rejected_counts()["STEER_CMD"]
    # The corrupted frame, and the next one as a counter jump from the last good reference.
    assert rejected == {"checksum": 1, "counter_skip": 1}


def test_without_commands_the_eps_returns_to_manual_after_200ms(rig_factory):
    rig = rig_factory().run()
    _engage(rig, angle=0.3, accel=1.0)
    rig.sleep(1.0)
    rig.stack.sending = False
    rig.sleep(0.6)
    tr = rig.node.truth()
    last_rx = rig.node.store.get("STEER_CMD").rx_time_s
    assert abs(last_rx - rig.stack.last_sent_s) < 0.1
    manual = tr.t_s[(tr.t_s > last_rx) & (tr.steer_mode == SteerMode.MANUAL)]
    active = tr.t_s[(tr.t_s > last_rx) & (tr.steer_mode == SteerMode.ACTIVE)]
    assert 0.2 < manual[0] - last_rx <= 0.2 + 0.011  # the first 10 ms tick past the 200 ms timeout
    assert active[-1] < manual[0]
    # The wheel stays where it was; the powertrain lost its stream too and brakes gently.
    held = tr.sw_ref_rad[tr.t_s >= manual[0]]
    assert np.all(held == held[0]) and held[0] == pytest.approx(0.3, abs=0.01)
    pt_lost = tr.t_s >= manual[0] + 0.05
    assert np.all(tr.pt_mode[pt_lost] == PowertrainMode.NOT_READY)
    assert np.all(tr.accel_req_mps2[pt_lost] < 0)


def test_driver_override_then_reengagement_needs_an_enable_edge(rig_factory):
    rig = rig_factory().run()
    _engage(rig, angle=0.4)
    rig.sleep(1.0)
    t_ovr = rig.clock.now() + 0.2
    rig.node.trigger_driver_override(t_ovr, 0.6)
    rig.clock.sleep_until(t_ovr + 0.05)
    rig.stack.angle_rad = -0.5  # ignored during the override and after it until re-armed
    rig.clock.sleep_until(t_ovr + 1.2)
    assert rig.node.eps.mode == SteerMode.READY
    rig.stack.enable = False
    rig.sleep(0.2)
    rig.stack.enable = True
    rig.sleep(1.5)
    tr = rig.node.truth()
    during = (tr.t_s >= t_ovr + 0.02) & (tr.t_s < t_ovr + 0.58)
    assert np.all(tr.steer_mode[during] == SteerMode.DRIVER_OVERRIDE)
    held = tr.sw_ref_rad[during]
    assert np.all(held == held[0]) and held[0] == pytest.approx(0.4, abs=0.01)
    assert np.ptp(tr.sw_angle_rad[during]) < 0.01  # the driver holds the wheel where it is
    between = (tr.t_s >= t_ovr + 0.62) & (tr.t_s < t_ovr + 1.2)
    assert np.all(tr.steer_mode[between] == SteerMode.READY)
    assert np.all(tr.sw_ref_rad[between] == held[0])
    assert tr.steer_mode[-1] == SteerMode.ACTIVE and tr.sw_angle_rad[-1] == pytest.approx(-0.5, abs=0.02)
    assert SteerMode.DRIVER_OVERRIDE in {s["MODE"] for _, s in rig.recorder.decoded("STEER_STATUS")}


def test_injected_fault_is_reported_and_blocks_commands(rig_factory):
    rig = rig_factory().run()
    _engage(rig, angle=0.2)
    rig.sleep(1.0)
    t_f = rig.clock.now() + 0.1
    rig.node.inject_fault(t_f, 0.5)
    rig.clock.sleep_until(t_f + 0.1)
    rig.stack.angle_rad = 0.6
    rig.clock.sleep_until(t_f + 0.8)
    tr = rig.node.truth()
    fault = (tr.t_s >= t_f + 0.01) & (tr.t_s < t_f + 0.49)
    assert np.all(tr.steer_mode[fault] == SteerMode.FAULT)
    assert np.all(tr.steer_mode[tr.t_s >= t_f + 0.52] == SteerMode.READY)  # no re-engagement on its own
    assert np.all(np.abs(tr.sw_ref_rad[tr.t_s >= t_f] - 0.2) < 0.02)
    assert SteerMode.FAULT in {s["MODE"] for _, s in rig.recorder.decoded("STEER_STATUS")}
    with pytest.raises(ValueError):
        rig.node.inject_fault(t_f, 1.0, ecu="brakes")


# --- run control ------------------------------------------------------------------------------------


def test_run_ends_after_the_car_stopped_at_the_end(rig_factory):
    path = build_path([Straight(12.0)], 12.0)
    limits = SpeedLimits(5.0, 1.0, 2.0, 2.0)
    traj = Trajectory("S12", "test", path, speed_profile(path, limits), limits)
    rig = rig_factory(trajectory=traj, rate=8.0).run()
    _engage(rig, accel=2.5)
    assert rig.wait_until(lambda: rig.node.car.state.x_m[0] > 12.5, 10.0)  # past the end (straight along x)
    rig.stack.accel_mps2 = -4.0
    rig.node._thread.join(40.0 / 8.0)
    assert not rig.node._thread.is_alive(), "the node did not end by itself"
    rig.node.join()
    tr = rig.node.truth()
    assert rig.node.end_reached and tr.v_mps[tr.t_s >= rig.node.end_time_s].max() < 0.05
    assert tr.s_m[-1] == pytest.approx(traj.length_m, abs=1e-6)  # clamped at the end of an open path
    assert tr.t_s[-1] - rig.node.end_time_s == pytest.approx(END_HOLD_S, abs=0.011)


class _FailingBus:
    """Enough of a bus for the node: nothing to receive, and the 5th send raises a non-CAN error."""

    def __init__(self) -> None:
        self.sends = 0

    def recv(self, timeout: float | None = None):
        return None

    def send(self, msg, timeout: float | None = None) -> None:
        self.sends += 1
        if self.sends == 5:
            raise RuntimeError("driver bug")


def test_a_tick_error_ends_run_and_is_raised_in_the_caller():
    node = SimulatorNode(_FailingBus(), get_trajectory("T1"), clock=ScaledClock(1.0))
    with pytest.raises(RuntimeError, match="driver bug"):
        node.run(threading.Event(), max_duration_s=5.0)
    assert isinstance(node.error, RuntimeError)
    threaded = SimulatorNode(_FailingBus(), get_trajectory("T1"), clock=ScaledClock(1.0))
    threaded.start(threading.Event(), max_duration_s=5.0)
    with pytest.raises(RuntimeError, match="driver bug"):
        threaded.join(5.0)


def test_can_send_errors_are_counted_not_fatal():
    class FullBus(_FailingBus):
        def send(self, msg, timeout=None):
            raise can.CanOperationError("Transmit buffer full")

    node = SimulatorNode(FullBus(), get_trajectory("T1"), clock=ScaledClock(1.0))
    stats = node.run(threading.Event(), max_duration_s=0.2)
    assert stats.ticks + stats.unpublished_ticks == 20 and stats.ticks > 0
    assert stats.send_errors > 0 and stats.frames_sent == 0


# --- the command ------------------------------------------------------------------------------------


def test_sim_command_prints_the_pty_first_and_a_summary(tmp_path, capsys):
    from latctl.commands import sim as sim_cmd

    parser = argparse.ArgumentParser()
    sim_cmd.add_parser(parser.add_subparsers())
    link = tmp_path / "gnss0"
    seen = {}

    args = parser.parse_args(["sim", "-i", "virtual", "-c", f"cli-{uuid.uuid4().hex}", "--trajectory", "T3",
                              "--rate", "10", "--max-time", "0.5", "--gnss-link", str(link)])
    orig = SimulatorNode.run

    def spy(self, *a, **kw):
        seen["link"] = str(link.readlink()) if link.is_symlink() else None
        return orig(self, *a, **kw)

    SimulatorNode.run = spy
    try:
        assert args.func(args) == 0
    finally:
        SimulatorNode.run = orig
    out = capsys.readouterr().out.splitlines()
    m = re.fullmatch(r"GNSS pty: (/dev/pts/\d+)", out[0])
    assert m and seen["link"] == m.group(1)
    assert not link.exists() and not link.is_symlink()  # removed at exit
    assert any("never engaged" in line for line in out) and any(re.match(r"ticks \d+: wall p50", line) for line in out)
    bad = parser.parse_args(["sim", "-i", "virtual", "-c", "x", "--rate", "0"])
    with pytest.raises(ValueError, match="--rate"):
        bad.func(bad)
