"""The engage state machine of the 20 Hz loop (Fig. 1's outer loop may steer only when it is safe).

Engaged only while every input is valid, the actuator is ready (or already active) and the driver
is not overriding, and only after an explicit engage request. Rules:

- Any failed check disengages in the same cycle, with the failed checks as the reason.
- Engaging needs a *request* (``request``): the driver's engage button (DRIVER_INPUT on CAN, see
  ``ButtonInput``), a terminal key (``TerminalInput``) or, only where the caller asks for it
  (``auto_once``: ``latctl sim``/``demo --engage auto``), one automatic request at the start that
  waits until the car is first ready and is spent by the first engagement.
- A request is taken in the next cycle. If a check fails in that cycle, or before the checks have
  passed for ``settle_s``, it is *refused* (an event with the failing checks); otherwise it waits at
  most ``settle_s`` for the checks to settle and then engages. Nothing is queued for later: a driver
  whose request was refused presses again.
- Every disengagement (failed check, driver override, fault, safety-gate block, cancel) drops any
  pending request; requests handed in during the cycle that disengages are dropped too (they were
  made before the driver could see the disengagement). So nothing ever re-engages without a new
  request issued after the disengagement.
- ``cancel`` (the cancel button or key) disengages, or drops a pending request (the automatic one
  included).

Requests and cancels may come from other threads (the CAN receive thread, a terminal reader); they
wait in a thread-safe inbox until ``update``. Requests, refusals and cancels are kept as
``EngageEvent``\\ s for the drive log (``take_events``).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import IO

ENGAGE, CANCEL = "engage", "cancel"
_TIME_EPS_S = 1e-9  # cycle times k * 50 ms are not exact binary fractions


class EngageState(StrEnum):
    DISENGAGED = "disengaged"
    ENGAGED = "engaged"


@dataclass(frozen=True)
class Transition:
    t_s: float
    from_state: str
    to_state: str
    reason: str


@dataclass(frozen=True)
class EngageEvent:
    """A request, refusal or cancel, for the drive log's ``/events``."""

    t_s: float
    kind: str
    """engage_request, engage_refused, engage_cancel."""
    message: str
    severity: str = "info"


@dataclass
class EngageMachine:
    settle_s: float = 0.3
    """The checks must have passed this long before an engagement [s]."""
    auto_once: bool = False
    """One automatic request at the start (simulator and demo only, never ``latctl drive``)."""
    state: EngageState = EngageState.DISENGAGED
    transitions: list[Transition] = field(default_factory=list)
    events: list[EngageEvent] = field(default_factory=list)
    _ok_since: float | None = None
    _pending: tuple[float, str] | None = None
    """(time, source) of the request waiting for the checks to settle."""
    _inbox: deque = field(default_factory=deque)
    _logged: int = 0

    def __post_init__(self) -> None:
        if not self.settle_s >= 0:
            raise ValueError("EngageMachine: settle_s must be >= 0")
        self._auto = bool(self.auto_once)

    # -- inputs (any thread) ----------------------------------------------------------------------

    def request(self, t_s: float, source: str = "button") -> None:
        """An engage request made at ``t_s`` (the loop's clock) by ``source``."""
        self._inbox.append((ENGAGE, float(t_s), source))

    def cancel(self, t_s: float, source: str = "button") -> None:
        """The driver's cancel: disengage, or drop a pending request."""
        self._inbox.append((CANCEL, float(t_s), source))

    @property
    def engaged(self) -> bool:
        return self.state is EngageState.ENGAGED

    @property
    def pending(self) -> bool:
        """A request (the automatic one included) waits for the checks."""
        return self._pending is not None or self._auto

    # -- the loop ---------------------------------------------------------------------------------

    def update(self, t_s: float, failures: dict[str, str]) -> Transition | None:
        """Advance with the checks that failed this cycle (name -> why; empty when all pass)."""
        cancel: str | None = None
        requests: list[tuple[float, str]] = []
        while self._inbox:
            kind, t_req, source = self._inbox.popleft()
            if kind == CANCEL:
                cancel = source
            else:
                requests.append((t_req, source))
        if cancel is not None:
            return self._cancel(t_s, cancel, len(requests))
        if failures:
            self._ok_since = None
            why = "; ".join(f"{k}: {v}" for k, v in sorted(failures.items()))
            if self._pending is not None:
                requests.append(self._pending)
            self._pending = None
            for t_req, source in requests:
                self._event(t_s, "engage_refused", f"{source} request at {t_req:.3f} s refused: {why}", "warning")
            if self.state is EngageState.ENGAGED:
                return self._go(t_s, EngageState.DISENGAGED, why)
            return None
        if self._ok_since is None:
            self._ok_since = t_s
        for t_req, source in requests:
            if self.engaged:
                self._event(t_s, "engage_request", f"{source} request at {t_req:.3f} s: already engaged")
            elif self._pending is None:
                self._pending = (t_req, source)
                self._event(t_s, "engage_request", f"{source} request at {t_req:.3f} s")
        if self.engaged or not self.pending or t_s - self._ok_since < self.settle_s - _TIME_EPS_S:
            return None
        source = self._pending[1] if self._pending is not None else "auto"
        self._pending, self._auto = None, False
        return self._go(t_s, EngageState.ENGAGED, f"{source} request; all inputs valid, actuator ready")

    def fail(self, t_s: float, failures: dict[str, str]) -> Transition | None:
        """A failure found later in the cycle (the safety gate, the controller's output)."""
        return self.update(t_s, failures)

    def take_events(self) -> list[EngageEvent]:
        """The events since the last call (for the drive log)."""
        new = self.events[self._logged:]
        self._logged = len(self.events)
        return new

    def _cancel(self, t_s: float, source: str, n_requests: int) -> Transition | None:
        dropped = self.pending or n_requests > 0
        self._pending, self._auto = None, False
        note = "; a request in the same cycle dropped" if n_requests else ""
        if self.engaged:
            self._event(t_s, "engage_cancel", f"{source} cancel{note}")
            return self._go(t_s, EngageState.DISENGAGED, f"cancelled by the driver ({source})")
        self._event(t_s, "engage_cancel", f"{source} cancel while disengaged"
                    + ("; pending request dropped" if dropped else ""))
        return None

    def _event(self, t_s: float, kind: str, message: str, severity: str = "info") -> None:
        self.events.append(EngageEvent(float(t_s), kind, message, severity))

    def _go(self, t_s: float, to: EngageState, reason: str) -> Transition:
        tr = Transition(t_s, self.state.value, to.value, reason)
        self.state = to
        self.transitions.append(tr)
        return tr


# -- request sources ------------------------------------------------------------------------------

DRIVER_INPUT = "DRIVER_INPUT"
ENGAGE_SIGNAL, CANCEL_SIGNAL = "ENGAGE_BTN", "CANCEL_BTN"


class ButtonInput:
    """The driver's buttons of DRIVER_INPUT (dbc/latctl.dbc), fed by ``CanStore.add_frame_callback``.

    Only frames the store accepted count (checksum, counter, range). A press is a rising edge,
    0 -> 1 between two accepted frames: a button already down in the first frame (or the first after
    a timeout gap, 10 cycle times) is not a press, so a stuck button never engages. Cancel wins over
    an engage edge in the same frame.
    """

    def __init__(self, machine: EngageMachine, cycle_time_s: float, timeout_cycles: float = 10.0) -> None:
        self.machine = machine
        self._gap_s = timeout_cycles * cycle_time_s
        self._last: tuple[float, bool, bool] | None = None
        self.presses = {ENGAGE: 0, CANCEL: 0}

    def on_frame(self, event) -> None:
        if event.reason is not None or event.frame.name != DRIVER_INPUT:
            return
        sig = event.frame.signals
        t = event.rx_time_s
        engage, cancel = int(sig[ENGAGE_SIGNAL]) == 1, int(sig[CANCEL_SIGNAL]) == 1
        last, self._last = self._last, (t, engage, cancel)
        if last is None or t - last[0] > self._gap_s:
            return
        if cancel and not last[2]:
            self.presses[CANCEL] += 1
            self.machine.cancel(t, "button")
        elif engage and not last[1] and not cancel:
            self.presses[ENGAGE] += 1
            self.machine.request(t, "button")


class TerminalInput:
    """Engage keys on a terminal: a line ``e`` requests, ``c`` cancels (``latctl drive``).

    A daemon thread reads ``stream`` line by line; anything else is ignored, end of input ends it.
    """

    def __init__(self, machine: EngageMachine, stream: IO[str], clock: Callable[[], float]) -> None:
        self.machine, self.stream, self.clock = machine, stream, clock
        self.thread = threading.Thread(target=self._run, name="engage-keys", daemon=True)

    def start(self) -> TerminalInput:
        self.thread.start()
        return self

    def _run(self) -> None:
        for line in self.stream:
            key = line.strip().lower()
            if key in ("e", "engage"):
                self.machine.request(self.clock(), "terminal")
            elif key in ("c", "cancel"):
                self.machine.cancel(self.clock(), "terminal")
