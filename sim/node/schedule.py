"""The node's real-time schedule: tick k at the absolute deadline k * tick_s of the node's clock.

A tick that starts late runs at once; more than ``max_backlog_s`` behind (an overloaded machine) it
runs *unpublished* (the caller's tick is told so: it computes but sends nothing) until the node has
caught up, so a backlog never bursts onto the bus and the simulated car never slows down in time.
The compute time of every published tick (wall and CPU time of the node's thread, the sleep
excluded) is kept: catch-up ticks skip the I/O, so they would understate the cost.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from vehicle_io.clock import ScaledClock

_SCHEDULE_TOL = 1e-9  # deadlines are not exact binary fractions


class TickSchedule:
    """Runs a tick function on the deadlines of ``clock``; counts late and unpublished ticks."""

    def __init__(self, clock: ScaledClock, tick_s: float, max_backlog_s: float, keep_times: int | None = None) -> None:
        """``keep_times``: how many tick timings to keep (the latest; None: all)."""
        self.clock = clock
        self.tick_s = float(tick_s)
        self.max_backlog_s = float(max_backlog_s)
        self.times: deque[tuple[float, float]] = deque(maxlen=keep_times)
        """(wall, CPU) seconds of each published tick's compute."""
        self.late_ticks = 0
        """Ticks that started more than one period (node clock) after their deadline."""
        self.unpublished_ticks = 0
        """Ticks run without publishing (more than ``max_backlog_s`` late)."""
        self.k: int | None = None
        """The tick running or next to run (None before ``run``)."""

    def run(self, tick: Callable[[int, bool], None], stop: threading.Event, max_duration_s: float | None = None,
            finished: Callable[[int], bool] | None = None) -> None:
        """``tick(k, publish)`` from the first deadline at or after now until ``stop`` is set,
        ``max_duration_s`` of node time has passed, or ``finished(k)`` (asked with the next k) is true.
        A tick's exception propagates (``k`` tells which)."""
        clock, dt = self.clock, self.tick_s
        k = math.ceil(clock.now() / dt - _SCHEDULE_TOL)
        k_last = None if max_duration_s is None else k + round(max_duration_s / dt)
        self.k = k
        while not stop.is_set():
            deadline = k * dt
            clock.sleep_until(deadline)
            behind = clock.now() - deadline
            publish = behind <= self.max_backlog_s
            if not publish:
                self.unpublished_ticks += 1
            if behind > dt:
                self.late_ticks += 1
            w0, c0 = time.perf_counter(), time.thread_time()
            tick(k, publish)
            if publish:
                self.times.append((time.perf_counter() - w0, time.thread_time() - c0))
            k += 1
            self.k = k
            if finished is not None and finished(k):
                break
            if k_last is not None and k >= k_last:
                break

    def percentiles(self) -> tuple[int, np.ndarray, np.ndarray]:
        """(ticks timed, wall p50/p99/max [s], CPU p50/p99 [s]); NaN without a timed tick."""
        times = np.array(self.times, dtype=float).reshape(-1, 2)
        n = len(times)
        wall = np.percentile(times[:, 0], [50, 99, 100]) if n else np.full(3, math.nan)
        cpu = np.percentile(times[:, 1], [50, 99]) if n else np.full(2, math.nan)
        return n, wall, cpu
