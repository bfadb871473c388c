"""The engage machine (vehicle_io.engage): engagement only on a request, never again after any kind
of disengagement without a new one; the automatic request of the simulator once; the DRIVER_INPUT
buttons as rising edges of accepted frames; terminal keys.

Times step by the loop's 50 ms; ``SETTLE_S`` is the machine's settle time, so "engages within the
settle time" means by the first cycle at least ``SETTLE_S`` after the checks started passing.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from vehicle_io.can_codec import CanCodec
from vehicle_io.can_store import CanStore
from vehicle_io.engage import ButtonInput, EngageMachine, TerminalInput

T = 0.05
SETTLE_S = 0.3
OK: dict[str, str] = {}
DISENGAGING = {
    "driver_override": {"actuator": "driver_override"},
    "actuator_fault": {"actuator": "fault"},
    "safety_gate": {"safety_gate": "rate: 9.00 rad/s above 6.98"},
    "controller_output": {"controller_output": "u_fb nan"},
    "stale_input": {"can": "IMU timeout"},
}


def _run(m: EngageMachine, t0: float, t1: float, failures=OK) -> list:
    """Cycles from t0 (inclusive) to t1 (exclusive) with the same failures; the transitions."""
    out, k = [], 0
    while (t := t0 + k * T) < t1 - 1e-9:
        if (tr := m.update(t, failures)) is not None:
            out.append(tr)
        k += 1
    return out


def _engaged_auto() -> EngageMachine:
    m = EngageMachine(settle_s=SETTLE_S, auto_once=True)
    trs = _run(m, 0.0, 1.0)
    assert [tr.to_state for tr in trs] == ["engaged"] and m.engaged
    return m


def test_no_request_no_engagement():
    m = EngageMachine(settle_s=SETTLE_S)
    assert _run(m, 0.0, 30.0) == [] and not m.engaged and not m.pending


def test_auto_engages_once_after_the_settle_time_and_waits_for_readiness():
    m = EngageMachine(settle_s=SETTLE_S, auto_once=True)
    assert _run(m, 0.0, 2.0, {"can": "STEER_STATUS missing"}) == []  # not ready: the auto request waits
    assert m.pending and m.events == []  # ... and is not refused
    trs = _run(m, 2.0, 3.0)
    assert len(trs) == 1 and trs[0].to_state == "engaged"
    assert trs[0].t_s == pytest.approx(2.0 + SETTLE_S)
    assert "auto request" in trs[0].reason and not m.pending


@pytest.mark.parametrize("kind", sorted(DISENGAGING))
def test_no_re_engagement_after_any_disengagement_without_a_new_request(kind):
    m = _engaged_auto()
    trs = _run(m, 1.0, 1.5, DISENGAGING[kind])
    key = next(iter(DISENGAGING[kind]))
    assert [tr.to_state for tr in trs] == ["disengaged"] and trs[0].reason.startswith(key), trs
    assert trs[0].t_s == pytest.approx(1.0)  # the same cycle
    assert _run(m, 1.5, 20.0) == [] and not m.engaged, "re-engaged without a request"
    m.request(20.0)
    trs = _run(m, 20.0, 21.0)
    assert [tr.to_state for tr in trs] == ["engaged"] and trs[0].t_s == pytest.approx(20.0)  # settled long ago


def test_no_re_engagement_after_a_gate_block_reported_by_fail():
    m = _engaged_auto()
    tr = m.fail(1.0, {"safety_gate": "angle: 9.000 rad beyond +-8.378"})
    assert tr == m.transitions[-1] and (tr.t_s, tr.from_state, tr.to_state) == (1.0, "engaged", "disengaged")
    assert tr.reason == "safety_gate: angle: 9.000 rad beyond +-8.378"
    assert _run(m, 1.05, 10.0) == []


def test_no_re_engagement_after_a_cancel():
    m = _engaged_auto()
    m.cancel(1.0)
    trs = _run(m, 1.0, 10.0)
    assert [(tr.t_s, tr.to_state, tr.reason) for tr in trs] == [(1.0, "disengaged", "cancelled by the driver (button)")]
    assert [(e.t_s, e.kind, e.message) for e in m.events] == [(1.0, "engage_cancel", "button cancel")]
    m.cancel(10.0)
    m.update(10.0, OK)
    assert (m.events[-1].kind, m.events[-1].message) == ("engage_cancel", "button cancel while disengaged")


def test_a_cancel_while_engaged_drops_a_request_of_the_same_cycle():
    m = _engaged_auto()
    m.request(1.0)
    m.cancel(1.0, "terminal")
    tr = m.update(1.0, OK)
    assert tr.reason == "cancelled by the driver (terminal)"
    assert m.events[-1].message == "terminal cancel; a request in the same cycle dropped"
    assert _run(m, 1.05, 5.0) == []


def test_a_request_in_the_cycle_that_disengages_is_dropped_and_logged_as_refused():
    m = _engaged_auto()
    m.request(0.99, "terminal")
    trs = _run(m, 1.0, 1.05, {"actuator": "driver_override"})
    assert trs[0].to_state == "disengaged"
    assert _run(m, 1.05, 10.0) == []
    refused = [e for e in m.events if e.kind == "engage_refused"]
    assert len(refused) == 1 and "terminal request at 0.990 s refused" in refused[0].message
    assert "driver_override" in refused[0].message and refused[0].severity == "warning"


def test_a_request_while_not_ready_is_refused_not_kept():
    m = EngageMachine(settle_s=SETTLE_S)
    m.request(1.0)
    assert _run(m, 1.0, 1.1, {"actuator": "manual", "can": "IMU timeout"}) == []
    assert [(e.t_s, e.kind, e.message) for e in m.events] == [
        (1.0, "engage_refused", "button request at 1.000 s refused: actuator: manual; can: IMU timeout")]
    assert not m.pending
    assert _run(m, 1.1, 10.0) == [], "a refused request must not engage later"


def test_a_request_before_the_checks_settled_waits_at_most_the_settle_time():
    m = EngageMachine(settle_s=SETTLE_S)
    _run(m, 0.0, 1.0, {"can": "recovering"})
    m.request(1.0)
    trs = _run(m, 1.0, 2.0)  # checks pass from 1.0 on
    assert [tr.to_state for tr in trs] == ["engaged"] and trs[0].t_s == pytest.approx(1.0 + SETTLE_S)
    assert [(e.kind, e.message, e.severity) for e in m.events] == [("engage_request", "button request at 1.000 s",
                                                                    "info")]


def test_a_pending_request_is_refused_when_a_check_fails_before_it_settles():
    m = EngageMachine(settle_s=SETTLE_S)
    _run(m, 0.0, 1.0, {"can": "recovering"})
    m.request(1.0)
    _run(m, 1.0, 1.2)
    assert m.pending
    assert _run(m, 1.2, 1.25, {"pose": "gnss_timeout"}) == []
    assert not m.pending and m.events[-1].kind == "engage_refused"
    assert _run(m, 1.25, 10.0) == []


def test_a_request_while_engaged_does_not_carry_over_a_later_disengagement():
    m = _engaged_auto()
    m.request(1.0)
    _run(m, 1.0, 1.5)
    assert (m.events[-1].kind, m.events[-1].message) == ("engage_request", "button request at 1.000 s: already engaged")
    _run(m, 1.5, 1.55, {"actuator": "driver_override"})
    assert _run(m, 1.55, 10.0) == [] and not m.engaged


def test_cancel_drops_the_automatic_request_and_a_pending_one():
    m = EngageMachine(settle_s=SETTLE_S, auto_once=True)
    m.cancel(0.0)
    assert _run(m, 0.0, 5.0) == [] and not m.pending
    m = EngageMachine(settle_s=SETTLE_S)
    _run(m, 0.0, 1.0, {"can": "recovering"})
    m.request(1.0)
    _run(m, 1.0, 1.1)
    m.cancel(1.1)
    assert _run(m, 1.1, 5.0) == []
    assert "pending request dropped" in m.events[-1].message


def test_cancel_wins_over_a_request_of_the_same_cycle():
    m = EngageMachine(settle_s=0.0)
    m.request(0.0)
    m.cancel(0.0)
    assert _run(m, 0.0, 2.0) == []
    assert m.events[-1].message == "button cancel while disengaged; pending request dropped"
    assert not m.engaged


def test_take_events_returns_each_event_once():
    m = EngageMachine(settle_s=SETTLE_S)
    m.request(0.0)
    m.update(0.0, {"can": "missing"})
    assert [e.kind for e in m.take_events()] == ["engage_refused"]
    assert m.take_events() == []


def test_settle_time_must_be_non_negative():
    with pytest.raises(ValueError, match="^EngageMachine: settle_s must be >= 0$"):
        EngageMachine(settle_s=-1.0)


# -- DRIVER_INPUT buttons ------------------------------------------------------------------------

CODEC = CanCodec()
CYCLE = CODEC.spec("DRIVER_INPUT").cycle_time_s


class _Rig:
    """A CAN store fed DRIVER_INPUT frames with a ButtonInput on it, as the loop wires them."""

    def __init__(self) -> None:
        self.machine = EngageMachine(settle_s=0.0)
        self.buttons = ButtonInput(self.machine, CYCLE)
        self.store = CanStore(CODEC, required=("DRIVER_INPUT",), clock=lambda: 0.0)
        self.store.add_frame_callback(self.buttons.on_frame)
        self.counter = 0

    def frame(self, t: float, engage: int = 0, cancel: int = 0, *, corrupt: bool = False) -> None:
        msg = CODEC.encode("DRIVER_INPUT", {"ENGAGE_BTN": engage, "CANCEL_BTN": cancel}, self.counter)
        self.counter += 1
        if corrupt:
            msg.data[7] ^= 0x01
        self.store.feed(msg, now=t)

    def inbox(self) -> list:
        return list(self.machine._inbox)


def test_a_rising_edge_of_the_engage_button_is_one_request():
    rig = _Rig()
    for k, e in enumerate([0, 0, 1, 1, 1, 0, 0]):
        rig.frame(k * CYCLE, engage=e)
    assert rig.inbox() == [("engage", pytest.approx(2 * CYCLE), "button")]
    assert rig.buttons.presses == {"engage": 1, "cancel": 0}
    for k, (e, c) in enumerate([(1, 0), (0, 1), (0, 0), (0, 1)]):
        rig.frame((7 + k) * CYCLE, engage=e, cancel=c)
    assert rig.buttons.presses == {"engage": 2, "cancel": 2} and rig.store.callback_errors == 0


def test_a_frame_exactly_one_timeout_after_the_last_still_has_a_previous_state():
    rig = _Rig()
    rig.frame(0.0)
    rig.frame(10 * CYCLE, engage=1)  # the store's timeout: 10 cycles; not yet beyond it
    assert len(rig.inbox()) == 1 and rig.store.callback_errors == 0


def test_a_button_down_in_the_first_frame_or_after_a_gap_is_not_a_press():
    rig = _Rig()
    for k in range(5):
        rig.frame(k * CYCLE, engage=1)  # stuck from the start
    assert rig.inbox() == []
    rig.frame(5 * CYCLE, engage=0)
    gap = 5 * CYCLE + 10 * CYCLE + 0.01  # longer than the message's timeout
    rig.frame(gap, engage=1)
    assert rig.inbox() == [], "the first frame after a timeout has no known previous state"
    rig.frame(gap + CYCLE, engage=0)
    rig.frame(gap + 2 * CYCLE, engage=1)
    assert len(rig.inbox()) == 1


def test_rejected_frames_never_press():
    rig = _Rig()
    rig.frame(0.0)
    rig.frame(CYCLE, engage=1, corrupt=True)  # bad checksum
    assert rig.inbox() == []
    msg = CODEC.encode("DRIVER_INPUT", {"ENGAGE_BTN": 1, "CANCEL_BTN": 0}, rig.counter + 5)  # counter jump
    rig.store.feed(msg, now=2 * CYCLE)
    assert rig.inbox() == []


def test_cancel_edge_cancels_and_wins_over_an_engage_edge_in_the_same_frame():
    rig = _Rig()
    rig.frame(0.0)
    rig.frame(CYCLE, engage=1, cancel=1)
    assert rig.inbox() == [("cancel", pytest.approx(CYCLE), "button")]
    rig.frame(2 * CYCLE, engage=1, cancel=0)  # engage was already down: no new edge
    assert len(rig.inbox()) == 1


def test_the_loop_sees_a_button_press_as_a_request_and_engages():
    rig = _Rig()
    rig.frame(0.0)
    rig.frame(CYCLE, engage=1)
    tr = rig.machine.update(0.1, OK)
    assert tr is not None and tr.to_state == "engaged" and tr.reason.startswith("button request")


def test_button_input_ignores_other_messages():
    m = EngageMachine()
    b = ButtonInput(m, CYCLE)
    event = SimpleNamespace(reason=None, frame=SimpleNamespace(name="IMU", signals={}), rx_time_s=0.0)
    b.on_frame(event)
    assert list(m._inbox) == []


# -- terminal keys -------------------------------------------------------------------------------

def test_terminal_keys_request_and_cancel():
    m = EngageMachine(settle_s=0.0)
    keys = TerminalInput(m, io.StringIO("x\nE\n\nc\nengage\nCancel\n"), clock=lambda: 7.0)
    assert keys.thread.name == "engage-keys" and keys.thread.daemon  # never keeps the process alive
    keys.start().thread.join(2.0)
    assert not keys.thread.is_alive()
    assert list(m._inbox) == [("engage", 7.0, "terminal"), ("cancel", 7.0, "terminal"),
                              ("engage", 7.0, "terminal"), ("cancel", 7.0, "terminal")]


# -- the simulated driver's presses (sim.driver_input) ------------------------------------------

def test_press_specs_parse_and_hold():
    from sim.driver_input import DEFAULT_HOLD_S, DriverButtons, parse_press

    p = parse_press("engage@3s")
    assert (p.button, p.at_s, p.hold_s) == ("engage", 3.0, DEFAULT_HOLD_S)
    assert parse_press(p.text) == p and parse_press("cancel @ 12.5 + 0.4s").hold_s == 0.4
    b = DriverButtons([p, parse_press("cancel@3.1s")])
    assert b.state(2.99) == {"ENGAGE_BTN": 0, "CANCEL_BTN": 0}
    assert b.state(3.12) == {"ENGAGE_BTN": 1, "CANCEL_BTN": 1}
    assert b.state(3.0 + DEFAULT_HOLD_S) == {"ENGAGE_BTN": 0, "CANCEL_BTN": 1}


@pytest.mark.parametrize("text, words", [("engage@", "expected BUTTON@START"), ("hoot@1s", "unknown button"),
                                         ("engage@1s+0s", "hold > 0"), ("engage@nan", "expected BUTTON@START")])
def test_bad_press_specs_are_one_line_errors(text, words):
    from sim.driver_input import parse_press

    with pytest.raises(ValueError, match=words):
        parse_press(text)


def test_the_cli_refuses_a_bad_press_in_one_line(tmp_path):
    p = subprocess.run([sys.executable, "-m", "latctl.cli", "demo", "--press", "hoot@1s", "--no-log"],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])})
    assert p.returncode == 2 and p.stderr.strip() == (
        "latctl demo: error: button press: unknown button 'hoot' (buttons: engage, cancel)")
