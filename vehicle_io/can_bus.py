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
import threading
import time
from collections import deque
from typing import Any

import can
import can.cli

ECHOING_INTERFACES = frozenset({"udp_multicast"})
"""Interfaces that deliver a bus's own frames back to it (udp_multicast: the multicast loopback that
carries frames between processes of one host also returns each sender's frames; python-can cannot
turn that off). ``open_bus`` drops those echoes on reception for them, by content (``OwnEchoFilter``)."""
ECHO_WINDOW_S = 2.0
"""A sent frame's echo is expected this long (a loopback echo takes microseconds; a receive thread
that a loaded machine starves for ~100 ms must not make a late echo look foreign)."""

# Namespace attributes that can.cli.add_bus_arguments may set (absent when not given).
_CLI_KEYS = ("channel", "interface", "bitrate", "fd", "data_bitrate", "timing", "can_filters")


def add_can_args(parser: argparse.ArgumentParser) -> None:
    """Add python-can's bus options: -i/--interface, -c/--channel, -b/--bitrate, --fd, --timing, ..."""
    can.cli.add_bus_arguments(parser)


class OwnEchoFilter(can.BusABC):
    """A bus that drops the echoes of the frames it sent itself, recognised by content.

    For the ``ECHOING_INTERFACES``. A received frame is an echo when it equals (id, id format, data)
    a frame this bus sent within the last ``window_s``, and it consumes the oldest such frame (echoes
    come back in sending order); every other frame passes, also one with an id this node transmits:
    another sender of that id is exactly what the foreign-sender monitor (vehicle_io.monitors) must
    see. Dropping by id would hide it. A foreign frame identical to one of ours whose echo is still
    pending is taken for the echo, and then that echo passes: one of the two is seen either way.
    ``foreign_own_id_frames`` counts passed frames with one of the ``own_ids``.

    Not python-can's acceptance filters: with software filtering, ``recv(timeout=0)`` returns None
    at the first filtered frame even when more wait behind it, and a node that drains its queue each
    tick would fall behind its own echoes. Here ``recv`` reads on through echoes (with no wait)
    until another frame or an empty queue.
    """

    def __init__(self, inner: can.BusABC, own_ids=(), window_s: float = ECHO_WINDOW_S) -> None:
        if not window_s > 0:
            raise ValueError("OwnEchoFilter: window_s must be > 0")
        self._inner = inner
        self._own = frozenset(int(i) for i in own_ids)
        self.window_s = float(window_s)
        self._pending: dict[tuple[int, bool, bytes], deque[int]] = {}
        """Content -> sequence numbers of the frames sent with it whose echo has not come back."""
        self._order: deque[tuple[float, int, tuple[int, bool, bytes]]] = deque()
        """(send time, sequence number, content) in sending order, for expiry."""
        self._seq = 0
        self._lock = threading.Lock()
        self.channel_info = f"{inner.channel_info} (own echoes dropped by content)"
        self.echoes_dropped = 0
        self.echoes_missed = 0
        """Frames sent whose echo did not come back within ``window_s``."""
        self.foreign_own_id_frames = 0
        super().__init__(channel=getattr(inner, "channel", None) or "echo-filter")

    @staticmethod
    def _key(msg: can.Message) -> tuple[int, bool, bytes]:
        return int(msg.arbitration_id), bool(msg.is_extended_id), bytes(msg.data or b"")

    def _expire(self, now: float) -> None:
        order, pending = self._order, self._pending
        while order and order[0][0] < now - self.window_s:
            _, seq, key = order.popleft()
            seqs = pending.get(key)
            if seqs and seqs[0] == seq:  # never echoed (consumed ones left ``pending`` already)
                seqs.popleft()
                self.echoes_missed += 1
            if seqs is not None and not seqs:
                del pending[key]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        key = self._key(msg)
        now = time.monotonic()
        with self._lock:  # before sending: the echo may be received before send() returns
            self._expire(now)
            self._seq += 1
            self._pending.setdefault(key, deque()).append(self._seq)
            self._order.append((now, self._seq, key))
        try:
            self._inner.send(msg, timeout)
        except BaseException:
            with self._lock:  # not sent: no echo to expect
                seqs = self._pending.get(key)
                if seqs:
                    seqs.pop()
            raise

    def _is_echo(self, msg: can.Message) -> bool:
        key = self._key(msg)
        with self._lock:
            self._expire(time.monotonic())
            seqs = self._pending.get(key)
            if not seqs:
                return False
            seqs.popleft()
            if not seqs:
                del self._pending[key]
            return True

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self._inner.recv(left)
            if msg is None or not self._is_echo(msg):
                if msg is not None and not msg.is_extended_id and msg.arbitration_id in self._own:
                    self.foreign_own_id_frames += 1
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
    ``ECHOING_INTERFACES``, which cannot honour that, the echoes of the frames it sent are dropped
    instead, recognised by content (``OwnEchoFilter``): a frame with one of the ``own_ids`` (the
    ids this node transmits) that this bus did not send still arrives, so on every interface a
    received frame with an own id comes from another sender.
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
        return OwnEchoFilter(bus, own_ids) if interface in ECHOING_INTERFACES else bus
    except can.CanInterfaceNotImplementedError as exc:
        if interface is None and "None" in str(exc):
            raise ValueError(
                "no CAN interface given: use -i/--interface, CAN_INTERFACE or ~/.canrc (python-can config)"
            ) from None
        raise ValueError(f"CAN interface unavailable: {_first_line(exc)}") from None
    except (can.CanError, OSError, ValueError, TypeError, ImportError, NotImplementedError) as exc:
        where = f"interface {interface or '(configured)'} channel {channel or '(configured)'}"
        raise ValueError(f"cannot open CAN bus ({where}): {_first_line(exc)}") from None


def bus_options_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The ``open_bus`` keyword arguments that ``add_can_args`` put into ``args`` (those given)."""
    given = {k: getattr(args, k) for k in _CLI_KEYS if getattr(args, k, None) is not None}
    given.update(getattr(args, "bus_kwargs", None) or {})
    return given


def open_bus_from_args(args: argparse.Namespace, **kw: Any) -> can.BusABC:
    """``open_bus`` with the options ``add_can_args`` put into ``args``."""
    given = bus_options_from_args(args)
    given.update(kw)
    interface, channel, bitrate = (given.pop(k, None) for k in ("interface", "channel", "bitrate"))
    return open_bus(interface, channel, bitrate, **given)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]
