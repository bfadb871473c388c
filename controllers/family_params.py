"""Typed parameters of each controller family (§4), checked once, when a Setup is made.

A Setup is made where a preset file is read (controllers.registry), where the tuner decodes a
parameter vector (sim.tuning) and where a front or selection is read back: every one of them gets
the same checks, and a bad value is one line naming the setup and the field, e.g.
``setup 'lqr-9': q1 must be a finite number > 0 (got -1)`` (the registry puts the file in front).
A controller reads its own dataclass (``Setup.family_params``) and never checks a gain again.

Each field carries its rule (``Rule``): finite, a bound, optionally a whole number. Units are those
of controllers/data/presets.toml: u_fb is the normalized feedback action of Eq. 24.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, Field, dataclass, field, fields
from typing import Any

from controllers.sampling import AHEAD_SAMPLES, CONTROL_PERIOD_S

MAX_HP = AHEAD_SAMPLES - 1
"""Longest NLMPC prediction horizon [samples]: 31, 1.55 s at T_s = 0.05 s. The prediction reads the
curvature at steps 0..h_p, and an Observation carries AHEAD_SAMPLES = 32 of them: a longer horizon
would predict on a curvature held constant. Table 3's horizons are 11-21, the tuning space 8-30
(sim.tuning), and the paper's runtime grows with h_p (§6.2: 25.3 ms at h_p = 21 of the 50 ms period).
Unbounded, h_p = 100000 asked numpy for 74.5 GiB."""

MAX_N_PID_1PS = 2.0 / CONTROL_PERIOD_S
"""Eq. 19's derivative pole 1 - N T_s is stable for 0 < N T_s < 2: N < 40 1/s at T_s = 0.05 s."""


@dataclass(frozen=True)
class Rule:
    """What a parameter value must be: a finite number within bounds (strict or not), maybe whole."""

    low: float | None = None
    low_strict: bool = False
    high: float | None = None
    high_strict: bool = False
    whole: bool = False
    why: str = ""
    """Appended to the error: the reason for the bound."""

    def holds(self, v: float) -> bool:
        if not math.isfinite(v) or (self.whole and not float(v).is_integer()):
            return False
        if self.low is not None and (v <= self.low if self.low_strict else v < self.low):
            return False
        return self.high is None or (v < self.high if self.high_strict else v <= self.high)

    def text(self) -> str:
        """E.g. 'a finite number > 0', 'a whole number in 1..31', 'a finite number in (0, 40)'."""
        what = "a whole number" if self.whole else "a finite number"
        lo, hi = self.low, self.high
        if self.whole and lo is not None and hi is not None and not (self.low_strict or self.high_strict):
            return f"{what} in {lo:g}..{hi:g}"
        if lo is not None and hi is not None:
            return f"{what} in {'(' if self.low_strict else '['}{lo:g}, {hi:g}{')' if self.high_strict else ']'}"
        if lo is not None:
            return f"{what} {'>' if self.low_strict else '>='} {lo:g}"
        if hi is not None:
            return f"{what} {'<' if self.high_strict else '<='} {hi:g}"
        return what


def _param(rule: Rule, default: Any = MISSING) -> Any:
    return field(default=default, metadata={"rule": rule})


FINITE = Rule()
POSITIVE = Rule(low=0.0, low_strict=True)
NON_NEGATIVE = Rule(low=0.0)
FILTER_C = Rule(low=0.5, low_strict=True, why="the filtered derivative's pole (C-1)/C is stable for C > 0.5 (Eq. 15)")
MFC_FILTER_C = 1.5
"""C of Eq. 15, fixed by design in §4.2."""


@dataclass(frozen=True, kw_only=True)
class PParams:
    """The foundation's proportional baseline: u_fb = -kp y1, y1 the preview-point lateral error."""

    kp: float = _param(FINITE)
    """Gain [1/m] (any sign: a negative one is the robustness tests' unstable case)."""


@dataclass(frozen=True, kw_only=True)
class LQRParams:
    """LQR of §4.1: Q = diag(q1..q4) of Eq. 9 on the state [e_y, de_y/dt, e_psi, de_psi/dt] in SI
    units, R = 1 per rad^2 of road-wheel angle (Eq. 8); rates from Eq. 10 with C = n_lqr."""

    q1: float = _param(Rule(low=0.0, low_strict=True, why="with q1 = 0 the cost does not see the lateral "
                                                           "error (a pole at z = 1, or no DARE solution)"))
    """Weight of e_y [1/m^2]; > 0."""
    q2: float = _param(NON_NEGATIVE)
    """Weight of de_y/dt [1/(m/s)^2]; >= 0 (Q positive semi-definite for the DARE)."""
    q3: float = _param(NON_NEGATIVE)
    """Weight of e_psi [1/rad^2]; >= 0."""
    q4: float = _param(NON_NEGATIVE)
    """Weight of de_psi/dt [1/(rad/s)^2]; >= 0."""
    n_lqr: float = _param(FILTER_C)
    """C of Eq. 10's filtered derivative (dimensionless; 1 = backward difference)."""


@dataclass(frozen=True, kw_only=True)
class IPDParams:
    """What MFC and SAMFC share: the second-order iPD of Eqs. 16/18 on y1 = e_y at the preview point,
    with the ultra-local model y1'' = F + alpha u of Eq. 12."""

    kp: float = _param(NON_NEGATIVE)
    """K_p [1/s^2]; >= 0 (the error dynamics y1'' + K_d y1' + K_p y1 = 0 is then stable or marginal)."""
    kd: float = _param(NON_NEGATIVE)
    """K_d [1/s]; >= 0."""
    c: float = _param(FILTER_C, MFC_FILTER_C)
    """C of Eq. 15 (dimensionless), 1.5 by design (§4.2)."""


@dataclass(frozen=True, kw_only=True)
class MFCParams(IPDParams):
    """MFC of §4.2: a constant alpha."""

    alpha: float = _param(POSITIVE)
    """alpha of Eq. 12 [m/s^2 per unit u_fb]; > 0 (it divides the control law, Eq. 16)."""


@dataclass(frozen=True, kw_only=True)
class SAMFCParams(IPDParams):
    """SAMFC of §4.3: the speed-adaptive alpha of Eq. 17."""

    alpha0: float = _param(POSITIVE)
    """alpha below v_x0 [m/s^2 per unit u_fb]; > 0."""
    vx0_mps: float = _param(NON_NEGATIVE)
    """v_x0, the knee of alpha(v_x) [m/s]; >= 0."""
    k_alpha: float = _param(NON_NEGATIVE)
    """K_alpha, alpha's slope above v_x0 [(m/s^2 per unit u_fb) per m/s]; >= 0 (alpha stays > 0)."""


@dataclass(frozen=True, kw_only=True)
class PIDParams:
    """PID of §4.4 (Eq. 19) on e = -y1, output u_fb."""

    kp: float = _param(NON_NEGATIVE)
    """K_p [1/m]; >= 0."""
    ki: float = _param(NON_NEGATIVE, 0.0)
    """K_i [1/(m s)]; >= 0, 0 in all of Table 3."""
    kd: float = _param(NON_NEGATIVE)
    """K_d [s/m]; >= 0."""
    n_pid: float = _param(Rule(low=0.0, low_strict=True, high=MAX_N_PID_1PS, high_strict=True,
                               why=f"the derivative pole 1 - N T_s is stable for 0 < N T_s < 2 at "
                                   f"T_s = {CONTROL_PERIOD_S:g} s (Eq. 19)"))
    """N of Eq. 19's derivative filter [1/s]."""


@dataclass(frozen=True, kw_only=True)
class NLMPCParams:
    """The "NLMPC" of §4.5 (an LTV MPC): horizons of Eq. 20 and the rate weight of Eq. 23."""

    hp: int = _param(Rule(low=1, high=MAX_HP, whole=True, why=f"the Observation carries {AHEAD_SAMPLES} "
                                                                "curvature samples ahead; Table 3 uses 11-21"))
    """Prediction horizon h_p [samples of T_s]."""
    hc: int = _param(Rule(low=1, high=MAX_HP, whole=True))
    """Control horizon h_c [samples of T_s]; 1 <= h_c <= h_p."""
    w_du: float = _param(NON_NEGATIVE)
    """Eq. 23's weight on the change of u_fb per sample [per unit u_fb^2] (the square of Table 3's
    MATLAB weight, controllers/data/presets.toml)."""

    def relation_error(self) -> str | None:
        if self.hc > self.hp:
            return f"hc must be a whole number in 1..hp = {self.hp} (got {self.hc})"
        return None


FamilyParams = PParams | LQRParams | MFCParams | SAMFCParams | PIDParams | NLMPCParams
FAMILY_PARAMS: dict[str, type] = {
    "p": PParams, "lqr": LQRParams, "mfc": MFCParams, "samfc": SAMFCParams, "pid": PIDParams, "nlmpc": NLMPCParams,
}
"""Setup.kind -> its parameter dataclass."""


def _required(f: Field) -> bool:
    return f.default is MISSING


def parse_params(setup_name: str, kind: str, raw: Any) -> FamilyParams:
    """The family's dataclass of the raw values (a TOML table, a tuning vector); a one-line ValueError
    ``setup NAME: FIELD must be ... (got VALUE)`` for the first thing wrong."""
    where = f"setup {setup_name!r}"
    cls = FAMILY_PARAMS.get(kind)
    if cls is None:
        raise ValueError(f"{where}: unknown controller kind {kind!r} (one of {', '.join(FAMILY_PARAMS)})")
    if not isinstance(raw, Mapping):
        raise ValueError(f"{where}: params must be a table of numbers (got {type(raw).__name__})")
    declared = fields(cls)
    names = [f.name for f in declared]
    unknown = sorted(repr(k) for k in raw if k not in names)
    if unknown:
        raise ValueError(f"{where}: unknown field{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} "
                         f"({kind} takes {', '.join(names)})")
    missing = [f.name for f in declared if _required(f) and f.name not in raw]
    if missing:
        raise ValueError(f"{where}: {', '.join(missing)} {'is' if len(missing) == 1 else 'are'} missing ({kind} "
                         f"needs {', '.join(f.name for f in declared if _required(f))})")
    values: dict[str, float | int] = {}
    for f in declared:
        if f.name not in raw:
            continue
        v, rule = raw[f.name], f.metadata["rule"]
        if isinstance(v, bool) or not isinstance(v, int | float) or not rule.holds(v):
            why = f": {rule.why}" if rule.why else ""
            raise ValueError(f"{where}: {f.name} must be {rule.text()} (got {v!r}){why}")
        values[f.name] = int(v) if rule.whole else float(v)
    params = cls(**values)
    relation = getattr(params, "relation_error", None)
    if relation is not None and (msg := relation()) is not None:
        raise ValueError(f"{where}: {msg}")
    return params
