"""What a running drive prints on stderr: Python ``logging`` records and, on a terminal, a status line.

Logging (``start_logging``, called once by the CLI with the ``-v/-q`` level): every record goes into a
queue (``logging.handlers.QueueHandler``: formatting only, no I/O in the caller) and a writer thread
prints it on stderr. The 20 Hz loop logs at transitions (engage, disengage, refusals, deadline misses:
vehicle_io.loop) and the simulator node at fault starts and ends (sim.sim_node), so nothing on the
cycle waits for a terminal or a pipe. ``--json`` results stay alone on stdout.

The status line (``StatusLine``): a thread that samples the loop's latest cycle record
(``ControlLoop.last_record``) every 0.5 s and redraws one line: state, speed, e_y, steering command
and measurement, deadline misses. Only when stderr is a terminal and not ``-q``; a log record clears
it first so the two never share a line.
"""

from __future__ import annotations

import atexit
import logging
import logging.handlers
import math
import queue
import sys
import threading

STATUS_PERIOD_S = 0.5
"""2 Hz: readable, and a redraw costs the loop nothing (another thread, the GIL for microseconds)."""
_CLEAR = "\r\x1b[K"  # carriage return + erase to the end of the line (ANSI, every terminal emulator)

_write_lock = threading.Lock()  # one writer at a time on stderr: the log thread or the status line
_status_shown = False  # a status line is on the terminal now (no newline after it)
_writer: _QueueWriter | None = None


def _stderr_write(text: str) -> None:
    """Write on the current ``sys.stderr`` (looked up each time: tests replace it)."""
    global _status_shown
    with _write_lock:
        stream = sys.stderr
        if _status_shown:
            stream.write(_CLEAR)
            _status_shown = False
        stream.write(text)
        stream.flush()


class _StderrHandler(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        try:
            _stderr_write(self.format(record) + "\n")
        except Exception:  # noqa: BLE001 - logging must never end a drive
            self.handleError(record)


class _QueueWriter:
    """The root logger's handler: records queued by the caller, written by one daemon thread."""

    def __init__(self, level: int) -> None:
        self.queue: queue.Queue = queue.Queue()
        self.handler = logging.handlers.QueueHandler(self.queue)
        self.handler.setLevel(level)
        out = _StderrHandler()
        out.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        self.listener = logging.handlers.QueueListener(self.queue, out, respect_handler_level=False)
        self.listener.start()

    def stop(self) -> None:
        """Write what is queued and end the thread."""
        self.listener.stop()


def start_logging(level: int) -> None:
    """Configure Python logging for the process: ``level`` and above go to stderr, written off the
    caller's thread. Called again (in-process CLI calls, tests) it replaces its own handler."""
    global _writer
    root = logging.getLogger()
    if _writer is not None:
        root.removeHandler(_writer.handler)
        _writer.stop()
    _writer = _QueueWriter(level)
    root.addHandler(_writer.handler)
    root.setLevel(level)


def flush_logging() -> None:
    """Write every queued record now (at exit; tests that read stderr in-process)."""
    global _writer
    if _writer is not None:
        logging.getLogger().removeHandler(_writer.handler)
        _writer.stop()
        _writer = None


atexit.register(flush_logging)


def status_wanted(args) -> bool:
    """A status line: stderr is a terminal and not ``-q`` (args.quiet, the top-level count)."""
    return not getattr(args, "quiet", 0) and sys.stderr.isatty()


def status_text(rec: dict | None, misses: int) -> str:
    """One status line from a cycle record (vehicle_io.loop.ControlLoop.cycle)."""
    if rec is None:
        return "waiting for the first cycle"

    def num(key: str, fmt: str, scale: float = 1.0) -> str:
        v = rec.get(key, math.nan)
        return format(v * scale, fmt) if isinstance(v, float | int) and math.isfinite(v) else "-"

    state = "ENGAGED" if rec.get("engaged") else "disengaged"
    if not rec.get("pose_valid", False):
        state += " (no pose)"
    deg = 180.0 / math.pi
    return (f"t {num('t_s', '.1f')} s  {state}  v {num('v_mps', '.1f')} m/s  e_y {num('e_y_cog_m', '+.2f')} m  "
            f"steer cmd {num('sw_angle_cmd_rad', '+.1f', deg)} deg meas {num('sw_angle_meas_rad', '+.1f', deg)} deg  "
            f"misses {misses}")


class StatusLine:
    """Redraw ``status_text`` of ``loop`` (anything with ``last_record`` and ``deadline_misses``) on
    stderr every ``period_s`` until ``stop()``, which erases it. ``attach(loop)`` may come after
    ``start()`` (the one-process demo builds its stack inside ``run_virtual_demo``). With
    ``enabled=False`` (``status_wanted``: not a terminal, or -q) start and stop do nothing."""

    def __init__(self, loop=None, period_s: float = STATUS_PERIOD_S, enabled: bool = True) -> None:
        self.loop = loop
        self.enabled = enabled
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="latctl-status", daemon=True)

    def attach(self, loop) -> None:
        self.loop = loop

    def start(self) -> StatusLine:
        if self.enabled:
            self._thread.start()
        return self

    def _run(self) -> None:
        global _status_shown
        while not self._stop.wait(self.period_s):
            loop = self.loop
            if loop is None:
                continue
            text = status_text(getattr(loop, "last_record", None), getattr(loop, "deadline_misses", 0))
            with _write_lock:
                sys.stderr.write(_CLEAR + text)
                sys.stderr.flush()
                _status_shown = True

    def stop(self) -> None:
        global _status_shown
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2 * self.period_s)
        with _write_lock:
            if _status_shown:
                sys.stderr.write(_CLEAR)
                sys.stderr.flush()
                _status_shown = False

    def __enter__(self) -> StatusLine:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
