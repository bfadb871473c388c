"""Monte Carlo robustness test of §5.3: every front setup on n vehicle variants of one trajectory.

Variants: ``sim.variants.sample_variants(n, seed)`` (mass ~ N(1372, 137.2) kg, I_z ~ N(1990, 199)
kg m^2, mu ~ U(0.5, 1.17), a3 ~ N(80157, 16031) N/rad). Every setup meets the *same* n vehicles and
the same sensor-noise realization (common random numbers: success rates differ by the setups
only). The noise seed is derived from the seed (``derive_seed(seed, "robustness-noise")``), not
equal to it: the variants and the noise would otherwise read the same random stream.

A setup's n variants run as one vehicle batch (``simulate(..., variants=..., record=False)``), one
job per setup. Success (§5.3) = end reached with |e_y| < 3 m throughout (``SimResult.success``).
Results are appended to robustness.csv per finished setup; a rerun with the same arguments skips
the setups already there.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.interface import Setup
from sim.campaign import Executor, ResultLog, derive_seed, progress
from sim.tuning import OBJECTIVES, load_front, param_space, setup_from_row
from sim.variants import sample_variants
from sim.vehicle import VehicleVariants

PAPER_RUNS = 217_400
"""§5.3: 1087 front setups x 200 variants of T5."""
RESULT_FIELDS = ("trajectory", "n_variants", "n_success", "n_end_reached", "success_rate", "median_max_abs_e_y_m",
                 "wall_s")


@dataclass(frozen=True)
class RobustnessJob:
    """One setup on ``n_variants`` Monte Carlo vehicles of one trajectory."""

    point: int
    setup: Setup
    trajectory: str
    n_variants: int
    seed: int


def job_variants(job: RobustnessJob) -> VehicleVariants:
    """The Monte Carlo vehicles of a job: the same draw for every setup of a campaign."""
    return sample_variants(job.n_variants, job.seed)


def run_robustness_job(job: RobustnessJob) -> dict[str, Any]:
    """Success counts of one setup over its variants (one batched closed-loop run, no recording)."""
    from sim.closed_loop import simulate
    from sim.trajectories import get_trajectory

    t0 = time.perf_counter()
    res = simulate(get_trajectory(job.trajectory), job.setup, variants=job_variants(job),
                   seed=derive_seed(job.seed, "robustness-noise"), record=False)
    ok = res.success
    return {"point": job.point, "trajectory": job.trajectory, "n_variants": job.n_variants,
            "n_success": int(ok.sum()), "n_end_reached": int(res.end_reached.sum()),
            "success_rate": float(ok.mean()), "median_max_abs_e_y_m": float(np.median(res.max_abs_e_y_m)),
            "wall_s": time.perf_counter() - t0}


@dataclass
class RobustnessResult:
    rows: list[dict[str, Any]]
    """One per setup, sorted by point id."""
    elapsed_s: float
    computed: int
    """Setups run in this call (the others came from the CSV)."""
    runs_computed: int
    """Closed-loop runs (setups x variants) in this call."""
    files: dict[str, Path]

    @property
    def runs_per_s(self) -> float:
        """Closed-loop runs per second of wall time in this call (0 if nothing ran)."""
        return self.runs_computed / self.elapsed_s if self.runs_computed and self.elapsed_s > 0 else 0.0


def run_setups(
    setups: Sequence[tuple[int, Setup, dict[str, Any]]],
    csv_path: str | Path,
    *,
    n_variants: int = 200,
    trajectory: str = "T5",
    seed: int = 0,
    executor: Executor | None = None,
    show_progress: bool = True,
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> RobustnessResult:
    """Run (or resume) the Monte Carlo of a list of (point id, setup, extra columns) into ``csv_path``.

    ``extra`` columns (parameters, objectives) are copied into each row; rows already in the CSV
    with the same point id and extra columns are skipped.
    """
    if n_variants < 1:
        raise ValueError(f"--variants must be >= 1 (got {n_variants})")
    if seed < 0:
        raise ValueError(f"--seed must be >= 0 (got {seed})")
    from sim.trajectories import get_trajectory

    get_trajectory(trajectory)  # fail early on a bad name
    points = [p for p, _, _ in setups]
    if len(set(points)) != len(points):
        raise ValueError("robustness: setup point ids must be unique")
    extra_cols = list(setups[0][2]) if setups else []
    log = ResultLog(csv_path, ["point", *extra_cols, *RESULT_FIELDS])
    done: dict[int, dict[str, str]] = {}
    for raw in log.read():
        if raw["trajectory"] != trajectory or int(raw["n_variants"]) != n_variants:
            raise ValueError(f"{log.path} was made with other arguments (trajectory {raw['trajectory']}, "
                             f"{raw['n_variants']} variants); delete it or use --trajectory/--variants as before")
        done[int(raw["point"])] = raw
    log.start()
    rows: list[dict[str, Any] | None] = [None] * len(setups)
    jobs, slots = [], []
    for k, (point, setup, extra) in enumerate(setups):
        raw = done.get(point)
        if raw is not None:
            if any(raw[c] != _text(v) for c, v in extra.items()):
                raise ValueError(f"{log.path}: row of point {point} does not match the front; delete the file")
            rows[k] = {**extra, **_parse_result(raw)}
            continue
        jobs.append(RobustnessJob(point, setup, trajectory, n_variants, seed))
        slots.append(k)

    bar = progress(len(setups) * n_variants, f"robustness {trajectory}", initial=(len(setups) - len(jobs)) * n_variants,
                   enabled=show_progress)

    def landed(j: int, result: dict[str, Any]) -> None:
        k = slots[j]
        row = {**setups[k][2], **result}
        log.append([row])
        rows[k] = row
        bar.update(n_variants)
        if on_result is not None:
            on_result(row)

    own = executor is None
    ex = executor or Executor()
    t0 = time.perf_counter()
    try:
        if own:
            ex.__enter__()
        ex.run(run_robustness_job, jobs, landed)
    finally:
        bar.close()
        if own:
            ex.__exit__(None, None, None)
    elapsed = time.perf_counter() - t0
    assert all(r is not None for r in rows)
    out = sorted((r for r in rows if r is not None), key=lambda r: r["point"])
    return RobustnessResult(out, elapsed, len(jobs), len(jobs) * n_variants, {"csv": log.path})


def _text(v: Any) -> str:
    return repr(float(v)) if isinstance(v, float | np.floating) else str(v)


def _parse_result(raw: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {"point": int(raw["point"]), "trajectory": raw["trajectory"]}
    for k in ("n_variants", "n_success", "n_end_reached"):
        out[k] = int(raw[k])
    for k in ("success_rate", "median_max_abs_e_y_m", "wall_s"):
        out[k] = float(raw[k])
    return out


def robustness(
    front_dir: str | Path,
    *,
    n_variants: int = 200,
    trajectory: str = "T5",
    seed: int = 0,
    executor: Executor | None = None,
    show_progress: bool = True,
    figures: bool = True,
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> RobustnessResult:
    """§5.3 for every setup of DIR/front.csv; writes DIR/robustness.csv (+ robustness.png)."""
    d = Path(front_dir)
    cfg, front = load_front(d)
    if not front:
        raise ValueError(f"{d}/front.csv has no points")
    names = [p.name for p in param_space(cfg.controller)]
    setups = [(r["point"], setup_from_row(cfg.controller, {n: _text(r[n]) for n in names},
                                          f"{cfg.controller}-front-{r['point']}"),
               {**{n: r[n] for n in names}, **{k: r[k] for k in OBJECTIVES}}) for r in front]
    res = run_setups(setups, d / "robustness.csv", n_variants=n_variants, trajectory=trajectory, seed=seed,
                     executor=executor, show_progress=show_progress, on_result=on_result)
    meta = {"front": str(d), "controller": cfg.controller, "trajectory": trajectory, "n_variants": n_variants,
            "seed": seed, "setups": len(setups), "computed_in_last_call": res.computed,
            "elapsed_last_call_s": round(res.elapsed_s, 3), "runs_per_s": round(res.runs_per_s, 3)}
    (d / "robustness.json").write_text(json.dumps(meta, indent=2))
    res.files["meta"] = d / "robustness.json"
    if figures:
        from sim.tuning_figures import plot_robustness

        by_point = {r["point"]: r["success_rate"] for r in res.rows}
        res.files["figure"] = plot_robustness(front, [by_point[r["point"]] for r in front], d / "robustness.png",
                                              title=f"{cfg.controller}: Monte Carlo success on {trajectory}")
    return res


def load_success(front_dir: str | Path) -> dict[int, float]:
    """point -> success rate from DIR/robustness.csv."""
    path = Path(front_dir) / "robustness.csv"
    if not path.exists():
        raise FileNotFoundError(f"{path} not found: run `latctl robustness --front {front_dir}` first")
    from sim.campaign import read_csv

    return {int(r["point"]): float(r["success_rate"]) for r in read_csv(path)}
