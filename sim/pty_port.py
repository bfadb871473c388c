"""A pseudo-terminal pair standing in for the GNSS receiver's serial port.

The simulator writes NMEA on the master side; the stack opens ``slave_path`` (e.g. /dev/pts/3) with
pyserial exactly as it would open /dev/ttyUSB0. Writes never block the simulator: the master is
non-blocking, and when the tty buffer is full (nobody reading) whole writes are dropped and counted.
A write cut short by a nearly full buffer keeps its tail (bounded) and sends it first next time, so
sentences are not spliced.
"""

from __future__ import annotations

import fcntl
import os
import tty


class PtyPort:
    """Master/slave pseudo-terminal; ``write`` on the master, ``slave_path`` for the reader."""

    def __init__(self, max_pending_bytes: int = 4096) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing, no CR/LF translation: bytes as sent
        flags = fcntl.fcntl(self._master, fcntl.F_GETFL)
        fcntl.fcntl(self._master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        # The slave fd stays open here so the path exists, and writes succeed, before a reader opens it.
        self.slave_path: str = os.ttyname(self._slave)
        self.max_pending_bytes = max_pending_bytes
        self._pending = b""
        self.bytes_written = 0
        self.bytes_dropped = 0
        self.writes_dropped = 0
        self._closed = False

    def _send(self, data: bytes) -> int:
        try:
            return os.write(self._master, data)
        except (BlockingIOError, InterruptedError):
            return 0

    def write(self, data: bytes) -> bool:
        """Queue ``data`` on the master without blocking; False if it was dropped (buffer full)."""
        if self._closed:
            raise ValueError("PtyPort is closed")
        if self._pending:
            n = self._send(self._pending)
            self.bytes_written += n
            self._pending = self._pending[n:]
            if self._pending:
                self.bytes_dropped += len(data)
                self.writes_dropped += 1
                return False
        n = self._send(data)
        self.bytes_written += n
        if n == 0 and data:
            self.bytes_dropped += len(data)
            self.writes_dropped += 1
            return False
        rest = data[n:]
        if len(rest) > self.max_pending_bytes:
            self.bytes_dropped += len(rest)
            return True
        self._pending = rest
        return True

    @property
    def pending_bytes(self) -> int:
        """Tail of a cut-short write still waiting to be sent."""
        return len(self._pending)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            os.close(self._master)
            os.close(self._slave)

    def __enter__(self) -> PtyPort:
        return self

    def __exit__(self, *_exc_info: object) -> None:
        self.close()
