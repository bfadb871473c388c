"""The simulated safety driver of long unattended runs (SimulatorNode ``reengage_after_s``, used by the
soak): the stack never re-engages by itself (issue #17), so a soak's car carries a driver who presses
the DRIVER_INPUT engage button a fixed delay after the steering is seen out of ACTIVE (at the start,
after a release), and again as long after each press while it stays out. The node runs on an
instant clock against scripted stack commands (tests/sim/test_faults.py), so times are exact to the
node's 10 ms tick."""

from __future__ import annotations

import numpy as np
import pytest

from sim.steering_ecu import SteerMode
from tests.sim.test_faults import CODEC, run_node

DELAY_S = 0.5
TICK_S = 0.01


def _engage_press_starts(bus) -> np.ndarray:
    """Times of the DRIVER_INPUT frames where ENGAGE_BTN goes from released to pressed."""
    out, prev = [], 0
    for t, msg in bus.of("DRIVER_INPUT"):
        down = int(CODEC.decode(msg).signals["ENGAGE_BTN"])
        if down and not prev:
            out.append(t)
        prev = down
    return np.array(out)


def test_the_safety_driver_presses_after_each_release_and_repeats_until_the_stack_steers():
    # The scripted stack keeps ENABLE=1 through the override, so the EPS is never re-armed (it needs
    # an ENABLE 0 -> 1 edge): the driver's press comes DELAY_S after the release and every DELAY_S after.
    node, bus, _ = run_node(["override@1s+0.3s"], duration=3.0, reengage_after_s=DELAY_S)
    modes = np.array(node.truth().steer_mode)
    t = node.truth().t_s
    release = t[np.flatnonzero((modes[:-1] == SteerMode.ACTIVE) & (modes[1:] != SteerMode.ACTIVE))[0] + 1]
    assert release == pytest.approx(1.0, abs=TICK_S)
    presses = _engage_press_starts(bus)
    period = CODEC.spec("DRIVER_INPUT").cycle_time_s  # the button is seen in the next DRIVER_INPUT frame
    expected = release + DELAY_S * np.arange(1, 10)
    expected = expected[expected < 3.0 - period]  # the node's last tick is 2.99 s
    assert len(presses) == len(expected) == node.reengage_presses
    assert np.all((presses >= expected - 1e-9) & (presses <= expected + period + 1e-9)), (presses, expected)


def test_no_press_while_the_steering_is_active_and_none_without_the_driver():
    node, bus, _ = run_node([], duration=2.0, reengage_after_s=DELAY_S)
    assert node.reengage_presses == 0 and len(_engage_press_starts(bus)) == 0
    node, bus, _ = run_node(["override@1s+0.3s"], duration=3.0)
    assert node.reengage_presses == 0 and len(_engage_press_starts(bus)) == 0


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_delay_is_one_line(bad):
    with pytest.raises(ValueError, match="re-engage delay"):
        run_node([], duration=0.1, reengage_after_s=bad)


def test_a_stack_that_never_steers_gets_a_press_every_delay_from_the_start():
    node, bus, _ = run_node([], duration=2.0, script=[], reengage_after_s=DELAY_S)
    expected = DELAY_S * np.arange(1, 4)  # 0.5, 1.0, 1.5 (the last tick is 1.99 s)
    presses = _engage_press_starts(bus)
    period = CODEC.spec("DRIVER_INPUT").cycle_time_s
    assert node.reengage_presses == len(expected) == len(presses)
    assert np.all((presses >= expected - 1e-9) & (presses <= expected + period + 1e-9)), presses
