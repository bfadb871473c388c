"""The integrity schemes a port file can name for a message's checksum (vehicle_io.port).

A small registry, each scheme on a CRC from vehicle_io.checksum (table-driven, its table from
crccheck) and tested against published vectors or frames whose checksums an independent
implementation computed (tests/vehicle_io/test_integrity.py):

- ``none``: no checksum (e.g. Toyota's wheel speeds and steering-angle sensor).
- ``latctl-crc8``: our contract's CRC-8 SAE J1850 over the id bytes and the payload
  (vehicle_io.checksum.frame_checksum, dbc/README.md).
- ``autosar-crc8h2f``: AUTOSAR E2E profile 2 as Volkswagen MQB uses it: CRC-8H2F over every payload
  byte but the checksum byte, in order, then one data-id byte chosen by the frame's counter (a list
  of 16, or one for every counter); the ids are the port file's (``data_ids``), per message.
- ``toyota-sum``: Toyota's byte sum: (payload length + the CAN id's bytes + every payload byte but
  the checksum byte) mod 256.
"""

from __future__ import annotations

from dataclasses import dataclass

from vehicle_io.checksum import crc8_autosar_h2f, frame_checksum

SCHEMES = ("none", "latctl-crc8", "autosar-crc8h2f", "toyota-sum")
COUNTER_SCHEMES = ("autosar-crc8h2f",)
"""Schemes whose checksum depends on the frame's counter (the message must have one)."""


@dataclass(frozen=True)
class Integrity:
    """One message's scheme and its parameters."""

    scheme: str = "none"
    data_ids: tuple[int, ...] = ()
    """autosar-crc8h2f: 16 data-id bytes, one per counter value, or 1 for all."""

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"unknown integrity scheme {self.scheme!r} (known: {', '.join(SCHEMES)})")
        if self.scheme == "autosar-crc8h2f":
            if len(self.data_ids) not in (1, 16) or not all(0 <= d <= 0xFF for d in self.data_ids):
                raise ValueError("autosar-crc8h2f needs data_ids: 1 or 16 bytes (0..255)")
        elif self.data_ids:
            raise ValueError(f"integrity scheme {self.scheme} takes no data_ids")

    @property
    def has_checksum(self) -> bool:
        return self.scheme != "none"

    def checksum(self, frame_id: int, payload: bytes, checksum_byte: int, counter: int | None) -> int:
        """The checksum byte of a frame; the value in ``payload[checksum_byte]`` does not matter."""
        data = bytes(payload)
        if not 0 <= checksum_byte < len(data):
            raise ValueError(f"checksum byte {checksum_byte} outside a {len(data)}-byte payload")
        rest = data[:checksum_byte] + data[checksum_byte + 1:]
        if self.scheme == "latctl-crc8":
            return frame_checksum(frame_id, data, checksum_byte)
        if self.scheme == "autosar-crc8h2f":
            if counter is None:
                raise ValueError("autosar-crc8h2f needs the frame's counter")
            data_id = self.data_ids[counter % 16] if len(self.data_ids) == 16 else self.data_ids[0]
            return crc8_autosar_h2f(rest + bytes((data_id,)))
        if self.scheme == "toyota-sum":
            id_bytes = sum(frame_id.to_bytes(4, "little"))
            return (len(data) + id_bytes + sum(rest)) & 0xFF
        raise ValueError("integrity scheme none has no checksum")
