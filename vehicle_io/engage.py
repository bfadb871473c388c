"""The engage state machine of the 20 Hz loop (Fig. 1's outer loop may steer only when it is safe).

Engaged only while every input is valid, the actuator is ready (or already active) and the driver
is not overriding. Any failed check disengages in the same cycle, with the failed checks as the
reason. Re-engagement needs every check passing for ``settle_s`` and an engage request (the
driver's button in the car; ``auto_engage`` for the simulator and the demo).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum


class EngageState(StrEnum):
    DISENGAGED = "disengaged"
    ENGAGED = "engaged"


@dataclass(frozen=True)
class Transition:
    t_s: float
    from_state: str
    to_state: str
    reason: str


@dataclass
class EngageMachine:
    settle_s: float = 0.3
    auto_engage: bool = True
    state: EngageState = EngageState.DISENGAGED
    transitions: list[Transition] = field(default_factory=list)
    _ok_since: float | None = None
    requested: bool = False

    def request(self, on: bool = True) -> None:
        """The driver's engage button (on) or cancel (off)."""
        self.requested = on

    @property
    def engaged(self) -> bool:
        return self.state is EngageState.ENGAGED

    def update(self, t_s: float, failures: dict[str, str]) -> Transition | None:
        """Advance with the checks that failed this cycle (name -> why; empty when all pass)."""
        if failures:
            self._ok_since = None
            if self.state is EngageState.ENGAGED:
                reason = "; ".join(f"{k}: {v}" for k, v in sorted(failures.items()))
                return self._go(t_s, EngageState.DISENGAGED, reason)
            return None
        if self._ok_since is None:
            self._ok_since = t_s
        wanted = self.auto_engage or self.requested
        if not wanted and self.state is EngageState.ENGAGED:
            return self._go(t_s, EngageState.DISENGAGED, "cancelled by the driver")
        if (self.state is EngageState.DISENGAGED and wanted and t_s - self._ok_since >= self.settle_s):
            return self._go(t_s, EngageState.ENGAGED, "all inputs valid, actuator ready")
        return None

    def _go(self, t_s: float, to: EngageState, reason: str) -> Transition:
        tr = Transition(t_s, self.state.value, to.value, reason)
        self.state = to
        self.transitions.append(tr)
        return tr
