"""The results of a bench campaign (sim.bench) as sim.bench and sim.figures both read them: one run
per (setup, trajectory), the whole campaign, the long-form rows and the best setup of each family."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from reference.metrics import METRICS

FAMILY_ORDER = ("lqr", "mfc", "samfc", "pid", "nlmpc")
BEST_OVER = ("T1", "T2", "T3")
"""§6.2 runs all 15 setups on T1-T3 and picks each family's best for T4 from them."""
CSV_COLUMNS = ("setup", "controller", "trajectory", *METRICS, "success", "duration_s")


def family_label(kind: str) -> str:
    return kind.upper()


@dataclass
class RunData:
    """One (setup, trajectory) run, compact: float64 metrics, float32 active samples for the figures."""

    setup: str
    kind: str
    trajectory: str
    metrics: dict
    """iae_m, mle_m, m_eps, m_zeta, duration_s (float), success (bool), from SimResult.metrics()."""
    t_s: np.ndarray
    e_y_cog_m: np.ndarray
    u_fb: np.ndarray
    kappa_1pm: np.ndarray
    step_time_s: np.ndarray
    """Controller compute time of every control step [s]."""
    wall_s: float
    """Worker time of the whole run [s]."""


@dataclass
class BenchResult:
    runs: list[RunData]
    setups: list[str]
    """Setup names, grouped by family in FAMILY_ORDER (others after), given order within a family."""
    kinds: dict[str, str]
    trajectories: list[str]
    seed: int
    noise: bool
    workers: int
    wall_s: float
    info: dict = field(default_factory=dict)

    def run(self, setup: str, trajectory: str) -> RunData:
        for r in self.runs:
            if r.setup == setup and r.trajectory == trajectory:
                return r
        raise KeyError(f"no run of {setup} on {trajectory}")

    def rows(self) -> list[dict]:
        """Long-form results (CSV_COLUMNS), in table order."""
        out = []
        for s in self.setups:
            for t in self.trajectories:
                m = self.run(s, t).metrics
                out.append({"setup": s, "controller": family_label(self.kinds[s]), "trajectory": t,
                            **{k: float(m[k]) for k in METRICS}, "success": bool(m["success"]),
                            "duration_s": float(m["duration_s"])})
        return out

    def best_setups(self) -> dict[str, str]:
        return best_setups(self.rows())

    def runtime_trajectory(self) -> str:
        """The trajectory whose controller step times the report and the figure show (T1 if run)."""
        return "T1" if "T1" in self.trajectories else self.trajectories[0]


def index_rows(rows: Sequence[dict]) -> tuple[list[str], list[str], dict[str, str], dict[tuple[str, str], dict]]:
    """(setups, trajectories, setup -> family label, (setup, trajectory) -> row), in first-seen order."""
    setups, trajs, fam, cell = [], [], {}, {}
    for r in rows:
        if r["setup"] not in fam:
            setups.append(r["setup"])
            fam[r["setup"]] = r["controller"]
        if r["trajectory"] not in trajs:
            trajs.append(r["trajectory"])
        cell[r["setup"], r["trajectory"]] = r
    return setups, trajs, fam, cell


def best_setups(rows: Sequence[dict], over: Sequence[str] = BEST_OVER) -> dict[str, str]:
    """Family label -> its setup with the minimum mean IAE (successful first) over the trajectories
    ``over`` that were run, or over all trajectories if none of them was."""
    setups, trajs, fam, cell = index_rows(rows)
    trajs = [t for t in trajs if t in over] or trajs
    out: dict[str, str] = {}
    for family in dict.fromkeys(fam.values()):
        members = [s for s in setups if fam[s] == family]

        def key(s: str) -> tuple[bool, float]:
            runs = [cell[s, t] for t in trajs if (s, t) in cell]
            ok = all(r["success"] for r in runs)
            return (not ok, float(np.mean([r["iae_m"] for r in runs])))

        out[family] = min(members, key=key)
    return out
