"""Property test of the safety gate (issue #17): whatever the requests and the timestamps, no
STEER_CMD leaves the gate (``check`` returns None) with an angle beyond the hard bound, with ENABLE=1
while not engaged, or, with ENABLE=1, moving faster than the hard rate bound relative to the last
ENABLE=1 frame that left.

Requests: angles finite, huge, +-inf and NaN (a non-finite value cannot be encoded: the codec
refuses it, also with ``clip=True``, so no frame exists; a huge one is clamped to the DBC range's
edge), or steps from the previous request; enable bits, engaged flags, measured angles and speeds
(NaN included); timestamps jittered, repeated, backwards and NaN; the gate's limits from the shipped
vehicle, from an absurd one (100 rad, 1000 rad/s) or any GateLimits at all. Two explicit examples
pin the holes the random search reaches only rarely.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from controllers.vehicle_params import default_vehicle
from vehicle_io.can_codec import CanCodec
from vehicle_io.safety_gate import (
    HARD_ANGLE_MARGIN_RAD,
    HARD_MAX_SW_ANGLE_RAD,
    GateContext,
    GateLimits,
    SafetyGate,
    hard_rate_at,
)

CODEC = CanCodec()
P = default_vehicle()
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
ANGLES = st.one_of(st.floats(-9.5, 9.5), st.sampled_from([math.nan, math.inf, -math.inf, 1e9, -1e9, 9.0, -9.0,
                                                          8.3776, 8.3796, 8.381]), ANY_FLOAT)
DTS = st.one_of(st.floats(0.0, 0.12), st.sampled_from([0.0, 0.05, -0.05, -1.0, 0.025, 0.0249, math.nan]),
                st.floats(-0.2, 0.3))
LIMITS = st.one_of(
    st.just(GateLimits.for_vehicle(P)),
    st.just(GateLimits.for_vehicle(P.with_(max_steering_wheel_angle_rad=100.0, max_steering_wheel_rate_radps=1000.0))),
    st.builds(lambda a, r0, r1, m: GateLimits(a, (0.0, 20.0), (r0, r1), 3.0, 8.0, angle_margin_rad=m),
              ANY_FLOAT, ANY_FLOAT, ANY_FLOAT, ANY_FLOAT),
)
# An angle is absolute, or a step from the previous request (so that sequences ride near the rate bound).
REQUEST = st.one_of(ANGLES.map(lambda a: ("abs", a)), st.floats(-0.8, 0.8).map(lambda d: ("rel", d)),
                    st.just(("rel", 0.0)))
# The measured angle: the request itself (the loop's follow rule while disengaged) or anything.
STEP = st.tuples(REQUEST, st.booleans(), st.booleans(), DTS, st.one_of(st.none(), st.floats(-9, 9), ANY_FLOAT),
                 st.one_of(st.floats(-5.0, 60.0), ANY_FLOAT))


@settings(max_examples=500, deadline=None)
@given(LIMITS, st.lists(STEP, min_size=1, max_size=60))
# issue #17's reset of the rate history: enabled at 0 rad, an ENABLE=0 frame at 5 rad, enabled at 5 rad
@example(GateLimits.for_vehicle(P), [(("abs", 0.0), True, True, 0.05, None, 1.0),
                                     (("abs", 5.0), False, True, 0.05, None, 1.0),
                                     (("rel", 0.0), True, True, 0.05, None, 1.0)])
# the edge of the DBC range (where clip=True puts a huge request) from a vehicle asking for 100 rad
@example(GateLimits.for_vehicle(P.with_(max_steering_wheel_angle_rad=100.0)), [(("abs", 1e9), True, True, 0.05,
                                                                                None, 1.0)])
def test_no_frame_leaves_beyond_the_hard_angle_or_rate(limits, steps):
    gate = SafetyGate(CODEC, limits)
    t = 0.0
    last_enabled: tuple[float, float] | None = None
    prev = 0.0
    for k, ((how, value), enable, engaged, dt, measured, speed) in enumerate(steps):
        angle = prev + value if how == "rel" else value
        prev = angle if math.isfinite(angle) else prev
        t_frame = t + dt if math.isfinite(dt) else math.nan
        if math.isfinite(t_frame):
            t = t_frame
        try:
            msg = CODEC.encode("STEER_CMD", {"ANGLE_REQ_RAD": angle, "ENABLE": int(enable)}, k, clip=True)
        except ValueError:
            assert not math.isfinite(angle), angle  # NaN and inf have no frame; finite values are clamped
            continue
        measured = angle if measured is None else measured
        if gate.check(msg, GateContext(t_frame, engaged, measured, speed)) is not None:
            continue
        sent = float(CODEC.decode(msg).signals["ANGLE_REQ_RAD"])
        assert abs(sent) <= HARD_MAX_SW_ANGLE_RAD + HARD_ANGLE_MARGIN_RAD + 1e-12, sent
        assert math.isfinite(t_frame)
        if enable:
            assert engaged
            if last_enabled is not None:
                t0, a0 = last_enabled
                bound = hard_rate_at(speed) * max(t_frame - t0, 0.0) + HARD_ANGLE_MARGIN_RAD
                assert abs(sent - a0) <= bound + 1e-12, (sent, a0, t_frame - t0, speed)
            last_enabled = (t_frame, sent)


def test_the_hard_rate_schedule():
    assert hard_rate_at(0.0) == hard_rate_at(10.0) == pytest.approx(math.radians(500.0))
    assert hard_rate_at(40.0) == pytest.approx(0.3 * math.radians(500.0)) == hard_rate_at(80.0)
    assert hard_rate_at(25.0) == pytest.approx(0.65 * math.radians(500.0))
    assert hard_rate_at(math.nan) == pytest.approx(hard_rate_at(40.0))
