"""Frame checksum of the latctl CAN contract (dbc/latctl.dbc, dbc/README.md), and the CRC-8s it is built on.

CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no reflection
(check value 0x4B for ASCII "123456789"), as in the AUTOSAR CRC library (Crc_CalculateCRC8).
The CRC of a frame runs over the data id (the 11-bit CAN id, low byte first, then high byte)
followed by every payload byte except the checksum byte, in payload order. Mixing in the id, as
AUTOSAR E2E profile 1 does, makes a payload that turns up under another id fail its check.
The per-byte values are crccheck's (a dependency of cantools); the byte loop is the usual
table-driven form, ~8x faster than crccheck's bit loop (every frame received or sent pays it).
The AUTOSAR CRC-8H2F (polynomial 0x2F, init 0xFF, xor-out 0xFF; check value 0xDF) is built the same
way for the production cars' schemes (vehicle_io.integrity).
"""

from __future__ import annotations

from functools import cache

from crccheck.crc import Crc8Base

_INIT, _XOR_OUT = 0xFF, 0xFF  # both CRC-8s below


def _crc8_table(poly: int) -> tuple[int, ...]:
    """CRC of each single byte b with zero init, no final XOR, not reflected: the byte loop's table."""

    class Raw(Crc8Base):
        _poly = poly
        _initvalue = 0x00
        _xor_output = 0x00
        _reflect_input = False
        _reflect_output = False

    return tuple(int(Raw.calc(bytes((b,)))) for b in range(256))


_TABLE = _crc8_table(0x1D)  # SAE J1850
_TABLE_H2F = _crc8_table(0x2F)  # AUTOSAR 8H2F


def _crc8_run(table: tuple[int, ...], crc: int, *parts: bytes | bytearray | memoryview | tuple[int, ...]) -> int:
    """The CRC register after the parts' bytes in order from ``crc``, as of their concatenation (not
    built: every frame sent or received pays this), before the final XOR."""
    for part in parts:
        for byte in part:
            crc = table[crc ^ byte]
    return crc


def _crc8(table: tuple[int, ...], *parts: bytes | bytearray | memoryview | tuple[int, ...]) -> int:
    """The CRC of the parts' bytes in order, as of their concatenation."""
    return _crc8_run(table, _INIT, *parts) ^ _XOR_OUT


@cache
def _id_register(key: int) -> int:
    """The J1850 register after a frame id's two bytes (``key``: the id's low 16 bits), once per id:
    two of the byte loop's nine steps a frame."""
    return _crc8_run(_TABLE, _INIT, (key & 0xFF, key >> 8))


def crc8_sae_j1850(data: bytes | bytearray | memoryview) -> int:
    """CRC-8 SAE J1850 of ``data`` (0..255)."""
    return _crc8(_TABLE, data)


def crc8_autosar_h2f(data: bytes | bytearray | memoryview) -> int:
    """AUTOSAR CRC-8H2F (Crc_CalculateCRC8H2F) of ``data`` (0..255)."""
    return _crc8(_TABLE_H2F, data)


def frame_checksum(frame_id: int, payload: bytes | bytearray | memoryview, checksum_byte: int) -> int:
    """Checksum of one frame: CRC-8 SAE J1850 over (id low, id high, payload without ``checksum_byte``).

    ``checksum_byte`` is the index of the checksum in ``payload``; its value does not matter.
    """
    if not 0 <= checksum_byte < len(payload):
        raise ValueError(f"checksum byte {checksum_byte} outside a {len(payload)}-byte payload")
    crc = _id_register(frame_id & 0xFFFF)
    return _crc8_run(_TABLE, crc, payload[:checksum_byte], payload[checksum_byte + 1:]) ^ _XOR_OUT
