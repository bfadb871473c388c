"""CRC-8 SAE J1850 of the CAN contract against the AUTOSAR check values and a bit-by-bit reference."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from vehicle_io.checksum import crc8_sae_j1850, frame_checksum


def crc8_bitwise(data: bytes, poly: int = 0x1D, init: int = 0xFF, xor_out: int = 0xFF) -> int:
    """Textbook MSB-first CRC, one bit at a time: independent of any table or library."""
    crc = init
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xor_out


# AUTOSAR SWS CRC Library, CRC8 (SAE J1850) check values, and the catalogue check of "123456789".
SPEC_VECTORS = [
    (b"123456789", 0x4B),
    (bytes.fromhex("00000000"), 0x59),
    (bytes.fromhex("F20183"), 0x37),
    (bytes.fromhex("0FAA0055"), 0x79),
    (bytes.fromhex("00FF5511"), 0xB8),
    (bytes.fromhex("332255AABBCCDDEEFF"), 0xCB),
    (bytes.fromhex("926B55"), 0x8C),
    (bytes.fromhex("FFFFFFFF"), 0x74),
]


@pytest.mark.parametrize(("data", "expected"), SPEC_VECTORS)
def test_spec_vectors(data: bytes, expected: int) -> None:
    assert crc8_bitwise(data) == expected
    assert crc8_sae_j1850(data) == expected


@given(st.binary(max_size=64))
def test_matches_bitwise_reference(data: bytes) -> None:
    from crccheck.crc import Crc8SaeJ1850

    assert crc8_sae_j1850(data) == crc8_bitwise(data) == Crc8SaeJ1850.calc(data)
    assert crc8_sae_j1850(bytearray(data)) == crc8_sae_j1850(memoryview(data))


@given(st.integers(0, 0x7FF), st.binary(min_size=1, max_size=8), st.data())
def test_frame_checksum_covers_id_and_payload_but_not_itself(frame_id: int, payload: bytes, data) -> None:
    idx = data.draw(st.integers(0, len(payload) - 1))
    covered = bytes([frame_id & 0xFF, frame_id >> 8]) + payload[:idx] + payload[idx + 1 :]
    assert frame_checksum(frame_id, payload, idx) == crc8_bitwise(covered)
    other = bytearray(payload)
    other[idx] ^= 0xA5  # the checksum byte's own value is not covered
    assert frame_checksum(frame_id, bytes(other), idx) == frame_checksum(frame_id, payload, idx)


def test_frame_checksum_rejects_bad_index() -> None:
    with pytest.raises(ValueError, match="outside"):
        frame_checksum(0x100, bytes(8), 8)
