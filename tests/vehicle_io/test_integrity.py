"""The port files' integrity schemes (vehicle_io.integrity) against references that are not ours:

- AUTOSAR CRC-8H2F: the check value and the test vectors of the AUTOSAR SWS CRC Library;
- autosar-crc8h2f with the VW MQB port's data ids: the frames recorded from real cars that opendbc
  ships in its own checksum tests (all 16 counter values of LWI_01, LH_EPS_03, ESP_02), read from
  the installed package, and opendbc's implementation (``volkswagen_mqb_meb_checksum``) on random
  payloads;
- toyota-sum: opendbc's ``toyota_checksum`` on random payloads of the Toyota port's messages.

The data ids are the port file's (dbc/ports/vw-mqb.toml), so a wrong id there fails here too.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle_io.checksum import crc8_autosar_h2f
from vehicle_io.integrity import Integrity

opendbc = pytest.importorskip("opendbc", reason="the car ports need opendbc: pip install 'latctl[cars]'")

from opendbc.car.toyota.toyotacan import toyota_checksum  # noqa: E402
from opendbc.car.volkswagen.mqbcan import volkswagen_mqb_meb_checksum  # noqa: E402

from vehicle_io.port import load_port  # noqa: E402

# AUTOSAR SWS CRC Library, CRC8H2F (polynomial 0x2F) check values, and the catalogue check of "123456789".
H2F_VECTORS = [
    (b"123456789", 0xDF),
    (bytes.fromhex("00000000"), 0x12),
    (bytes.fromhex("F20183"), 0xC2),
    (bytes.fromhex("0FAA0055"), 0xC6),
    (bytes.fromhex("00FF5511"), 0x77),
    (bytes.fromhex("332255AABBCCDDEEFF"), 0x11),
    (bytes.fromhex("926B55"), 0x33),
    (bytes.fromhex("FFFFFFFF"), 0x6C),
]


@cache
def _vw_messages():
    """The VW MQB port's car messages, loaded once (the DBC takes a while to parse)."""
    return load_port("vw-mqb").messages


@pytest.mark.parametrize(("data", "expected"), H2F_VECTORS)
def test_crc8h2f_autosar_vectors(data: bytes, expected: int) -> None:
    assert crc8_autosar_h2f(data) == expected


def _opendbc_recorded_frames(test_name: str) -> list[bytes]:
    """The byte strings of one of opendbc's checksum tests (frames from real cars), without running it."""
    src = Path(opendbc.__file__).parent / "can" / "tests" / "test_checksums.py"
    for node in ast.walk(ast.parse(src.read_text())):
        if isinstance(node, ast.FunctionDef) and node.name == test_name:
            return [c.value for c in ast.walk(node) if isinstance(c, ast.Constant) and isinstance(c.value, bytes)]
    raise AssertionError(f"opendbc has no {test_name}")


@pytest.mark.parametrize("message", ["LWI_01", "LH_EPS_03", "ESP_02"])
def test_vw_mqb_port_checks_frames_recorded_on_real_cars(message: str) -> None:
    """Every recorded frame's byte 0 is what our scheme computes with the port's data id, and one
    flipped payload bit makes it wrong (all 16 counters: the data id is chosen by the counter)."""
    car = _vw_messages()[message]
    frames = _opendbc_recorded_frames(f"test_volkswagen_mqb_crc_{message.lower()}")
    assert sorted(f[1] & 0x0F for f in frames) == list(range(16))
    for f in frames:
        counter = f[1] & 0x0F
        assert car.integrity.checksum(car.frame_id, f, car.checksum_byte, counter) == f[0]
        flipped = f[:3] + bytes((f[3] ^ 0x01,)) + f[4:]
        assert car.integrity.checksum(car.frame_id, flipped, car.checksum_byte, counter) != f[0]


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["LWI_01", "LH_EPS_03", "ESP_02"]), st.binary(min_size=7, max_size=7), st.integers(0, 15))
def test_vw_mqb_scheme_matches_opendbc(message: str, rest: bytes, counter: int) -> None:
    car = _vw_messages()[message]
    data = bytearray(bytes((0,)) + rest)
    data[1] = (data[1] & 0xF0) | counter
    ours = car.integrity.checksum(car.frame_id, bytes(data), car.checksum_byte, counter)
    assert ours == volkswagen_mqb_meb_checksum(car.frame_id, None, data)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([0x260, 0x262, 0xB4, 0x7FF, 0x24]), st.binary(min_size=1, max_size=8))
def test_toyota_sum_matches_opendbc(frame_id: int, payload: bytes) -> None:
    """opendbc sums every byte but the last (Toyota's checksum byte): so do we with it last."""
    ours = Integrity("toyota-sum").checksum(frame_id, payload, len(payload) - 1, None)
    assert ours == toyota_checksum(frame_id, None, bytearray(payload))


def test_scheme_parameters_are_checked() -> None:
    with pytest.raises(ValueError, match="unknown integrity scheme"):
        Integrity("crc32")
    with pytest.raises(ValueError, match="1 or 16"):
        Integrity("autosar-crc8h2f", (1, 2))
    with pytest.raises(ValueError, match="takes no data_ids"):
        Integrity("toyota-sum", (1,))
