"""CanCodec.encode with ``clip``: cantools' strict check is skipped only where it cannot fail.

The reference is cantools itself with its strict check on every frame (what the codec did for every
frame before): the documented clip (finite non-bool numbers clamped to the DBC range), then
``Message.encode(strict=True)`` and the frame checksum. Over random inputs -- values far outside the
ranges, bools, labels good and bad, NaN and inf, missing and unknown signals -- the codec gives the
same bytes, or a ValueError exactly where the reference raises.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle_io.can_codec import CHECKSUM_SIGNAL, COUNTER_SIGNAL, CanCodec
from vehicle_io.checksum import frame_checksum

CODEC = CanCodec()


def reference(name: str, signals: dict, counter: int) -> bytes | None:
    """The frame's payload by the strict path alone, None where it raises."""
    msg = CODEC.db.get_message_by_name(name)
    values = dict(signals)
    for sig in ("FRESHNESS", "MAC"):
        if sig in {s.name for s in msg.signals}:
            values.setdefault(sig, 0)
    for s in msg.signals:
        v = values.get(s.name)
        if (s.minimum is not None and s.maximum is not None and isinstance(v, int | float)
                and not isinstance(v, bool) and math.isfinite(v)):
            values[s.name] = min(max(v, float(s.minimum)), float(s.maximum))
    values[COUNTER_SIGNAL], values[CHECKSUM_SIGNAL] = counter % 16, 0
    if any(isinstance(v, float) and not math.isfinite(v) for v in values.values()):
        return None
    try:
        data = bytearray(msg.encode(values, scaling=True, padding=False, strict=True))
    except Exception:  # noqa: BLE001 - any refusal of cantools' is a refusal
        return None
    spec = CODEC.spec(name)
    data[spec.checksum_byte] = frame_checksum(spec.frame_id, data, spec.checksum_byte)
    return bytes(data)


def _value(signal: str, name: str):
    labels = list(CODEC.choices(name, signal).values())
    return st.one_of(
        st.floats(-1e4, 1e4), st.integers(-10**6, 10**6), st.booleans(),
        st.sampled_from([math.nan, math.inf, -math.inf]),
        st.sampled_from(labels + ["no_such_label"]) if labels else st.just("no_such_label"),
    )


@st.composite
def frames(draw):
    name = draw(st.sampled_from(CODEC.message_names))
    values = {}
    for sig in CODEC.signal_names(name):
        kind = draw(st.integers(0, 9))
        if kind == 0:
            continue  # a missing signal
        values[sig] = draw(st.floats(-1e4, 1e4)) if kind < 6 else draw(_value(sig, name))
    if draw(st.integers(0, 9)) == 0:
        values["NOT_A_SIGNAL"] = 1.0
    return name, values, draw(st.integers(0, 1000))


@settings(max_examples=600, deadline=None)
@given(frames())
def test_clipped_encode_equals_the_strict_path(frame) -> None:
    name, values, counter = frame
    expected = reference(name, values, counter)
    if expected is None:
        with pytest.raises(ValueError, match=f"cannot encode CAN message {name}"):
            CODEC.encode(name, values, counter, clip=True)
    else:
        msg = CODEC.encode(name, values, counter, clip=True)
        assert bytes(msg.data) == expected and msg.arbitration_id == CODEC.spec(name).frame_id


def test_in_range_frames_take_the_fast_path_and_out_of_range_commands_still_raise() -> None:
    """The node's sensor frames (every value a number, clipped) skip cantools' check and give its
    bytes; the stack's commands (no clip) are range-checked as before: out of range is an error."""
    sensors = {"ANGLE_RAD": 12.0, "RATE_RADPS": -0.5, "TORQUE_NM": 3.0, "MODE": 2}
    fast = CODEC.encode("STEER_STATUS", sensors, 7, clip=True)
    assert bytes(fast.data) == reference("STEER_STATUS", sensors, 7)
    assert CODEC.decode(fast).signals["ANGLE_RAD"] == pytest.approx(9.0)  # clipped to the DBC's 9 rad
    with pytest.raises(ValueError, match="STEER_CMD"):
        CODEC.encode("STEER_CMD", {"ANGLE_REQ_RAD": 9.5, "ENABLE": 1}, 0)


@st.composite
def in_range_frames(draw):
    """Every signal of a message present, each a number anywhere in its DBC range (its bounds, both
    signs, ints and floats): the frames that take the clamp's in-range shortcut."""
    name = draw(st.sampled_from(CODEC.message_names))
    values: dict[str, float | int] = {}
    for sig in CODEC.signal_names(name) + tuple(s for s in ("FRESHNESS", "MAC")
                                                  if s in {g.name for g in CODEC.db.get_message_by_name(name).signals}):
        s = CODEC.db.get_message_by_name(name).get_signal_by_name(sig)
        lo, hi = float(s.minimum), float(s.maximum)
        values[sig] = draw(st.one_of(st.sampled_from([lo, hi]), st.floats(lo, hi),
                                     st.integers(math.ceil(lo), math.floor(hi))))
    return name, values, draw(st.integers(0, 1000))


@settings(max_examples=200, deadline=None)
@given(in_range_frames())
def test_in_range_frames_give_cantools_strict_bytes(frame) -> None:
    """Every message, every value in range (the clamp's shortcut: the value is left as it is): the
    clipped encode gives cantools' own strict payload."""
    name, values, counter = frame
    assert bytes(CODEC.encode(name, values, counter, clip=True).data) == reference(name, values, counter)


@settings(max_examples=200, deadline=None)
@given(in_range_frames())
def test_in_range_frames_without_clip_give_cantools_strict_bytes(frame) -> None:
    """The same frames without ``clip`` (the fault injector's, a port's): the direct pack is taken as
    well, and it is cantools' strict payload too."""
    name, values, counter = frame
    assert bytes(CODEC.encode(name, values, counter).data) == reference(name, values, counter)


def test_every_message_of_the_contract_is_packed_directly() -> None:
    """The direct pack (cantools' compiled format, without Message.encode's generic layers) serves
    every message, so the hypothesis tests above compare it on every signal of the DBC."""
    assert all(CODEC._packing[name] is not None for name in CODEC.message_names)
