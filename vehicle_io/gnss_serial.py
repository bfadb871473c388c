"""The GNSS receiver on a serial port: a background reader that keeps the latest solution.

Works on a real receiver (/dev/ttyUSB0, /dev/ttyACM0), on the simulator's pseudo-terminal
(/dev/pts/N, see sim/pty_port.py) and on any pyserial URL (``loop://``, ``socket://host:port``).
Every complete line is stamped with the injected monotonic clock when its chunk arrives, passed raw
to an optional callback (the MCAP logger records raw NMEA) and parsed; the latest GGA, RMC/VTG, HDT
and GST records are kept under a lock and read with ``latest()``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from vehicle_io.nmea import (
    GnssAccuracy,
    GnssFix,
    GnssHeading,
    GnssVelocity,
    NmeaParser,
    NmeaStats,
)

SentenceCallback = Callable[[float, bytes], None]
"""Called from the reader thread with (rx_time_s, raw line incl. CR LF) for every line received."""

log = logging.getLogger(__name__)


def _reason(err: BaseException) -> str:
    """One line saying why: the OS error under pyserial's wrapper if there is one."""
    cause = err.__cause__ or err.__context__
    base = cause if isinstance(cause, OSError) and cause.strerror else err
    text = base.strerror if isinstance(base, OSError) and base.strerror else str(base)
    text = (text.splitlines() or [type(err).__name__])[0]
    if isinstance(base, PermissionError):
        text += " (is the user in the dialout group?)"
    return text


class GnssPortError(RuntimeError):
    """The GNSS serial port cannot be opened or read; the message is one line, fit for the user."""


@dataclass(frozen=True, slots=True)
class GnssSolution:
    """The latest record of each kind (None until received); ``seq`` counts records kept."""

    fix: GnssFix | None = None
    velocity: GnssVelocity | None = None
    heading: GnssHeading | None = None
    accuracy: GnssAccuracy | None = None
    seq: int = 0


class GnssSerialReader:
    """Reads NMEA from a serial port in a daemon thread: ``start()``, ``latest()``, ``stop()``."""

    def __init__(self, port: str, baudrate: int = 115200, *, clock: Callable[[], float] = time.monotonic,
                 on_sentence: SentenceCallback | None = None, read_timeout_s: float = 0.05,
                 parser: NmeaParser | None = None) -> None:
        self.port = port
        self.baudrate = baudrate
        self.read_timeout_s = read_timeout_s
        self._clock = clock
        self._on_sentence = on_sentence
        self._parser = parser or NmeaParser()
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._solution = GnssSolution()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._serial: serial.SerialBase | None = None
        self.callback_errors = 0
        self.error: str | None = None
        """Why the reader thread ended early (device unplugged...), None while fine."""

    def start(self) -> GnssSerialReader:
        """Open the port and start reading; raises GnssPortError (one line) if the port cannot open."""
        if self._thread is not None:
            raise RuntimeError("GnssSerialReader already started")
        try:
            self._serial = serial.serial_for_url(self.port, baudrate=self.baudrate,
                                                 timeout=self.read_timeout_s)
        except (serial.SerialException, ValueError, OSError) as err:
            raise GnssPortError(f"cannot open GNSS port {self.port!r}: {_reason(err)}") from None
        try:
            # whatever sat in the buffer before we opened is old: stamping it now would lie about its age
            self._serial.reset_input_buffer()
        except (serial.SerialException, OSError, NotImplementedError):
            pass
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"gnss-{self.port}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        ser = self._serial
        assert ser is not None
        while not self._stop.is_set():
            try:
                data = ser.read(ser.in_waiting or 1)
            except (serial.SerialException, OSError, TypeError, AttributeError) as err:
                if not self._stop.is_set():  # closed under our feet by stop() is not an error
                    self.error = f"GNSS port {self.port!r}: {_reason(err)}"
                    log.error("%s: the GNSS reader stopped", self.error)
                break
            if not data:
                continue
            rx = self._clock()
            self.feed(data, rx)

    def feed(self, data: bytes, rx: float) -> None:
        """Take the bytes of one serial read, received at ``rx`` (the reader thread's call; a
        virtual-time run calls it directly, without a port or a thread)."""
        lines = self._parser.feed(data, rx)
        cb = self._on_sentence
        kept = []
        for raw, rec in lines:
            if cb is not None:
                try:
                    cb(rx, raw)
                except Exception:  # noqa: BLE001 - a logger fault must not stop the GNSS stream
                    self.callback_errors += 1
            if rec is not None:
                kept.append(rec)
        if not kept:
            return
        with self._cond:
            sol = self._solution
            fix, vel, hdg, acc = sol.fix, sol.velocity, sol.heading, sol.accuracy
            for rec in kept:
                if isinstance(rec, GnssFix):
                    fix = rec
                elif isinstance(rec, GnssVelocity):
                    vel = rec
                elif isinstance(rec, GnssHeading):
                    hdg = rec
                else:
                    acc = rec
            self._solution = GnssSolution(fix, vel, hdg, acc, sol.seq + len(kept))
            self._cond.notify_all()

    def latest(self) -> GnssSolution:
        """The latest solution (an immutable snapshot; cheap, callable from any thread)."""
        with self._lock:
            return self._solution

    def wait_for(self, predicate: Callable[[GnssSolution], bool], timeout_s: float) -> GnssSolution | None:
        """Block until ``predicate(latest())`` holds (then return it) or timeout_s passes (None)."""
        with self._cond:
            ok = self._cond.wait_for(lambda: predicate(self._solution), timeout=timeout_s)
            return self._solution if ok else None

    @property
    def stats(self) -> NmeaStats:
        """A copy of the parser counters (read without stopping the reader; may lag by a chunk)."""
        return self._parser.stats.copy()

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, timeout_s: float = 1.0) -> None:
        """Stop the thread and close the port (idempotent)."""
        self._stop.set()
        ser = self._serial
        if ser is not None and hasattr(ser, "cancel_read"):
            try:
                ser.cancel_read()  # wake a blocking read now rather than at its timeout
            except (serial.SerialException, OSError, AttributeError):
                pass
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass
            self._serial = None

    def __enter__(self) -> GnssSerialReader:
        return self if self._thread is not None else self.start()

    def __exit__(self, *_exc_info: object) -> None:
        self.stop()
