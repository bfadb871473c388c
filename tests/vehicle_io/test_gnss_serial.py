"""GNSS over a real pseudo-terminal: sim/pty_port writes NMEA, vehicle_io/gnss_serial reads it with pyserial."""

from __future__ import annotations

import itertools
import threading
import time
from datetime import UTC, datetime, timedelta

import pytest

from sim import nmea_out
from sim.nmea_out import GnssEpoch
from sim.pty_port import PtyPort
from vehicle_io.gnss_serial import GnssPortError, GnssSerialReader, GnssSolution

T0 = datetime(2024, 5, 1, 10, 0, 0, tzinfo=UTC)


def epoch(k: int, lat: float = 40.3129) -> GnssEpoch:
    return GnssEpoch(utc=T0 + timedelta(seconds=0.1 * k), lat_deg=lat + 1e-6 * k, lon_deg=-3.4834,
                     alt_m=620.0, speed_mps=8.0, psi_rad=0.5)


class FakeClock:
    """Monotonic clock under test control: every call returns the next value."""

    def __init__(self) -> None:
        self._it = itertools.count(1000.0, 0.5)
        self.lock = threading.Lock()

    def __call__(self) -> float:
        with self.lock:
            return next(self._it)


def utc_second(sol: GnssSolution) -> float:
    t = sol.fix.utc_time
    return t.second + t.microsecond * 1e-6


def test_latest_fix_arrives_over_pty() -> None:
    raw: list[tuple[float, bytes]] = []
    clock = FakeClock()
    with PtyPort() as pty:
        assert pty.slave_path.startswith("/dev/")
        reader = GnssSerialReader(pty.slave_path, 115200, clock=clock,
                                  on_sentence=lambda t, b: raw.append((t, b))).start()
        try:
            written = b""
            for k in range(10):
                data = nmea_out.sentences(epoch(k))
                assert pty.write(data)
                written += data
                time.sleep(0.005)
            sol = reader.wait_for(lambda s: s.fix is not None and abs(utc_second(s) - 0.9) < 1e-6, 5.0)
            assert sol is not None, reader.stats
            e = epoch(9)
            assert sol.fix.lat_deg == pytest.approx(e.lat_deg, abs=1e-9)
            assert sol.fix.quality == 4
            assert sol.velocity.speed_mps == pytest.approx(8.0, abs=1e-3)
            assert sol.heading.heading_deg == pytest.approx(90 - 28.6478897565, abs=1e-3)
            assert sol.accuracy.std_lat_m == pytest.approx(e.std_lat_m)
            assert reader.wait_for(lambda s: s.seq == 40, 5.0) is not None
            # rx times come from the injected clock, every raw line reaches the callback unchanged
            assert b"".join(b for _, b in raw) == written
            times = [t for t, _ in raw]
            assert all((t - 1000.0) % 0.5 == 0.0 for t in times) and times == sorted(times)
            last_gga_rx = [t for t, b in raw if b.startswith(b"$GNGGA")][-1]
            assert sol.fix.rx_time_s == last_gga_rx
            st = reader.stats
            assert st.lines == 40 and st.dropped == 0
        finally:
            reader.stop()
        assert not reader.alive
        reader.stop()  # idempotent


def test_partial_lines_and_stale_buffer() -> None:
    with PtyPort() as pty:
        # written before anyone listens: old data that must not be stamped as fresh
        pty.write(nmea_out.sentences(epoch(0, lat=10.0)))
        with GnssSerialReader(pty.slave_path) as reader:
            data = nmea_out.gga(epoch(1))
            pty.write(data[:25])
            time.sleep(0.05)
            assert reader.latest().fix is None
            pty.write(data[25:])
            sol = reader.wait_for(lambda s: s.fix is not None, 5.0)
            assert sol is not None and sol.fix.lat_deg == pytest.approx(epoch(1).lat_deg, abs=1e-9)
            assert reader.stats.lines == 1


def test_writer_never_blocks_and_counts_drops() -> None:
    with PtyPort() as pty:  # nobody reads: the tty buffer fills
        data = nmea_out.sentences(epoch(0))
        total = 0
        for _ in range(2000):
            pty.write(data)
            total += len(data)
        assert pty.writes_dropped > 0
        assert pty.bytes_written + pty.bytes_dropped + pty.pending_bytes == total
        assert pty.pending_bytes <= pty.max_pending_bytes
    with pytest.raises(ValueError):
        pty.write(b"x")


def test_missing_device_is_one_clear_line() -> None:
    with pytest.raises(GnssPortError) as info:
        GnssSerialReader("/dev/ttyUSB_latctl_absent").start()
    msg = str(info.value)
    assert "\n" not in msg and "/dev/ttyUSB_latctl_absent" in msg and "No such file" in msg


def test_port_vanishing_ends_reader_with_error() -> None:
    pty = PtyPort()
    reader = GnssSerialReader(pty.slave_path).start()
    pty.write(nmea_out.gga(epoch(0)))
    assert reader.wait_for(lambda s: s.fix is not None, 5.0) is not None
    pty.close()  # the "receiver" is unplugged
    deadline = time.monotonic() + 5.0
    while reader.alive and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not reader.alive and reader.error is not None and "\n" not in reader.error
    assert reader.latest().fix is not None  # the last solution stays readable
    reader.stop()
