"""Encode and decode the frames of the latctl CAN contract (dbc/latctl.dbc) with cantools.

cantools packs and unpacks every signal; this module only adds what the contract layers on top:
the rolling COUNTER and the CHECKSUM (vehicle_io.checksum), a range check, and a decode that never
raises: a frame that cannot be used comes back with ``reason`` set (see ``REASONS``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from itertools import repeat
from pathlib import Path
from typing import Any, NamedTuple

import can
import cantools
from cantools.database.can import Database, Message
from cantools.database.utils import create_encode_decode_formats

from dbc import contract_path
from vehicle_io.checksum import frame_checksum

DEFAULT_DBC_PATH = contract_path()  # dbc/latctl.dbc, in the checkout or as installed package data
COUNTER_SIGNAL = "COUNTER"
CHECKSUM_SIGNAL = "CHECKSUM"
FRESHNESS_SIGNAL, MAC_SIGNAL = "FRESHNESS", "MAC"
AUTH_SIGNALS = (FRESHNESS_SIGNAL, MAC_SIGNAL)
"""SecOC fields of an authenticated message (vehicle_io.secoc): 0 unless a sender with a key fills them."""
_CONTRACT_SIGNALS = (COUNTER_SIGNAL, CHECKSUM_SIGNAL, *AUTH_SIGNALS)

# Why a frame is unusable, in the order the codec checks (the store adds counter_skip/counter_repeat).
REASONS = ("not_data", "unknown_id", "length", "checksum", "undecodable", "range")

SignalValue = float | int
_NUMBER = (int, float)


@dataclass(frozen=True)
class MessageSpec:
    """What the receiver needs to know about one message of the DBC."""

    name: str
    frame_id: int
    length_bytes: int
    cycle_time_s: float
    """GenMsgCycleTime of the DBC [s]."""
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    checksum_byte: int
    """Index of the CHECKSUM byte in the payload."""
    counter_modulus: int
    """The COUNTER rolls over at this value (16 for 4 bits)."""


@dataclass(frozen=True)
class _Packing:
    """One message's bits as cantools packs them, for a message whose every signal is little-endian
    and that has no multiplexer (every message of the contract): cantools' own compiled bitstruct
    format of the message (``create_encode_decode_formats``, what ``Message.encode``/``decode`` use)
    and each signal's cantools conversion. ``Message.encode`` is ``encode_data`` of these plus its
    generic layers (the container, strict and multiplexer branches, a big-endian pack of nothing,
    two int conversions); with only little-endian signals the payload is the little-endian pack's
    bytes reversed (``decode_data`` unpacks the reversed payload the same way)."""

    pack: Callable[[Mapping[str, int | float]], bytes]
    unpack: Callable[[bytes], dict[str, int | float]]
    to_raw: tuple[tuple[str, float, float, int | None, Callable[[float], int | float]], ...]
    """(signal, minimum, maximum, value if absent, ``conversion.numeric_scaled_to_raw``) of every
    payload signal (all but COUNTER and CHECKSUM, in the DBC's order); minimum/maximum NaN where the
    DBC has none; absent: 0 for FRESHNESS and MAC, None (not encodable) for the others."""
    counter_raw: Callable[[float], int | float]
    checksum_raw: int | float
    """The raw value of a CHECKSUM of 0 (set over it after the pack)."""
    to_scaled: tuple[tuple[str, Callable[[float, bool], Any]], ...]
    """(signal, ``conversion.raw_to_scaled``) of every signal, in the DBC's order (decode_data's);
    called with decode_choices False: a number (cantools types it with the labels too)."""


def _packing(msg: Message) -> _Packing | None:
    """The message's ``_Packing``, None where cantools' generic path is needed (big-endian signals,
    multiplexing)."""
    if any(s.byte_order != "little_endian" or s.is_multiplexer or s.multiplexer_ids for s in msg.signals):
        return None
    formats = create_encode_decode_formats(msg.signals, msg.length)
    conv = {s.name: s.conversion for s in msg.signals}
    return _Packing(
        pack=formats.little_endian.pack, unpack=formats.little_endian.unpack,
        to_raw=tuple((s.name, math.nan if s.minimum is None else float(s.minimum),
                      math.nan if s.maximum is None else float(s.maximum), 0 if s.name in AUTH_SIGNALS else None,
                      s.conversion.numeric_scaled_to_raw)
                     for s in msg.signals if s.name not in (COUNTER_SIGNAL, CHECKSUM_SIGNAL)),
        counter_raw=conv[COUNTER_SIGNAL].numeric_scaled_to_raw,
        checksum_raw=conv[CHECKSUM_SIGNAL].numeric_scaled_to_raw(0),
        to_scaled=tuple((s.name, s.conversion.raw_to_scaled) for s in msg.signals))


class DecodedFrame(NamedTuple):
    """Result of decoding one received frame; ``reason is None`` means usable (apart from the counter).

    Immutable like the frozen dataclass it was, at a third of its construction cost (a tuple, no
    ``object.__setattr__`` per field): every frame received and every frame the gate checks makes one."""

    name: str | None
    """Message name, None for an id the DBC does not define."""
    frame_id: int
    signals: dict[str, SignalValue]
    """Physical values (enumerations as their integer), empty when the payload could not be decoded."""
    valid_checksum: bool
    counter: int | None
    reason: str | None
    """None, or one of ``REASONS``."""
    detail: str = ""
    """Human-readable detail of ``reason`` for logs."""

    @property
    def valid(self) -> bool:
        return self.reason is None


def _check_signal_bits(msg: Message, name: str, length: int) -> cantools.database.can.Signal:
    try:
        sig = msg.get_signal_by_name(name)
    except KeyError:
        raise ValueError(f"DBC message {msg.name} has no {name} signal") from None
    if sig.length != length or sig.byte_order != "little_endian" or sig.is_signed:
        raise ValueError(f"DBC message {msg.name}: {name} must be unsigned little-endian {length} bits")
    return sig


class CanCodec:
    """The DBC loaded once; ``encode`` builds frames, ``decode`` checks and unpacks them."""

    def __init__(self, dbc_path: str | Path | None = None, cycle_times_s: Mapping[str, float] | None = None) -> None:
        """``cycle_times_s``: periods that replace the DBC's GenMsgCycleTime of some messages (a port's:
        vehicle_io.port), for the store's timeouts, the arrival monitor and the simulator's schedule."""
        path = Path(dbc_path) if dbc_path is not None else DEFAULT_DBC_PATH
        if not path.is_file():
            raise ValueError(f"DBC file not found: {path}")
        try:
            db = cantools.database.load_file(path, database_format="dbc", strict=True)
        except (cantools.database.errors.Error, cantools.database.UnsupportedDatabaseFormatError) as exc:
            raise ValueError(f"cannot load DBC {path}: {str(exc).splitlines()[0]}") from None
        if not isinstance(db, Database):  # the dbc format always loads a CAN database
            raise ValueError(f"cannot load DBC {path}: not a CAN database")
        self.db: Database = db
        self.dbc_path = path
        self._specs: dict[str, MessageSpec] = {}
        self._by_id: dict[int, Message] = {}
        # Per message: (signal name, minimum, maximum, half a resolution step) of range-checked signals.
        self._ranges: dict[str, list[tuple[str, float, float, float]]] = {}
        self._auth: dict[str, tuple[str, ...]] = {}
        self._signal_set: dict[str, frozenset[str]] = {}
        # Per message: the (signal, minimum, maximum) ``clip`` clamps (COUNTER and CHECKSUM are set after it).
        self._clipped: dict[str, list[tuple[str, float, float]]] = {}
        # Per frame id, what decode needs (one lookup a frame): the message, its spec and its range
        # checks as (signal, minimum, maximum, lowest accepted, highest accepted), COUNTER and CHECKSUM aside.
        self._rx: dict[int, tuple[Message, MessageSpec, tuple[tuple[str, float, float, float, float], ...],
                                  _Packing | None]] = {}
        # Per message: its _Packing (None: cantools' generic encode and decode), and the signals a caller
        # may give ``encode`` (all but COUNTER and CHECKSUM).
        self._packing: dict[str, _Packing | None] = {}
        self._payload_set: dict[str, frozenset[str]] = {}
        for msg in self.db.messages:
            if msg.is_extended_frame or msg.is_fd or msg.is_container:
                raise ValueError(f"DBC message {msg.name}: only classical CAN frames with 11-bit ids")
            if not msg.cycle_time:
                raise ValueError(f"DBC message {msg.name} has no GenMsgCycleTime")
            csum = _check_signal_bits(msg, CHECKSUM_SIGNAL, 8)
            if csum.start % 8:
                raise ValueError(f"DBC message {msg.name}: CHECKSUM must fill one whole byte")
            ctr = _check_signal_bits(msg, COUNTER_SIGNAL, 4)
            self._specs[msg.name] = MessageSpec(
                name=msg.name,
                frame_id=msg.frame_id,
                length_bytes=msg.length,
                cycle_time_s=(cycle_times_s or {}).get(msg.name, msg.cycle_time / 1000.0),
                senders=tuple(msg.senders),
                receivers=tuple(sorted({r for s in msg.signals for r in s.receivers})),
                checksum_byte=csum.start // 8,
                counter_modulus=1 << ctr.length,
            )
            self._by_id[msg.frame_id] = msg
            self._auth[msg.name] = tuple(s.name for s in msg.signals if s.name in AUTH_SIGNALS)
            self._ranges[msg.name] = [
                (s.name, float(s.minimum), float(s.maximum), 0.5 * abs(float(s.scale)))
                for s in msg.signals
                if s.minimum is not None and s.maximum is not None
            ]
            self._signal_set[msg.name] = frozenset(s.name for s in msg.signals)
            self._clipped[msg.name] = [(n, lo, hi) for n, lo, hi, _ in self._ranges[msg.name]
                                       if n not in (COUNTER_SIGNAL, CHECKSUM_SIGNAL)]
            for n, lo, hi in self._clipped[msg.name]:
                if not lo <= hi:
                    raise ValueError(f"DBC message {msg.name}: {n} has minimum {lo} above maximum {hi}")
            # Whether a frame of numbers within their bounds passes cantools' strict check by construction:
            # every signal has both bounds, COUNTER's and CHECKSUM's take every value encode writes.
            clip_proves = (all(s.minimum is not None and s.maximum is not None for s in msg.signals)
                           and (ctr.minimum or 0) <= 0 and (ctr.maximum or 0) >= (1 << ctr.length) - 1
                           and (csum.minimum or 0) <= 0)
            packing = _packing(msg)
            self._packing[msg.name] = packing if clip_proves else None
            self._payload_set[msg.name] = self._signal_set[msg.name] - {COUNTER_SIGNAL, CHECKSUM_SIGNAL}
            self._rx[msg.frame_id] = (msg, self._specs[msg.name], tuple(
                (n, lo, hi, lo - tol, hi + tol) for n, lo, hi, tol in self._ranges[msg.name]
                if n not in (COUNTER_SIGNAL, CHECKSUM_SIGNAL)), packing)  # those two are taken out before the check

    # --- the contract ---------------------------------------------------------------------------

    @property
    def message_names(self) -> tuple[str, ...]:
        return tuple(self._specs)

    def spec(self, name: str) -> MessageSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise ValueError(f"unknown CAN message {name!r} (DBC has {', '.join(self._specs)})") from None

    def received_by(self, node: str) -> tuple[str, ...]:
        """Names of the messages that ``node`` (a DBC node, e.g. ``STACK``) receives."""
        return tuple(s.name for s in self._specs.values() if node in s.receivers)

    def sent_by(self, node: str) -> tuple[str, ...]:
        return tuple(s.name for s in self._specs.values() if node in s.senders)

    def signal_names(self, name: str) -> tuple[str, ...]:
        """Payload signals of ``name``, without COUNTER, CHECKSUM, FRESHNESS and MAC."""
        self.spec(name)
        return tuple(s.name for s in self.db.get_message_by_name(name).signals if s.name not in _CONTRACT_SIGNALS)

    def signal_range(self, name: str, signal: str) -> tuple[float, float]:
        for sig, lo, hi, _ in self._ranges[self.spec(name).name]:
            if sig == signal:
                return lo, hi
        raise ValueError(f"CAN message {name} has no signal {signal!r}")

    def choices(self, name: str, signal: str) -> dict[int, str]:
        """The VAL_ table of a signal (value -> label), empty if it has none."""
        self.spec(name)
        try:
            sig = self.db.get_message_by_name(name).get_signal_by_name(signal)
        except KeyError:
            raise ValueError(f"CAN message {name} has no signal {signal!r}") from None
        return {int(k): str(v) for k, v in (sig.choices or {}).items()}

    def value_of(self, name: str, signal: str, label: str) -> int:
        """Integer value of a VAL_ label, e.g. ``value_of("STEER_STATUS", "MODE", "active") == 2``."""
        for value, text in self.choices(name, signal).items():
            if text == label:
                return value
        raise ValueError(f"{name}.{signal} has no value named {label!r}")

    # --- encode / decode ------------------------------------------------------------------------

    def encode(
        self,
        name: str,
        signals: Mapping[str, SignalValue | str],
        counter: int,
        *,
        clip: bool = False,
    ) -> can.Message:
        """A frame of ``name`` with ``signals`` (physical values or VAL_ labels), COUNTER and CHECKSUM.

        ``counter`` is any integer (e.g. the transmit count); the frame carries it modulo 16.
        Values outside the DBC range raise ValueError, unless ``clip`` clamps them to the range.
        FRESHNESS and MAC, where the message has them, are 0 unless given (vehicle_io.secoc fills them).

        A frame whose signals are all numbers within the DBC's ranges (after the clamp with ``clip``),
        none missing and none unknown -- every frame the loop and the simulator node send -- is
        packed by cantools' compiled format and conversions directly (``_Packing``): cantools'
        strict check cannot fail on it. Anything else (labels, bools, NaN, a missing or unknown
        signal, out of range without ``clip``) goes through cantools' ``Message.encode`` with its
        strict check. The bytes are cantools' either way (tests/vehicle_io/test_can_codec_clip.py).
        """
        spec = self.spec(name)
        packing = self._packing[name]
        if packing is not None and signals.keys() <= self._payload_set[name]:
            raw: dict[str, int | float] = {}
            for sig, lo, hi, absent, to_raw in packing.to_raw:
                v = signals.get(sig, absent)
                if (type(v) is float or type(v) is int) and lo <= v <= hi:
                    raw[sig] = to_raw(v)  # the common case, unchanged by the clamp (NaN fails)
                elif clip and isinstance(v, _NUMBER) and not isinstance(v, bool) and math.isfinite(v):
                    raw[sig] = to_raw(min(max(v, lo), hi))
                else:  # a label, a bool, not finite, out of range without clip, a missing signal: cantools judges
                    break
            else:
                raw[COUNTER_SIGNAL] = packing.counter_raw(int(counter) % spec.counter_modulus)
                raw[CHECKSUM_SIGNAL] = packing.checksum_raw
                try:
                    data = bytearray(packing.pack(raw)[::-1])
                except (cantools.database.errors.EncodeError, ValueError, TypeError, KeyError) as exc:
                    raise ValueError(f"cannot encode CAN message {name}: {exc}") from None
                data[spec.checksum_byte] = frame_checksum(spec.frame_id, data, spec.checksum_byte)
                return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=data)
        return self._encode_strict(spec, signals, counter, clip)

    def _encode_strict(self, spec: MessageSpec, signals: Mapping[str, SignalValue | str], counter: int,
                       clip: bool) -> can.Message:
        """``encode`` of any other frame: the clamp, then cantools' ``Message.encode`` with its strict check."""
        name = spec.name
        msg = self._by_id[spec.frame_id]
        values: dict[str, SignalValue | str] = dict(signals)
        for sig in self._auth[name]:
            values.setdefault(sig, 0)
        if clip:
            for sig, lo, hi in self._clipped[name]:
                v = values.get(sig)
                if isinstance(v, _NUMBER) and not isinstance(v, bool) and math.isfinite(v):
                    values[sig] = min(max(v, lo), hi)
        values[COUNTER_SIGNAL] = int(counter) % spec.counter_modulus
        values[CHECKSUM_SIGNAL] = 0
        try:
            for sig, v in values.items():
                if isinstance(v, float) and not math.isfinite(v):
                    raise ValueError(f"signal {sig!r} is {v}")
            data = bytearray(msg.encode(values, scaling=True, padding=False, strict=True))
            # CHECKSUM fills one whole byte (checked at construction): set it in place, not by a second encode
            data[spec.checksum_byte] = frame_checksum(spec.frame_id, data, spec.checksum_byte)
        except (cantools.database.errors.EncodeError, ValueError, TypeError, KeyError) as exc:
            raise ValueError(f"cannot encode CAN message {name}: {exc}") from None
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=data)

    def decode(self, frame: can.Message) -> DecodedFrame:
        """Check and unpack ``frame``; never raises: an unusable frame has ``reason`` set."""
        fid = int(getattr(frame, "arbitration_id", -1))
        if frame.is_error_frame or frame.is_remote_frame or frame.is_fd:
            return DecodedFrame(None, fid, {}, False, None, "not_data", "error, remote or FD frame")
        rx = None if frame.is_extended_id else self._rx.get(fid)
        if rx is None:
            ext = " (extended)" if frame.is_extended_id else ""
            return DecodedFrame(None, fid, {}, False, None, "unknown_id", f"id 0x{fid:X}{ext} not in the DBC")
        msg, spec, ranges, packing = rx
        data = bytes(frame.data or b"")
        if len(data) != spec.length_bytes:
            return DecodedFrame(
                msg.name, fid, {}, False, None, "length", f"{len(data)} bytes, expected {spec.length_bytes}"
            )
        signals: dict[str, SignalValue]
        if packing is not None:  # decode_data's unpack and scaling without Message.decode's generic layers
            unpacked = packing.unpack(data[::-1])  # a payload of the message's length always unpacks
            signals = {sig: to_scaled(unpacked[sig], False) for sig, to_scaled in packing.to_scaled}
        else:
            try:
                raw = msg.decode(data, decode_choices=False, scaling=True)
            except Exception as exc:  # noqa: BLE001 - a receiver must survive any payload
                return DecodedFrame(msg.name, fid, {}, False, None, "undecodable", str(exc))
            if not isinstance(raw, dict):  # a container message decodes to a list; the contract has none
                return DecodedFrame(msg.name, fid, {}, False, None, "undecodable", "container message")
            if all(map(isinstance, raw.values(), repeat(_NUMBER))):  # without choices, all numbers: checked in C
                signals = dict(raw)  # type: ignore[arg-type]
            else:
                signals = {k: v for k, v in raw.items() if isinstance(v, _NUMBER)}
        counter = int(signals.pop(COUNTER_SIGNAL))
        received = int(signals.pop(CHECKSUM_SIGNAL))
        expected = frame_checksum(fid, data, spec.checksum_byte)
        if received != expected:
            why = f"got 0x{received:02X}, expected 0x{expected:02X}"
            return DecodedFrame(msg.name, fid, signals, False, counter, "checksum", why)
        for sig, lo, hi, lowest, highest in ranges:
            value = signals.get(sig)
            if value is not None and not lowest <= value <= highest:
                why = f"{sig}={value} outside [{lo}, {hi}]"
                return DecodedFrame(msg.name, fid, signals, True, counter, "range", why)
        return DecodedFrame(msg.name, fid, signals, True, counter, None)

