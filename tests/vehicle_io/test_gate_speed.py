"""The safety gate's speed comes from the wheel speeds on CAN, never from the pose (vehicle_io.loop
rear_wheel_speed_mps): an invalid pose used to give the gate speed 0, its rate schedule's most permissive
entry. Through a virtual-time drive with a GNSS outage (the pose turns invalid and the loop
disengages), each cycle's GateContext against the node's true speed."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from controllers.registry import get_setup
from controllers.vehicle_params import default_vehicle
from latctl.virtual_time import run_virtual_time
from reference.trajectories import get_trajectory
from sim.faults import parse_fault
from vehicle_io.loop import rear_wheel_speed_mps
from vehicle_io.safety_gate import GateLimits, SafetyGate

VEH = default_vehicle()


def test_the_gate_speed_is_the_rear_wheels_mean_and_nan_without_a_frame():
    frame = SimpleNamespace(signals={"FL_MPS": 30.0, "FR_MPS": 30.0, "RL_MPS": 12.0, "RR_MPS": 13.0})
    assert rear_wheel_speed_mps(frame) == 12.5
    assert math.isnan(rear_wheel_speed_mps(None))


def test_without_a_speed_the_gate_takes_its_lowest_rate():
    from vehicle_io.can_codec import CanCodec

    gate = SafetyGate(CanCodec(), GateLimits.for_vehicle(VEH))
    assert gate.rate_at(rear_wheel_speed_mps(None)) == min(gate.rate_at(v) for v in np.linspace(0.0, 60.0, 61))
    assert gate.rate_at(rear_wheel_speed_mps(None)) < gate.rate_at(0.0)


@pytest.fixture(scope="module")
def outage_drive():
    seen: list[tuple[float, float, bool]] = []

    def on_loop(loop):
        inner = loop.gate.check

        def spy(msg, ctx):
            seen.append((ctx.t_s, ctx.speed_mps, ctx.engaged))
            return inner(msg, ctx)

        loop.gate.check = spy

    run = run_virtual_time(get_trajectory("T1"), get_setup("pid-1"), VEH, seed=1, t_max_s=6.0, on_loop=on_loop,
                           faults=[parse_fault("gnss_outage@3s")])
    return run, seen


@pytest.mark.slow
def test_an_invalid_pose_leaves_the_gate_the_cars_speed(outage_drive):
    run, seen = outage_drive
    drive = run.drive
    valid = drive.pose_valid.astype(bool)
    assert valid[:40].any() and not valid[-10:].any(), "the outage must invalidate the pose"
    ctx_t = np.array([t for t, _, _ in seen])
    ctx_v = np.array([v for _, v, _ in seen])
    true_v = np.interp(ctx_t, run.truth.t_s, run.truth.v_mps)
    invalid_t = drive.t_s[~valid & (drive.t_s > 1.0)]
    late = np.isin(np.round(ctx_t, 6), np.round(invalid_t, 6))
    assert late.sum() >= 20  # both frames of each cycle are judged
    # Not 0: the car's speed within the wheel-speed sensors' noise and the frame's age.
    assert true_v[late].max() > 2.0  # the car was moving when the pose went invalid
    np.testing.assert_allclose(ctx_v[late], true_v[late], atol=0.3)
    # While the pose is valid the gate's speed is the limiter's (the pose's), so saturated commands pass.
    valid_t = drive.t_s[valid]
    early = np.isin(np.round(ctx_t, 6), np.round(valid_t, 6))
    rec_v = np.interp(ctx_t[early], drive.t_s, drive.v_mps)
    np.testing.assert_array_equal(ctx_v[early], rec_v)
    assert not np.array([e for _, _, e in seen])[late].any()
