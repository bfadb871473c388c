"""The simulator's GNSS receiver output: one epoch of truth -> NMEA sentences GGA, RMC, HDT, GST.

Sentences are built and checksummed by pynmeagps (``NMEAMessage(...).serialize()``). Precision:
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

from pynmeagps import GET, NMEAMessage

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


def gga(epoch: GnssEpoch, talker: str = "GN", high_precision: bool = True) -> bytes:
    utc = _utc_rounded(epoch.utc)
    fixed = epoch.fix_quality != FixQuality.INVALID
    diff = epoch.fix_quality in (FixQuality.DGPS, FixQuality.RTK_FIXED, FixQuality.RTK_FLOAT)
    return NMEAMessage(
        talker, "GGA", GET, hpnmeamode=high_precision, time=utc.time(),
        lat=epoch.lat_deg if fixed else "", lon=epoch.lon_deg if fixed else "",
        quality=int(epoch.fix_quality), numSV=epoch.num_sats, HDOP=_f(epoch.hdop, 2),
        alt=_f(epoch.alt_m, 3) if fixed else "", altUnit="M", sep="0.000", sepUnit="M",
        diffAge=_f(epoch.diff_age_s, 1) if diff else "", diffStation=epoch.station_id if diff else "",
    ).serialize()


def rmc(epoch: GnssEpoch, talker: str = "GN", high_precision: bool = True) -> bytes:
    utc = _utc_rounded(epoch.utc)
    fixed = epoch.fix_quality != FixQuality.INVALID
    return NMEAMessage(
        talker, "RMC", GET, hpnmeamode=high_precision, time=utc.time(), status="A" if fixed else "V",
        lat=epoch.lat_deg if fixed else "", lon=epoch.lon_deg if fixed else "",
        spd=_f(epoch.speed_mps / KNOT_MPS, 3), cog=_f(true_heading_from_enu_yaw(epoch.psi_rad), 3),
        date=utc.date(), mv="", mvEW="", posMode=_POS_MODE.get(FixQuality(epoch.fix_quality), "N"),
        navStatus="V",
    ).serialize()


def hdt(epoch: GnssEpoch, talker: str = "GN") -> bytes:
    hdg = true_heading_from_enu_yaw(epoch.psi_rad)
    text = _f(hdg, 3)
    if text == "360.000":  # rounding of 359.9996 deg
        text = "0.000"
    return NMEAMessage(talker, "HDT", GET, headingT=text, headingTu="T").serialize()


def gst(epoch: GnssEpoch, talker: str = "GN") -> bytes:
    utc = _utc_rounded(epoch.utc)
    major, minor = max(epoch.std_lat_m, epoch.std_lon_m), min(epoch.std_lat_m, epoch.std_lon_m)
    orient = 0.0 if epoch.std_lat_m >= epoch.std_lon_m else 90.0  # axis-aligned error ellipse
    return NMEAMessage(
        talker, "GST", GET, time=utc.time(), rangeRms=_f(epoch.range_rms_m, 3),
        stdMajor=_f(major, 3), stdMinor=_f(minor, 3), orient=_f(orient, 1),
        stdLat=_f(epoch.std_lat_m, 3), stdLong=_f(epoch.std_lon_m, 3), stdAlt=_f(epoch.std_alt_m, 3),
    ).serialize()


def sentences(epoch: GnssEpoch, talker: str = "GN", high_precision: bool = True,
              which: tuple[str, ...] = ("GGA", "RMC", "HDT", "GST")) -> bytes:
    """The epoch's sentences, concatenated in the order given (each ends with CR LF)."""
    out = []
    for sid in which:
        if sid == "GGA":
            out.append(gga(epoch, talker, high_precision))
        elif sid == "RMC":
            out.append(rmc(epoch, talker, high_precision))
        elif sid == "HDT":
            out.append(hdt(epoch, talker))
        elif sid == "GST":
            out.append(gst(epoch, talker))
        else:
            raise ValueError(f"unsupported NMEA sentence {sid!r} (GGA, RMC, HDT, GST)")
    return b"".join(out)
