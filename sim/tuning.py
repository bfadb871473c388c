"""Fair tuning of §5.2: multi-objective search of each controller's parameters with pymoo.

Problem (Eqs. 26-27): minimize J(p) = (max_i IAE_i, max_i M_eps,i, max_i M_zeta,i) over the tuning
trajectories i (T1, T5, T6 by default) for p in the box ``PARAM_SPACES[kind]``. Every candidate runs
the closed loop on the nominal vehicle with sensor noise on and a fixed seed.

Choices the paper leaves open (it used MATLAB's paretosearch):
- Algorithm: pymoo NSGA-II (LHS start, SBX + polynomial mutation, duplicate elimination). It is
  generational, so a whole population is evaluated as one batch (one vectorized vehicle batch per
  job, jobs spread over workers); its population size is free (NSGA-III ties it to reference
  directions, SMS-EMOA is steady-state, one offspring per step); its crowding distance is
  scale-free, so objectives of different ranges and the failure penalty below do not distort it
  (NSGA-III normalizes with ideal/nadir points, which one penalized point would stretch).
  Three objectives are well within what NSGA-II handles. The reported front is the non-dominated
  set of *all* successful evaluations (the archive), not only the last population.
- Encoding: parameters that span decades (LQR q's, MFC alpha, ...) are searched in log10; the MPC
  horizons are integers (rounded by a repair, so duplicates are eliminated on the real values).
- Failure: a run that fails (§5.3 criterion: end not reached or |e_y| >= 3 m), or whose metrics are
  not finite, scores PENALTY * (2 - progress) on all three objectives of that trajectory, progress
  being the fraction of the path driven. That is >= 100, above any successful value (IAE < 3 m,
  M_eps <= 0.015*80 = 1.2, M_zeta <= 0.04*80 = 3.2 for |u_fb| <= 1), so any success dominates any
  failure, while the grading still leads the search out of failing regions.
- Budget: ``budget`` closed-loop evaluations (one parameter vector on all trajectories); the last
  generation is cut to what is left.
- Noise: the seed of a job's sensor noise is derived from (seed, trajectory) only. The noise of a
  vehicle then depends on its slot in the job's batch, and jobs are fixed chunks of ``batch``
  candidates of a generation: results depend on the arguments, never on workers or backend.
- Resume: evaluations.csv is appended per finished job; a rerun with the same arguments replays
  the optimization (deterministic given the seed) and takes each (generation, index) from the file
  when its parameter vector matches, so it continues exactly where it stopped.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from controllers.interface import Setup
from controllers.registry import make_controller
from controllers.sampling import CONTROL_PERIOD_S
from controllers.vehicle_params import default_vehicle
from reference.criteria import WORK_ZONE
from sim.campaign import Executor, ResultLog, derive_seed, progress, read_csv, write_csv

PENALTY = 100.0
"""Objective value scale of a failed run (see the module docstring)."""
OBJECTIVES = ("iae_m", "m_eps", "m_zeta")
PER_TRAJECTORY = ("iae_m", "mle_m", "m_eps", "m_zeta", "success", "progress")
DEFAULT_TRAJECTORIES = ("T1", "T5", "T6")  # §5.2


@dataclass(frozen=True)
class Param:
    """One tunable parameter: a key of Setup.params, or preview_distance_m / preview_time_s."""

    name: str
    low: float
    high: float
    scale: Literal["lin", "log", "int"]
    reason: str

    def encode_bounds(self) -> tuple[float, float]:
        return (math.log10(self.low), math.log10(self.high)) if self.scale == "log" else (self.low, self.high)

    def decode(self, x: float) -> float | int:
        if self.scale == "log":
            return float(10.0 ** x)
        if self.scale == "int":
            return int(round(x))
        return float(x)

    def encode(self, value: float) -> float:
        return math.log10(value) if self.scale == "log" else float(value)

    def parse(self, text: str) -> float | int:
        return int(text) if self.scale == "int" else float(text)


_DP0 = Param("preview_distance_m", 0.0, 4.0, "lin", "d_p0: Table 3 spans 0-2.35 m; 4 m is past the front bumper")
_TP = Param("preview_time_s", 0.0, 1.0, "lin",
            "t_p: presets 0.175 s, NLMPC 0.4 s (p-1 0.7 s); 1 s looks 28 m ahead at T5's top speed, cutting corners")

# One table of bounds, each bracketing Table 3 (units as in controllers/data/presets.toml).
PARAM_SPACES: dict[str, tuple[Param, ...]] = {
    "lqr": (
        Param("q1", 1e-5, 1e-1, "log", "Q weight of e_y [1/m^2]: Table 3 1e-3..2e-3, two decades each side"),
        Param("q2", 1e-6, 1e-2, "log", "Q weight of de_y/dt: Table 3 2e-4, two decades each side"),
        Param("q3", 1e-5, 1e-1, "log", "Q weight of e_psi [1/rad^2]: Table 3 1e-3, two decades each side"),
        Param("q4", 1e-6, 1e-2, "log", "Q weight of de_psi/dt: Table 3 1e-4..2e-4, two decades each side"),
        Param("n_lqr", 1.0, 20.0, "lin", "Eq. 10 filter C: 1 = backward difference, > 0.5 stable; Table 3 6.2-9.5"),
        _DP0, _TP,
    ),
    "mfc": (
        Param("alpha", 50.0, 2000.0, "log", "ultra-local gain [m/s^2 per unit u]: Table 3 373-502; spans decades"),
        Param("kp", 0.0, 10.0, "lin", "[1/s^2]: Table 3 0; 10 is critical damping for kd ~ 6.3"),
        Param("kd", 0.5, 8.0, "lin", "[1/s]: Table 3 1.8-3.6"),
        _DP0, _TP,
    ),
    "samfc": (
        Param("kp", 0.0, 10.0, "lin", "[1/s^2]: Table 3 0-0.75"),
        Param("kd", 0.5, 8.0, "lin", "[1/s]: Table 3 2.1-4.3"),
        Param("alpha0", 20.0, 500.0, "log", "Eq. 17 low-speed alpha: Table 3 93-94.4; spans decades"),
        Param("vx0_mps", 0.0, 25.0, "lin", "Eq. 17 knee [m/s]: Table 3 2.7-12.8; T5 tops at 27.8 m/s"),
        Param("k_alpha", 0.0, 30.0, "lin", "Eq. 17 slope: Table 3 10 (all three; likely their bound), bracketed"),
        _DP0, _TP,
    ),
    "pid": (
        Param("kp", 0.01, 1.0, "log", "[1/m]: Table 3 0.071-0.16; two decades"),
        Param("ki", 0.0, 0.2, "lin", "[1/(m s)]: Table 3 0; small, an integrator on y1 mostly adds overshoot"),
        Param("kd", 0.0, 0.15, "lin", "[s/m]: Table 3 0.027-0.065; kd > 0.1 failed T5 in 9 of 10 trials (noise gain)"),
        Param("n_pid", 1.0, 30.0, "lin", "Eq. 19 filter [1/s]: Table 3 3-20; pole 1 - N T_s stays stable below 40"),
        _DP0, _TP,
    ),
    "nlmpc": (
        Param("hp", 8, 30, "int", "prediction horizon [samples]: Table 3 11-21; 30 < the 32 curvature samples ahead"),
        Param("hc", 1, 8, "int", "control horizon [samples]: Table 3 3-4; <= 8 <= min hp keeps hc <= hp"),
        Param("w_du", 10.0, 1e4, "log", "Eq. 23 rate weight: Table 3's 15-43 squared (MATLAB weights) = 225-1858"),
        _DP0, _TP,
    ),
    "p": (
        Param("kp", 0.01, 1.0, "log", "baseline P gain [1/m]: p-1 0.12"),
        _DP0, _TP,
    ),
}


def param_space(kind: str) -> tuple[Param, ...]:
    try:
        return PARAM_SPACES[kind]
    except KeyError:
        raise ValueError(f"no tuning space for controller {kind!r}; use one of {', '.join(PARAM_SPACES)}") from None


def make_setup(kind: str, values: dict[str, float | int], name: str) -> Setup:
    """The Setup of one parameter vector (preview keys go to the Setup fields)."""
    params = {k: v for k, v in values.items() if k not in ("preview_distance_m", "preview_time_s")}
    return Setup(name=name, kind=kind, params=params, preview_distance_m=float(values.get("preview_distance_m", 0.0)),
                 preview_time_s=float(values.get("preview_time_s", 0.0)))


def setup_from_row(kind: str, row: dict[str, str], name: str) -> Setup:
    """Rebuild a candidate's Setup from a CSV row (front.csv, evaluations.csv)."""
    return make_setup(kind, {p.name: p.parse(row[p.name]) for p in param_space(kind)}, name)


# -- evaluation of candidates (runs in workers) ------------------------------------------------


@dataclass(frozen=True)
class TuneJob:
    """A fixed chunk of one generation's candidates, run on every tuning trajectory."""

    kind: str
    generation: int
    indices: tuple[int, ...]
    values: tuple[dict[str, float | int], ...]
    trajectories: tuple[str, ...]
    seed: int
    noise: bool = True
    ideal: bool = False

    @property
    def key(self) -> str:
        return f"g{self.generation}i{self.indices[0]}"


def trajectory_columns(trajectories: Sequence[str]) -> list[str]:
    return [f"{t}:{m}" for t in trajectories for m in PER_TRAJECTORY]


def _score(metrics: dict[str, Any]) -> tuple[float, float, float]:
    vals = [float(metrics[k]) for k in OBJECTIVES]
    if metrics["success"] and all(np.isfinite(vals)):
        return vals[0], vals[1], vals[2]
    pen = PENALTY * (2.0 - float(metrics["progress"]))
    return pen, pen, pen


def evaluate_chunk(job: TuneJob) -> list[dict[str, Any]]:
    """Closed-loop metrics of the job's candidates: one vehicle batch (one Group each) per trajectory.

    Returns one row per candidate: generation, index, job, parameters, the three objectives (maxima
    over trajectories, penalized on failure), overall success, and per-trajectory metrics.
    """
    from reference.trajectories import get_trajectory
    from sim.closed_loop import Group, simulate_groups
    from sim.sensors import SensorConfig
    from sim.vehicle import VehicleVariants

    vehicle = default_vehicle(job.ideal)
    setups = [make_setup(job.kind, v, f"{job.kind}-g{job.generation}-i{i}") for i, v in zip(job.indices,
                                                                                            job.values, strict=True)]
    per: list[dict[str, Any]] = [{} for _ in setups]
    for tname in job.trajectories:
        traj = get_trajectory(tname)
        groups, slots = [], []
        for j, s in enumerate(setups):
            try:  # a parameter vector the controller refuses (e.g. a DARE failure) is a failed run
                ctl = make_controller(s, vehicle, 1, CONTROL_PERIOD_S)
            except (ValueError, np.linalg.LinAlgError, ArithmeticError):
                per[j][tname] = dict(iae_m=math.nan, mle_m=math.nan, m_eps=math.nan, m_zeta=math.nan, success=False,
                                     progress=0.0)
                continue
            groups.append(Group(s, VehicleVariants.nominal(vehicle, 1), ctl))
            slots.append(j)
        if not groups:
            continue
        res = simulate_groups(traj, groups, vehicle=vehicle, seed=derive_seed(job.seed, "tune-noise", tname),
                              sensors=SensorConfig(enabled=job.noise))
        s_driven = np.where(res.active, res.s_m, -np.inf).max(axis=0)
        for col, (j, m) in enumerate(zip(slots, res.metrics(), strict=True)):
            frac = float(np.clip(s_driven[col] / traj.length_m, 0.0, 1.0)) if np.isfinite(s_driven[col]) else 0.0
            per[j][tname] = dict(iae_m=m["iae_m"], mle_m=m["mle_m"], m_eps=m["m_eps"], m_zeta=m["m_zeta"],
                                 success=bool(m["success"]), progress=1.0 if m["success"] else frac)
    rows = []
    for i, values, p in zip(job.indices, job.values, per, strict=True):
        scores = np.array([_score(p[t]) for t in job.trajectories])
        row: dict[str, Any] = {"generation": job.generation, "index": i, "job": job.key, **values}
        row.update(dict(zip(OBJECTIVES, (float(v) for v in scores.max(axis=0)), strict=True)))
        row["success"] = all(p[t]["success"] for t in job.trajectories)
        for t in job.trajectories:
            row.update({f"{t}:{k}": p[t][k] for k in PER_TRAJECTORY})
        rows.append(row)
    return rows


# -- the campaign --------------------------------------------------------------------------------


@dataclass(frozen=True)
class TuneConfig:
    """What defines a tuning campaign: same config (and seed) -> same evaluations and front."""

    controller: str
    trajectories: tuple[str, ...] = DEFAULT_TRAJECTORIES
    budget: int = 200
    seed: int = 0
    pop_size: int = 40
    batch: int = 10
    """Candidates per job (one vehicle batch). Fixed, so results do not depend on the worker count."""
    noise: bool = True
    initial: tuple[str, ...] = ()
    """Preset names put into the initial population (e.g. the family's Table 3 setups); LHS fills the rest."""
    ideal: bool = False
    """The ideal plant (every real-car effect off, docs/plant.md); campaigns from before it were ideal."""

    def __post_init__(self) -> None:
        param_space(self.controller)
        # the counts first: the --init check below divides them up and would misreport a bad one
        if self.budget < 2:
            raise ValueError(f"--budget {self.budget}: must be at least 2 closed-loop evaluations "
                             "(NSGA-II needs a population of >= 2)")
        if self.pop_size < 2:
            raise ValueError(f"--pop-size {self.pop_size}: must be at least 2 (NSGA-II needs two parents)")
        if self.batch < 1:
            raise ValueError(f"--batch {self.batch}: must be at least 1 candidate per job")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0 (got {self.seed})")
        if not self.trajectories:
            raise ValueError("--trajectories: give at least one trajectory")
        if len(self.initial) > self.population:
            raise ValueError(f"--init: {len(self.initial)} presets do not fit a population of {self.population} "
                             "(min of --pop-size and --budget)")

    @property
    def population(self) -> int:
        return min(self.pop_size, self.budget)

    def fieldnames(self) -> list[str]:
        return (["generation", "index", "job"] + [p.name for p in param_space(self.controller)] + list(OBJECTIVES)
                + ["success"] + trajectory_columns(self.trajectories))

    def describe(self) -> dict[str, Any]:
        d = asdict(self)
        d["trajectories"] = list(self.trajectories)
        d["initial"] = list(self.initial)
        d["bounds"] = [asdict(p) for p in param_space(self.controller)]
        d["algorithm"] = {"name": "NSGA-II (pymoo)", "population": self.population, "sampling": "LHS",
                          "crossover": "SBX(prob=0.9, eta=15)", "mutation": "PM(eta=20)",
                          "eliminate_duplicates": True}
        d["penalty"] = f"failed trajectory: {PENALTY} * (2 - progress) on all three objectives"
        return d


@dataclass
class TuneResult:
    config: TuneConfig
    evaluations: list[dict[str, Any]]
    """Every evaluation (sorted by generation, index), values parsed."""
    front: list[dict[str, Any]]
    work_zone: list[dict[str, Any]]
    elapsed_s: float = 0.0
    evaluated_now: int = 0
    """Evaluations computed in this call (the rest came from evaluations.csv)."""
    files: dict[str, Path] = field(default_factory=dict)


def _field(raw: dict[str, str], key: str, parse: Callable[[str], Any]) -> Any:
    """One CSV cell parsed, or a one-line ValueError naming the field."""
    text = raw.get(key)
    if text is None:
        raise ValueError(f"no field {key!r}")
    try:
        return parse(text)
    except ValueError:
        raise ValueError(f"field {key!r}: {text!r} is not a valid value") from None


def _finite(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    def parse_finite(text: str) -> Any:
        v = parse(text)
        if not math.isfinite(v):
            raise ValueError(text)
        return v

    return parse_finite


def _parse_row(cfg: TuneConfig, raw: dict[str, str]) -> dict[str, Any]:
    row: dict[str, Any] = {"generation": _field(raw, "generation", int), "index": _field(raw, "index", int),
                           "job": _field(raw, "job", str)}
    for p in param_space(cfg.controller):
        row[p.name] = _field(raw, p.name, _finite(p.parse))
    for k in OBJECTIVES:
        row[k] = _field(raw, k, float)
    row["success"] = _field(raw, "success", str) == "1"
    for t in cfg.trajectories:
        for k in PER_TRAJECTORY:
            key = f"{t}:{k}"
            row[key] = _field(raw, key, str) == "1" if k == "success" else _field(raw, key, float)
    return row


def parse_rows(cfg: TuneConfig, path: Path, raws: Iterable[dict[str, str]], point: bool = False
               ) -> list[dict[str, Any]]:
    """The rows of a campaign CSV (evaluations.csv, front.csv with ``point``), each error one line
    naming the file, the row and the field."""
    rows = []
    for n, raw in enumerate(raws, start=2):  # line 1 is the header
        try:
            r = _parse_row(cfg, raw)
            rows.append({"point": _field(raw, "point", int), **r} if point else r)
        except ValueError as exc:
            raise ValueError(f"{path}: line {n}: {exc}") from None
    return rows


def non_dominated(f: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated rows of an (n, m) objective matrix (minimization)."""
    from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting

    if len(f) == 0:
        return np.zeros(0, dtype=int)
    return np.sort(np.asarray(NonDominatedSorting().do(f, only_non_dominated_front=True), dtype=int))


def pareto_front(cfg: TuneConfig, evaluations: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Non-dominated successful evaluations (first evaluation of a repeated vector), sorted by IAE,
    numbered by a ``point`` column."""
    names = [p.name for p in param_space(cfg.controller)]
    seen, ok = set(), []
    for r in evaluations:
        key = tuple(r[n] for n in names)
        if r["success"] and key not in seen:
            seen.add(key)
            ok.append(r)
    if not ok:
        return []
    f = np.array([[r[k] for k in OBJECTIVES] for r in ok])
    idx = non_dominated(f)
    front = sorted((ok[i] for i in idx), key=lambda r: (r["iae_m"], r["m_eps"], r["m_zeta"]))
    return [{"point": k, **r} for k, r in enumerate(front)]


def in_work_zone(row: dict[str, Any]) -> bool:
    return all(float(row[k]) < lim for k, lim in WORK_ZONE.items())


def _problem_and_algorithm(cfg: TuneConfig):
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.problem import Problem
    from pymoo.core.repair import Repair
    from pymoo.core.sampling import Sampling
    from pymoo.operators.crossover.sbx import SBX
    from pymoo.operators.mutation.pm import PM
    from pymoo.operators.sampling.lhs import LHS

    space = param_space(cfg.controller)
    bounds = np.array([p.encode_bounds() for p in space])
    ints = np.array([p.scale == "int" for p in space])

    class IntegerRepair(Repair):
        def _do(self, problem, X, **kwargs):
            X = np.array(X, dtype=float)
            X[:, ints] = np.round(X[:, ints])
            return X

    fixed = initial_vectors(cfg)

    class SeededLHS(Sampling):
        """The given presets, then a Latin hypercube (drawn from the algorithm's seeded generator)."""

        def _do(self, problem, n_samples, random_state=None, **kwargs):
            rest = LHS().do(problem, n_samples - len(fixed), random_state=random_state).get("X")
            return np.vstack([fixed, rest]) if len(fixed) else rest

    problem = Problem(n_var=len(space), n_obj=len(OBJECTIVES), xl=bounds[:, 0], xu=bounds[:, 1])
    algorithm = NSGA2(pop_size=cfg.population, sampling=SeededLHS(), crossover=SBX(prob=0.9, eta=15),
                      mutation=PM(eta=20), repair=IntegerRepair(), eliminate_duplicates=True)
    return problem, algorithm


def initial_vectors(cfg: TuneConfig) -> np.ndarray:
    """Encoded parameter vectors of ``cfg.initial`` (shipped presets of the same kind, inside the bounds)."""
    from controllers.registry import get_setup

    space = param_space(cfg.controller)
    rows = []
    for name in cfg.initial:
        s = get_setup(name)
        if s.kind != cfg.controller:
            raise ValueError(f"--init: preset {name!r} is a {s.kind}, not a {cfg.controller}")
        values = {**s.params, "preview_distance_m": s.preview_distance_m, "preview_time_s": s.preview_time_s}
        row = []
        for p in space:
            v = float(values.get(p.name, 0.0))
            if not p.low <= v <= p.high:
                raise ValueError(f"--init: preset {name!r} has {p.name} = {v}, outside [{p.low}, {p.high}]")
            row.append(p.encode(v))
        rows.append(row)
    return np.array(rows, dtype=float).reshape(len(rows), len(space))


def _code_version() -> str | None:
    """git commit of this checkout (provenance only: a resume does not check it)."""
    import subprocess

    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _check_resume(out: Path, cfg: TuneConfig) -> None:
    meta = out / "tune.json"
    if not meta.exists():
        return
    old = {"ideal": True, **read_campaign(meta)}  # written before the realistic plant: the ideal one
    new = cfg.describe()
    diff = [k for k in new if old.get(k) != new[k]]
    if diff:
        k = diff[0]
        raise ValueError(f"{out} holds a campaign with different arguments ({k}: {old.get(k)!r} != {new[k]!r}); "
                         "use another --out")


def tune(
    cfg: TuneConfig,
    out_dir: str | Path,
    *,
    executor: Executor | None = None,
    on_evaluation: Callable[[dict[str, Any]], None] | None = None,
    show_progress: bool = True,
    figures: bool = True,
) -> TuneResult:
    """Run (or resume) the §5.2 search; writes evaluations.csv, front.csv, work_zone.csv, tune.json.

    ``on_evaluation(row)`` is called for each new evaluation once it is on disk (tests use it to
    interrupt a campaign). Without ``executor`` a default local process pool is used.
    """
    from pymoo.core.termination import NoTermination

    initial_vectors(cfg)  # bad presets fail before anything is written
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _check_resume(out, cfg)
    space = param_space(cfg.controller)
    names = [p.name for p in space]
    meta = {"campaign": cfg.describe(), "status": "running", "code_version": _code_version()}
    (out / "tune.json").write_text(json.dumps(meta, indent=2))

    log = ResultLog(out / "evaluations.csv", cfg.fieldnames())
    cached = {(r["generation"], r["index"]): r for r in parse_rows(cfg, log.path, log.read())}
    log.start()
    problem, algorithm = _problem_and_algorithm(cfg)
    algorithm.setup(problem, termination=NoTermination(), seed=cfg.seed, verbose=False)

    t0 = time.perf_counter()
    own = executor is None
    ex = executor or Executor()
    evaluations: list[dict[str, Any]] = []
    computed = 0
    bar = progress(cfg.budget, f"tune {cfg.controller}", enabled=show_progress)
    try:
        if own:
            ex.__enter__()
        gen = 0
        while len(evaluations) < cfg.budget:
            if gen > 0:
                algorithm.n_offsprings = min(cfg.population, cfg.budget - len(evaluations))
            pop = algorithm.ask()
            if pop is None or len(pop) == 0:
                break  # no new unique offspring: converged
            x = np.asarray(pop.get("X"), dtype=float)
            values = [{p.name: p.decode(v) for p, v in zip(space, xi, strict=True)} for xi in x]
            rows: list[dict[str, Any] | None] = [None] * len(values)
            jobs = []
            for start in range(0, len(values), cfg.batch):
                idx = tuple(range(start, min(start + cfg.batch, len(values))))
                hits = [cached.get((gen, i)) for i in idx]
                for i, h in zip(idx, hits, strict=True):
                    if h is not None and any(h[n] != values[i][n] for n in names):
                        raise ValueError(f"{log.path}: evaluation (generation {gen}, index {i}) does not match this "
                                         "campaign's parameters; use another --out")
                if all(h is not None for h in hits):
                    for i, h in zip(idx, hits, strict=True):
                        rows[i] = h
                    bar.update(len(idx))
                    continue
                jobs.append(TuneJob(cfg.controller, gen, idx, tuple(values[i] for i in idx), cfg.trajectories,
                                    cfg.seed, cfg.noise, cfg.ideal))

            def landed(_: int, result: list[dict[str, Any]], rows=rows) -> None:
                nonlocal computed
                log.append(result)
                for r in result:
                    rows[r["index"]] = r
                    computed += 1
                    bar.update(1)
                    if on_evaluation is not None:
                        on_evaluation(r)

            ex.run(evaluate_chunk, jobs, landed)
            assert all(r is not None for r in rows)
            f = np.array([[r[k] for k in OBJECTIVES] for r in rows])  # type: ignore[index]
            pop.set("F", f)
            algorithm.tell(infills=pop)
            evaluations.extend(rows)  # type: ignore[arg-type]
            gen += 1
    finally:
        bar.close()
        if own:
            ex.__exit__(None, None, None)

    # The tables are rebuilt from the file, so a fresh and a resumed run write identical bytes.
    evaluations = sorted(parse_rows(cfg, log.path, log.read()), key=lambda r: (r["generation"], r["index"]))
    dedup = {(r["generation"], r["index"]): r for r in evaluations}
    evaluations = [dedup[k] for k in sorted(dedup)]
    front = pareto_front(cfg, evaluations)
    zone = [r for r in front if in_work_zone(r)]
    cols = ["point"] + cfg.fieldnames()
    write_csv(out / "front.csv", cols, front)
    write_csv(out / "work_zone.csv", cols, zone)
    elapsed = time.perf_counter() - t0
    files = {"evaluations": log.path, "front": out / "front.csv", "work_zone": out / "work_zone.csv",
             "meta": out / "tune.json"}
    if figures and front:
        from sim.tuning_figures import plot_front

        files["figure"] = plot_front(front, out / "pareto_front.png", title=f"{cfg.controller}: Pareto front")
    meta.update(status="done", summary={"evaluations": len(evaluations), "evaluated_in_last_call": computed,
                                        "front_points": len(front), "work_zone_points": len(zone),
                                        "elapsed_last_call_s": round(elapsed, 3), "backend": ex.description})
    (out / "tune.json").write_text(json.dumps(meta, indent=2))
    return TuneResult(cfg, evaluations, front, zone, elapsed, computed, files)


def load_front(front_dir: str | Path) -> tuple[TuneConfig, list[dict[str, Any]]]:
    """The config (from tune.json) and the parsed front.csv of a tuning directory."""
    d = Path(front_dir)
    meta_path = d / "tune.json"
    if not meta_path.exists():
        raise FileNotFoundError(f"{meta_path} not found: run `latctl tune --out {d}` first")
    camp = read_campaign(meta_path)
    for key, kind in _CAMPAIGN_FIELDS.items():
        if key == "initial" and key not in camp:
            continue  # written by later versions only
        v = camp.get(key)
        ok = isinstance(v, kind) and not (kind is int and isinstance(v, bool))  # JSON true is no count
        if ok and isinstance(v, list):
            ok = all(isinstance(t, str) for t in v)
        if not ok:
            raise ValueError(f"{meta_path}: field campaign.{key} must be {_KIND_WORDS[kind]} (got {v!r})")
    try:
        cfg = TuneConfig(controller=camp["controller"], trajectories=tuple(camp["trajectories"]),
                         budget=camp["budget"], seed=camp["seed"], pop_size=camp["pop_size"], batch=camp["batch"],
                         noise=camp["noise"], initial=tuple(camp.get("initial", ())),
                         ideal=bool(camp.get("ideal", True)))
    except ValueError as exc:
        raise ValueError(f"{meta_path}: campaign: {exc}") from None
    return cfg, parse_rows(cfg, d / "front.csv", read_csv(d / "front.csv"), point=True)


_CAMPAIGN_FIELDS: dict[str, type] = {"controller": str, "trajectories": list, "budget": int, "seed": int,
                                     "pop_size": int, "batch": int, "noise": bool, "initial": list}
"""tune.json's campaign object: what load_front reads (TuneConfig's fields), with their JSON types."""
_KIND_WORDS = {str: "a string", list: "a list of strings", int: "an integer", bool: "true or false"}


def read_campaign(meta_path: Path) -> dict[str, Any]:
    """The ``campaign`` object of a tune.json (one-line ValueError naming the file and the field)."""
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta_path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{meta_path}: not a text file") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{meta_path}: expected a JSON object with a 'campaign' object, got {type(meta).__name__}")
    camp = meta.get("campaign")
    if not isinstance(camp, dict):
        raise ValueError(f"{meta_path}: field campaign must be an object (got {camp!r})")
    return camp
