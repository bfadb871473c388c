"""The live view of a run: a Foxglove WebSocket server (``foxglove-sdk``) fed by the drive logger.

``FoxgloveLive`` is a ``LiveSink`` of vehicle_io.mcap_log.DriveLogger: the logger's writer thread
hands it every message it encodes for the file, with the channel table of the file (one list of
topics and schemas, vehicle_io.log_schema.channel_table), so a Foxglove client sees the same
channels, schemas and JSON as the drive log. The 20 Hz loop never calls into it.

Off the hot path: the loop only appends to the logger's bounded queue (full: the message is dropped
and counted, ``LoggerStatus.dropped_total``, for the file and the live view alike); the logger's
writer thread encodes it and hands it to the SDK (``Channel.log``: a few microseconds, never
waiting for a client), whose server keeps a bounded backlog per client (``BACKLOG_PER_CLIENT``)
and drops that client's oldest messages when it does not read (the SDK reports each such episode on
its log, ``outbox for client ... full``, counted here as ``slow_client_episodes``; it does not say
how many messages went). So a stalled client costs neither the loop nor the file nor the other
clients anything. (A queue and thread of this sink's own, between the writer and the SDK, were
measured first: one more thread waking every 10 ms for a call that does not block.)

Clients may come and go: the SDK advertises every channel to each new client; ``/path/reference``
(written once at the start, ``log_schema.LATCHED_TOPICS``) is sent again when a client subscribes.

Control from the Foxglove side (``control=True``, ``--foxglove-control``): the server then offers the
client-publish capability, and a client that advertises ``/control/engage_request`` and sends
``{"request": "engage"}`` or ``{"request": "cancel"}`` hands a request to the engage machine
(``attach_engage``), exactly as the driver's buttons do (source ``foxglove``): the machine alone
decides, and its events and transitions are logged as for any request. Without ``control`` the SDK
refuses the client's channel (a status message, error level, to that client) and nothing reaches
the machine.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import foxglove
from foxglove.websocket import Capability, ServerListener

from vehicle_io import log_schema as ls

log = logging.getLogger(__name__)

BACKLOG_PER_CLIENT = 1024
"""Messages the SDK buffers per client before dropping its oldest: ~1.4 s of a drive's ~700
messages/s, enough for a client on a busy link, small enough that a stalled one holds ~0.5 MB."""
SUBSCRIBE_SETTLE_S = 0.2
"""``wait_for_subscriber``: quiet time after a client's last subscription before a stream starts [s]."""
_SDK_SLOW_CLIENT_LOGGER = "foxglove.websocket.connected_client.send_lossy"
_REQUESTS = {"engage", "cancel"}


@dataclass(frozen=True)
class LiveAddress:
    """Where the server listens: loopback unless a host is given."""

    host: str
    port: int
    """TCP port (0: any free port, the tests' choice)."""

    @classmethod
    def parse(cls, text: str) -> LiveAddress:
        """``PORT`` or ``HOST:PORT`` (``--foxglove``); ValueError with one line otherwise."""
        host, sep, port = str(text).rpartition(":")
        if not sep:
            host = "127.0.0.1"
        try:
            value = int(port)
        except ValueError:
            raise ValueError(f"--foxglove {text!r}: expected [HOST:]PORT with PORT a number") from None
        if not 0 <= value <= 65535 or not host:
            raise ValueError(f"--foxglove {text!r}: expected [HOST:]PORT with PORT in 0..65535")
        return cls(host.strip("[]"), value)


@dataclass(frozen=True)
class LiveStats:
    """What the live server did over a run (a snapshot)."""

    port: int
    clients: int
    """Clients that connected (each reconnection counts)."""
    published: int
    """Messages handed to the SDK (each goes to every client subscribed to its channel)."""
    slow_client_episodes: int
    """Times the SDK found a client's backlog full and began dropping its oldest messages."""
    requests_accepted: int
    """Engage/cancel requests handed to the engage machine (only with control on)."""
    requests_rejected: int
    """Client messages that were not a valid request, or came before the machine was attached."""

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class _SlowClientCounter(logging.Handler):
    """Counts the SDK's ``outbox for client ... full`` records (it gives no drop count)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        if "full" in record.getMessage():
            self.count += 1


class FoxgloveLive:
    """A Foxglove WebSocket server on ``address`` publishing a DriveLogger's channels (module
    docstring). ``stop()`` ends it; ``stats()`` reports. Needs the ``foxglove-sdk`` package."""

    def __init__(self, address: LiveAddress, *, control: bool = False, backlog_per_client: int = BACKLOG_PER_CLIENT,
                 name: str = "latctl") -> None:
        self.control = bool(control)
        self._context = foxglove.Context()
        self._channels: list[Any] = []
        self._latched: dict[int, tuple[int, bytes]] = {}  # channel index -> its last message
        self._latched_ids: set[int] = set()
        self._index_of_id: dict[int, int] = {}
        self._published = 0
        self._clients = 0
        self._accepted = 0
        self._rejected = 0
        self._engage: tuple[Any, Callable[[], float]] | None = None
        self._request_channels: set[tuple[int, int]] = set()  # (client id, client channel id)
        self._lock = threading.Lock()
        self._slow = _SlowClientCounter()
        sdk_log = logging.getLogger(_SDK_SLOW_CLIENT_LOGGER)
        sdk_log.addHandler(self._slow)
        sdk_log.setLevel(logging.INFO)
        foxglove.set_log_level("INFO")  # the SDK's records reach Python logging (first call only)
        self.server = foxglove.start_server(
            name=name, host=address.host, port=address.port, context=self._context,
            server_listener=_Listener(self), supported_encodings=[ls.MESSAGE_ENCODING],
            capabilities=[Capability.ClientPublish] if self.control else [],
            message_backlog_size=int(backlog_per_client))
        self.port = int(self.server.port)
        self._subscribed = threading.Event()
        self._last_subscribe_s = -math.inf
        self._stopped = False

    # -- LiveSink (the logger's writer thread) ----------------------------------------------------

    def open(self, channels: Sequence[tuple[str, dict[str, Any]]]) -> None:
        """Advertise the run's channels (vehicle_io.log_schema.channel_table) to every client."""
        fg = foxglove
        with self._lock:
            for i, (topic, schema) in enumerate(channels):
                ch = fg.Channel(topic, message_encoding=ls.MESSAGE_ENCODING, context=self._context,
                                schema=fg.Schema(name=schema["title"], encoding=ls.SCHEMA_ENCODING,
                                                 data=ls.schema_bytes(schema)))
                self._channels.append(ch)
                self._index_of_id[ch.id()] = i
                if topic in ls.LATCHED_TOPICS:
                    self._latched_ids.add(i)

    def publish(self, index: int, log_time_ns: int, data: bytes) -> None:
        if index in self._latched_ids:
            self._latched[index] = (log_time_ns, data)
        self._channels[index].log(data, log_time=log_time_ns)
        self._published += 1

    # -- control ----------------------------------------------------------------------------------

    def attach_engage(self, machine: Any, clock: Callable[[], float]) -> None:
        """The engage machine (vehicle_io.engage.EngageMachine) requests go to, on the loop's clock."""
        self._engage = (machine, clock)

    def _on_request(self, client_id: int, channel_id: int, data: bytes) -> None:
        target = self._engage
        try:
            request = json.loads(data)["request"]
        except (ValueError, KeyError, TypeError):
            request = None
        if (not self.control or target is None or request not in _REQUESTS
                or (client_id, channel_id) not in self._request_channels):
            self._rejected += 1
            log.warning("foxglove client %d: message on channel %d ignored (not an engage request)",
                        client_id, channel_id)
            return
        machine, clock = target
        self._accepted += 1
        log.info("foxglove client %d: %s request", client_id, request)
        (machine.request if request == "engage" else machine.cancel)(clock(), "foxglove")

    # -- the SDK's threads ------------------------------------------------------------------------

    def _resend_latched(self, channel_id: int) -> None:
        index = self._index_of_id.get(channel_id)
        last = self._latched.get(index) if index is not None else None
        if index is not None and last is not None:
            self._channels[index].log(last[1], log_time=last[0])

    def wait_for_subscriber(self, stop: threading.Event | None = None, timeout_s: float | None = None,
                            settle_s: float = SUBSCRIBE_SETTLE_S) -> bool:
        """Wait until a client has subscribed (or ``stop`` is set, or the timeout), then until its
        subscriptions have stopped coming for ``settle_s`` (a client subscribes channel by channel:
        what is sent before a channel's subscription lands never reaches it)."""
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while not self._subscribed.wait(0.1):
            if (stop is not None and stop.is_set()) or (end is not None and time.monotonic() > end):
                return False
        while (quiet := time.monotonic() - self._last_subscribe_s) < settle_s:
            if stop is None:
                time.sleep(settle_s - quiet)
            elif stop.wait(settle_s - quiet):
                return False
        return True

    def stats(self) -> LiveStats:
        return LiveStats(self.port, self._clients, self._published, self._slow.count, self._accepted, self._rejected)

    def stop(self) -> LiveStats:
        """Stop the server (idempotent); close the logger first, so that all it has is sent."""
        if not self._stopped:
            self._stopped = True
            self.server.stop()
            logging.getLogger(_SDK_SLOW_CLIENT_LOGGER).removeHandler(self._slow)
        return self.stats()


class _Listener(ServerListener):
    """The SDK's ServerListener: called on the SDK's threads."""

    def __init__(self, live: FoxgloveLive) -> None:
        self.live = live
        self._seen: set[int] = set()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if client.id not in self._seen:  # the SDK has no connect callback: a client's first subscription
            self._seen.add(client.id)
            self.live._clients += 1
        self.live._last_subscribe_s = time.monotonic()
        self.live._subscribed.set()
        self.live._resend_latched(channel.id)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        """Nothing to do: the SDK stops sending that channel to the client."""

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        if channel.topic == ls.TOPIC_ENGAGE_REQUEST:
            self.live._request_channels.add((client.id, channel.id))

    def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
        self.live._request_channels.discard((client.id, client_channel_id))

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        self.live._on_request(client.id, client_channel_id, data)
