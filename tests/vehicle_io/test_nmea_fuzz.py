"""Fuzzing the NMEA parser: random bytes, truncated and mutated sentences never raise and are counted."""

from __future__ import annotations

from datetime import UTC, datetime

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim import nmea_out
from sim.nmea_out import GnssEpoch
from vehicle_io.nmea import NmeaParser

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

_EPOCH = GnssEpoch(utc=datetime(2024, 5, 1, 12, 30, 15, 420000, tzinfo=UTC), lat_deg=40.3129,
                   lon_deg=-3.4834, alt_m=612.3, speed_mps=13.2, psi_rad=-2.1)
VALID = nmea_out.sentences(_EPOCH).splitlines(keepends=True) + [
    b"$GPVTG,054.7,T,034.4,M,005.5,N,010.2,K*48\r\n",
    b"$GPGGA,092750.000,5321.6802,N,00630.3372,W,1,8,1.03,61.7,M,55.2,M,,*76\r\n",
]


def reference(line: bytes):
    return NmeaParser().parse_line(line, 1.0)


def consistent(p: NmeaParser) -> bool:
    s = p.stats
    return s.lines == sum(s.parsed.values()) + s.dropped


@SETTINGS
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_random_bytes_never_raise(chunks: list[bytes]) -> None:
    p = NmeaParser()
    for c in chunks:
        p.feed(c, 1.0)
    assert consistent(p)
    assert len(p._buf) <= p.max_line_bytes


@SETTINGS
@given(st.sampled_from(VALID), st.data())
def test_truncated_sentences_give_nothing(line: bytes, data) -> None:
    body = line.rstrip(b"\r\n")
    cut = data.draw(st.integers(0, len(body) - 1))
    p = NmeaParser()
    assert p.parse_line(body[:cut] + b"\r\n", 1.0) is None
    assert p.stats.dropped == 1 and consistent(p)


@SETTINGS
@given(st.sampled_from(VALID), st.data())
def test_mutated_sentences_are_rejected_or_unchanged(line: bytes, data) -> None:
    """One byte changed, inserted or deleted: the XOR checksum (or framing) catches it, or the
    mutation did not change the meaning (hex case of the checksum, a lost CR)."""
    pos = data.draw(st.integers(0, len(line) - 1))
    byte = bytes([data.draw(st.integers(0, 255))])
    kind = data.draw(st.sampled_from(["replace", "insert", "delete"]))
    if kind == "replace":
        mutated = line[:pos] + byte + line[pos + 1:]
    elif kind == "insert":
        mutated = line[:pos] + byte + line[pos:]
    else:
        mutated = line[:pos] + line[pos + 1:]
    p = NmeaParser()
    got = [r for _, r in p.feed(mutated, 1.0) if r is not None]
    assert got == [] or got == [reference(line)]
    assert consistent(p)


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(VALID), st.binary(max_size=40)), min_size=1, max_size=6))
def test_valid_sentences_survive_interleaved_noise(items) -> None:
    """Noise between sentences never costs a sentence that starts on a fresh line."""
    p = NmeaParser()
    stream = b"".join(noise + b"\n" + line for line, noise in items)
    got = [r for _, r in p.feed(stream, 1.0) if r is not None]
    assert got == [reference(line) for line, _ in items]
    assert consistent(p)
