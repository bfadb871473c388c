"""The benchmark of §6.2 in simulation: every setup in closed loop on the nominal vehicle, Table 4 and a report.

One job = one (setup, trajectory) pair run by ``sim.closed_loop.simulate`` with the same seed, so every
setup meets the same sensor-noise realization on a trajectory (common random numbers: differences
between setups are the controllers', not the noise draws'), and a setup's numbers do not depend on
which other setups are benchmarked with it. Batching all setups of a trajectory in one vehicle batch
(``simulate_groups``) costs ~35 % less CPU for the cheap families but gives each setup its own noise
draws and ties results to the selection (measured figures in the lead's report). Jobs run in a
process pool, longest first (LPT) so the MPC runs do not end up alone at the tail.

Workers send back only what the table and the figures need: metrics computed in float64 in the worker,
and the active samples of t, e_y (CoG), u_fb and kappa plus the per-step controller time as float32.

Choices the paper leaves open, made here:
- "best setup" of a family (Figs. 8-13): the one with the minimum mean IAE over T1-T3, the runs
  §6.2 makes with all 15 setups (the paper picks the minimum IAE on its Pareto front; on our
  simulated vehicle the ordering can differ, so it is measured). T4 does not vote: the paper runs
  only the best setups there. A setup that failed one of those runs is chosen only if all of its
  family did. Without any of T1-T3 in the bench, all benchmarked trajectories vote.
- Table 4: means per family and per setup are plain means of the shown values; a failed run (§5.3
  criterion) is marked with a dagger, and neither it nor a mean that contains it is a bold candidate.
"""

from __future__ import annotations

import csv
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.interface import Setup
from controllers.registry import load_setups
from controllers.vehicle_params import default_vehicle
from reference.criteria import WORK_ZONE
from reference.metrics import METRIC_LABELS, METRICS
from reference.trajectories import get_trajectory
from sim.bench_results import (
    CSV_COLUMNS,
    FAMILY_ORDER,
    BenchResult,
    RunData,
    index_rows,
)
from sim.closed_loop import simulate
from sim.sensors import SensorConfig

TABLE3_SETUPS = tuple(f"{kind}-{i}" for kind in ("lqr", "mfc", "samfc", "pid", "nlmpc") for i in (1, 2, 3))
"""The 15 setups of Table 3, in the paper's order."""
DEFAULT_TRAJECTORIES = ("T1", "T2", "T3", "T4")
MPC_COST_FACTOR = 4.0
"""Rough CPU cost of an nlmpc run relative to the other families (measured: ~7-9 s vs ~2 s on T3)."""


# ---- input ---------------------------------------------------------------------------------------


def resolve_setups(spec: str, extra_presets: Iterable[str | Path] = ()) -> list[Setup]:
    """Setups named by ``spec``: "all" (the 15 of Table 3, or every preset if some are missing) or
    a comma-separated list of names. Extra preset files override/add shipped setups."""
    known = load_setups()
    for p in extra_presets:
        try:
            known.update(load_setups(p))
        except OSError as exc:
            raise ValueError(f"presets file {p}: {exc.strerror or exc}") from None
    if spec.strip().lower() == "all":
        names = list(TABLE3_SETUPS) if all(n in known for n in TABLE3_SETUPS) else list(known)
    else:
        names = [n.strip() for n in spec.split(",") if n.strip()]
        if not names:
            raise ValueError("--setups: no setup named")
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ValueError(f"unknown setup(s) {', '.join(unknown)}; known: {', '.join(known)}")
    if len(set(names)) != len(names):
        raise ValueError(f"--setups: a setup is named twice in {spec!r}")
    return [known[n] for n in names]


def resolve_trajectories(spec: str | Sequence[str]) -> list[str]:
    """Trajectory specs (T1..T6 or path CSVs), checked by loading each once here."""
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    if not items:
        raise ValueError("--trajectories: no trajectory named")
    names = []
    for item in items:
        try:
            names.append(get_trajectory(item).name)
        except FileNotFoundError:
            raise ValueError(f"trajectory file {item!r} not found") from None
    if len(set(names)) != len(names):
        raise ValueError(f"--trajectories: a trajectory is named twice in {items}")
    return items


def prepare_out_dir(out: str | Path) -> Path:
    """Create ``out`` and check it is writable, before any simulation runs."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-test-"):
            pass
    except OSError as exc:
        raise ValueError(f"output directory {str(out)!r} is not writable: {exc.strerror or exc}") from None
    return out


# ---- jobs ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    setup: Setup
    trajectory: str
    """T1..T6 or a path CSV (rebuilt in the worker: cheaper to pickle than the path arrays)."""
    seed: int
    noise: bool
    ideal: bool = False
    """The ideal plant (every real-car effect off, docs/plant.md)."""


def run_job(job: Job) -> RunData:
    """Worker entry point: one closed-loop run on the nominal vehicle."""
    t0 = time.perf_counter()
    traj = get_trajectory(job.trajectory)
    res = simulate(traj, job.setup, vehicle=default_vehicle(job.ideal), seed=job.seed,
                   sensors=SensorConfig(enabled=job.noise))
    m = res.active[:, 0]

    def f32(name: str) -> np.ndarray:
        return np.ascontiguousarray(getattr(res, name)[m, 0], dtype=np.float32)

    return RunData(
        setup=job.setup.name, kind=job.setup.kind, trajectory=traj.name, metrics=res.metrics()[0],
        t_s=np.asarray(res.t_s[m], dtype=np.float32), e_y_cog_m=f32("e_y_cog_m"), u_fb=f32("u_fb"),
        kappa_1pm=f32("kappa_1pm"), step_time_s=np.asarray(res.step_time_s[job.setup.name], dtype=np.float32),
        wall_s=time.perf_counter() - t0,
    )


def _job_cost(job: Job, durations: dict[str, float]) -> float:
    return durations[job.trajectory] * (MPC_COST_FACTOR if job.setup.kind == "nlmpc" else 1.0)


def order_setups(setups: Sequence[Setup]) -> list[Setup]:
    rank = {k: i for i, k in enumerate(FAMILY_ORDER)}
    return sorted(setups, key=lambda s: rank.get(s.kind, len(rank)))  # stable: given order within a family


def run_bench(
    setups: Sequence[Setup],
    trajectories: Sequence[str],
    *,
    seed: int = 0,
    noise: bool = True,
    workers: int | None = None,
    progress: bool = True,
    ideal: bool = False,
) -> BenchResult:
    """Run every setup on every trajectory, in parallel over ``workers`` processes (default: all cores)."""
    from tqdm import tqdm

    workers = int(workers) if workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ValueError("--workers must be >= 1")
    setups = order_setups(setups)
    traj_names = {spec: get_trajectory(spec).name for spec in trajectories}
    durations = {spec: get_trajectory(spec).duration_s for spec in trajectories}
    jobs = [Job(s, t, seed, noise, ideal) for s in setups for t in trajectories]
    jobs.sort(key=lambda j: -_job_cost(j, durations))
    load_before = _loadavg()
    t0 = time.perf_counter()
    runs: list[RunData] = []
    bar = tqdm(total=len(jobs), file=sys.stderr, unit="run", desc="bench", disable=not progress, dynamic_ncols=True)
    try:
        if workers == 1:
            for job in jobs:
                runs.append(run_job(job))
                bar.set_postfix_str(f"{job.setup.name} {traj_names[job.trajectory]}", refresh=False)
                bar.update()
        else:
            with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
                pending: set[Future] = {pool.submit(run_job, job) for job in jobs}
                try:
                    while pending:
                        done, pending = wait(pending, return_when=FIRST_COMPLETED)
                        for fut in done:
                            r = fut.result()
                            runs.append(r)
                            bar.set_postfix_str(f"{r.setup} {r.trajectory}", refresh=False)
                            bar.update()
                except BaseException:
                    for fut in pending:
                        fut.cancel()
                    raise
    finally:
        bar.close()
    return BenchResult(
        runs=runs, setups=[s.name for s in setups], kinds={s.name: s.kind for s in setups},
        trajectories=[traj_names[t] for t in trajectories], seed=seed, noise=noise, workers=workers,
        wall_s=time.perf_counter() - t0,
        info={"load average (1 min) before / after": f"{load_before} / {_loadavg()}",
              "plant": "ideal (--ideal)" if ideal else "realistic (docs/plant.md)"},
    )


def _loadavg() -> str:
    """The 1-minute load average: the runtimes and wall time only mean something next to it."""
    try:
        return f"{os.getloadavg()[0]:.2f}"
    except OSError:
        return "n/a"


# ---- tables --------------------------------------------------------------------------------------


def write_csv(rows: Sequence[dict], path: Path) -> None:
    """results.csv: floats written with repr, so they read back bit-identical."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(r[k]) if isinstance(r[k], float) else r[k]) for k in CSV_COLUMNS})


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k in (*METRICS, "duration_s"):
            r[k] = float(r[k])
        r["success"] = r["success"] == "True"
    return rows


@dataclass
class _Cell:
    value: float
    valid: bool  # from successful runs only: a candidate for bold

    def text(self, bold: bool) -> str:
        if not math.isfinite(self.value):
            return "—"
        s = f"{self.value:.3f}" + ("" if self.valid else "†")
        return f"**{s}**" if bold else s


def table4_markdown(rows: Sequence[dict]) -> str:
    """Table 4 of §6.2 as Markdown from long-form rows (``BenchResult.rows()`` or ``read_csv``).

    Rows: setups grouped by family, each family followed by its mean row; columns: IAE, MLE, M_eps,
    M_zeta per trajectory, then their means over the trajectories. Bold: the minimum of each column
    among the setup rows, and separately among the mean rows.
    """
    setups, trajs, fam, cell = index_rows(rows)
    groups = [t for t in trajs] + ["Mean"]
    cols = [(g, m) for g in groups for m in METRICS]

    def setup_cells(s: str) -> list[_Cell]:
        out = []
        per_traj = {}
        for t in trajs:
            r = cell.get((s, t))
            per_traj[t] = r
        for g, m in cols:
            if g == "Mean":
                rs = [r for r in (per_traj[t] for t in trajs) if r is not None]
                out.append(_Cell(float(np.mean([r[m] for r in rs])) if rs else math.nan,
                                 bool(rs) and all(r["success"] for r in rs)))
            else:
                r = per_traj[g]
                out.append(_Cell(r[m], r["success"]) if r is not None else _Cell(math.nan, False))
        return out

    families = list(dict.fromkeys(fam.values()))
    body: list[tuple[str, list[_Cell], bool]] = []  # (label, cells, is_mean_row)
    for family in families:
        members = [s for s in setups if fam[s] == family]
        member_cells = [setup_cells(s) for s in members]
        body += [(s, c, False) for s, c in zip(members, member_cells, strict=True)]
        mean = [_Cell(float(np.mean([mc[j].value for mc in member_cells])), all(mc[j].valid for mc in member_cells))
                for j in range(len(cols))]
        body.append((f"{family} mean", mean, True))

    def minima(is_mean: bool) -> list[float]:
        out = []
        for j in range(len(cols)):
            vals = [c[j].value for _, c, m in body if m == is_mean and c[j].valid and math.isfinite(c[j].value)]
            out.append(min(vals) if vals else math.nan)
        return out

    mins = {False: minima(False), True: minima(True)}
    header = "| Setup | " + " | ".join(f"{g} {METRIC_LABELS[m]}" for g, m in cols) + " |"
    lines = [header, "|---|" + "---:|" * len(cols)]
    for label, cells, is_mean in body:
        texts = [c.text(c.valid and c.value == mins[is_mean][j]) for j, c in enumerate(cells)]
        name = f"*{label}*" if is_mean else label
        lines.append(f"| {name} | " + " | ".join(texts) + " |")
    notes = [
        "",
        "IAE and MLE in m (CoG lateral error), M_eps and M_zeta dimensionless (§5.1.3). Bold: minimum of "
        "the column among the setups and, separately, among the family mean rows (italic).",
    ]
    if any(not r["success"] for r in rows):
        notes.append("† the run failed the §5.3 criterion (end not reached or |e_y| >= 3 m): its metrics cover "
                     "only the driven part, and it is no candidate for bold.")
    return "\n".join(lines + notes) + "\n"


def work_zone_violations(rows: Sequence[dict], trajectories: Iterable[str] | None = None) -> list[dict]:
    """Runs outside the §5.2 work zone (IAE < 0.35 m, M_eps < 0.25, M_zeta < 0.7), one dict per excess."""
    keep = set(trajectories) if trajectories is not None else None
    out = []
    for r in rows:
        if keep is not None and r["trajectory"] not in keep:
            continue
        for m, limit in WORK_ZONE.items():
            if not r[m] < limit:
                out.append({"setup": r["setup"], "trajectory": r["trajectory"], "metric": m, "value": r[m],
                            "limit": limit})
        if not r["success"]:
            out.append({"setup": r["setup"], "trajectory": r["trajectory"], "metric": "success", "value": 0.0,
                        "limit": 1.0})
    return out


# ---- report --------------------------------------------------------------------------------------


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _version(module: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(module)
    except metadata.PackageNotFoundError:
        return "not installed"


def _git_describe() -> str:
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def environment_info() -> dict[str, str]:
    return {
        "platform": platform.platform(),
        "cpu": _cpu_model(),
        "cores": str(os.cpu_count()),
        "python": platform.python_version(),
        **{m: _version(m) for m in ("numpy", "scipy", "osqp", "control", "matplotlib")},
        "latctl commit": _git_describe(),
    }


def runtime_stats(result: BenchResult, trajectory: str) -> list[dict]:
    """Per-step controller runtime of each setup on one trajectory [ms] (Fig. 14)."""
    out = []
    for s in result.setups:
        ms = result.run(s, trajectory).step_time_s.astype(np.float64) * 1e3
        out.append({"setup": s, "mean_ms": float(ms.mean()), "std_ms": float(ms.std()),
                    "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())})
    return out


def report_markdown(result: BenchResult, figures: Sequence[tuple[str, str]], command_line: str) -> str:
    """report.md: links to the table and figures, environment, seed, command, wall time, checks."""
    rows = result.rows()
    info = {**environment_info(), **result.info}
    lines = [
        "# latctl bench: lateral controllers in the closed-loop simulation",
        "",
        f"{len(result.setups)} setups x {len(result.trajectories)} trajectories "
        f"({', '.join(result.trajectories)}) on the nominal simulated vehicle "
        f"({result.info.get('plant', 'realistic')} plant), sensor noise "
        f"{'on' if result.noise else 'off'}, seed {result.seed}: {len(result.runs)} runs in "
        f"{result.wall_s:.1f} s wall time on {result.workers} worker process(es).",
        "",
        "- Table 4 (§6.2): [table4.md](table4.md); long form: [results.csv](results.csv)",
    ]
    lines += [f"- {title}: [{file}]({file})" for title, file in figures]
    lines += ["", "## Environment", "", f"- command: `{command_line}`"]
    lines += [f"- {k}: {v}" for k, v in info.items()]
    lines += ["", "## Best setup of each family (minimum mean IAE over T1-T3)", ""]
    lines += [f"- {fam}: {s}" for fam, s in result.best_setups().items()]
    lines += ["", "## §5.2 work zone (IAE < 0.35 m, M_eps < 0.25, M_zeta < 0.7)", ""]
    viol = work_zone_violations(rows)
    if not viol:
        lines.append("Every run is inside the work zone.")
    else:
        lines += ["| Setup | Trajectory | Metric | Value | Limit |", "|---|---|---|---:|---:|"]
        lines += [f"| {v['setup']} | {v['trajectory']} | {METRIC_LABELS.get(v['metric'], v['metric'])} | "
                  f"{v['value']:.3f} | {v['limit']:g} |" for v in viol]
    rt = result.runtime_trajectory()
    lines += ["", f"## Controller runtime per step on {rt} (Fig. 14)", "",
              "Measured with the worker processes sharing the machine's cores, so indicative only.", "",
              "| Setup | mean ms | std ms | p99 ms | max ms |", "|---|---:|---:|---:|---:|"]
    lines += [f"| {r['setup']} | {r['mean_ms']:.3f} | {r['std_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_ms']:.3f} |"
              for r in runtime_stats(result, rt)]
    return "\n".join(lines) + "\n"


def write_outputs(result: BenchResult, out: Path, command_line: str, figures: bool = True) -> dict[str, Path]:
    """results.csv, table4.md, the figures and report.md into ``out``; returns name -> path."""
    out = Path(out)
    rows = result.rows()
    paths = {"results.csv": out / "results.csv", "table4.md": out / "table4.md", "report.md": out / "report.md"}
    write_csv(rows, paths["results.csv"])
    paths["table4.md"].write_text(table4_markdown(rows))
    figs: list[tuple[str, str]] = []
    if figures:
        from sim.figures import write_figures

        figs = write_figures(result, out)
        paths.update({f: out / f for _, f in figs})
    paths["report.md"].write_text(report_markdown(result, figs, command_line))
    return paths


def bench(
    setups: str = "all",
    trajectories: str | Sequence[str] = DEFAULT_TRAJECTORIES,
    out: str | Path = "out/bench",
    *,
    seed: int = 0,
    workers: int | None = None,
    noise: bool = True,
    presets: Iterable[str | Path] = (),
    command_line: str = "",
    progress: bool = True,
    figures: bool = True,
    ideal: bool = False,
) -> tuple[BenchResult, dict[str, Path]]:
    """Validate the input, run the campaign, write everything. All bad input fails before any run."""
    chosen = resolve_setups(setups, presets)
    trajs = resolve_trajectories(trajectories)
    out_dir = prepare_out_dir(out)
    if workers is not None and workers < 1:
        raise ValueError("--workers must be >= 1")
    result = run_bench(chosen, trajs, seed=seed, noise=noise, workers=workers, progress=progress, ideal=ideal)
    return result, write_outputs(result, out_dir, command_line or "latctl bench", figures=figures)
