"""The CAN contract dbc/latctl.dbc and the codec over it: loading, round trips, ranges, bad frames."""

from __future__ import annotations

import logging
import subprocess
import sys
import warnings
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.vehicle_params import default_vehicle
from vehicle_io.can_codec import DEFAULT_DBC_PATH, CanCodec

REPO = Path(__file__).resolve().parents[2]
DBC = REPO / "dbc" / "latctl.dbc"
EXPECTED_CYCLES_MS = {
    "STEER_CMD": 50,
    "ACCEL_CMD": 50,
    "STEER_STATUS": 10,
    "IMU": 10,
    "WHEEL_SPEEDS": 20,
    "POWERTRAIN_STATUS": 20,
    "DRIVER_INPUT": 50,
}


def crc8_bitwise(data: bytes) -> int:
    """Independent bit-by-bit CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@pytest.fixture(scope="module")
def codec() -> CanCodec:
    return CanCodec()


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return cantools.database.load_file(DBC, strict=True)


def test_default_path_is_the_repo_dbc() -> None:
    assert DEFAULT_DBC_PATH.resolve() == DBC.resolve()


def test_loads_strict_without_warnings(caplog: pytest.LogCaptureFixture) -> None:
    with warnings.catch_warnings(), caplog.at_level(logging.DEBUG, logger="cantools"):
        warnings.simplefilter("error")
        cantools.database.load_file(DBC, strict=True)
    assert [r for r in caplog.records if r.levelno >= logging.INFO] == []
    # and in a fresh interpreter with every warning an error
    code = f"import cantools; cantools.database.load_file({str(DBC)!r}, strict=True)"
    subprocess.run([sys.executable, "-W", "error", "-c", code], check=True, capture_output=True)


def test_nodes_cycles_and_directions(db) -> None:
    assert {n.name for n in db.nodes} == {"STACK", "EPS", "ABS", "IMU", "PT", "HMI"}
    assert {m.name: m.cycle_time for m in db.messages} == EXPECTED_CYCLES_MS
    to_stack = {m.name for m in db.messages if all("STACK" in s.receivers for s in m.signals)}
    assert to_stack == {"STEER_STATUS", "IMU", "WHEEL_SPEEDS", "POWERTRAIN_STATUS", "DRIVER_INPUT"}
    assert {m.name for m in db.messages if m.senders == ["STACK"]} == {"STEER_CMD", "ACCEL_CMD"}
    assert len({m.frame_id for m in db.messages}) == len(db.messages)
    for m in db.messages:
        assert not m.is_extended_frame and m.frame_id <= 0x7FF and m.length == 8


def test_every_message_has_counter_and_checksum_in_byte7(db) -> None:
    for m in db.messages:
        ctr, csum = m.get_signal_by_name("COUNTER"), m.get_signal_by_name("CHECKSUM")
        assert (ctr.length, ctr.is_signed, ctr.minimum, ctr.maximum) == (4, False, 0, 15)
        assert (csum.start, csum.length, csum.byte_order) == (56, 8, "little_endian")


def test_checksum_algorithm_is_written_down(db) -> None:
    text = DBC.read_text()
    readme = (REPO / "dbc" / "README.md").read_text()
    for doc in (text, readme):
        assert "CRC-8 SAE J1850" in doc and "0x1D" in doc and "init 0xFF" in doc
    assert all("CRC-8 SAE J1850" in m.get_signal_by_name("CHECKSUM").comment for m in db.messages)


def test_units_are_si_and_ranges_fit_the_raw_field(db) -> None:
    si = {"", "rad", "rad/s", "m/s", "m/s^2", "N m"}
    for m in db.messages:
        for s in m.signals:
            assert s.unit in si or s.unit is None, (m.name, s.name, s.unit)
            assert s.minimum is not None and s.maximum is not None and s.minimum < s.maximum
            if s.is_signed:
                raw_lo, raw_hi = -(1 << s.length - 1), (1 << s.length - 1) - 1
            else:
                raw_lo, raw_hi = 0, (1 << s.length) - 1
            lo, hi = sorted(((s.minimum - s.offset) / s.scale, (s.maximum - s.offset) / s.scale))
            assert raw_lo <= lo and hi <= raw_hi, (m.name, s.name)


def test_steering_range_covers_the_vehicle(codec: CanCodec) -> None:
    delta_max = default_vehicle().max_steering_wheel_angle_rad
    for name, sig in (("STEER_CMD", "ANGLE_REQ_RAD"), ("STEER_STATUS", "ANGLE_RAD")):
        lo, hi = codec.signal_range(name, sig)
        assert lo <= -8.4 and hi >= 8.4 and hi >= delta_max and lo <= -delta_max
    rate_hi = codec.signal_range("STEER_STATUS", "RATE_RADPS")[1]
    assert rate_hi >= default_vehicle().max_steering_wheel_rate_radps


def test_mode_tables(codec: CanCodec) -> None:
    assert codec.choices("STEER_STATUS", "MODE") == {
        0: "manual",
        1: "ready",
        2: "active",
        3: "driver_override",
        4: "fault",
    }
    assert codec.value_of("POWERTRAIN_STATUS", "MODE", "fault") == 3
    with pytest.raises(ValueError, match="no value named"):
        codec.value_of("STEER_STATUS", "MODE", "sleeping")


def _signal_strategy(sig) -> st.SearchStrategy:
    if sig.scale == 1 and sig.offset == 0:
        return st.integers(int(sig.minimum), int(sig.maximum))
    return st.floats(float(sig.minimum), float(sig.maximum), allow_nan=False)


_DB = cantools.database.load_file(DBC, strict=True)


@pytest.mark.parametrize("name", sorted(EXPECTED_CYCLES_MS))
def test_round_trip_every_message(codec: CanCodec, name: str) -> None:
    msg = _DB.get_message_by_name(name)
    sigs = {s.name: s for s in msg.signals if s.name not in ("COUNTER", "CHECKSUM")}
    strategy = st.fixed_dictionaries({n: _signal_strategy(s) for n, s in sigs.items()})

    @settings(max_examples=60, deadline=None)
    @given(values=strategy, counter=st.integers(0, 10_000))
    def check(values: dict, counter: int) -> None:
        frame = codec.encode(name, values, counter)
        assert frame.arbitration_id == msg.frame_id and not frame.is_extended_id and len(frame.data) == 8
        out = codec.decode(frame)
        assert out.valid and out.valid_checksum and out.name == name, out
        assert out.counter == counter % 16
        data = bytes(frame.data)
        assert data[7] == crc8_bitwise(bytes([msg.frame_id & 0xFF, msg.frame_id >> 8]) + data[:7])
        assert set(out.signals) == set(values)
        for n, v in values.items():
            tol = sigs[n].scale / 2 + 1e-9 * max(1.0, abs(v))
            assert abs(out.signals[n] - v) <= tol, (n, v, out.signals[n])

    check()


def test_labels_encode(codec: CanCodec) -> None:
    f = codec.encode("STEER_STATUS", {"ANGLE_RAD": 0, "RATE_RADPS": 0, "TORQUE_NM": 0, "MODE": "active"}, 0)
    assert codec.decode(f).signals["MODE"] == 2


def test_out_of_range_is_refused_or_clipped(codec: CanCodec) -> None:
    hi = codec.signal_range("STEER_CMD", "ANGLE_REQ_RAD")[1]
    with pytest.raises(ValueError, match="STEER_CMD"):
        codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": hi + 0.5, "ENABLE": 1}, 0)
    with pytest.raises(ValueError, match="nan"):
        codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": float("nan"), "ENABLE": 1}, 0)
    clipped = codec.decode(codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": -50.0, "ENABLE": 1}, 0, clip=True))
    assert clipped.valid and clipped.signals["ANGLE_REQ_RAD"] == pytest.approx(-hi)


def test_bad_encode_input_is_a_value_error(codec: CanCodec) -> None:
    with pytest.raises(ValueError, match="unknown CAN message"):
        codec.encode("NOPE", {}, 0)
    with pytest.raises(ValueError, match="required"):
        codec.encode("STEER_CMD", {"ENABLE": 1}, 0)


def _steer_cmd(codec: CanCodec) -> can.Message:
    return codec.encode("STEER_CMD", {"ANGLE_REQ_RAD": 0.321, "ENABLE": 1}, 5)


def test_every_single_bit_flip_fails_the_checksum(codec: CanCodec) -> None:
    good = bytes(_steer_cmd(codec).data)
    for bit in range(64):
        data = bytearray(good)
        data[bit // 8] ^= 1 << (bit % 8)
        out = codec.decode(can.Message(arbitration_id=0x100, is_extended_id=False, data=data))
        assert out.reason == "checksum" and not out.valid_checksum and not out.valid, bit


def test_payload_under_another_id_fails(codec: CanCodec) -> None:
    data = bytes(_steer_cmd(codec).data)
    other = codec.spec("ACCEL_CMD").frame_id
    coincide = crc8_bitwise(bytes([other & 0xFF, other >> 8]) + data[:7]) == data[7]
    out = codec.decode(can.Message(arbitration_id=other, is_extended_id=False, data=data))
    assert out.valid is coincide and out.name == "ACCEL_CMD"


def test_malformed_frames_say_why(codec: CanCodec) -> None:
    good = _steer_cmd(codec)
    cases = {
        "length": can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(good.data)[:7]),
        "unknown_id": can.Message(arbitration_id=0x7F0, is_extended_id=False, data=bytes(8)),
        "not_data": can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8),
    }
    cases["unknown_id (extended)"] = can.Message(arbitration_id=0x100, is_extended_id=True, data=good.data)
    cases["not_data (error)"] = can.Message(is_error_frame=True)
    for reason, frame in cases.items():
        out = codec.decode(frame)
        assert out.reason == reason.split()[0] and not out.valid and out.detail, (reason, out)


def test_out_of_range_payload_with_good_checksum_is_refused(codec: CanCodec) -> None:
    msg = _DB.get_message_by_name("STEER_STATUS")
    values = {"ANGLE_RAD": 0.0, "RATE_RADPS": 0.0, "TORQUE_NM": 0.0, "MODE": 7, "COUNTER": 1, "CHECKSUM": 0}
    raw = msg.encode(values, strict=False)
    values["CHECKSUM"] = crc8_bitwise(bytes([0x00, 0x02]) + raw[:7])
    data = msg.encode(values, strict=False)
    out = codec.decode(can.Message(arbitration_id=0x200, is_extended_id=False, data=data))
    assert out.valid_checksum and out.reason == "range" and "MODE" in out.detail


@settings(max_examples=300, deadline=None)
@given(
    fid=st.integers(0, 0x1FFFFFFF),
    ext=st.booleans(),
    data=st.binary(max_size=8),
    known=st.sampled_from([None, 0x100, 0x110, 0x200, 0x210, 0x220, 0x230]),
)
def test_decode_never_raises(codec: CanCodec, fid: int, ext: bool, data: bytes, known: int | None) -> None:
    if known is not None:
        fid, ext = known, False
    if not ext:
        fid &= 0x7FF
    out = codec.decode(can.Message(arbitration_id=fid, is_extended_id=ext, data=data))
    if out.valid:
        assert len(data) == 8 and data[7] == crc8_bitwise(bytes([fid & 0xFF, fid >> 8]) + data[:7])


def test_bad_dbc_files(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not found"):
        CanCodec(tmp_path / "missing.dbc")
    garbage = tmp_path / "garbage.dbc"
    garbage.write_text("this is not a dbc\n")
    with pytest.raises(ValueError, match="cannot load DBC"):
        CanCodec(garbage)
    no_counter = tmp_path / "no_counter.dbc"
    text = DBC.read_text().replace(" SG_ COUNTER : 52|4@1+ (1,0) [0|15] \"\" EPS\n", "", 1)
    comment = 'CM_ SG_ 256 COUNTER "Rolling counter 0..15, incremented by 1 (mod 16) per frame.";\n'
    no_counter.write_text(text.replace(comment, ""))
    with pytest.raises(ValueError, match="STEER_CMD has no COUNTER"):
        CanCodec(no_counter)


def test_received_and_sent_by(codec: CanCodec) -> None:
    assert set(codec.received_by("STACK")) == {"STEER_STATUS", "IMU", "WHEEL_SPEEDS", "POWERTRAIN_STATUS",
                                                "DRIVER_INPUT"}
    assert set(codec.sent_by("STACK")) == {"STEER_CMD", "ACCEL_CMD"}
    assert codec.received_by("EPS") == ("STEER_CMD",)
    assert codec.spec("IMU").cycle_time_s == pytest.approx(0.010)
