"""NMEA 0183: simulator sentences parse back (checksums enforced); receiver sentences decode; drops are counted."""

from __future__ import annotations

import math
from datetime import UTC, date, datetime, time
from functools import reduce

import numpy as np
import pytest

from sim import nmea_out
from sim.nmea_out import GnssEpoch
from vehicle_io.nmea import (
    KNOT_MPS,
    FixQuality,
    GnssAccuracy,
    GnssFix,
    GnssHeading,
    GnssVelocity,
    NmeaParser,
    enu_yaw_from_true_heading,
    true_heading_from_enu_yaw,
)

M_PER_DEG_LAT = 111_000.0  # within 0.5 % anywhere: enough to turn degree errors into metre bounds


def xor_checksum(line: bytes) -> str:
    """Independent NMEA checksum: XOR of the bytes between '$' and '*'."""
    body = line.strip()[1:].split(b"*")[0]
    return f"{reduce(lambda a, b: a ^ b, body, 0):02X}"


def parse_all(data: bytes, rx: float = 1.0) -> tuple[list, NmeaParser]:
    p = NmeaParser()
    return [rec for _, rec in p.feed(data, rx) if rec is not None], p


def epochs() -> list[GnssEpoch]:
    rng = np.random.default_rng(7)
    out = []
    for k in range(40):
        out.append(GnssEpoch(
            utc=datetime(2024, 5, 1, 23, 59, 50, tzinfo=UTC).replace(microsecond=int(rng.integers(0, 10**6))),
            lat_deg=float(rng.uniform(-89.0, 89.0)) if k % 4 == 0 else 40.3129 + float(rng.uniform(-0.03, 0.03)),
            lon_deg=float(rng.uniform(-179.9, 179.9)) if k % 4 == 1 else -3.4834 + float(rng.uniform(-0.03, 0.03)),
            alt_m=float(rng.uniform(-50.0, 900.0)), speed_mps=float(rng.uniform(0.0, 40.0)),
            psi_rad=float(rng.uniform(-math.pi, math.pi)),
            fix_quality=int(rng.choice([1, 2, 4, 5])), num_sats=int(rng.integers(4, 30)),
            hdop=float(rng.uniform(0.5, 3.0)), std_lat_m=float(rng.uniform(0.005, 2.0)),
            std_lon_m=float(rng.uniform(0.005, 2.0)), std_alt_m=float(rng.uniform(0.01, 3.0)),
        ))
    return out


def ang_diff_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


@pytest.mark.parametrize("high_precision", [True, False])
def test_simulator_sentences_round_trip(high_precision: bool) -> None:
    # resolution of the written lat/lon: 1e-7 (hp) or 1e-5 arc-minutes; rounding -> half a step
    half_step_deg = 0.5 * (1e-7 if high_precision else 1e-5) / 60.0 + 1e-10
    worst_m = 0.0
    for e in epochs():
        data = nmea_out.sentences(e, high_precision=high_precision)
        for line in data.splitlines(keepends=True):
            assert line.endswith(b"\r\n")
            assert line.strip().split(b"*")[1].decode() == xor_checksum(line)
        recs, parser = parse_all(data)
        assert parser.stats.dropped == 0 and parser.stats.lines == 4
        fix, vel, hdg, acc = recs
        assert isinstance(fix, GnssFix) and isinstance(vel, GnssVelocity)
        assert isinstance(hdg, GnssHeading) and isinstance(acc, GnssAccuracy)
        assert abs(fix.lat_deg - e.lat_deg) <= half_step_deg
        assert abs(fix.lon_deg - e.lon_deg) <= half_step_deg
        worst_m = max(worst_m, abs(fix.lat_deg - e.lat_deg) * M_PER_DEG_LAT)
        assert fix.height_m == pytest.approx(e.alt_m, abs=5e-4)
        assert fix.quality == e.fix_quality and fix.num_sats == e.num_sats
        assert fix.hdop == pytest.approx(e.hdop, abs=5e-3)
        # UTC to the 10 ms of NMEA (rounded, so the day may roll over at 23:59:59.995)
        t_true = e.utc.hour * 3600 + e.utc.minute * 60 + e.utc.second + e.utc.microsecond * 1e-6
        for t in (fix.utc_time, vel.utc_time, acc.utc_time):
            t_read = t.hour * 3600 + t.minute * 60 + t.second + t.microsecond * 1e-6
            assert abs((t_read - t_true + 43200) % 86400 - 43200) <= 0.005 + 1e-9
        assert vel.source == "RMC" and vel.valid
        assert vel.speed_mps == pytest.approx(e.speed_mps, abs=0.0005 * KNOT_MPS + 1e-12)
        hdg_true = (90.0 - math.degrees(e.psi_rad)) % 360.0
        assert ang_diff_deg(vel.course_deg, hdg_true) <= 0.0005 + 1e-9
        assert ang_diff_deg(hdg.heading_deg, hdg_true) <= 0.0005 + 1e-9
        assert abs(math.remainder(hdg.psi_rad - e.psi_rad, 2 * math.pi)) <= math.radians(0.0005) + 1e-12
        assert acc.std_lat_m == pytest.approx(e.std_lat_m, abs=5e-4)
        assert acc.std_lon_m == pytest.approx(e.std_lon_m, abs=5e-4)
        assert acc.std_alt_m == pytest.approx(e.std_alt_m, abs=5e-4)
        assert acc.std_major_m == pytest.approx(max(e.std_lat_m, e.std_lon_m), abs=5e-4)
    # why hpnmeamode: 5-decimal minutes quantise latitude by up to ~0.9 cm, 7 decimals by < 0.1 mm
    if high_precision:
        assert worst_m < 1e-4
    else:
        assert 3e-3 < worst_m < 0.0093


def test_no_fix_epoch() -> None:
    e = GnssEpoch(utc=datetime(2024, 1, 2, 3, 4, 5, tzinfo=UTC), lat_deg=40.0, lon_deg=-3.0, alt_m=0.0,
                  speed_mps=0.0, psi_rad=0.0, fix_quality=FixQuality.INVALID)
    (fix, vel), _ = parse_all(nmea_out.sentences(e, which=("GGA", "RMC")))
    assert fix.quality == 0 and not fix.has_position and math.isnan(fix.lat_deg)
    assert not vel.valid


def test_heading_conventions() -> None:
    # ENU yaw from East, CCW; NMEA true heading from North, CW
    for psi, hdg in [(0.0, 90.0), (math.pi / 2, 0.0), (math.pi, 270.0), (-math.pi / 2, 180.0),
                     (math.pi / 4, 45.0), (-3 * math.pi / 4, 225.0)]:
        assert true_heading_from_enu_yaw(psi) == pytest.approx(hdg, abs=1e-9)
        assert math.remainder(enu_yaw_from_true_heading(hdg) - psi, 2 * math.pi) == pytest.approx(0, abs=1e-12)
    psis = np.random.default_rng(0).uniform(-10, 10, 200)
    for psi in psis:
        h = true_heading_from_enu_yaw(psi)
        assert 0.0 <= h < 360.0
        back = enu_yaw_from_true_heading(h)
        assert -math.pi < back <= math.pi
        assert math.remainder(back - psi, 2 * math.pi) == pytest.approx(0, abs=1e-9)
    assert enu_yaw_from_true_heading(270.0) == pytest.approx(math.pi)  # (-pi, pi]: +pi, not -pi


def test_receiver_sentences_decode() -> None:
    """Published receiver sentences, values decoded by hand."""
    data = (b"$GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,*76\r\n"
            b"$GPRMC,092750.000,A,5321.6802,N,00630.3372,W,0.02,31.66,280511,,,A*43\r\n"
            b"$GPVTG,054.7,T,034.4,M,005.5,N,010.2,K*48\r\n"
            b"$GPGST,172814.0,0.006,0.023,0.020,273.6,0.023,0.020,0.031*6A\r\n"
            b"$HEHDT,274.07,T*19\r\n"
            b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n")
    recs, p = parse_all(data, rx=5.0)
    assert p.stats.dropped == 0
    gga, rmc, vtg, gst, hdt, gga2 = recs
    assert gga.lat_deg == pytest.approx(53 + 21.6802 / 60, abs=1e-10)
    assert gga.lon_deg == pytest.approx(-(6 + 30.3372 / 60), abs=1e-10)
    assert (gga.quality, gga.num_sats, gga.hdop) == (1, 8, 1.03)
    assert gga.alt_msl_m == 61.7 and gga.height_m == pytest.approx(61.7 + 55.2)
    assert gga.utc_time == time(9, 27, 50) and math.isnan(gga.diff_age_s) and gga.rx_time_s == 5.0
    assert rmc.speed_mps == pytest.approx(0.02 * 1852 / 3600) and rmc.course_deg == 31.66
    assert rmc.utc_date == date(2011, 5, 28) and rmc.valid
    assert vtg.source == "VTG" and vtg.speed_mps == pytest.approx(10.2 / 3.6) and vtg.course_deg == 54.7
    assert (gst.std_lat_m, gst.std_lon_m, gst.std_alt_m, gst.orient_deg) == (0.023, 0.020, 0.031, 273.6)
    assert hdt.heading_deg == 274.07 and hdt.talker == "HE"
    assert hdt.psi_rad == pytest.approx(math.radians(90 - 274.07 + 360))
    assert gga2.lat_deg == pytest.approx(48 + 7.038 / 60) and gga2.lon_deg == pytest.approx(11 + 31 / 60)


def with_checksum(body: bytes) -> bytes:
    """``$...`` body -> complete sentence with its (independently computed) checksum and CR LF."""
    return body + b"*" + xor_checksum(body + b"*").encode() + b"\r\n"


def test_drops_are_counted_not_raised() -> None:
    good = b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n"
    cases = {
        "bad_checksum": [
            b"$HEHDT,274.07,T*03\r\n",  # published with a wrong checksum (it is 19)
            good.replace(b"*47", b"*48"),
            good.replace(b"545.4", b"545.5"),  # a corrupted field: the checksum no longer matches
        ],
        "unknown_talker": [with_checksum(b"$XXGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,")],
        "unsupported": [with_checksum(b"$GPGSV,1,1,00"), with_checksum(b"$PUBX,00,081350.00,4717.113210,N"),
                        with_checksum(b"$GPGLL,4916.45,N,12311.12,W,225444,A")],
        "bad_field": [with_checksum(b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,abc,545.4,M,46.9,M,,"),
                      with_checksum(b"$GPGGA,123519,9907.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"),
                      with_checksum(b"$GPHDT,nan,T"), with_checksum(b"$GPGGA,123519")],
        "malformed": [b"\x00\xff\xfe garbage \x80\r\n", b"GPGGA,123519,4807.038,N*00\r\n",
                      good[:30] + b"\r\n", b"\r\n", b"$GPGGA,1*4\r\n", b"$gpgga,1*00\r\n"],
    }
    data = b"".join(ln for group in cases.values() for ln in group) + good
    recs, p = parse_all(data)
    st = p.stats
    assert len(recs) == 1 and isinstance(recs[0], GnssFix)
    for counter, group in cases.items():
        assert getattr(st, counter) == len(group), counter
    assert st.lines == sum(map(len, cases.values())) + 1 == st.parsed["GGA"] + st.dropped
    # a narrower talker set turns GP into an unknown talker
    p = NmeaParser(talkers={"GN"})
    assert p.parse_line(good, 0.0) is None and p.stats.unknown_talker == 1


def test_stream_framing_and_resync() -> None:
    e = GnssEpoch(utc=datetime(2024, 1, 2, 3, 4, 5, tzinfo=UTC), lat_deg=40.31, lon_deg=-3.48, alt_m=610.0,
                  speed_mps=12.0, psi_rad=1.0)
    data = nmea_out.sentences(e)
    whole, _ = parse_all(data)
    for cut in range(1, len(data)):  # any split of the stream across two reads gives the same records
        p = NmeaParser()
        recs = [r for _, r in p.feed(data[:cut], 1.0) + p.feed(data[cut:], 1.0) if r is not None]
        assert recs == whole
    # a sentence cut off by line noise, then a good one without its own line start
    recs, p = parse_all(b"$GNGGA,1200" + data)
    assert recs == whole and p.stats.resynced == 1
    # an endless line without newline is dropped once and does not grow the buffer
    p = NmeaParser()
    for _ in range(100):
        p.feed(b"A" * 100, 1.0)
    assert p.stats.overlong == 1 and len(p._buf) <= p.max_line_bytes
    recs = [r for _, r in p.feed(b"\r\n" + data, 1.0) if r is not None]
    assert recs == whole


def test_enu_pose_through_nmea_and_back() -> None:
    """Simulator pose in the path frame -> GGA/HDT -> parsed -> ENU again: sub-millimetre with hpnmeamode."""
    from vehicle_io.localization import LocalFrame

    frame = LocalFrame(40.3129, -3.4834)
    rng = np.random.default_rng(11)
    for _ in range(30):
        x, y, psi = float(rng.uniform(-3000, 3000)), float(rng.uniform(-3000, 3000)), float(rng.uniform(-4, 4))
        e = nmea_out.epoch_from_enu(frame, x, y, 0.0, 15.0, psi, datetime(2024, 5, 1, tzinfo=UTC))
        (fix, hdg), _ = parse_all(nmea_out.sentences(e, which=("GGA", "HDT")))
        x2, y2, z2 = frame.to_enu(fix.lat_deg, fix.lon_deg, fix.height_m)
        assert math.hypot(x2 - x, y2 - y) < 2e-4 and abs(z2) < 1e-3
        assert abs(math.remainder(hdg.psi_rad - psi, 2 * math.pi)) < 1e-5
