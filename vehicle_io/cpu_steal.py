"""CPU time the hypervisor took from this (virtual) machine: Linux's "steal" in /proc/stat.

A deadline miss on a VM is often not the loop's doing: a vCPU that the host does not schedule for
100 ms wakes no thread on time, whatever its priority. The loop samples the steal counter in its
slack and, at each miss, tells the two apart (``StealMonitor``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

PROC_STAT = "/proc/stat"


def read_steal_s(path: str = PROC_STAT) -> float | None:
    """Steal time summed over all CPUs since boot [s], or None where there is no such counter."""
    try:
        with open(path, "rb") as f:
            fields = f.readline().split()
        if fields[0] != b"cpu" or len(fields) < 9:
            return None
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


@dataclass
class StealMonitor:
    """Steal over a drive, and how many deadline misses came with at least one period of it."""

    period_s: float
    """The loop's period in wall time [s]: a miss is the host's if at least this much was stolen."""
    path: str = PROC_STAT
    sample_every_cycles: int = 20
    start_s: float | None = None
    last_s: float | None = None
    misses_in_steal: int = 0
    _available: bool = field(default=True, repr=False)
    _cycles: int = field(default=0, repr=False)
    _misses: int = field(default=0, repr=False)

    def after_cycle(self, misses: int) -> None:
        """Call in the slack after each cycle with the rate keeper's miss count so far: new misses
        are attributed at once, and the counter is read every ``sample_every_cycles`` cycles."""
        if misses > self._misses:
            self.on_miss(misses - self._misses)
            self._misses = misses
        self._cycles += 1
        if self._cycles % self.sample_every_cycles == 0:
            self.sample()

    def sample(self) -> None:
        """Read the counter (in the loop's slack, about once a second)."""
        if not self._available:
            return
        now = read_steal_s(self.path)
        if now is None:
            self._available = False
            return
        if self.start_s is None:
            self.start_s = now
        self.last_s = now

    def on_miss(self, missed: int) -> None:
        """``missed`` cycles were just skipped: attribute them to steal if at least one period of it
        accrued since the last sample (<= a second ago)."""
        before = self.last_s
        self.sample()
        if before is not None and self.last_s is not None and self.last_s - before >= self.period_s:
            self.misses_in_steal += missed

    @property
    def total_s(self) -> float | None:
        """Steal since the first sample [s] (None: no counter on this system)."""
        if self.start_s is None or self.last_s is None:
            return None
        return self.last_s - self.start_s


def steal_note(misses_in_steal: int, steal_s: float | None) -> str:
    """``"3 during hypervisor steal, 0.42 s stolen"``, or "" where the system has no steal counter."""
    if steal_s is None:
        return ""
    return f"{misses_in_steal} during hypervisor steal, {steal_s:.2f} s stolen"
