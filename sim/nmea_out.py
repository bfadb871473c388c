"""The simulator's GNSS receiver output: one epoch of truth -> NMEA sentences GGA, RMC, HDT, GST.

Sentences are formatted and checksummed by pynmeagps: each sentence's fields (``sentence_fields``:
the keyword arguments of ``pynmeagps.NMEAMessage``) are written in the order of pynmeagps's payload
definition (``NMEA_PAYLOADS_GET``), each by pynmeagps's own field formatter (``NMEAMessage.val2str``),
the checksum by its ``calc_checksum``: what ``NMEAMessage(...).serialize()`` gives, byte for byte
(tests/sim/test_nmea_out_serialize.py, over random epochs), without building the message object, whose
generic attribute machinery cost the simulator node ~0.5 ms per epoch. Precision:
standard NMEA writes latitude/longitude with 5 decimals of arc-minutes, i.e. 1e-5' = 1.85 cm of
latitude -- a quantisation as large as the RTK error itself. RTK receivers therefore emit 7
decimals (0.19 mm); so do we, through pynmeagps's ``hpnmeamode`` (``high_precision=True``, the
default). Numeric fields are passed as formatted strings so their resolution is ours, not
``str(float)``'s: speed 0.001 kn, heading 0.001 deg, altitude and std devs 1 mm, time 10 ms.

Altitude: ``alt_m`` is the height above the WGS84 ellipsoid; GGA is written with a geoid separation
of 0, so its MSL altitude equals that height and parsers recover it exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from pynmeagps import CH, DE, HX, IN, LAD, LND, NMEA_PAYLOADS_GET, QS, ST, NMEAMessage, calc_checksum

from vehicle_io.localization import LocalFrame
from vehicle_io.nmea import KNOT_MPS, FixQuality, true_heading_from_enu_yaw

# RMC/GGA mode indicator (NMEA 2.3+) for each fix quality
_POS_MODE = {FixQuality.INVALID: "N", FixQuality.GPS: "A", FixQuality.DGPS: "D",
             FixQuality.RTK_FIXED: "R", FixQuality.RTK_FLOAT: "F", FixQuality.DEAD_RECKONING: "E",
             FixQuality.MANUAL: "M", FixQuality.SIMULATION: "S"}


@dataclass(frozen=True)
class GnssEpoch:
    """What the simulated receiver reports for one measurement epoch."""

    utc: datetime
    """Measurement time, timezone-aware UTC (naive datetimes are taken as UTC)."""
    lat_deg: float
    lon_deg: float
    alt_m: float
    """Height above the WGS84 ellipsoid [m]."""
    speed_mps: float
    """Speed over ground [m/s]."""
    psi_rad: float
    """ENU yaw (from East, counter-clockwise) [rad]; written as HDT and as RMC course."""
    fix_quality: int = FixQuality.RTK_FIXED
    num_sats: int = 16
    hdop: float = 0.7
    diff_age_s: float = 1.0
    station_id: int = 0
    std_lat_m: float = 0.01
    """1-sigma position error, North [m] (GST)."""
    std_lon_m: float = 0.01
    """1-sigma position error, East [m] (GST)."""
    std_alt_m: float = 0.02
    range_rms_m: float = 0.3
    """RMS of the pseudorange residuals [m] (GST)."""


def epoch_from_enu(frame: LocalFrame, x_m: float, y_m: float, z_m: float, speed_mps: float,
                   psi_rad: float, utc: datetime, **kwargs) -> GnssEpoch:
    """A GnssEpoch from a pose in the path's local ENU frame (x East, y North, z Up) [m]."""
    lat, lon, h = frame.to_geodetic(x_m, y_m, z_m)
    return GnssEpoch(utc=utc, lat_deg=lat, lon_deg=lon, alt_m=h, speed_mps=speed_mps,
                     psi_rad=psi_rad, **kwargs)


def _utc_rounded(utc: datetime) -> datetime:
    """UTC rounded to the 10 ms NMEA time resolution (pynmeagps truncates)."""
    if utc.tzinfo is None:
        utc = utc.replace(tzinfo=UTC)
    utc = utc.astimezone(UTC)
    cs = round(utc.microsecond / 10_000)
    return utc.replace(microsecond=0) + timedelta(milliseconds=10 * cs)


def _f(value: float, decimals: int) -> str:
    return f"{value:.{decimals}f}"


SENTENCE_IDS = ("GGA", "RMC", "HDT", "GST")
"""The sentences this module writes."""
_DEFINITIONS = {sid: tuple(NMEA_PAYLOADS_GET[sid].items()) for sid in SENTENCE_IDS}
"""pynmeagps's payload definition of each sentence: (attribute, type) in the sentence's order."""
_PLAIN = frozenset({CH, ST, QS, HX, DE, IN})
"""The types ``NMEAMessage.val2str`` writes as ``str(value)``."""


def sentence_fields(epoch: GnssEpoch, sid: str, high_precision: bool = True,
                    utc: datetime | None = None) -> dict[str, object]:
    """The fields of sentence ``sid`` for ``epoch``: ``pynmeagps.NMEAMessage`` keyword arguments.
    ``utc``: the epoch's UTC rounded to 10 ms, if the caller has it (``sentences`` rounds it once)."""
    if sid == "HDT":
        text = _f(true_heading_from_enu_yaw(epoch.psi_rad), 3)
        return {"headingT": "0.000" if text == "360.000" else text, "headingTu": "T"}  # 359.9996 deg rounds up
    utc = _utc_rounded(epoch.utc) if utc is None else utc
    fixed = epoch.fix_quality != FixQuality.INVALID
    if sid == "GGA":
        diff = epoch.fix_quality in (FixQuality.DGPS, FixQuality.RTK_FIXED, FixQuality.RTK_FLOAT)
        return {"time": utc.time(), "lat": epoch.lat_deg if fixed else "", "lon": epoch.lon_deg if fixed else "",
                "quality": int(epoch.fix_quality), "numSV": epoch.num_sats, "HDOP": _f(epoch.hdop, 2),
                "alt": _f(epoch.alt_m, 3) if fixed else "", "altUnit": "M", "sep": "0.000", "sepUnit": "M",
                "diffAge": _f(epoch.diff_age_s, 1) if diff else "", "diffStation": epoch.station_id if diff else ""}
    if sid == "RMC":
        return {"time": utc.time(), "status": "A" if fixed else "V",
                "lat": epoch.lat_deg if fixed else "", "lon": epoch.lon_deg if fixed else "",
                "spd": _f(epoch.speed_mps / KNOT_MPS, 3), "cog": _f(true_heading_from_enu_yaw(epoch.psi_rad), 3),
                "date": utc.date(), "mv": "", "mvEW": "", "posMode": _POS_MODE.get(FixQuality(epoch.fix_quality), "N"),
                "navStatus": "V"}
    if sid == "GST":
        major, minor = max(epoch.std_lat_m, epoch.std_lon_m), min(epoch.std_lat_m, epoch.std_lon_m)
        orient = 0.0 if epoch.std_lat_m >= epoch.std_lon_m else 90.0  # axis-aligned error ellipse
        return {"time": utc.time(), "rangeRms": _f(epoch.range_rms_m, 3), "stdMajor": _f(major, 3),
                "stdMinor": _f(minor, 3), "orient": _f(orient, 1), "stdLat": _f(epoch.std_lat_m, 3),
                "stdLong": _f(epoch.std_lon_m, 3), "stdAlt": _f(epoch.std_alt_m, 3)}
    raise ValueError(f"unsupported NMEA sentence {sid!r} ({', '.join(SENTENCE_IDS)})")


_PLANS = {sid: tuple((attr, kind, kind in _PLAIN) for attr, kind in defs) for sid, defs in _DEFINITIONS.items()}
"""Each sentence's fields in order: (attribute, type, written as ``str(value)``), decided once."""


def _serialize(talker: str, sid: str, fields: dict[str, object], high_precision: bool,
               formatted: dict[tuple[str, object], str] | None = None) -> bytes:
    """``NMEAMessage(talker, sid, GET, hpnmeamode=high_precision, **fields).serialize()``, built from
    pynmeagps's definition, field formatter and checksum (the module docstring). ``formatted``: the
    formatter's results by (type, value), kept across the sentences of one epoch with one
    ``high_precision`` (its time is in three sentences, its position in two)."""
    val2str = NMEAMessage.val2str
    parts = [talker + sid]
    append = parts.append
    for attr, kind, plain in _PLANS[sid]:
        val: object
        if plain:
            append(str(fields[attr]))
            continue
        if kind == LAD:  # the hemisphere from the sign, as pynmeagps derives it ("N" for an empty field)
            lat = fields["lat"]
            val = "S" if isinstance(lat, int | float) and lat < 0 else "N"
        elif kind == LND:
            lon = fields["lon"]
            val = "W" if isinstance(lon, int | float) and lon < 0 else "E"
        else:
            val = fields[attr]
        if formatted is None:
            append(val2str(val, kind, high_precision))
            continue
        key = (kind, val)
        text = formatted.get(key)
        if text is None:
            text = formatted[key] = val2str(val, kind, high_precision)
        append(text)
    body = ",".join(parts)
    return f"${body}*{calc_checksum(body)}\r\n".encode()


def gga(epoch: GnssEpoch, talker: str = "GN", high_precision: bool = True) -> bytes:
    return _serialize(talker, "GGA", sentence_fields(epoch, "GGA", high_precision), high_precision)


def rmc(epoch: GnssEpoch, talker: str = "GN", high_precision: bool = True) -> bytes:
    return _serialize(talker, "RMC", sentence_fields(epoch, "RMC", high_precision), high_precision)


def hdt(epoch: GnssEpoch, talker: str = "GN") -> bytes:
    return _serialize(talker, "HDT", sentence_fields(epoch, "HDT"), False)


def gst(epoch: GnssEpoch, talker: str = "GN") -> bytes:
    return _serialize(talker, "GST", sentence_fields(epoch, "GST"), False)


def sentences(epoch: GnssEpoch, talker: str = "GN", high_precision: bool = True,
              which: tuple[str, ...] = SENTENCE_IDS) -> bytes:
    """The epoch's sentences, concatenated in the order given (each ends with CR LF)."""
    utc = _utc_rounded(epoch.utc)  # once for the epoch's sentences, as each formatted field
    formatted: dict[tuple[str, object], str] = {}
    return b"".join(_serialize(talker, sid, sentence_fields(epoch, sid, high_precision, utc), high_precision,
                               formatted) for sid in which)
