"""A Foxglove WebSocket client for the tests, on the ``websockets`` library, none of our server's code.

It speaks the published protocol (github.com/foxglove/ws-protocol, docs/spec.md, v1): JSON text
messages ``serverInfo``, ``advertise``, ``unadvertise``, ``status`` from the server; ``subscribe``,
``advertise`` (client channels) from the client; binary server ``Message Data`` (opcode 0x01,
subscription id uint32 LE, log time uint64 LE, payload) and client ``Message Data`` (opcode 0x01,
client channel id uint32 LE, payload). The subprotocol offered is ``foxglove.sdk.v1``, what the
Foxglove app offers and foxglove-sdk 0.30 requires (it refuses ``foxglove.websocket.v1``); the
frames are those of the v1 spec.
"""

from __future__ import annotations

import json
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
_MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")  # opcode, subscription id, log time [ns]


@dataclass
class Received:
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    """Advertised channel id -> its advertisement (topic, encoding, schemaName, schema, schemaEncoding)."""
    messages: dict[int, list[tuple[int, bytes]]] = field(default_factory=dict)
    """Channel id -> (log time [ns], payload) of every message received on it."""
    status: list[dict[str, Any]] = field(default_factory=list)
    server_info: dict[str, Any] | None = None


class FoxgloveClient:
    """One connection; ``pump`` reads for a while, subscribing to every channel as it is advertised."""

    def __init__(self, port: int, host: str = "127.0.0.1", recv_buffer_bytes: int | None = None,
                 subscribe: bool = True) -> None:
        sock = socket.create_connection((host, port), timeout=5.0)
        if recv_buffer_bytes is not None:  # a stalled client: the kernel buffers little for it
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, recv_buffer_bytes)
        # entered as a context manager (websockets 17 warns otherwise); closed by close()
        self.ws = connect(f"ws://{host}:{port}", sock=sock, subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
                          max_size=None, open_timeout=5.0, close_timeout=0.5).__enter__()
        self.got = Received()
        self.subscribe = subscribe
        self._client_channel = 0

    def pump(self, duration_s: float, until=None) -> Received:
        """Read for ``duration_s`` (or until ``until(self.got)`` is true)."""
        end = time.monotonic() + duration_s
        while time.monotonic() < end and not (until is not None and until(self.got)):
            try:
                msg = self.ws.recv(timeout=max(0.0, min(0.1, end - time.monotonic())))
            except TimeoutError:
                continue
            except ConnectionClosed:
                break
            self._handle(msg)
        return self.got

    def _handle(self, msg: str | bytes) -> None:
        if isinstance(msg, bytes):
            if msg[0] == _MESSAGE_DATA:
                _, sub_id, t_ns = _HEADER.unpack_from(msg)
                self.got.messages.setdefault(sub_id, []).append((t_ns, msg[_HEADER.size:]))
            return
        doc = json.loads(msg)
        op = doc.get("op")
        if op == "serverInfo":
            self.got.server_info = doc
        elif op == "advertise":
            new = [c for c in doc["channels"] if c["id"] not in self.got.channels]
            for c in new:
                self.got.channels[c["id"]] = c
            if self.subscribe and new:  # subscription id = channel id: messages map back directly
                self.ws.send(json.dumps({"op": "subscribe",
                                         "subscriptions": [{"id": c["id"], "channelId": c["id"]} for c in new]}))
        elif op == "status":
            self.got.status.append(doc)

    def advertise(self, topic: str, schema_name: str) -> int:
        """A client channel (JSON); returns its id."""
        self._client_channel += 1
        self.ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": self._client_channel, "topic": topic, "encoding": "json", "schemaName": schema_name}]}))
        return self._client_channel

    def publish(self, channel_id: int, message: dict[str, Any]) -> None:
        self.ws.send(struct.pack("<BI", _MESSAGE_DATA, channel_id) + json.dumps(message).encode())

    def close(self) -> None:
        self.ws.close()
