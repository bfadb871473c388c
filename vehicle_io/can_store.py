"""Background CAN reception into a thread-safe latest-value store with per-message validity.

``CanStore`` is a python-can ``Listener``: python-can's ``Notifier`` calls it from its receive
thread, the 20 Hz loop reads it with ``get`` / ``valid`` / ``can_valid``. Other listeners (the MCAP
logger) sit on the same Notifier (``notifier.add_listener``) and see every raw frame; a
``add_frame_callback`` hook also hands each frame out with the store's verdict.

Rules (modelled on openpilot's CANParser and the AUTOSAR E2E profile 1 check + state machine):

- A frame is *accepted* only if its id is in the DBC, its length is the DBC's, its checksum is
  right, every signal lies in its DBC range and its COUNTER continues the sequence: counter =
  previous + 1 (mod 16). ``get`` returns only accepted frames; nothing else is ever used.
- A repeated counter (``counter_repeat``) or a jump (``counter_skip``) rejects that frame; it still
  becomes the reference, so the next frame that continues from it is accepted again. A frame with a
  bad checksum leaves the reference alone (its counter is not trusted), so the frame after it is
  rejected as ``counter_skip`` too: one corrupted frame costs two.
- The first frame of a message, and the first one after a timeout, starts a new sequence.
- A message is *valid* at ``now`` when its last accepted frame is at most ``timeout_cycles`` cycle
  times (GenMsgCycleTime) old and at most ``max_window_errors`` of its last ``window_frames``
  frames were rejected (a sliding window as in the E2E state machine).
- Frames of a message the node transmits itself (the stack's STEER_CMD / ACCEL_CMD) are judged and
  counted like the others but never read: no interface hands a node its own frames (see
  vehicle_io.can_bus), so one that arrives comes from a second sender, which
  ``vehicle_io.monitors.ForeignSenderMonitor`` (a frame callback) turns into a disengagement.
- ``can_valid(now)`` (all required messages valid) drops at once and comes back only after every
  required message has been seen valid at every check for ``recover_s`` seconds.

Time is the store's clock (monotonic seconds, injectable) at reception: python-can's
``msg.timestamp`` means different things on different interfaces, so it is kept for logs only.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import NamedTuple

import can

from vehicle_io.can_codec import CanCodec, DecodedFrame, SignalValue

UNKNOWN_MESSAGE = "<unknown>"
"""Key under which frames with an id outside the DBC are counted."""

STATUS_OK = "ok"
STATUS_MISSING = "missing"
STATUS_TIMEOUT = "timeout"
STATUS_ERRORS = "errors"


class Latest(NamedTuple):
    """The last accepted frame of one message (immutable; a tuple: one is made per accepted frame)."""

    name: str
    signals: Mapping[str, SignalValue]
    """Physical values in DBC units (SI); enumerations as integers (read-only)."""
    counter: int
    rx_time_s: float
    """Store clock at reception [s, monotonic]."""
    bus_timestamp_s: float
    """``msg.timestamp`` as the interface reported it (for logs; its epoch depends on the interface)."""


class RxEvent(NamedTuple):
    """One received frame and what the store made of it (handed to frame callbacks; immutable, a tuple:
    one is made per frame received)."""

    msg: can.Message
    frame: DecodedFrame
    rx_time_s: float
    reason: str | None
    """None if accepted, else the rejection reason (codec reasons, counter_skip, counter_repeat)."""


@dataclass
class _MessageState:
    cycle_time_s: float
    window: deque[bool]
    latest: Latest | None = None
    ref_counter: int | None = None
    ref_time_s: float = float("-inf")
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)


class CanStore(can.Listener):
    """Latest accepted values per message, validity per message and overall (see module docstring)."""

    def __init__(
        self,
        codec: CanCodec,
        *,
        node: str = "STACK",
        required: Iterable[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
        timeout_cycles: float = 10.0,
        window_frames: int = 10,
        max_window_errors: int = 2,
        recover_s: float = 0.2,
    ) -> None:
        """``required``: messages ``can_valid`` needs (default: those the DBC has ``node`` receive)."""
        if timeout_cycles <= 0 or recover_s < 0 or window_frames < 1 or max_window_errors < 0:
            raise ValueError("CanStore: timeout_cycles > 0, recover_s >= 0, window_frames >= 1 required")
        self.codec = codec
        self.clock = clock
        self.timeout_cycles = float(timeout_cycles)
        self.max_window_errors = int(max_window_errors)
        self.recover_s = float(recover_s)
        names = codec.received_by(node) if required is None else tuple(required)
        self.required: tuple[str, ...] = tuple(codec.spec(n).name for n in names)
        self._state = {
            n: _MessageState(codec.spec(n).cycle_time_s, deque(maxlen=int(window_frames)))
            for n in codec.message_names
        }
        self._required_states = tuple(self._state[n] for n in self.required)
        self._unknown: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._all_valid_since: float | None = None
        self._callbacks: list[Callable[[RxEvent], object]] = []
        self.callback_errors = 0
        self.last_callback_error: BaseException | None = None

    # --- reception (Notifier thread) ------------------------------------------------------------

    def on_message_received(self, msg: can.Message) -> None:
        self.feed(msg)

    def feed(self, msg: can.Message, now: float | None = None) -> str | None:
        """Take one frame received at store time ``now`` (default: the clock); return why it was rejected."""
        rx = self.clock() if now is None else float(now)
        frame = self.codec.decode(msg)
        with self._lock:
            reason = self._judge(msg, frame, rx)
        if self._callbacks:
            event = RxEvent(msg, frame, rx, reason)
            for cb in tuple(self._callbacks):
                try:
                    cb(event)
                except Exception as exc:  # noqa: BLE001 - a faulty logger must not stop reception
                    self.callback_errors += 1
                    self.last_callback_error = exc
        return reason

    def _judge(self, msg: can.Message, frame: DecodedFrame, rx: float) -> str | None:
        if frame.name is None:
            self._unknown[frame.reason or "unknown_id"] += 1
            return frame.reason
        st = self._state[frame.name]
        reason = frame.reason
        if frame.valid_checksum and frame.counter is not None:
            ref = st.ref_counter
            timed_out = rx - st.ref_time_s > self.timeout_cycles * st.cycle_time_s
            if ref is not None and not timed_out:  # else a fresh reference: no step to judge
                step = (frame.counter - ref) % self.codec.spec(frame.name).counter_modulus
                if step == 0:
                    reason = reason or "counter_repeat"
                elif step != 1:
                    reason = reason or "counter_skip"
            st.ref_counter = frame.counter
            st.ref_time_s = rx
        st.window.append(reason is None)
        if reason is not None:
            st.rejected[reason] += 1
            return reason
        st.accepted += 1
        assert frame.counter is not None  # the codec gives every frame without a counter a reason
        signals = MappingProxyType(frame.signals)
        st.latest = Latest(frame.name, signals, frame.counter, rx, float(msg.timestamp))
        return None

    # --- hooks ----------------------------------------------------------------------------------

    def add_frame_callback(self, callback: Callable[[RxEvent], object]) -> None:
        """Call ``callback(event)`` for every frame received (accepted or not), in the receive thread."""
        self._callbacks.append(callback)

    # --- reading (control loop) -----------------------------------------------------------------

    def _st(self, name: str) -> _MessageState:
        try:
            return self._state[name]
        except KeyError:
            self.codec.spec(name)  # raises the clear "unknown CAN message" error
            raise

    def get(self, name: str) -> Latest | None:
        """The last accepted frame of ``name`` (whatever its age: check ``valid``), or None."""
        with self._lock:
            return self._st(name).latest

    def get_many(self, names: Iterable[str]) -> dict[str, Latest | None]:
        """``get`` of each of ``names`` under one lock: the frames of one instant (the loop's cycle)."""
        with self._lock:
            try:
                return {name: self._state[name].latest for name in names}
            except KeyError:
                for name in names:
                    self._st(name)  # raises the clear "unknown CAN message" error
                raise

    def status(self, name: str, now: float | None = None) -> str:
        """``ok``, ``missing`` (never accepted), ``timeout`` or ``errors`` (too many rejections lately)."""
        t = self.clock() if now is None else float(now)
        with self._lock:
            return self._status(self._st(name), t)

    def _status(self, st: _MessageState, now: float) -> str:
        if st.latest is None:
            return STATUS_MISSING
        if now - st.latest.rx_time_s > self.timeout_cycles * st.cycle_time_s:
            return STATUS_TIMEOUT
        if st.window.count(False) > self.max_window_errors:
            return STATUS_ERRORS
        return STATUS_OK

    def valid(self, name: str, now: float | None = None) -> bool:
        return self.status(name, now) == STATUS_OK

    def invalid_messages(self, now: float | None = None) -> dict[str, str]:
        """Required messages that are not valid at ``now``, with their status."""
        t = self.clock() if now is None else float(now)
        with self._lock:
            out = {n: self._status(self._state[n], t) for n in self.required}
        return {n: s for n, s in out.items() if s != STATUS_OK}

    def can_valid(self, now: float | None = None) -> bool:
        """All required messages valid, with hysteresis: False at once, True after ``recover_s`` valid."""
        t = self.clock() if now is None else float(now)
        with self._lock:
            ok = True
            for st in self._required_states:
                if self._status(st, t) != STATUS_OK:
                    ok = False
                    break
            if not ok:
                self._all_valid_since = None
                return False
            if self._all_valid_since is None:
                self._all_valid_since = t
            return t - self._all_valid_since >= self.recover_s

    # --- counts for logging ---------------------------------------------------------------------

    def accepted_counts(self) -> dict[str, int]:
        with self._lock:
            return {n: st.accepted for n, st in self._state.items()}

    def rejected_counts(self) -> dict[str, dict[str, int]]:
        """Rejected frames: message name (or ``UNKNOWN_MESSAGE``) -> reason -> count."""
        with self._lock:
            out = {n: dict(st.rejected) for n, st in self._state.items() if st.rejected}
            if self._unknown:
                out[UNKNOWN_MESSAGE] = dict(self._unknown)
            return out


def start_notifier(
    bus: can.BusABC, store: CanStore, listeners: Iterable[can.Listener] = (), timeout_s: float = 0.1
) -> can.Notifier:
    """Start python-can's receive thread feeding ``store`` (and ``listeners``); ``notifier.stop()`` ends it.

    python-can allows one active Notifier per bus: further listeners join with ``notifier.add_listener``.
    """
    return can.Notifier(bus, [store, *listeners], timeout=timeout_s)
