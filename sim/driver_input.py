"""The simulated driver's buttons: the DRIVER_INPUT frames (dbc/latctl.dbc) the simulator node sends.

A press is scheduled as ``BUTTON@START[+HOLD]`` on the node's clock: ``engage@3s`` holds the engage
button from 3 s for ``DEFAULT_HOLD_S`` (three 50 ms frames, a short human press), ``cancel@12s+0.5s``
holds cancel for 0.5 s. ``latctl sim --press SPEC`` and ``latctl demo --press SPEC`` take them
(repeatable); ``SimulatorNode.press`` schedules one from a test. ``SafetyDriver`` is the driver of an
unattended run who presses engage whenever the steering has been out of ACTIVE for a while.
"""

from __future__ import annotations

import math
import re
import threading
from collections.abc import Iterable
from dataclasses import dataclass

BUTTONS = ("engage", "cancel")
DEFAULT_HOLD_S = 0.15
_SCHEDULE_TOL_S = 1e-9  # tick times are not exact binary fractions
_PRESS_RE = re.compile(r"^\s*(\w+)\s*@\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*s?\s*"
                       r"(?:\+\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*s?)?\s*$")


@dataclass(frozen=True)
class ButtonPress:
    button: str
    """engage or cancel."""
    at_s: float
    hold_s: float = DEFAULT_HOLD_S

    def __post_init__(self) -> None:
        if self.button not in BUTTONS:
            raise ValueError(f"button press: unknown button {self.button!r} (buttons: {', '.join(BUTTONS)})")
        if not (math.isfinite(self.at_s) and self.at_s >= 0 and math.isfinite(self.hold_s) and self.hold_s > 0):
            raise ValueError(f"button press {self.button}: start >= 0 and hold > 0 seconds, both finite")

    @property
    def text(self) -> str:
        return f"{self.button}@{self.at_s:g}s+{self.hold_s:g}s"


def parse_press(text: str) -> ButtonPress:
    """``engage@3s``, ``cancel@12.5s+0.4s`` (ValueError with one line if malformed)."""
    m = _PRESS_RE.match(text)
    if not m:
        raise ValueError(f"--press {text!r}: expected BUTTON@START[+HOLD], e.g. engage@3s or cancel@12s+0.5s")
    hold = float(m.group(3)) if m.group(3) is not None else DEFAULT_HOLD_S
    return ButtonPress(m.group(1).lower(), float(m.group(2)), hold)


class DriverButtons:
    """Which buttons are down at a time, from the scheduled presses."""

    def __init__(self, presses: Iterable[ButtonPress] = ()) -> None:
        self.presses: list[ButtonPress] = list(presses)
        self._lock = threading.Lock()  # add() from any thread, state() from the node's

    def add(self, press: ButtonPress) -> None:
        with self._lock:
            self.presses.append(press)

    def state(self, t_s: float) -> dict[str, float]:
        """ENGAGE_BTN and CANCEL_BTN (1 pressed, 0 not; ints) at node time ``t_s``: a frame's signals."""
        down = {b: 0 for b in BUTTONS}
        with self._lock:
            if any(p.at_s + p.hold_s <= t_s for p in self.presses):  # over: forgotten (a soak's stay few)
                self.presses = [p for p in self.presses if p.at_s + p.hold_s > t_s]
            for p in self.presses:
                if p.at_s <= t_s < p.at_s + p.hold_s:
                    down[p.button] = 1
        return {"ENGAGE_BTN": down["engage"], "CANCEL_BTN": down["cancel"]}


class SafetyDriver:
    """Presses engage ``reengage_after_s`` after the steering is seen out of ACTIVE (at the start or
    after a release), and again as long after each press while it stays out (a refused request needs
    a new one). The stack never re-engages by itself: unattended runs (the soak) need this driver."""

    def __init__(self, buttons: DriverButtons, reengage_after_s: float) -> None:
        if not (math.isfinite(reengage_after_s) and reengage_after_s > 0):
            raise ValueError(f"re-engage delay must be a positive number of seconds, not {reengage_after_s}")
        self.buttons = buttons
        self.reengage_after_s = float(reengage_after_s)
        self.presses = 0
        """Engage presses made."""
        self._next_s: float | None = None

    def update(self, t_s: float, steering_active: bool) -> None:
        """At node time ``t_s``, seeing whether the EPS is ACTIVE (after its update of that tick)."""
        if steering_active:
            self._next_s = None
        elif self._next_s is None:
            self._next_s = t_s + self.reengage_after_s
        if self._next_s is not None and t_s >= self._next_s - _SCHEDULE_TOL_S:
            self.buttons.add(ButtonPress("engage", float(t_s)))
            self.presses += 1
            self._next_s = t_s + self.reengage_after_s


def add_press_args(parser) -> None:
    parser.add_argument("--press", action="append", default=[], metavar="BUTTON@T[+HOLD]",
                        help="the simulated driver presses a DRIVER_INPUT button: engage@3s, cancel@12s+0.5s "
                             f"(hold {DEFAULT_HOLD_S:g} s unless given; repeatable)")


def presses_from_args(args) -> list[ButtonPress]:
    return [parse_press(text) for text in getattr(args, "press", None) or ()]
