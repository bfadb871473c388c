"""ScaledClock.sleep_until: how it waits (on a fake monotonic clock, so nothing here is timed)."""

from __future__ import annotations

import pytest

import vehicle_io.clock as clock_mod
from vehicle_io.clock import SPIN_S, ScaledClock


class _FakeTime:
    """time.monotonic / time.sleep of vehicle_io.clock: sleeping advances the clock by the request
    plus a fixed overshoot (time.sleep's on Linux); every sleep is recorded."""

    def __init__(self, overshoot_s: float) -> None:
        self.t = 100.0
        self.overshoot_s = overshoot_s
        self.sleeps: list[float] = []

    def monotonic(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += s + (self.overshoot_s if s > 0 else 1e-6)  # sleep(0): a spin step of ~1 us


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> _FakeTime:
    ft = _FakeTime(overshoot_s=5e-5)
    monkeypatch.setattr(clock_mod.time, "monotonic", ft.monotonic)
    monkeypatch.setattr(clock_mod.time, "sleep", ft.sleep)
    return ft


@pytest.mark.parametrize("rate", [1.0, 10.0])
def test_without_spin_one_sleep_of_the_whole_wait(fake: _FakeTime, rate: float) -> None:
    """spin_s = 0 (the simulator node's own process): one time.sleep of the whole remaining wall
    time, no sleep(0) steps, and it never returns early."""
    clk = ScaledClock(rate, fake.monotonic(), spin_s=0.0)
    clk.sleep_until(0.004 * rate)  # 4 ms of wall time ahead
    assert fake.sleeps == [pytest.approx(0.004)]
    assert clk.now() >= 0.004 * rate


def test_with_spin_the_last_part_is_spun(fake: _FakeTime) -> None:
    """The default (the 20 Hz loop): it sleeps to SPIN_S before the deadline, then spins in
    sleep(0) steps to it, so it wakes less than one step late instead of time.sleep's overshoot."""
    clk = ScaledClock(1.0, fake.monotonic())
    assert clk.spin_s == SPIN_S
    clk.sleep_until(0.004)
    assert fake.sleeps[0] == pytest.approx(0.004 - SPIN_S)
    assert len(fake.sleeps) > 1 and all(s == 0 for s in fake.sleeps[1:])
    assert 0 <= clk.now() - 0.004 < 2e-6


def test_a_past_deadline_returns_at_once(fake: _FakeTime) -> None:
    for spin in (0.0, SPIN_S):
        ScaledClock(2.0, fake.monotonic() - 1.0, spin_s=spin).sleep_until(1.0)
    assert fake.sleeps == []


def test_bad_spin_is_refused() -> None:
    with pytest.raises(ValueError, match="spin_s"):
        ScaledClock(1.0, spin_s=-1e-3)
