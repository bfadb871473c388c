"""ControlLoop.run's cycle-record sink (vehicle_io.loop.CycleSink): a list keeps every record and the
DriveResult's series are its records; DropRecords keeps none (empty series) while the drive runs its
course; a sink that returns True ends the drive after that cycle. The cycle is a stand-in that
counts its calls (the real one needs the CAN stack: tests/test_soak.py drives run with the soak's
sink end to end). A loaded machine may skip slots (RateKeeper), so the counts are compared with the
calls, not with t_max / period."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_io.clock import ScaledClock
from vehicle_io.engage import EngageMachine
from vehicle_io.loop import ControlLoop, DropRecords, LoopConfig

T_MAX_S = 0.5


class _Plan:
    s_m = np.array([0.0, 100.0])
    end_tolerance_m = 1.0


def _loop() -> ControlLoop:
    """A loop whose cycle returns a record of its time and counts its calls (``loop.calls``)."""
    import threading

    loop = ControlLoop.__new__(ControlLoop)  # run's own attributes only
    loop.cfg = LoopConfig(t_max_s=T_MAX_S)
    loop.clock = ScaledClock(10.0)  # 5 ms of wall time a cycle
    loop.stop_event = threading.Event()
    loop.plan = _Plan()
    loop.engage = EngageMachine()
    loop.deadline_misses, loop._miss_line_t = 0, -math.inf
    loop.calls = 0

    def cycle(t: float, jitter: float) -> dict:
        loop.calls += 1
        return {"t_s": t, "s_m": 10.0, "v_mps": 5.0, "engaged": True, "compute_ms": 0.1, "jitter_ms": jitter * 1e3}

    loop.cycle = cycle
    return loop


def test_a_list_keeps_every_record_and_is_the_results_series():
    kept: list[dict] = []
    loop = _loop()
    res = loop.run(kept)
    assert len(kept) == loop.calls == len(res.t_s) > 1
    assert res.t_s.tolist() == [r["t_s"] for r in kept] and res.engaged.all()
    assert kept[-1]["t_s"] - kept[0]["t_s"] > T_MAX_S - 0.01  # ended by t_max (the first cycle starts a hair late)


def test_the_default_sink_is_a_list():
    loop = _loop()
    assert len(loop.run().t_s) == loop.calls > 1


def test_drop_records_keeps_nothing_but_the_drive_still_runs_its_course():
    loop = _loop()
    res = loop.run(DropRecords())
    assert len(res.t_s) == 0 and loop.calls > 1
    assert loop.clock.now() > T_MAX_S  # it ran to t_max, not stopped at once


@pytest.mark.parametrize("stop_after", [1, 5])
def test_a_sink_that_returns_true_ends_the_drive_after_that_cycle(stop_after):
    class Stop:
        def __init__(self) -> None:
            self.seen = 0

        def append(self, record: dict) -> bool:
            self.seen += 1
            return self.seen >= stop_after

    sink, loop = Stop(), _loop()
    res = loop.run(sink)
    assert sink.seen == stop_after == loop.calls and len(res.t_s) == 0
