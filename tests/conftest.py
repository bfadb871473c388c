"""Shared pytest setup. SocketCAN: tests marked ``socketcan`` skip unless vcan0 is usable."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

VCAN = "vcan0"


def _socketcan_unavailable(ifname: str = VCAN) -> str | None:
    """Why SocketCAN on ``ifname`` cannot be used here, or None if it can."""
    if not Path(f"/sys/class/net/{ifname}").exists():
        return f"no {ifname} on this machine: run inside ../shared/vcan-vm/run (kernel without CAN)"
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no socket.AF_CAN"
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind((ifname,))
    except OSError as exc:
        return f"SocketCAN on {ifname} unusable: {exc}"
    return None


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("socketcan") is not None:
        reason = _socketcan_unavailable()
        if reason:
            pytest.skip(reason)


@pytest.fixture
def vcan0() -> str:
    """Name of the usable SocketCAN test interface (the marker's check has passed)."""
    return VCAN
