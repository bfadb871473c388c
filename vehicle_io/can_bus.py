"""Open a python-can bus the way python-can's own tools do (can.logger, can.viewer).

Interface, channel and bitrate come from the command line (``add_can_args``) or, when left out,
from python-can's configuration: environment variables CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE,
then ``~/.canrc``, ``~/.can`` or ``/etc/can.conf`` (and ``can.ini`` on Windows). SocketCAN
(``-i socketcan -c vcan0`` or ``can0``) is the primary target; ``-i virtual`` connects Bus
instances inside one process (each instance sees the others' frames, never its own); any other
python-can interface works unchanged.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import can
import can.cli

ECHOING_INTERFACES = frozenset({"udp_multicast"})
"""Interfaces that deliver a bus's own frames back to it (udp_multicast: the multicast loopback that
carries frames between processes of one host also returns each sender's frames; python-can cannot
turn that off). ``open_bus(own_ids=...)`` drops those ids on reception for them."""

# Namespace attributes that can.cli.add_bus_arguments may set (absent when not given).
_CLI_KEYS = ("channel", "interface", "bitrate", "fd", "data_bitrate", "timing", "can_filters")


def add_can_args(parser: argparse.ArgumentParser) -> None:
    """Add python-can's bus options: -i/--interface, -c/--channel, -b/--bitrate, --fd, --timing, ..."""
    can.cli.add_bus_arguments(parser)


class OwnEchoFilter(can.BusABC):
    """A bus that drops received standard frames with the ids its node transmits (``own_ids``).

    For the ``ECHOING_INTERFACES``. Not python-can's acceptance filters: with software filtering,
    ``recv(timeout=0)`` returns None at the first filtered frame even when more wait behind it, and
    a node that drains its queue each tick would fall behind its own echoes. Here ``recv`` reads
    on through echoes (with no wait) until a frame of another node or an empty queue.
    """

    def __init__(self, inner: can.BusABC, own_ids) -> None:
        self._inner = inner
        self._own = frozenset(int(i) for i in own_ids)
        self.channel_info = f"{inner.channel_info} (own ids dropped on reception)"
        self.echoes_dropped = 0
        super().__init__(channel=getattr(inner, "channel", None) or "echo-filter")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self._inner.recv(left)
            if msg is None or msg.is_extended_id or msg.arbitration_id not in self._own:
                return msg, False
            self.echoes_dropped += 1

    def shutdown(self) -> None:
        try:
            self._inner.shutdown()
        finally:
            super().shutdown()


_IP_MULTICAST_ALL = 49  # Linux <netinet/in.h>; Python's socket module does not export it


def _this_group_only(bus: can.BusABC) -> None:
    """Linux hands a socket bound to a port the datagrams of every group any socket joined on that
    port (IP_MULTICAST_ALL defaults to 1): two udp_multicast buses with different channels (groups)
    but python-can's one default port would hear each other. Turn it off on the bus's socket (a
    private attribute of python-can's UdpMulticastBus: skipped silently if it is not there)."""
    import socket

    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if sock is None or sock.family != socket.AF_INET:
        return
    try:
        sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
    except OSError:
        pass


def open_bus(
    interface: str | None = None,
    channel: str | int | None = None,
    bitrate: int | None = None,
    own_ids=(),
    **kw: Any,
) -> can.BusABC:
    """A python-can bus; arguments left None come from python-can's config file / environment.

    Frames this bus sends are never delivered back to it (``receive_own_messages=False``); on the
    ``ECHOING_INTERFACES``, which cannot honour that, received frames with the ``own_ids`` (the ids
    this node transmits) are dropped instead (``OwnEchoFilter``).
    Raises ValueError with a one-line message if the interface is unknown or the channel unusable.
    """
    config: dict[str, Any] = {k: v for k, v in kw.items() if v is not None}
    if interface is not None:
        config["interface"] = interface
    if channel is not None:
        config["channel"] = channel
    if bitrate is not None:
        config["bitrate"] = int(bitrate)
    config["receive_own_messages"] = False
    try:
        bus = can.Bus(**config)
        if interface == "udp_multicast":
            _this_group_only(bus)
        return OwnEchoFilter(bus, own_ids) if interface in ECHOING_INTERFACES and own_ids else bus
    except can.CanInterfaceNotImplementedError as exc:
        if interface is None and "None" in str(exc):
            raise ValueError(
                "no CAN interface given: use -i/--interface, CAN_INTERFACE or ~/.canrc (python-can config)"
            ) from None
        raise ValueError(f"CAN interface unavailable: {_first_line(exc)}") from None
    except (can.CanError, OSError, ValueError, TypeError, ImportError, NotImplementedError) as exc:
        where = f"interface {interface or '(configured)'} channel {channel or '(configured)'}"
        raise ValueError(f"cannot open CAN bus ({where}): {_first_line(exc)}") from None


def open_bus_from_args(args: argparse.Namespace, **kw: Any) -> can.BusABC:
    """``open_bus`` with the options ``add_can_args`` put into ``args``."""
    given = {k: getattr(args, k) for k in _CLI_KEYS if getattr(args, k, None) is not None}
    given.update(getattr(args, "bus_kwargs", None) or {})
    given.update(kw)
    interface, channel, bitrate = (given.pop(k, None) for k in ("interface", "channel", "bitrate"))
    return open_bus(interface, channel, bitrate, **given)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]
