"""``latctl tune``: the multi-objective tuning of §5.2 for one controller family (pymoo NSGA-II)."""

from __future__ import annotations

from pathlib import Path

from latctl.commands.common import add_ideal_arg
from sim.campaign import Executor
from sim.tuning import DEFAULT_TRAJECTORIES, PARAM_SPACES, TuneConfig, tune


def add_parser(sub) -> None:
    p = sub.add_parser("tune", help="Pareto search of a controller's parameters (§5.2)")
    p.add_argument("--controller", required=True, choices=sorted(PARAM_SPACES), help="controller family")
    p.add_argument("--trajectories", default=",".join(DEFAULT_TRAJECTORIES),
                   help="comma-separated T1..T6 or path CSVs (default T1,T5,T6)")
    p.add_argument("--budget", type=int, default=200, help="closed-loop evaluations, each on all trajectories")
    p.add_argument("--seed", type=int, default=0, help="seed of the optimizer and the sensor noise")
    p.add_argument("--pop-size", type=int, default=40, help="NSGA-II population (default 40)")
    p.add_argument("--batch", type=int, default=10, help="candidates per job, one vehicle batch (default 10)")
    p.add_argument("--init", default="",
                   help="comma-separated presets for the initial population; 'table3' = the family's Table 3 setups")
    p.add_argument("--no-noise", action="store_true", help="perfect sensors (the paper's tuning has noise)")
    p.add_argument("--workers", type=int, help="local worker processes (default: all cores; 1 = in-process)")
    p.add_argument("--dask", metavar="tcp://HOST:PORT", help="run the jobs on this Dask scheduler instead")
    p.add_argument("-o", "--out", type=Path, required=True, help="output directory (rerun the same command to resume)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_ideal_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    trajs = tuple(t.strip() for t in args.trajectories.split(",") if t.strip())
    init = tuple(n.strip() for n in args.init.split(",") if n.strip())
    if init == ("table3",):
        init = tuple(f"{args.controller}-{k}" for k in (1, 2, 3))
    cfg = TuneConfig(args.controller, trajs, budget=args.budget, seed=args.seed, pop_size=args.pop_size,
                     batch=args.batch, noise=not args.no_noise, initial=init, ideal=args.ideal)
    from reference.trajectories import get_trajectory

    for t in trajs:  # fail early on a bad name, before any worker starts
        get_trajectory(t)
    with Executor(args.workers, args.dask) as ex:
        res = tune(cfg, args.out, executor=ex, show_progress=not args.no_progress)
    print(f"{cfg.controller}: {len(res.evaluations)} evaluations ({res.evaluated_now} computed now, "
          f"{ex.description}, {res.elapsed_s:.1f} s), {len(res.front)} front points, "
          f"{len(res.work_zone)} in the work zone")
    for key, path in res.files.items():
        print(f"  {key:12s} {path}")
    return 0
