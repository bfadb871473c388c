"""Authenticated STEER_CMD, AUTOSAR SecOC style (dbc/README.md "Authenticated commands").

A frame of a secured message carries the low bits of a *freshness value* (FV: a 32-bit counter the
sender increments per frame) and a *truncated MAC*: the first bytes of AES-128-CMAC (RFC 4493, from
the ``cryptography`` package; no MAC of our own) over the data to authenticate:

    data id (the 11-bit CAN id as 2 bytes, big-endian) || authentic bytes || full FV (4 bytes, big-endian)

The authentic bytes are every payload byte that holds neither FRESHNESS, MAC nor CHECKSUM, in payload
order (STEER_CMD: bytes 0, 1 and 6: the angle, ENABLE, the reserved bits and COUNTER). The MAC bytes
sit in the frame in CMAC order (MAC signal = their little-endian reading), then the CRC is computed
over the finished frame. Byte positions come from the DBC (``SecuredLayout.from_codec`` checks them).

The receiver keeps the last accepted FV L (0 at its start; the sender's first is 1) and reconstructs
the full FV as SecOC does: the smallest value > L whose low bits are the frame's, then the next ones
(+256 each) up to L + ``window`` (one CMAC per candidate). A frame is accepted when its MAC matches
one candidate; L becomes that value. Otherwise the reason is ``freshness`` when the MAC matches the
latest FV <= L with those low bits (a replay of one of the last 256 frames) or when every candidate
is outside the window, else ``mac``.
"""

from __future__ import annotations

import hmac
import os
import stat
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import can
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from vehicle_io.can_codec import FRESHNESS_SIGNAL, MAC_SIGNAL
from vehicle_io.checksum import frame_checksum

KEY_BYTES = 16
"""AES-128."""
FV_BYTES = 4
"""The full freshness value: 32 bits (at 20 Hz, 6.8 years of frames)."""
FV_MAX = (1 << (8 * FV_BYTES)) - 1
DEFAULT_WINDOW = 256
"""Largest forward step of the FV the receiver accepts [frames]: one candidate with 8 low bits
(12.8 s of lost frames at 20 Hz). Beyond it the two ends need a restart (dbc/README.md)."""
REASONS = ("mac", "freshness")


def aes_cmac(key: bytes, data: bytes) -> bytes:
    """AES-128-CMAC of ``data`` (16 bytes, RFC 4493) by ``cryptography``."""
    c = CMAC(algorithms.AES(key))
    c.update(data)
    return c.finalize()


def load_key(path: str | Path) -> bytes:
    """The 16-byte key of a key file: 32 hex characters (surrounding whitespace allowed). ValueError
    (one line) for a missing, unreadable, malformed or world-readable/-writable file."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise ValueError(f"--steer-key {p}: no such file") from None
    except OSError as exc:
        raise ValueError(f"--steer-key {p}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"--steer-key {p}: not a regular file")
    if st.st_mode & (stat.S_IROTH | stat.S_IWOTH):
        raise ValueError(f"--steer-key {p}: readable or writable by others (mode {stat.S_IMODE(st.st_mode):03o}); "
                         f"chmod o-rw {p}")
    try:
        raw = p.read_bytes()[:4096]
    except OSError as exc:
        raise ValueError(f"--steer-key {p}: {exc.strerror}") from None
    text = raw.decode("ascii", "replace").strip()
    if len(text) != 2 * KEY_BYTES or any(c not in "0123456789abcdefABCDEF" for c in text):
        raise ValueError(f"--steer-key {p}: expected {2 * KEY_BYTES} hex characters (a 16-byte AES-128 key), "
                         f"got {len(text)} characters" + ("" if len(text) != 2 * KEY_BYTES else " with non-hex ones"))
    return bytes.fromhex(text)


def write_key(path: str | Path, key: bytes | None = None) -> bytes:
    """Write a key file readable by its owner only (a new random key unless ``key``); returns the key."""
    key = os.urandom(KEY_BYTES) if key is None else bytes(key)
    if len(key) != KEY_BYTES:
        raise ValueError(f"a key has {KEY_BYTES} bytes, not {len(key)}")
    fd = os.open(Path(path), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(key.hex() + "\n")
    return key


@dataclass(frozen=True)
class SecuredLayout:
    """Where the secured fields of one message sit (from the DBC)."""

    name: str
    frame_id: int
    length_bytes: int
    freshness_byte: int
    """FRESHNESS fills this whole byte: the FV's low 8 bits."""
    mac_bytes: tuple[int, ...]
    """MAC fills these bytes, in CMAC order (the first bytes of the CMAC)."""
    checksum_byte: int
    authentic_bytes: tuple[int, ...]
    """Every other byte, in payload order: authenticated as they are."""

    @classmethod
    def from_codec(cls, codec, name: str = "STEER_CMD") -> SecuredLayout:
        """The layout of ``name`` in ``codec``'s DBC; ValueError unless FRESHNESS is one whole byte and
        MAC whole bytes, both unsigned little-endian (the byte order of the contract)."""
        spec = codec.spec(name)
        msg = codec.db.get_message_by_name(name)

        def whole_bytes(sig_name: str) -> tuple[int, ...]:
            try:
                sig = msg.get_signal_by_name(sig_name)
            except KeyError:
                raise ValueError(f"DBC message {name} has no {sig_name} signal: it cannot be authenticated") from None
            if sig.start % 8 or sig.length % 8 or sig.byte_order != "little_endian" or sig.is_signed:
                raise ValueError(f"DBC message {name}: {sig_name} must fill whole bytes, unsigned little-endian")
            return tuple(range(sig.start // 8, (sig.start + sig.length) // 8))

        fresh = whole_bytes(FRESHNESS_SIGNAL)
        mac = whole_bytes(MAC_SIGNAL)
        if len(fresh) != 1 or not 2 <= len(mac) <= 16:
            raise ValueError(f"DBC message {name}: FRESHNESS must be 8 bits and MAC 16..128 bits")
        taken = {*fresh, *mac, spec.checksum_byte}
        return cls(name, spec.frame_id, spec.length_bytes, fresh[0], mac, spec.checksum_byte,
                   tuple(i for i in range(spec.length_bytes) if i not in taken))


class _Mac:
    """The truncated CMAC of one layout under one key (a keyed CMAC copied per frame: ~1 us)."""

    def __init__(self, key: bytes, layout: SecuredLayout) -> None:
        key = bytes(key)
        if len(key) != KEY_BYTES:
            raise ValueError(f"a steering key has {KEY_BYTES} bytes, not {len(key)}")
        self.layout = layout
        self._keyed = CMAC(algorithms.AES(key))
        self._data_id = layout.frame_id.to_bytes(2, "big")

    def data_to_authenticate(self, payload: bytes | bytearray, fv: int) -> bytes:
        p = payload
        return self._data_id + bytes(p[i] for i in self.layout.authentic_bytes) + fv.to_bytes(FV_BYTES, "big")

    def mac(self, payload: bytes | bytearray, fv: int) -> bytes:
        """The frame's MAC bytes for ``payload`` (its authentic bytes) and the full ``fv``."""
        c = self._keyed.copy()
        c.update(self.data_to_authenticate(payload, fv))
        return c.finalize()[: len(self.layout.mac_bytes)]


class SecOcSender:
    """Fills FRESHNESS and MAC (and the CRC again) of every frame it is given, with FV 1, 2, ..."""

    def __init__(self, key: bytes, layout: SecuredLayout, first_fv: int = 1) -> None:
        if not 1 <= first_fv <= FV_MAX:
            raise ValueError(f"first freshness value must be in 1..{FV_MAX}")
        self._mac = _Mac(key, layout)
        self.layout = layout
        self.next_fv = int(first_fv)
        """The FV of the next frame."""

    def protect(self, msg: can.Message) -> can.Message:
        """``msg`` (a frame of the layout's message) with its FV's low byte, its MAC and its checksum;
        every other byte as it was. Consumes one FV."""
        lay = self.layout
        if msg.arbitration_id != lay.frame_id or msg.is_extended_id or len(msg.data) != lay.length_bytes:
            raise ValueError(f"SecOC: not a {lay.name} frame (id 0x{msg.arbitration_id:X}, {len(msg.data)} bytes)")
        fv = self.next_fv
        if fv > FV_MAX:
            raise ValueError("SecOC: freshness value exhausted: a new key is needed")
        self.next_fv = fv + 1
        data = bytearray(msg.data)
        data[lay.freshness_byte] = fv & 0xFF
        for i, b in zip(lay.mac_bytes, self._mac.mac(data, fv), strict=True):
            data[i] = b
        data[lay.checksum_byte] = frame_checksum(lay.frame_id, data, lay.checksum_byte)
        return can.Message(arbitration_id=lay.frame_id, is_extended_id=False, data=bytes(data),
                           timestamp=msg.timestamp)


class SecOcReceiver:
    """Verifies frames of one secured message (module docstring); counts rejections by reason."""

    def __init__(self, key: bytes, layout: SecuredLayout, window: int = DEFAULT_WINDOW, last_fv: int = 0) -> None:
        if not 1 <= window <= 1 << 16:
            raise ValueError("SecOC window must be 1..65536 frames")
        self._mac = _Mac(key, layout)
        self.layout = layout
        self.window = int(window)
        self.last_fv = int(last_fv)
        """The last accepted FV (0: none yet; the sender starts at 1)."""
        self.accepted = 0
        self.rejections: Counter[str] = Counter()
        """``mac`` / ``freshness`` -> frames rejected."""

    def candidates(self, low: int) -> range:
        """The full FVs the receiver tries for a frame carrying ``low``: > last, within the window."""
        last = self.last_fv
        first = last + 1 + ((low - last - 1) % 256)
        return range(first, min(last + self.window, FV_MAX) + 1, 256)

    def verify(self, msg: can.Message) -> str | None:
        """None (accepted: the last FV moves on) or the reason the frame is rejected."""
        why = self._check(msg)
        if why is None:
            self.accepted += 1
        else:
            self.rejections[why] += 1
        return why

    def _check(self, msg: can.Message) -> str | None:
        lay = self.layout
        data = bytes(msg.data or b"")
        if (msg.arbitration_id != lay.frame_id or msg.is_extended_id or msg.is_remote_frame
                or len(data) != lay.length_bytes):
            return "mac"  # nothing that can carry a MAC of this message
        got = bytes(data[i] for i in lay.mac_bytes)
        low = data[lay.freshness_byte]
        cands = self.candidates(low)
        for fv in cands:
            if hmac.compare_digest(self._mac.mac(data, fv), got):
                self.last_fv = fv
                return None
        back = self.last_fv - ((self.last_fv - low) % 256)  # the latest FV <= last with these low bits
        if not cands or (back >= 1 and hmac.compare_digest(self._mac.mac(data, back), got)):
            return "freshness"
        return "mac"


def add_steer_key_arg(p) -> None:
    p.add_argument("--steer-key", type=Path, metavar="FILE",
                   help="authenticate STEER_CMD (SecOC-style AES-128-CMAC, dbc/README.md) with the 16-byte key in "
                        "FILE (32 hex characters, not readable by others); without it STEER_CMD is not authenticated")


def steer_key_from_args(args) -> bytes | None:
    """The key of ``--steer-key`` (ValueError, one line, for a bad file), or None."""
    path = getattr(args, "steer_key", None)
    return None if path is None else load_key(path)
