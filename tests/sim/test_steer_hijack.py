"""The ``steer_hijack`` fault (a second sender of STEER_CMD) in the simulator node, on virtual time
against a scripted stack, and the EPS's one-sender rules (sim/steering_ecu.py) against it.

Bounds: the stack's frames come every 50 ms and the second sender's every 10 ms tick; the EPS's
stream check sees the stack's next frame after the other's as a conflict (sim.steering_ecu), so the
other sender's requests can be obeyed for at most one stack cycle plus the node's tick (60 ms), in
which the wheel reference moves at most its ``rate`` times that.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim.faults import parse_fault
from sim.steering_ecu import SteerMode
from tests.sim.test_faults import CODEC, commands, run_node

START_S = 1.0
OBEYED_S = 0.05 + 0.01  # one stack cycle + one node tick


def test_steer_hijack_parses_with_its_parameters_and_refuses_bad_ones():
    spec = parse_fault("steer_hijack:angle=-4,rate=1.5@3s+2s", CODEC.message_names)
    assert spec.params == {"angle": -4.0, "rate": 1.5} and parse_fault(spec.text) == spec
    assert parse_fault("steer_hijack@1s").params == {"angle": 3.0, "rate": 2.0}
    for text, words in (("steer_hijack:rate=0@1", "> 0"), ("steer_hijack:angle=nan@1", "finite"),
                        ("steer_hijack:speed=1@1", "bad parameter")):
        with pytest.raises(ValueError, match=words):
            parse_fault(text)
    # Outside STEER_CMD's DBC range: refused by the node (one line), not clipped silently.
    with pytest.raises(ValueError, match="DBC range") as exc:
        run_node(["steer_hijack:angle=12@1s"], duration=0.1)
    assert "\n" not in str(exc.value)


@pytest.fixture(scope="module", params=[True, False], ids=["stack engaged", "stack disengaged"])
def hijacked(request):
    enable = request.param
    node, bus, _ = run_node([f"steer_hijack:angle=3,rate=2@{START_S}s+2s"], noise=False, duration=4.0,
                            script=commands(enable=enable, t1=4.0))
    return enable, node, bus


def test_the_second_sender_puts_counter_continuing_valid_enable_frames_on_the_bus(hijacked):
    _, node, bus = hijacked
    frames = bus.of("STEER_CMD")
    t = np.array([t for t, _ in frames])
    assert len(frames) == node.faults.hijack_sent == 200  # one per 10 ms tick for 2 s
    assert t.min() == pytest.approx(START_S) and t.max() < START_S + 2.0
    dec = [CODEC.decode(m) for _, m in frames]
    assert all(d.valid and d.signals["ENABLE"] == 1 for d in dec)
    # The counter continues the last one seen on the bus: the stack's (received first in its tick,
    # scripted every 50 ms from 0.105 s with counter n) or its own of the tick before.
    stack = [(np.ceil(round(t_n / 0.01, 6)) * 0.01, 0, n % 16)
             for n, t_n in enumerate(np.arange(0.105, 4.0 - 1e-9, 0.05))]
    seq = sorted(stack + [(t_h, 1, d.counter) for t_h, d in zip(t, dec, strict=True)],
                 key=lambda e: (round(e[0], 6), e[1]))
    pairs = [(seq[i - 1][2], seq[i][2]) for i in range(1, len(seq)) if seq[i][1] == 1]
    assert len(pairs) == 200 and all(c == (prev + 1) % 16 for prev, c in pairs)
    # The angle ramps at rate= from the wheel towards angle= (0.02 rad per 10 ms tick).
    a = np.array([d.signals["ANGLE_REQ_RAD"] for d in dec])
    assert abs(a[0]) <= 0.02 + 1e-3  # from the wheel (at 0: the scripted stack steers straight)
    assert np.allclose(a, np.minimum(3.0, a[0] + 0.02 * np.arange(len(a))), atol=1.5e-3)  # DBC step 0.001


def test_the_receivers_e2e_check_alone_lets_most_of_them_through(hijacked):
    """Why the EPS needs its own rule: counter and CRC are unkeyed, the other sender continues the
    counter, so the receiver's store accepts its frames and discards the stack's instead."""
    _, node, _ = hijacked
    acc, rej = node.store.accepted_counts()["STEER_CMD"], node.store.rejected_counts()["STEER_CMD"]
    # 2 s: 200 foreign frames, 40 of the stack's rejected as counter repeats/jumps.
    assert sum(rej.values()) == pytest.approx(40, abs=2) and acc >= 200


def test_the_eps_obeys_the_second_sender_for_at_most_one_stack_cycle_then_latches_a_stream_fault(hijacked):
    enable, node, _ = hijacked
    tr = node.truth()
    during = tr.t_s >= START_S + OBEYED_S
    assert not np.any(tr.steer_mode[during] == SteerMode.ACTIVE)
    assert np.all(tr.steer_mode[during] == SteerMode.FAULT)  # ends 1 s after it, but the scripted stack is gone
    assert node.eps.stream_faults == 1 and node.eps.stream_conflicts >= 39
    ref0 = tr.sw_ref_rad[tr.t_s < START_S][-1]
    assert np.max(np.abs(tr.sw_ref_rad[tr.t_s >= START_S] - ref0)) <= 2.0 * OBEYED_S + 1e-9
    if not enable:  # disengaged stack: the other sender never got the car for a whole stack cycle
        active = (tr.steer_mode == SteerMode.ACTIVE) & (tr.t_s >= START_S)
        assert active.sum() * 0.01 < 0.05
