"""The simulator node over python-can's virtual bus, on a fast clock, against a fake stack."""

from __future__ import annotations

import argparse
import math
import re
import threading
import time
import uuid
from dataclasses import dataclass, field
from datetime import datetime

import can
import numpy as np
import pytest
import serial

from reference.trajectories import SpeedLimits, Straight, Trajectory, build_path, get_trajectory, speed_profile
from sim.pty_port import PtyPort
from sim.sensors import SensorConfig
from sim.sim_node import DEFAULT_UTC_START, END_HOLD_S, SimulatorNode
from sim.steering_ecu import PowertrainMode, SteerMode
from tests.support.scripted_node import InstantClock, Script, ScriptBus
from vehicle_io.can_codec import CanCodec
from vehicle_io.can_store import CanStore
from vehicle_io.clock import ScaledClock
from vehicle_io.localization import LocalFrame
from vehicle_io.nmea import FixQuality, GnssFix, GnssHeading, NmeaParser

RATE = 3.0
TOLERANT_TIMEOUT_S = 2.0
"""EPS/PT command timeout of the real-time rigs: the fake stack's thread can starve for a few 50 ms
cycles on a loaded machine. The 200 ms rule itself is tested with the default timeout below, and
exactly in the scripted (virtual-time) tests."""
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
                 sensors: SensorConfig | None = None, seed: int = 0,
                 command_timeout_s: float = TOLERANT_TIMEOUT_S) -> None:
        channel = f"sim-node-{uuid.uuid4().hex}"
        self.clock = ScaledClock(rate)
        self.node_bus = can.Bus(interface="virtual", channel=channel)
        self.stack_bus = can.Bus(interface="virtual", channel=channel)
        self.pty = PtyPort() if gnss else None
        self.traj = trajectory or get_trajectory("T1")
        self.node = SimulatorNode(self.node_bus, self.traj, clock=self.clock, gnss_port=self.pty,
                                  sensors=sensors, seed=seed, command_timeout_s=command_timeout_s)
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

    def finish(self) -> None:
        """Stop the node and wait until the stack has received all it sent."""
        self.stop_event.set()
        self.node.join(5.0)
        self.settle()

    def settle(self) -> None:
        """Wait (real time) until the stack's Notifier has delivered every frame sent so far."""
        n = -1
        while n != len(self.recorder.frames):
            n = len(self.recorder.frames)
            time.sleep(0.03)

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


class RecordingBus:
    def __init__(self) -> None:
        self.sent: list[can.Message] = []

    def recv(self, timeout=None):
        return None

    def send(self, msg, timeout=None) -> None:
        self.sent.append(msg)


def test_the_transmit_schedule_follows_the_dbc_cycle_times():
    bus = RecordingBus()
    node = SimulatorNode(bus, get_trajectory("T1"), clock=InstantClock())
    stats = node.run(max_duration_s=2.0)
    assert stats.ticks == 200 and stats.unpublished_ticks == 0 and stats.late_ticks == 0
    ids = [m.arbitration_id for m in bus.sent]
    for name in ("STEER_STATUS", "IMU", "WHEEL_SPEEDS", "POWERTRAIN_STATUS", "DRIVER_INPUT"):
        spec = CODEC.spec(name)
        assert ids.count(spec.frame_id) == round(2.0 / spec.cycle_time_s), name
    # 20 ms messages on alternate ticks: 3 frames per tick, 4 on the ticks of the 50 ms DRIVER_INPUT only.
    per_tick = np.diff(np.flatnonzero([i == CODEC.spec("STEER_STATUS").frame_id for i in ids] + [True]))
    assert set(per_tick) == {3, 4}
    assert np.count_nonzero(per_tick == 4) == ids.count(CODEC.spec("DRIVER_INPUT").frame_id)


def _expect(t: np.ndarray, table: list[tuple[float, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Expected mode at each t from (start, mode) rows, and a mask away from the boundaries (±15 ms)."""
    starts = np.array([a for a, _ in table])
    modes = np.array([m for _, m in table])
    expected = modes[np.searchsorted(starts, t + 1e-9, side="right") - 1]
    clear = np.min(np.abs(t[:, None] - starts[None, 1:]), axis=1) > 0.015
    return expected, clear


def test_scripted_engagement_override_fault_and_timeout_as_the_stack_sees_them():
    # Commands 5 ms after a tick are taken at the next tick (10 ms grid): stream times + 5 ms.
    script = (Script()
              .stream(0.105, 0.5, 0.5, enable=False)               # ready
              .stream(0.505, 1.0, 0.5, enable=True)                # active, wheel to 0.5
              .stream(1.005, 2.0, -0.3, enable=True)               # override 1.0-1.5 then ready: no edge
              .stream(2.005, 2.1, -0.3, enable=False)              # the edge ...
              .stream(2.105, 3.0, -0.3, enable=True, corrupt_at=2.305))  # ... active; a bad frame
    clock = InstantClock()
    bus = ScriptBus(clock, script.frames)
    node = SimulatorNode(bus, get_trajectory("T1"), clock=clock)
    node.trigger_driver_override(1.0, 0.5)
    node.inject_fault(2.5, 0.3)  # steering only
    node.run(max_duration_s=3.5)
    last_cmd = 2.96  # the last stream frame (2.955) is taken at the 2.96 tick; manual 200 ms later
    eps_table = [(0.0, SteerMode.MANUAL), (0.11, SteerMode.READY), (0.51, SteerMode.ACTIVE),
                 (1.0, SteerMode.DRIVER_OVERRIDE), (1.5, SteerMode.READY), (2.11, SteerMode.ACTIVE),
                 (2.5, SteerMode.FAULT), (2.8, SteerMode.READY), (last_cmd + 0.205, SteerMode.MANUAL)]
    pt_table = [(0.0, PowertrainMode.NOT_READY), (0.11, PowertrainMode.READY), (0.51, PowertrainMode.ACTIVE),
                (2.01, PowertrainMode.READY), (2.11, PowertrainMode.ACTIVE), (last_cmd + 0.205,
                                                                                PowertrainMode.NOT_READY)]
    tr = node.truth()
    for name, table, truth_modes in (("STEER_STATUS", eps_table, tr.steer_mode),
                                     ("POWERTRAIN_STATUS", pt_table, tr.pt_mode)):
        t_frames, sigs = bus.signals(name)
        expected, clear = _expect(t_frames, table)
        got = np.array([s["MODE"] for s in sigs])
        assert np.array_equal(got[clear], expected[clear]), name
        expected, clear = _expect(tr.t_s, table)
        assert np.array_equal(truth_modes[clear], expected[clear]), name
    # References: the request while active, a constant hold otherwise (the angle when it stopped).
    def ref(a, b):
        return tr.sw_ref_rad[(tr.t_s > a + 0.015) & (tr.t_s < b - 0.015)]

    assert np.all(ref(0.51, 1.0) == 0.5) and np.all(ref(2.11, 2.5) == pytest.approx(-0.3))
    for a, b in ((1.0, 2.11), (2.5, 3.5)):
        held = ref(a, b)
        assert np.ptp(held) == 0.0
        assert held[0] == pytest.approx(np.interp(a, tr.t_s, tr.sw_angle_rad), abs=2e-3)
    assert np.all(tr.sw_ref_rad < 1.0)  # the corrupted request (2.0 rad) was never used
    assert node.store.rejected_counts() == {"STEER_CMD": {"checksum": 1, "counter_skip": 1}}
    # Powertrain: the request while active; released (gentle braking) once its stream is gone.
    assert np.all(tr.accel_req_mps2[(tr.t_s > 0.52) & (tr.t_s < 2.0)] == 0.5)
    late = tr.t_s > last_cmd + 0.22
    assert np.all(tr.accel_req_mps2[late & (tr.v_mps > 0.05)] < 0)


def test_torque_is_the_pd_motor_torque_within_the_dbc_range():
    clock = InstantClock()
    bus = ScriptBus(clock, Script().stream(0.105, 1.5, 0.5, enable=True, accel=0.0).frames)
    node = SimulatorNode(bus, get_trajectory("T1"), clock=clock, sensors=SensorConfig(enabled=False))
    node.run(max_duration_s=1.5)
    tr = node.truth()
    t_frames, sigs = bus.signals("STEER_STATUS")
    p = node.params
    sw = np.interp(t_frames, tr.t_s, tr.sw_angle_rad)
    ref = np.interp(t_frames, tr.t_s, tr.sw_ref_rad)
    # T_c = K_llp (ref - angle) - K_lld rate, gains per rad (18 N m/deg = 1031 N m/rad), + = left.
    model = p.pd_kp_nm_per_rad * (ref - sw) - p.pd_kd_nms_per_rad * np.array([s["RATE_RADPS"] for s in sigs])
    torque = np.array([s["TORQUE_NM"] for s in sigs])
    assert p.pd_kp_nm_per_rad == pytest.approx(18.0 * 180.0 / math.pi)
    inside = np.abs(model) < 319.0
    # DBC resolution 0.01 N m, RATE_RADPS 0.001 rad/s (x K_lld = 0.14 N m).
    assert np.max(np.abs(torque[inside] - model[inside])) < 0.2
    assert torque[np.argmax(t_frames >= 0.11)] == 320.0  # the 0.5 rad step: 516 N m, clipped to the range
    assert np.all(np.abs(torque) <= 320.0) and inside.sum() > 100


@pytest.mark.realtime
def test_every_sensor_message_at_its_cycle_time_with_valid_counters_and_checksums(rig_factory):
    rig = rig_factory().run(max_duration_s=4.0)
    stats = rig.node.join(10.0)
    rig.settle()  # the last frames may still be in the receive thread when the node stops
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
    if stats.unpublished_ticks > 0.05 * (stats.ticks + stats.unpublished_ticks):
        pytest.skip(f"this machine could not keep the node at rate {RATE:g} ({stats.unpublished_ticks} ticks "
                    "unpublished): frame rates on the clock not checked")
    t0 = rig.node.truth().t_s[0]
    window = (t0 + 0.5, t0 + 3.5)
    for name in ("STEER_STATUS", "IMU", "WHEEL_SPEEDS", "POWERTRAIN_STATUS"):
        cycle = CODEC.spec(name).cycle_time_s
        times = np.array([t for t, _ in rig.recorder.decoded(name)])
        n = np.count_nonzero((times >= window[0]) & (times < window[1]))
        expected = (window[1] - window[0]) / cycle
        assert abs(n - expected) <= 0.1 * expected, (name, n, expected)


@pytest.mark.realtime
def test_sensor_values_follow_the_moving_car(rig_factory):
    rig = rig_factory().run()
    _engage(rig, angle=2.0, accel=1.5)
    rig.sleep(1.5)
    rig.stack.accel_mps2 = 0.0  # then roll on at a nearly steady state
    rig.sleep(1.5)
    rig.finish()
    tr = rig.node.truth()
    status = rig.recorder.decoded("STEER_STATUS")
    pt = rig.recorder.decoded("POWERTRAIN_STATUS")
    assert status[-1][1]["MODE"] == SteerMode.ACTIVE and pt[-1][1]["MODE"] == PowertrainMode.ACTIVE
    # Measured angle and speed are the truth plus the sensor noise (sigma 2 mm rad, 2 cm/s).
    assert abs(status[-1][1]["ANGLE_RAD"] - tr.sw_angle_rad[-1]) < 0.03
    assert abs(pt[-1][1]["SPEED_MPS"] - tr.v_mps[-1]) < 0.1
    assert tr.v_mps[-1] > 1.5
    # Turning left slowly: yaw rate near the kinematic v*tan(delta/R_S)/L, lateral acceleration near
    # v*r (steady cornering), both positive; IMU noise 2 mrad/s and 0.05 m/s^2.
    p = rig.node.params
    imu = rig.recorder.decoded("IMU")[-1][1]
    r_kin = tr.v_mps[-1] * math.tan(2.0 / p.steering_ratio) / p.wheelbase_m
    assert imu["YAW_RATE_RADPS"] == pytest.approx(r_kin, rel=0.2)
    assert imu["ACCEL_LAT_MPS2"] == pytest.approx(tr.v_mps[-1] * r_kin, abs=0.2)
    assert tr.v_mps[-1] * r_kin > 0.15


# --- GNSS -------------------------------------------------------------------------------------------


def _read_pty(path: str, clock: ScaledClock, stop: threading.Event, out: list) -> None:
    with serial.Serial(path, timeout=0.02) as port:
        while not stop.is_set():
            data = port.read(max(1, port.in_waiting))  # return on the first byte: rx time = arrival
            if data:
                out.append((clock.now(), data))


def _antenna_truth(rig, tr, t_s):
    """The true position of the node's GNSS antenna at ``t_s``: the CoG's plus R(psi) times the
    vehicle's lever arm ([plant.gnss_lever_arm], the shipped one's: 0.5 m behind the CoG)."""
    fwd, left = rig.node.params.plant.gnss_lever_arm.effective_m
    x, y, psi = (np.interp(t_s, tr.t_s, q) for q in (tr.x_m, tr.y_m, tr.psi_rad))
    return x + np.cos(psi) * fwd - np.sin(psi) * left, y + np.sin(psi) * fwd + np.cos(psi) * left


@pytest.mark.realtime
def test_gnss_sentences_on_the_pty_match_the_truth_within_rtk_noise(rig_factory):
    rig = rig_factory(gnss=True, sensors=SensorConfig())
    cfg = rig.node.plant.sensors.config  # with the vehicle's RTK receiver ([plant.gnss_rtk])
    chunks: list = []
    stop = threading.Event()
    reader = threading.Thread(target=_read_pty, args=(rig.pty.slave_path, rig.clock, stop, chunks), daemon=True)
    reader.start()
    rig.run()
    _engage(rig, angle=0.8, accel=1.5)
    t_start = rig.clock.now()
    rig.sleep(4.0)
    t_stop = rig.clock.now()
    rig.stop_event.set()
    rig.node.join(5.0)
    rig.sleep(0.2)  # let the reader drain the last epoch
    stop.set()
    reader.join(2.0)
    parser = NmeaParser()
    records = [rec for t, data in chunks for _, rec in parser.feed(data, t) if rec is not None]
    fixes = [r for r in records if isinstance(r, GnssFix) and t_start + 0.2 <= r.rx_time_s <= t_stop - 0.2]
    assert parser.stats.dropped == 0 and rig.pty.writes_dropped == 0
    # Every epoch written arrived, each as GGA (RTK fixed), RMC, HDT, GST, at the SensorConfig's rate:
    # measurement times 50 ms apart (gaps only where an overloaded machine left ticks unpublished).
    assert parser.stats.parsed["GGA"] == rig.node.gnss_epochs
    assert all(parser.stats.parsed[k] == rig.node.gnss_epochs for k in ("RMC", "HDT", "GST"))
    assert {f.quality for f in fixes} == {FixQuality.RTK_FIXED}
    tr = rig.node.truth()
    assert tr.v_mps[-1] > 2.0  # the latency matters: 50 ms is > 10 cm at this speed
    frame = LocalFrame(rig.traj.origin_lat_deg, rig.traj.origin_lon_deg)
    day = DEFAULT_UTC_START.date()
    t_meas = np.array([(datetime.combine(day, f.utc_time, DEFAULT_UTC_START.tzinfo) - DEFAULT_UTC_START)
                       .total_seconds() for f in fixes])
    e, n, _ = frame.to_enu(np.array([f.lat_deg for f in fixes]), np.array([f.lon_deg for f in fixes]),
                           np.array([f.height_m for f in fixes]))
    # The antenna's truth at the measurement time the sentence carries (its UTC), on the node's 10 ms grid.
    ax, ay = _antenna_truth(rig, tr, t_meas)
    dx, dy = e - ax, n - ay
    sigma = math.hypot(cfg.gnss_position_sigma_m, cfg.gnss_position_jitter_m)
    assert np.max(np.abs(dx)) < 4.5 * sigma and np.max(np.abs(dy)) < 4.5 * sigma
    assert np.std(dx) > 0.1 * cfg.gnss_position_jitter_m  # noisy, not the truth itself
    # The solution arrives one latency after its measurement time (reader scheduling adds a little).
    steps = np.round(np.diff(t_meas) * cfg.gnss_rate_hz, 6)
    assert np.all(steps == np.round(steps)) and np.median(steps) == 1.0
    st = rig.node.stats()
    if st.unpublished_ticks <= 0.05 * (st.ticks + st.unpublished_ticks):  # else the machine was overloaded
        span = t_stop - t_start - 0.4
        assert abs(len(fixes) - cfg.gnss_rate_hz * span) <= 0.1 * cfg.gnss_rate_hz * span
    delay = np.array([f.rx_time_s for f in fixes]) - t_meas
    assert cfg.gnss_latency_s - 0.011 <= np.median(delay) <= cfg.gnss_latency_s + 0.05
    # Against the truth at reception the error is the distance driven during the latency: larger.
    ax_rx, ay_rx = _antenna_truth(rig, tr, np.array([f.rx_time_s for f in fixes]))
    dx_rx, dy_rx = e - ax_rx, n - ay_rx
    assert np.median(np.hypot(dx_rx, dy_rx)) > 2.0 * np.median(np.hypot(dx, dy))
    # Heading (HDT, after its epoch's GGA) against the truth yaw at the epoch's measurement time.
    psi_err, last_fix = [], None
    for r in records:
        if isinstance(r, GnssFix):
            last_fix = r
        elif isinstance(r, GnssHeading) and last_fix is not None and last_fix in fixes:
            t_fix = (datetime.combine(day, last_fix.utc_time, DEFAULT_UTC_START.tzinfo)
                     - DEFAULT_UTC_START).total_seconds()
            psi_err.append(math.remainder(r.psi_rad - np.interp(t_fix, tr.t_s, tr.psi_rad), 2 * math.pi))
    assert len(psi_err) == len(fixes)
    assert np.max(np.abs(psi_err)) < 5.0 * math.hypot(cfg.gnss_heading_sigma_rad, cfg.gnss_heading_jitter_rad)


@pytest.mark.realtime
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
    ax, ay = _antenna_truth(rig, tr, t_meas)  # the lever arm is geometry: it stays with the noise off
    assert np.max(np.hypot(e - ax, n - ay)) < 2e-3


# --- commands ---------------------------------------------------------------------------------------


@pytest.mark.realtime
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
    rig.finish()
    tr = rig.node.truth()
    # The PD of §5.1.1 brings the wheel to the request (dominant lag K_lld/K_llp = 0.28 s).
    assert tr.sw_angle_rad[-1] == pytest.approx(0.5, abs=0.01)
    assert np.all(tr.sw_ref_rad[tr.t_s > t_on + 0.1] == pytest.approx(0.5, abs=1e-3))
    modes = [s["MODE"] for _, s in rig.recorder.decoded("STEER_STATUS")]
    assert SteerMode.READY in modes and modes[-1] == SteerMode.ACTIVE


@pytest.mark.realtime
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


@pytest.mark.realtime
def test_without_commands_the_eps_returns_to_manual_after_200ms(rig_factory):
    rig = rig_factory(command_timeout_s=0.2).run()
    _engage(rig, angle=0.3, accel=1.0)
    rig.sleep(1.0)
    rig.stack.sending = False
    rig.sleep(0.6)
    tr = rig.node.truth()
    last = rig.node.store.get("STEER_CMD")
    assert last.counter == (rig.stack.sent - 1) % 16  # the stack's last frame was the last one accepted
    last_rx = last.rx_time_s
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


@pytest.mark.realtime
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
