"""The CAN round trip over SocketCAN on vcan0 (run inside ../shared/vcan-vm; skipped elsewhere)."""

from __future__ import annotations

import time

import can
import pytest

from vehicle_io.can_bus import open_bus
from vehicle_io.can_codec import CanCodec
from vehicle_io.can_store import CanStore, start_notifier

pytestmark = pytest.mark.socketcan

PAYLOADS = {
    "STEER_STATUS": {"ANGLE_RAD": -1.234, "RATE_RADPS": 0.5, "TORQUE_NM": -2.5, "MODE": 2},
    "IMU": {"YAW_RATE_RADPS": -0.2, "ACCEL_LONG_MPS2": 1.0, "ACCEL_LAT_MPS2": 0.5},
    "WHEEL_SPEEDS": {"FL_MPS": 20.0, "FR_MPS": 20.5, "RL_MPS": 19.5, "RR_MPS": 20.25},
    "POWERTRAIN_STATUS": {"ACCEL_ACTUAL_MPS2": -0.4, "SPEED_MPS": 20.0, "MODE": 2},
}


def wait_for(cond, timeout_s: float = 20.0) -> bool:
    """Poll what the receive thread fills (generous: Python runs ~14x slower in the VM)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def test_socketcan_round_trip(vcan0: str) -> None:
    codec = CanCodec()
    tx, rx = open_bus("socketcan", vcan0), open_bus("socketcan", vcan0)
    raw = can.BufferedReader()
    # The loop's required messages (DRIVER_INPUT, also received by the stack, is optional: not sent here).
    store = CanStore(codec, required=tuple(PAYLOADS), recover_s=0.0)
    notifier = start_notifier(rx, store, [raw])
    try:
        n = 10
        for k in range(n):
            for name, payload in PAYLOADS.items():
                tx.send(codec.encode(name, payload, k))
        bad = codec.encode("STEER_STATUS", PAYLOADS["STEER_STATUS"], n)
        tx.send(can.Message(arbitration_id=bad.arbitration_id, is_extended_id=False, data=bytes(bad.data)[:7]))
        assert wait_for(lambda: sum(store.accepted_counts().values()) == n * len(PAYLOADS))
        assert wait_for(lambda: "STEER_STATUS" in store.rejected_counts())
        assert store.rejected_counts() == {"STEER_STATUS": {"length": 1}}
        for name, payload in PAYLOADS.items():
            latest = store.get(name)
            assert latest.counter == n - 1
            msg = codec.db.get_message_by_name(name)
            for sig, v in payload.items():
                assert latest.signals[sig] == pytest.approx(v, abs=msg.get_signal_by_name(sig).scale)
        assert store.can_valid(now=max(store.get(name).rx_time_s for name in PAYLOADS))
        count = 0
        while raw.get_message(0.0) is not None:
            count += 1
        assert count == n * len(PAYLOADS) + 1
        assert tx.recv(timeout=0.2) is None  # receive_own_messages=False
    finally:
        notifier.stop()
        tx.shutdown()
        rx.shutdown()


def test_socketcan_missing_channel_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="cannot open CAN bus"):
        open_bus("socketcan", "nosuchcan9")
