"""Clocks and the absolute-deadline rate keeper of the 20 Hz loop.

``ScaledClock(rate)`` runs ``rate`` times faster than the monotonic clock (rate 1 in the car, > 1
for accelerated tests and soak runs); the loop and the simulator node share one when they run in
one process, or each make their own with the same rate when they are separate processes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

SPIN_S = 2e-4
"""``sleep_until`` spins (instead of sleeping) for the last this much of a wait [s wall]: time.sleep
overshoots by ~0.1 ms on Linux."""


@dataclass
class ScaledClock:
    """Seconds since construction, ``rate`` times faster than ``time.monotonic``.

    ``spin_s``: how much of the end of each ``sleep_until`` is spun for a start on time (``SPIN_S``
    for the 20 Hz loop's start jitter); 0: sleep only, ~0.1 ms late (the simulator node in a process
    of its own: at rate 10 its period is 1 ms of wall time, and a spin would fill most of what its
    tick leaves, a busy core the stack beside it needs)."""

    rate: float = 1.0
    _t0: float = field(default_factory=time.monotonic)
    spin_s: float = SPIN_S

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ValueError("clock rate must be > 0")
        if not self.spin_s >= 0:
            raise ValueError("clock spin_s must be >= 0")

    @classmethod
    def starting_at(cls, rate: float, zero_monotonic_s: float, spin_s: float = SPIN_S) -> ScaledClock:
        """A clock that reads 0 at ``time.monotonic() == zero_monotonic_s``: CLOCK_MONOTONIC is
        system-wide, so another process's clock with the same zero and rate reads the same."""
        return cls(rate, zero_monotonic_s, spin_s)

    @property
    def zero_monotonic_s(self) -> float:
        return self._t0

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.rate

    def sleep_until(self, t_s: float) -> None:
        """Sleep until this clock reads ``t_s`` (returns at once if that is past)."""
        spin = self.spin_s
        while True:
            remaining = (t_s - self.now()) / self.rate
            if remaining <= 0:
                return
            if not spin:
                time.sleep(remaining)
            else:  # sleep most of the way, then spin briefly
                time.sleep(remaining - spin if remaining > spin + 3e-4 else 0)


@dataclass
class RateKeeper:
    """Absolute deadlines t_k = t_0 + k*period: no drift, late cycles counted, never "caught up" in a burst.

    ``wait()`` sleeps to the next deadline and returns the start jitter (how late it woke) [s]. A
    cycle that starts after its deadline is over (jitter > period) is a deadline miss; the schedule
    then skips the missed slots instead of running them back to back.
    """

    clock: ScaledClock
    period_s: float
    start_s: float = field(init=False)
    """t_0: the clock's time at construction [s]."""
    k: int = 0
    misses: int = 0

    def __post_init__(self) -> None:
        self.start_s = self.clock.now()

    def deadline(self) -> float:
        return self.start_s + self.k * self.period_s

    def wait(self) -> float:
        target = self.deadline()
        self.clock.sleep_until(target)
        jitter = self.clock.now() - target
        if jitter > self.period_s:
            skipped = int(jitter // self.period_s)
            self.misses += skipped
            self.k += skipped
        self.k += 1
        return jitter
