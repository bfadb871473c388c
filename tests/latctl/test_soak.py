"""The soak machinery (latctl/soak.py) on a short drive: laps of a small closed circuit at real time,
memory sampled, the bounds evaluated from the samples, the drive log complete and its counts equal
to the loop's. The hour-long run is ``latctl soak``; its figures are measured, not asserted here.
"""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from controllers.speed_control import SpeedPlan
from latctl.soak import (
    BLOCKS_PER_CHUNK_INDEX,
    MemorySample,
    SoakConfig,
    _sample,
    log_index_blocks,
    memory_growth,
    read_rss_kb,
    run_soak,
)
from reference.trajectories import SpeedLimits, Straight, Turn, circuit, get_trajectory
from vehicle_io.mcap_read import DriveLog

pytestmark = pytest.mark.slow  # accelerated soak runs (~30 s fixture, a two-process run ~25 s)

MINI = circuit("mini", [Straight(5.0), Turn(180.0, 10.0, 5.0), Straight(10.0), Turn(180.0, 10.0, 5.0),
                        Straight(5.0)], SpeedLimits(8.0, 1.5, 2.0, 2.5))
DURATION_S, SAMPLE_S, WARMUP_S = 28.0, 4.0, 8.0


@pytest.fixture(scope="module")
def soak(tmp_path_factory):
    log = tmp_path_factory.mktemp("soak") / "soak.mcap"
    cfg = SoakConfig(duration_s=DURATION_S, rate=1.0, sample_every_s=SAMPLE_S, warmup_s=WARMUP_S, log_path=log)
    return run_soak(cfg, trajectory=MINI), log


def test_the_circuit_closes_and_its_speed_plan_never_stops():
    c1 = get_trajectory("C1")
    for tr in (c1, MINI):
        p = tr.path
        assert p.closed and p.x_m[0] == p.x_m[-1] and p.y_m[0] == p.y_m[-1]
        assert p.psi_rad[-1] - p.psi_rad[0] == pytest.approx(2 * math.pi, abs=1e-9)
        assert tr.speed_mps[0] == tr.speed_mps[-1] > 1.0  # periodic: no stop at the start line
        plan = SpeedPlan(p.s_m, tr.speed_mps, closed=True)
        s = np.linspace(0.0, 3.0 * tr.length_m, 2001)
        v = np.full_like(s, 5.0)
        v_ref, _ = plan.reference(s, v)
        want = np.maximum(np.interp(np.mod(s + 1.0 + 0.5 * v, tr.length_m), p.s_m, tr.speed_mps), 1.0)
        assert np.allclose(v_ref, want) and v_ref.min() >= 1.0
        assert not np.any(s >= plan.s_m[-1] - plan.end_tolerance_m)  # the loop's end check never fires


@pytest.mark.realtime
def test_memory_is_sampled_on_the_sim_clock(soak):
    """Samples at the first cycle, then at the first cycle at or after each k * SAMPLE_S of the sim
    clock (its zero is before the stack's start-up, so the first interval is shorter), and at the
    last cycle. A cycle starts at most the drive's worst start lateness after its slot (RateKeeper
    skips missed slots) plus one period: three cycles unless the drive was later."""
    res, _ = soak
    t = np.array([s.t_s for s in res.samples])
    assert len(res.samples) >= DURATION_S / SAMPLE_S  # every SAMPLE_S from 0, and the last cycle
    assert np.all(np.diff(t) > 0) and t[-1] - t[0] == pytest.approx(DURATION_S, abs=0.1)
    assert 0.0 <= t[0] < SAMPLE_S
    late_s = max(0.05 * 3, res.jitter_max_ms / 1e3 + 0.05)
    after_grid = t[1:-1] - SAMPLE_S * np.arange(1, len(t) - 1)
    assert np.all((after_grid >= -1e-9) & (after_grid <= late_s + 1e-9)), (t, late_s, res.deadline_misses)
    assert all(s.rss_kb > 10_000 and s.py_blocks > 10_000 for s in res.samples)
    assert all(math.isnan(s.traced_kb) for s in res.samples)  # tracemalloc off by default


@pytest.mark.realtime
def test_the_bounds_are_evaluated_from_the_samples(soak):
    res, _ = soak
    cfg = res.config
    after = [s for s in res.samples if s.t_s >= WARMUP_S - 1e-9]
    rss = [s.rss_kb for s in after]
    blocks = [s.py_blocks for s in after]
    assert res.rss_growth_mb == pytest.approx((max(rss) - rss[0]) / 1024.0)
    assert res.blocks_growth == max(blocks) - blocks[0]
    assert res.checks["rss_growth"] == (res.rss_growth_mb <= cfg.rss_growth_bound_mb)
    assert res.checks["blocks_growth"] == (res.blocks_leak <= cfg.blocks_growth_bound)
    assert res.checks["deadline_misses"] == (res.deadline_misses <= cfg.max_miss_fraction * res.cycles)
    assert res.checks["lateral_error"] == (res.mle_m <= cfg.max_lateral_error_m)
    assert res.blocks_leak == pytest.approx(res.blocks_growth - res.log_index_blocks)
    print(f"soak: RSS +{res.rss_growth_mb:.2f} MB, blocks +{res.blocks_growth:.0f} "
          f"(chunk indexes {res.log_index_blocks:.0f}), misses {res.deadline_misses}/{res.cycles}")


@pytest.mark.realtime
def test_laps_are_driven(soak):
    res, _ = soak
    assert res.laps >= 1 and res.distance_m > MINI.length_m
    assert res.engaged_cycles > 0.5 * res.cycles
    assert res.engaged_fraction >= 0.95 and res.checks["engaged"]
    assert res.mle_m < 3.0  # the success criterion of §5.3


@pytest.mark.realtime
def test_the_log_is_complete_and_its_counts_are_the_loops(soak):
    res, path = soak
    assert res.log["complete"] and res.log["dropped_total"] == 0 and res.log["counts_match"], res.log
    assert res.log["got"] == res.log["expected"]
    assert res.log["expected"]["/control/cycle"] == res.cycles
    log = DriveLog(path)
    assert log.complete
    assert len(log.columns("/control/cycle", ["t_s"])["t_s"]) == res.cycles
    assert res.checks["log_complete"]


def test_growth_and_chunk_index_accounting_on_made_up_samples():
    def s(t, wall, blocks, rss=100_000):
        return MemorySample(t, wall, rss, blocks, math.nan, math.nan, 0)

    samples = [s(0, 0, 900), s(10, 10, 1000), s(20, 20, 1300), s(30, 30, 1200)]
    assert memory_growth(samples, 10, "py_blocks") == 300
    assert math.isnan(memory_growth(samples, 30, "py_blocks"))
    # 60 chunks over 30 wall seconds: 2 per second between the first sample after warm-up and the top one.
    assert log_index_blocks(samples, 10, 60, 30.0) == BLOCKS_PER_CHUNK_INDEX * 2 * 10


def test_a_sample_reads_rss_blocks_and_tracemalloc_when_tracing():
    class Stack:
        logger = None

    started = not tracemalloc.is_tracing()
    if started:
        tracemalloc.start()
    try:
        keep = [bytearray(1000) for _ in range(1000)]
        smp = _sample(1.0, 0.0, Stack())
    finally:
        if started:
            tracemalloc.stop()
    assert smp.traced_kb >= 1000 * 1000 / 1024 and smp.traced_peak_kb >= smp.traced_kb
    assert smp.rss_kb == pytest.approx(read_rss_kb(), rel=0.2) and smp.py_blocks > 0
    del keep


def _udp_multicast_group() -> str:
    """A random administratively scoped group, so concurrent runs do not hear each other."""
    import random

    import can

    group = f"239.74.{random.randint(0, 255)}.{random.randint(1, 254)}"
    try:
        can.Bus(interface="udp_multicast", channel=group).shutdown()
    except Exception as exc:  # noqa: BLE001 - any failure means: not on this machine
        pytest.skip(f"python-can udp_multicast unavailable here: {exc}")
    return group


@pytest.mark.realtime
def test_two_process_soak_runs_the_simulator_as_a_child(tmp_path):
    log = tmp_path / "soak2.mcap"
    cfg = SoakConfig(duration_s=12.0, rate=1.0, sample_every_s=4.0, warmup_s=4.0, log_path=log,
                     interface="udp_multicast", channel=_udp_multicast_group())
    res = run_soak(cfg)
    assert abs(res.cycles - 240) <= 2
    assert res.engaged_cycles > 0.7 * res.cycles and not res.disengagements
    assert res.distance_m > 30.0  # C1 from standstill: ~60 m in 12 s, counted from the loop's own s
    # the log holds every cycle and command; the node's per-message counts are not known here
    assert res.log["complete"] and res.log["counts_match"] and res.log["sensor_frames_sent"] is None, res.log
    assert res.node_late_ticks >= 0 and len(res.samples) >= 3


@pytest.mark.parametrize("t_end", [2.0, 2.0 + 4e-10, 2.0 - 4e-10, 2.0004, 1.995])
def test_the_last_cycle_is_sampled_once(t_end):
    """A drive whose last cycle falls on a sample time (up to float rounding of the cycle times, which
    the sample keeps to the ms) ends with that one sample, not a second one at the same time; one
    that does not (1.995) gets its own."""
    from types import SimpleNamespace

    from latctl.soak import SoakConfig, SoakResult, SoakStats

    stack = SimpleNamespace(loop=SimpleNamespace(path=SimpleNamespace(length_m=100.0)), logger=None)
    cfg = SoakConfig(sample_every_s=1.0)
    res = SoakResult(cfg)
    stats = SoakStats(stack, cfg, res, 0.0, None, lambda: None)
    for t in [*np.arange(0.0, 1.99, 0.05), t_end]:
        stats.append({"t_s": float(t), "compute_ms": 0.5, "jitter_ms": 0.0, "engaged": True})
    stats.finish(SimpleNamespace(deadline_misses=0, deadline_misses_in_steal=0, cpu_steal_s=0.0, disengagements=0))
    t = [s.t_s for s in res.samples]
    assert np.all(np.diff(t) > 0), t
    assert t[:2] == [0.0, 1.0] and t[-1] == round(t_end, 3) and len(t) == 3
