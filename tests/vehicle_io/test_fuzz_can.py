"""Fuzzing the CAN receive path: random frames into CanCodec.decode and CanStore.feed never raise, and
nothing is ever accepted whose checksum is wrong.

The checksum reference is a bitwise CRC-8 SAE J1850 written here from its definition (poly 0x1D,
init 0xFF, xor-out 0xFF, MSB first; check value 0x4B), independent of crccheck.
"""

from __future__ import annotations

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vehicle_io.can_codec import CanCodec
from vehicle_io.can_store import CanStore

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
CODEC = CanCodec()
NAMES = CODEC.message_names
IDS = [CODEC.spec(n).frame_id for n in NAMES]


def crc8_j1850(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_the_reference_crc_has_the_standard_check_value():
    assert crc8_j1850(b"123456789") == 0x4B


def checksum_ok(msg: can.Message) -> bool:
    """The contract's rule from dbc/latctl.dbc: CRC over id low, id high, payload bytes 0..6 = byte 7."""
    fid, data = msg.arbitration_id, bytes(msg.data)
    return len(data) == 8 and crc8_j1850(bytes((fid & 0xFF, fid >> 8)) + data[:7]) == data[7]


frame_ids = st.one_of(st.sampled_from(IDS), st.integers(0, 0x7FF))
frames = st.builds(
    lambda fid, ext, data, remote, error, fd: can.Message(
        arbitration_id=fid | (0x1000_0000 if ext else 0), is_extended_id=ext, data=data if not remote else b"",
        is_remote_frame=remote, is_error_frame=error, is_fd=fd, dlc=len(data) if not remote else 0),
    frame_ids, st.booleans(), st.binary(max_size=12), st.booleans(), st.booleans(), st.booleans())


@SETTINGS
@given(st.lists(frames, max_size=40), st.lists(st.floats(0.0, 0.05), min_size=40, max_size=40))
def test_random_frames_never_raise_and_nothing_with_a_bad_checksum_is_accepted(msgs, gaps):
    store = CanStore(CODEC, node="STACK")
    t = 0.0
    for msg, dt in zip(msgs, gaps, strict=False):
        t += dt
        frame = CODEC.decode(msg)
        assert frame.reason is None or frame.reason in ("not_data", "unknown_id", "length", "checksum",
                                                        "undecodable", "range")
        reason = store.feed(msg, now=t)
        if reason is None:
            assert checksum_ok(msg) and not msg.is_extended_id and msg.arbitration_id in IDS
            latest = store.get(frame.name)
            assert latest is not None and latest.rx_time_s == t and dict(latest.signals) == frame.signals
        else:
            assert frame.reason is None or reason == frame.reason
    for name in store.required:
        store.valid(name, t)
    store.can_valid(t)


valid_frames = st.builds(
    lambda name, values, counter: CODEC.encode(
        name, {s: v for s, v in zip(CODEC.signal_names(name), values, strict=False)}, counter, clip=True),
    st.sampled_from(NAMES), st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=8, max_size=8),
    st.integers(0, 15))


@SETTINGS
@given(valid_frames, st.integers(0, 6), st.integers(1, 255))
def test_any_single_byte_corruption_of_a_valid_frame_is_never_accepted(msg, index, xor):
    assert CODEC.decode(msg).valid and checksum_ok(msg)
    data = bytearray(msg.data)
    data[index] ^= xor
    bad = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=bytes(data))
    frame = CODEC.decode(bad)
    assert frame.reason == "checksum" and not checksum_ok(bad)
    store = CanStore(CODEC, node="STACK")
    assert store.feed(bad, now=0.0) == "checksum" and store.get(frame.name) is None


@SETTINGS
@given(valid_frames, st.binary(min_size=8, max_size=8))
def test_arbitrary_payloads_under_a_dbc_id_are_accepted_only_with_a_right_crc(msg, payload):
    bad = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=payload)
    store = CanStore(CODEC, node="STACK")
    if store.feed(bad, now=0.0) is None:
        assert checksum_ok(bad)
    else:
        assert store.get(CODEC.decode(bad).name) is None


@SETTINGS
@given(st.sampled_from(NAMES), st.binary(min_size=8, max_size=8))
def test_decode_gives_cantools_values_for_every_payload(name, data):
    """Any payload of a message's length: the codec's signals are cantools' own ``Message.decode``
    (scaled, labels off), value, type and order, every signal of the DBC; COUNTER and CHECKSUM apart."""
    msg = CODEC.db.get_message_by_name(name)
    expected = msg.decode(data, decode_choices=False, scaling=True)
    frame = CODEC.decode(can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=data))
    assert frame.counter == expected.pop("COUNTER")
    expected.pop("CHECKSUM")
    got = frame.signals if frame.reason in (None, "checksum", "range") else {}
    assert [(k, v, type(v)) for k, v in got.items()] == [(k, v, type(v)) for k, v in expected.items()]
