"""vehicle_io.cpu_steal against fabricated /proc/stat files (and the real one where it exists)."""

from __future__ import annotations

import os

import pytest

from vehicle_io.cpu_steal import StealMonitor, read_steal_s, steal_note

HZ = os.sysconf("SC_CLK_TCK")


def _stat(path, steal_ticks: int) -> None:
    # user nice system idle iowait irq softirq steal guest guest_nice
    path.write_text(f"cpu  100 0 50 1000 3 0 2 {steal_ticks} 0 0\ncpu0 50 0 25 500 1 0 1 {steal_ticks} 0 0\n")


def test_reads_the_eighth_value_of_the_cpu_line(tmp_path):
    f = tmp_path / "stat"
    _stat(f, 250)
    assert read_steal_s(str(f)) == pytest.approx(250 / HZ)


@pytest.mark.parametrize("text", ["", "intr 1 2 3\n", "cpu 1 2 3\n", "cpu a b c d e f g h\n"])
def test_unreadable_counters_give_none(tmp_path, text):
    f = tmp_path / "stat"
    f.write_text(text)
    assert read_steal_s(str(f)) is None
    assert read_steal_s(str(tmp_path / "missing")) is None


def test_misses_are_attributed_only_when_a_period_was_stolen(tmp_path):
    f = tmp_path / "stat"
    period = 0.05
    _stat(f, 1000)
    mon = StealMonitor(period, str(f))
    mon.sample()
    ticks_per_period = period * HZ
    _stat(f, 1000 + int(0.5 * ticks_per_period))  # less than a period stolen: the loop's own miss
    mon.on_miss(1)
    assert mon.misses_in_steal == 0
    _stat(f, 1000 + int(0.5 * ticks_per_period) + int(round(3 * ticks_per_period)))  # 150 ms stolen
    mon.on_miss(2)
    assert mon.misses_in_steal == 2
    assert mon.total_s == pytest.approx((int(0.5 * ticks_per_period) + int(round(3 * ticks_per_period))) / HZ)


def test_no_counter_means_no_attribution(tmp_path):
    mon = StealMonitor(0.05, str(tmp_path / "missing"))
    mon.sample()
    mon.on_miss(3)
    assert mon.misses_in_steal == 0 and mon.total_s is None


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="no /proc/stat on this system")
def test_the_real_counter_is_monotonic():
    a = read_steal_s()
    b = read_steal_s()
    assert a is not None and b is not None and b >= a >= 0.0


def test_after_cycle_samples_on_its_cadence_and_attributes_new_misses(tmp_path):
    f = tmp_path / "stat"
    _stat(f, 0)
    mon = StealMonitor(0.05, str(f), sample_every_cycles=3)
    mon.sample()
    big = int(round(0.2 * HZ))  # 200 ms
    _stat(f, big)
    mon.after_cycle(0)
    mon.after_cycle(0)
    assert mon.last_s == 0.0  # not sampled yet: two cycles of three
    mon.after_cycle(0)
    assert mon.last_s == pytest.approx(big / HZ)  # third cycle: sampled, no miss to attribute
    assert mon.misses_in_steal == 0
    _stat(f, 2 * big)
    mon.after_cycle(2)  # two misses reported by the rate keeper, with 200 ms stolen since
    assert mon.misses_in_steal == 2
    mon.after_cycle(2)  # the same count again: nothing new
    assert mon.misses_in_steal == 2
    assert steal_note(mon.misses_in_steal, mon.total_s) == f"2 during hypervisor steal, {2 * big / HZ:.2f} s stolen"
    assert steal_note(0, None) == ""
