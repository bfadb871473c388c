"""Sim-vs-car: how well the simulator predicts a logged drive (issue #14, ``latctl validate``).

The logged drive's setup, vehicle and path come from its log (the ``latctl.run`` metadata that
``drive`` and ``demo`` write; ``--vehicle`` replaces the logged vehicle as the simulated car, e.g.
by one that ``latctl identify`` fitted, while the simulated stack keeps the logged one: the car's
stack believed it drove that). The lockstep simulation (sim.closed_loop) drives that setup on that path
``runs`` times, each vehicle with its own sensor-noise stream (the car's noise is not known, so the
prediction is a spread, not one number). Both sides are evaluated the same way and on the same
quantity: the lateral error the car's own localization gives (the log has no other; the simulation
records it beside the truth, ``SimResult.e_y_cog_est_m``), §5.1.3's metrics over the engaged span,
overall and per section of the path: each straight of ``Trajectory.straight_sections`` (IAE, MLE,
M_eps, M_zeta) and each curve between them (IAE and MLE: the steering metrics are defined on
straights).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.interface import Setup
from controllers.vehicle_params import VehicleParams
from reference.metrics import METRICS, evaluate_drive
from reference.trajectories import Trajectory, get_trajectory
from sim.closed_loop import simulate
from vehicle_io.log_schema import TOPIC_CYCLE
from vehicle_io.mcap_read import DriveLog, LogError

CURVE_MIN_LENGTH_M = 1.0
"""A gap between two straights shorter than this is not reported as a curve."""
CURVE_METRICS = ("iae_m", "mle_m")


@dataclass(frozen=True)
class Section:
    """A stretch of the path the metrics are reported for."""

    name: str
    kind: str
    """straight, curve or overall."""
    s_start_m: float
    s_end_m: float

    @property
    def metrics(self) -> tuple[str, ...]:
        return CURVE_METRICS if self.kind == "curve" else METRICS


def sections(trajectory: Trajectory, s_start_m: float = 0.0, s_end_m: float = math.inf) -> list[Section]:
    """Overall, then the straights (§5.1.3) and the curves between them, in path order; only what
    lies in [s_start_m, s_end_m] (the part a drive covered), clipped to it."""
    length = float(trajectory.path.length_m)
    out = [Section("overall", "overall", 0.0, length)]
    edge = 0.0
    curves = straights = 0
    for st in trajectory.straight_sections():
        if st.s_start_m - edge >= CURVE_MIN_LENGTH_M:
            curves += 1
            out.append(Section(f"curve {curves}", "curve", edge, st.s_start_m))
        straights += 1
        out.append(Section(f"straight {straights}", "straight", st.s_start_m, st.s_end_m))
        edge = st.s_end_m
    if length - edge >= CURVE_MIN_LENGTH_M:
        curves += 1
        out.append(Section(f"curve {curves}", "curve", edge, length))
    lo, hi = max(0.0, s_start_m), min(length, s_end_m)
    return [Section(x.name, x.kind, max(x.s_start_m, lo), min(x.s_end_m, hi)) for x in out
            if min(x.s_end_m, hi) - max(x.s_start_m, lo) >= CURVE_MIN_LENGTH_M]


@dataclass
class DriveSeries:
    """One drive's cycles: time [s], arc length [m], lateral error at the CoG [m], normalized
    feedback, and the straight and engaged flags."""

    t_s: np.ndarray
    s_m: np.ndarray
    e_y_m: np.ndarray
    u_fb: np.ndarray
    straight: np.ndarray
    engaged: np.ndarray

    def metrics(self, section: Section) -> dict[str, float]:
        """§5.1.3's metrics of the engaged cycles in ``section`` (reference.metrics.evaluate_drive)."""
        inside = (self.s_m >= section.s_start_m) & (self.s_m <= section.s_end_m)
        if section.kind == "overall":
            straight = self.straight
        else:
            straight = np.full(len(self.t_s), section.kind == "straight")
        k = np.flatnonzero(inside)
        if k.size < 2:
            return {m: math.nan for m in section.metrics}
        span = slice(k[0], k[-1] + 1)  # contiguous in time: the spectra need the real series
        m = evaluate_drive(self.t_s[span], self.e_y_m[span], self.u_fb[span], straight[span],
                           self.engaged[span] & inside[span])
        return {name: m[name] for name in section.metrics}


@dataclass
class LoggedDrive:
    """What a drive log says about its run: setup, vehicle, trajectory and the cycles."""

    path: Path
    setup: Setup
    vehicle: VehicleParams
    """The car to simulate: the logged one, or the one given (e.g. calibrated by latctl identify)."""
    trajectory: Trajectory
    series: DriveSeries
    stack_vehicle: VehicleParams | None = None
    """The vehicle the logged stack was configured with, when ``vehicle`` replaces it (None: the same)."""


def _meta_json(run: dict[str, str], key: str, path: Path) -> dict:
    if key not in run:
        raise LogError(f"{path}: the log has no {key!r} in its run metadata (not written by latctl drive/demo?)")
    try:
        value = json.loads(run[key])
    except ValueError:
        raise LogError(f"{path}: the run metadata's {key!r} is not JSON") from None
    if not isinstance(value, dict):
        raise LogError(f"{path}: the run metadata's {key!r} is not an object")
    return value


def read_logged_drive(path: str | Path, vehicle: VehicleParams | None = None) -> LoggedDrive:
    """The drive of a latctl log (LogError, one line, for a log that lacks what is needed)."""
    path = Path(path)
    log = DriveLog(path)
    run = log.run_info()
    s = _meta_json(run, "controller", path)
    try:
        setup = Setup(name=str(s["name"]), kind=str(s["kind"]), params=dict(s.get("params", {})),
                      preview_distance_m=float(s.get("preview_distance_m", 0.0)),
                      preview_time_s=float(s.get("preview_time_s", 0.0)))
    except (KeyError, TypeError, ValueError) as exc:
        raise LogError(f"{path}: the logged controller setup is incomplete ({exc})") from None
    try:
        logged: VehicleParams | None = VehicleParams.from_mapping(_meta_json(run, "vehicle", path))
    except (ValueError, LogError) as exc:
        if vehicle is None:
            raise LogError(f"{path}: the logged vehicle: {exc}; give one with --vehicle") from None
        logged = None  # the stack then is simulated with the given vehicle too
    if vehicle is None:
        vehicle, logged = logged, None
    name = run.get("trajectory")
    if not name:
        raise LogError(f"{path}: the run metadata names no trajectory")
    try:
        trajectory = get_trajectory(name)
    except (ValueError, OSError) as exc:
        raise LogError(f"{path}: the logged trajectory {name!r} cannot be loaded here ({exc})") from None
    c = log.columns(TOPIC_CYCLE)
    missing = [f for f in ("t_s", "s_m", "e_y_cog_m", "u_fb", "straight", "engaged") if f not in c]
    if missing:
        raise LogError(f"{path}: {TOPIC_CYCLE} lacks {', '.join(missing)}")
    series = DriveSeries(np.asarray(c["t_s"], float), np.asarray(c["s_m"], float), np.asarray(c["e_y_cog_m"], float),
                         np.asarray(c["u_fb"], float), np.asarray(c["straight"], bool), np.asarray(c["engaged"], bool))
    if not series.engaged.any():
        raise LogError(f"{path}: the drive was never engaged: nothing to compare")
    assert vehicle is not None
    return LoggedDrive(path, setup, vehicle, trajectory, series, logged)


def simulated_drives(drive: LoggedDrive, runs: int, seed: int = 0) -> list[DriveSeries]:
    """The logged setup on the logged path, ``runs`` vehicles of the given vehicle, each with its own
    noise stream, in one batch; each series as the car's log would hold it."""
    if runs < 1:
        raise ValueError("--runs must be >= 1")
    res = simulate(drive.trajectory, drive.setup, vehicle=drive.vehicle, n=runs, seed=seed,
                   stack_vehicle=drive.stack_vehicle)
    out = []
    for i in range(runs):
        m = res.active[:, i]
        out.append(DriveSeries(res.t_s[m], res.s_m[m, i], res.e_y_cog_est_m[m, i], res.u_fb[m, i],
                               res.straight[m, i], np.ones(int(m.sum()), dtype=bool)))
    return out


@dataclass
class Comparison:
    """One section's metric: the logged value and the simulated runs' values."""

    section: Section
    metric: str
    logged: float
    simulated: list[float] = field(default_factory=list)

    @property
    def sim_mean(self) -> float:
        v = [x for x in self.simulated if math.isfinite(x)]
        return float(np.mean(v)) if v else math.nan

    @property
    def error_pct(self) -> float:
        """(simulated mean - logged) / logged [%]."""
        if not (math.isfinite(self.logged) and self.logged != 0.0):
            return math.nan
        return 100.0 * (self.sim_mean - self.logged) / abs(self.logged)

    def row(self) -> dict:
        v = [x for x in self.simulated if math.isfinite(x)]
        return {"section": self.section.name, "kind": self.section.kind, "s_start_m": self.section.s_start_m,
                "s_end_m": self.section.s_end_m, "metric": self.metric, "logged": self.logged,
                "simulated_mean": self.sim_mean, "simulated_min": min(v) if v else math.nan,
                "simulated_max": max(v) if v else math.nan, "error_pct": self.error_pct}


def compare(drive: LoggedDrive, sims: list[DriveSeries]) -> list[Comparison]:
    """Each metric of each section of the path that the logged drive covered while engaged (a drive
    that disengaged or stopped early is compared on its part of the path only)."""
    d = drive.series
    s = d.s_m[d.engaged & np.isfinite(d.s_m)]
    out = []
    for sec in sections(drive.trajectory, float(s.min()), float(s.max())):
        logged = drive.series.metrics(sec)
        per_run = [s.metrics(sec) for s in sims]
        for name in sec.metrics:
            out.append(Comparison(sec, name, float(logged[name]), [float(r[name]) for r in per_run]))
    return out


def validate(path: str | Path, vehicle: VehicleParams | None = None, runs: int = 3,
             seed: int = 0) -> tuple[LoggedDrive, list[DriveSeries], list[Comparison]]:
    """Read the log, simulate its run ``runs`` times, compare section by section."""
    drive = read_logged_drive(path, vehicle)
    sims = simulated_drives(drive, runs, seed)
    return drive, sims, compare(drive, sims)
