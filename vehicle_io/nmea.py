"""NMEA 0183 from a GNSS receiver: GGA, RMC, VTG, HDT, GST -> typed records (pynmeagps does the parsing).

The GNSS receiver of §6.1 (RTK-GNSS) talks NMEA over a serial line. ``NmeaParser`` frames a byte
stream into lines, checks each with pynmeagps (checksum enforced) and turns the five sentences the
stack uses into frozen dataclasses stamped with the receive time (the caller's monotonic clock) and
the sentence's own UTC time. Anything else -- garbage, truncated lines, bad checksums, unknown
talkers, sentences we do not use, fields that do not parse -- is counted in ``NmeaStats`` and
dropped: no exception ever leaves ``feed`` or ``parse_line``.

Heading convention: NMEA headings/courses are true, from North, clockwise, in degrees; latctl's yaw
psi is ENU, from East, counter-clockwise, in rad: hdt_deg = (90 - degrees(psi)) mod 360.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from datetime import date, time
from enum import IntEnum

from pynmeagps import VALNONE, NMEAReader
from pynmeagps.nmeahelpers import calc_checksum

KNOT_MPS = 1852.0 / 3600.0
"""One knot in m/s (international nautical mile per hour)."""

GNSS_TALKERS = frozenset({"GP", "GL", "GA", "GB", "BD", "GQ", "GI", "GN", "HE"})
"""Talkers accepted by default: the GNSS constellations, multi-GNSS (GN) and a gyro (HE) for HDT."""

# $ + address (talker + sentence id, or P + proprietary id), printable payload without * or $, *HH.
# Framing is checked here so each drop lands in the right counter; pynmeagps then decodes the fields.
_SENTENCE = re.compile(rb"\$([A-Z][A-Z0-9]{1,9})((?:,[\x20-\x23\x25-\x29\x2b-\x7e]*)*)\*([0-9A-Fa-f]{2})")

MAX_LINE_BYTES = 160
"""Longer lines are dropped (NMEA allows 82 chars; high-precision RTK GGA reaches ~95)."""


class FixQuality(IntEnum):
    """GGA fix quality indicator."""

    INVALID = 0
    GPS = 1
    DGPS = 2
    PPS = 3
    RTK_FIXED = 4
    RTK_FLOAT = 5
    DEAD_RECKONING = 6
    MANUAL = 7
    SIMULATION = 8


@dataclass(frozen=True, slots=True)
class GnssFix:
    """Position and its quality from GGA."""

    rx_time_s: float
    """Receive time on the caller's monotonic clock [s] (arrival of the line's end)."""
    utc_time: time | None
    """UTC time of the solution (GGA has no date) or None if the field is empty."""
    talker: str
    lat_deg: float
    """Latitude, North positive [deg]; nan without a fix."""
    lon_deg: float
    """Longitude, East positive [deg]; nan without a fix."""
    alt_msl_m: float
    """Altitude above mean sea level [m]; nan if absent."""
    geoid_sep_m: float
    """Geoid separation (ellipsoid height = alt_msl_m + geoid_sep_m) [m]; 0 if absent."""
    quality: int
    """Fix quality (FixQuality): 0 invalid, 1 GPS, 2 DGPS, 4 RTK fixed, 5 RTK float..."""
    num_sats: int
    hdop: float
    """Horizontal dilution of precision [-]; nan if absent."""
    diff_age_s: float
    """Age of the differential corrections [s]; nan if absent."""

    @property
    def height_m(self) -> float:
        """Height above the WGS84 ellipsoid [m]."""
        return self.alt_msl_m + self.geoid_sep_m

    @property
    def has_position(self) -> bool:
        return self.quality != FixQuality.INVALID and math.isfinite(self.lat_deg + self.lon_deg)


@dataclass(frozen=True, slots=True)
class GnssVelocity:
    """Speed and course over ground from RMC or VTG."""

    rx_time_s: float
    utc_time: time | None
    """UTC time (RMC only; VTG carries none)."""
    utc_date: date | None
    """UTC date (RMC only)."""
    talker: str
    source: str
    """Sentence it came from: "RMC" or "VTG"."""
    speed_mps: float
    """Speed over ground [m/s]."""
    course_deg: float
    """Course over ground, true, from North clockwise [deg]; nan if absent (e.g. at standstill)."""
    valid: bool
    """RMC status A / mode indicator not N (no fix)."""


@dataclass(frozen=True, slots=True)
class GnssHeading:
    """True heading from HDT (dual-antenna receiver or gyro)."""

    rx_time_s: float
    talker: str
    heading_deg: float
    """True heading from North, clockwise [deg]."""

    @property
    def psi_rad(self) -> float:
        """The same heading as an ENU yaw [rad] in (-pi, pi]."""
        return enu_yaw_from_true_heading(self.heading_deg)


@dataclass(frozen=True, slots=True)
class GnssAccuracy:
    """Pseudorange error statistics from GST (1-sigma, metres)."""

    rx_time_s: float
    utc_time: time | None
    talker: str
    range_rms_m: float
    std_major_m: float
    std_minor_m: float
    orient_deg: float
    """Orientation of the semi-major axis, from true North clockwise [deg]."""
    std_lat_m: float
    std_lon_m: float
    std_alt_m: float


NmeaRecord = GnssFix | GnssVelocity | GnssHeading | GnssAccuracy


@dataclass(slots=True)
class NmeaStats:
    """Counters of a parser (lines = parsed + the sum of the drop counters)."""

    lines: int = 0
    parsed: dict[str, int] = field(default_factory=dict)
    """Records produced, by sentence id (GGA, RMC, VTG, HDT, GST)."""
    malformed: int = 0
    """Not an NMEA sentence: garbage, truncated, bad framing, non-ASCII."""
    bad_checksum: int = 0
    unknown_talker: int = 0
    unsupported: int = 0
    """Well-formed sentences we do not use (GSV, GSA, proprietary...)."""
    bad_field: int = 0
    """Right sentence, unusable content (non-numeric or out-of-range field)."""
    resynced: int = 0
    """Lines with bytes before their last "$" (line noise, a cut-off sentence): the tail is parsed."""
    overlong: int = 0
    """Lines longer than MAX_LINE_BYTES (their bytes are discarded up to the next newline)."""

    @property
    def dropped(self) -> int:
        return (self.malformed + self.bad_checksum + self.unknown_talker + self.unsupported
                + self.bad_field + self.overlong)

    def copy(self) -> NmeaStats:
        return replace(self, parsed=dict(self.parsed))


def wrap_pi(angle_rad: float) -> float:
    """An angle wrapped to (-pi, pi] [rad]."""
    a = math.remainder(angle_rad, 2.0 * math.pi)
    return a + 2.0 * math.pi if a <= -math.pi else a


def enu_yaw_from_true_heading(heading_deg: float) -> float:
    """ENU yaw psi [rad] in (-pi, pi] from a true heading (from North, clockwise) [deg]."""
    return wrap_pi(math.radians(90.0 - heading_deg))


def true_heading_from_enu_yaw(psi_rad: float) -> float:
    """True heading [deg] in [0, 360) from an ENU yaw psi [rad]."""
    hdg = math.fmod(90.0 - math.degrees(psi_rad), 360.0)
    hdg = hdg + 360.0 if hdg < 0.0 else hdg
    return 0.0 if hdg >= 360.0 else hdg


class _BadField(ValueError):
    pass


def _num(value: object, *, required: bool = False) -> float:
    """A pynmeagps numeric field ("" when empty) as a finite float, nan when empty and optional."""
    if value == "" or value is None:
        if required:
            raise _BadField("empty field")
        return math.nan
    try:
        out = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as err:
        raise _BadField(str(value)) from err
    if not math.isfinite(out):  # float() accepts "nan"/"inf"; a receiver never sends them
        raise _BadField(str(value))
    return out


def _int(value: object, default: int = 0) -> int:
    if value == "" or value is None:
        return default
    if not isinstance(value, int):
        raise _BadField(str(value))
    return value


def _utc(value: object) -> time | None:
    return value if isinstance(value, time) else None


class NmeaParser:
    """Turns NMEA bytes into records; counts and drops everything else. Not thread-safe (one per reader)."""

    SENTENCES = ("GGA", "RMC", "VTG", "HDT", "GST")

    def __init__(self, talkers: frozenset[str] | set[str] = GNSS_TALKERS,
                 max_line_bytes: int = MAX_LINE_BYTES) -> None:
        self.talkers = frozenset(talkers)
        self.max_line_bytes = max_line_bytes
        self.stats = NmeaStats()
        self._buf = bytearray()
        self._discarding = False  # inside an overlong line: skip to the next newline

    def feed(self, data: bytes, rx_time_s: float) -> list[tuple[bytes, NmeaRecord | None]]:
        """Frame a chunk of the byte stream; returns (raw line, record or None) for each complete line.

        All lines completed by this chunk get ``rx_time_s`` (the chunk's arrival time). A partial
        line is kept for the next chunk.
        """
        out: list[tuple[bytes, NmeaRecord | None]] = []
        buf = self._buf
        buf += data
        start = 0
        while True:
            nl = buf.find(b"\n", start)
            if nl < 0:
                break
            line = bytes(buf[start:nl + 1])
            start = nl + 1
            if self._discarding:
                self._discarding = False
                continue
            out.append((line, self.parse_line(line, rx_time_s)))
        del buf[:start]
        if len(buf) > self.max_line_bytes:
            if not self._discarding:
                self.stats.lines += 1
                self.stats.overlong += 1
                self._discarding = True
            buf.clear()
        return out

    def parse_line(self, line: bytes, rx_time_s: float) -> NmeaRecord | None:
        """One line (with or without CR LF) -> a record, or None (counted in ``stats``)."""
        st = self.stats
        st.lines += 1
        if len(line) > self.max_line_bytes:
            st.overlong += 1
            return None
        stripped = line.strip(b" \r\n")
        dollar = stripped.rfind(b"$")
        if dollar > 0:  # noise or a cut-off sentence before this one ("$" never occurs in a payload)
            st.resynced += 1
            stripped = stripped[dollar:]
        m = _SENTENCE.fullmatch(stripped)
        if m is None:
            st.malformed += 1
            return None
        address = m.group(1).decode()
        if calc_checksum(stripped[1:m.start(3) - 1].decode()) != m.group(3).decode().upper():
            st.bad_checksum += 1
            return None
        talker, msg_id = address[:2], address[2:]
        if address[0] == "P" or len(address) != 5:  # proprietary or non-standard address
            st.unsupported += 1
            return None
        if talker not in self.talkers:
            st.unknown_talker += 1
            return None
        if msg_id not in self.SENTENCES:
            st.unsupported += 1
            return None
        try:
            # VALNONE: the checksum was checked above (pynmeagps' VALCKSUM computes it a second time)
            msg = NMEAReader.parse(stripped, validate=VALNONE)
        except Exception:  # noqa: BLE001 - untrusted bytes into a third-party parser: never propagate
            st.bad_field += 1
            return None
        try:
            rec = self._record(msg_id, talker, msg, rx_time_s)
        except (_BadField, AttributeError, TypeError, ValueError):
            st.bad_field += 1
            return None
        st.parsed[msg_id] = st.parsed.get(msg_id, 0) + 1
        return rec

    @staticmethod
    def _record(msg_id: str, talker: str, msg, rx_time_s: float) -> NmeaRecord:
        if msg_id == "GGA":
            quality = _int(msg.quality)
            lat, lon = _num(msg.lat), _num(msg.lon)
            if quality != FixQuality.INVALID and not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
                raise _BadField("position out of range or missing")
            sep = _num(msg.sep)
            return GnssFix(
                rx_time_s=rx_time_s, utc_time=_utc(msg.time), talker=talker,
                lat_deg=lat, lon_deg=lon, alt_msl_m=_num(msg.alt),
                geoid_sep_m=0.0 if math.isnan(sep) else sep, quality=quality,
                num_sats=_int(msg.numSV), hdop=_num(msg.HDOP), diff_age_s=_num(msg.diffAge),
            )
        if msg_id == "RMC":
            mode = getattr(msg, "posMode", "")
            return GnssVelocity(
                rx_time_s=rx_time_s, utc_time=_utc(msg.time),
                utc_date=msg.date if isinstance(msg.date, date) else None, talker=talker, source="RMC",
                speed_mps=_num(msg.spd, required=True) * KNOT_MPS, course_deg=_num(msg.cog),
                valid=msg.status == "A" and mode != "N",
            )
        if msg_id == "VTG":
            kmh = _num(msg.sogk)
            speed = kmh / 3.6 if math.isfinite(kmh) else _num(msg.sogn, required=True) * KNOT_MPS
            mode = getattr(msg, "posMode", "")
            return GnssVelocity(
                rx_time_s=rx_time_s, utc_time=None, utc_date=None, talker=talker, source="VTG",
                speed_mps=speed, course_deg=_num(msg.cogt), valid=mode not in ("N", "E"),
            )
        if msg_id == "HDT":
            hdg = _num(msg.headingT, required=True)
            if not 0.0 <= hdg <= 360.0:
                raise _BadField("heading out of range")
            return GnssHeading(rx_time_s=rx_time_s, talker=talker, heading_deg=hdg % 360.0)
        # GST
        return GnssAccuracy(
            rx_time_s=rx_time_s, utc_time=_utc(msg.time), talker=talker,
            range_rms_m=_num(msg.rangeRms), std_major_m=_num(msg.stdMajor),
            std_minor_m=_num(msg.stdMinor), orient_deg=_num(msg.orient),
            std_lat_m=_num(msg.stdLat), std_lon_m=_num(msg.stdLong), std_alt_m=_num(msg.stdAlt),
        )
