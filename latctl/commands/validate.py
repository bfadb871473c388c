"""``latctl validate LOG.mcap``: how well the simulator predicts a logged drive (sim.validation).

Re-runs the logged setup on the logged path with the logged vehicle (or ``--vehicle``), ``--runs``
times with different sensor noise, and prints the logged drive's IAE, MLE, M_eps and M_zeta next to
the simulated ones (mean and range), overall and per straight and curve; ``--plot`` draws the
lateral errors along the path and the per-section IAE.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from controllers.vehicle_params import VehicleParams
from reference.metrics import METRIC_LABELS


def add_parser(sub) -> None:
    p = sub.add_parser("validate", help="compare a logged drive with the simulator's prediction of it",
                       description=__doc__.splitlines()[0])
    p.add_argument("log", type=Path, help="drive log (.mcap) of latctl drive or demo")
    p.add_argument("--vehicle", type=Path, help="vehicle TOML of the simulated car, e.g. from latctl identify "
                   "(default: the vehicle the log names; the simulated stack keeps the logged one)")
    p.add_argument("--runs", type=int, default=3, help="simulated runs, each with its own sensor noise (default 3)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated sensor noise")
    p.add_argument("--plot", type=Path, metavar="FIG.png", help="write a figure of the comparison")
    p.add_argument("--json", action="store_true", help="print the comparison as one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    from sim.validation import validate
    from vehicle_io.mcap_read import LogError

    if not args.log.is_file():
        raise ValueError(f"{args.log}: no such log file")
    vehicle = VehicleParams.from_toml(args.vehicle) if args.vehicle else None
    try:
        drive, sims, rows = validate(args.log, vehicle, args.runs, args.seed)
    except LogError as exc:
        raise ValueError(str(exc)) from None
    if args.plot is not None:
        _plot(drive, sims, rows, args.plot)
    out = {"log": str(args.log), "setup": drive.setup.name, "trajectory": drive.trajectory.name,
           "runs": args.runs, "vehicle": str(args.vehicle) if args.vehicle else "logged",
           "rows": [_finite(r.row()) for r in rows]}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{drive.setup.name} on {drive.trajectory.name}: the log vs {args.runs} simulated runs "
          f"({out['vehicle']} vehicle)")
    print(f"{'section':<12} {'s [m]':>15}  {'metric':<7} {'logged':>9} {'simulated':>9} {'range':>21} {'error':>8}")
    for c in rows:
        r = c.row()
        span = f"{r['s_start_m']:.0f}-{r['s_end_m']:.0f}"
        rng = f"[{r['simulated_min']:.4f}, {r['simulated_max']:.4f}]"
        err = f"{r['error_pct']:+.0f} %" if math.isfinite(r["error_pct"]) else "-"
        print(f"{r['section']:<12} {span:>15}  {METRIC_LABELS[r['metric']]:<7} {r['logged']:9.4f} "
              f"{r['simulated_mean']:9.4f} {rng:>21} {err:>8}")
    if args.plot is not None:
        print(f"figure: {args.plot}")
    return 0


def _finite(row: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in row.items()}


def _plot(drive, sims, rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 7), constrained_layout=True)
    d = drive.series
    for i, s in enumerate(sims):
        ax1.plot(s.s_m, s.e_y_m, color="tab:orange", lw=0.8, alpha=0.6, label="simulated" if i == 0 else None)
    ax1.plot(d.s_m[d.engaged], d.e_y_m[d.engaged], color="tab:blue", lw=1.0, label="logged")
    ax1.set(xlabel="s [m]", ylabel="e_y at the CoG [m]", title=f"{drive.setup.name} on {drive.trajectory.name}")
    ax1.legend()
    iae = [c for c in rows if c.metric == "iae_m"]
    x = range(len(iae))
    ax2.bar([i - 0.2 for i in x], [c.logged for c in iae], 0.4, label="logged")
    ax2.bar([i + 0.2 for i in x], [c.sim_mean for c in iae], 0.4, label="simulated (mean)")
    ax2.set_xticks(list(x), [c.section.name for c in iae], rotation=30, ha="right")
    ax2.set(ylabel="IAE [m]")
    ax2.legend()
    try:
        fig.savefig(path, dpi=120)
    except OSError as exc:
        raise ValueError(f"--plot {path}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
