#!/usr/bin/env python3
"""Benchmark of the batched vehicle (sim.vehicle) and of the robustness campaign's throughput.

- vehicle-steps per second for N = 1 and N = 200;
- ``--campaign-setups``: CPU time of one closed-loop batch of 200 Monte Carlo variants of T5 per setup;
- ``--throughput``: runs/s of the campaign as `latctl robustness` runs it (``--group`` copies of a
  setup on 200 variants each in one ``simulate_groups`` batch, one batch per worker, ``--workers``
  processes), per setup, and the projected paper campaign (§5.3: 1087 setups x 200 variants, NLMPC
  one fifth of them) from the harmonic mean over families;
- ``--dask-local K``: the same jobs on a loopback Dask cluster of K single-threaded worker processes
  (``--dask ADDRESS``: on a running scheduler), ``--workers`` jobs (batches); the scaling of a
  cluster is the wall rate with K workers over K times the rate with one, both at the same job size;
- ``--save FILE.npz``: every vehicle's max |e_y|, end reached and duration of the throughput runs,
  to compare two code versions (``--compare OLD.npz``);
- ``--vs-ideal PAIRS``: instead, the realistic plant's throughput against the ideal plant's, PAIRS
  batches of each alternated in this process (CPU time; the ratio per pair and the median);
- ``--amdahl``: instead, one ``--throughput`` batch per setup in this process, its CPU per lockstep
  step split into the compiled numba kernels (each timed where Python calls it), the noise
  generators (sim.sensors.NoiseStreams) and the rest, the Python and numpy glue of a step.

    python tools/bench_vehicle.py [--seconds 3] [--campaign-setups pid-1,nlmpc-3]
    python tools/bench_vehicle.py --throughput pid-1,lqr-1,mfc-1,samfc-1,nlmpc-3 --workers 2 --group 4

``--ideal``: the ideal plant (every real-car effect off, docs/plant.md) instead of the realistic one;
``--paper-variants``: the Monte Carlo draws only the paper's mass, I_z, mu, a3 (§5.3), the real-car
effects at their TOML values (default: each vehicle also draws its own, sim.variants.sample_fleet).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

PAPER_SETUPS = 1087
NLMPC_SHARE = 0.2


def vehicle_steps_per_s(n: int, seconds: float, ideal: bool = False, paper: bool = False) -> float:
    import numpy as np

    from controllers.vehicle_params import default_vehicle
    from sim.variants import variants_for
    from sim.vehicle import BatchVehicle, VehicleState

    p = default_vehicle(ideal)
    car = BatchVehicle(p, variants_for(p, n, 0, paper))
    st = VehicleState.zeros(n)
    st.v_x_mps[:] = 20.0
    car.reset(st)
    ref = np.full(n, 0.3)
    steps, t0 = 0, time.process_time()
    while time.process_time() - t0 < seconds:
        car.step(ref, 0.0, 0.05)  # 5 substeps of 10 ms
        steps += 5
    return n * steps / (time.process_time() - t0)


def campaign_projection(setup_name: str, variants: int = 200, ideal: bool = False, paper: bool = False) -> dict:
    from controllers.registry import get_setup
    from controllers.vehicle_params import default_vehicle
    from reference.trajectories import get_trajectory
    from sim.closed_loop import simulate
    from sim.variants import monte_carlo_variants

    t0 = time.process_time()
    p = default_vehicle(ideal)
    res = simulate(get_trajectory("T5"), get_setup(setup_name), vehicle=p,
                   variants=monte_carlo_variants(p, variants, 1, paper or ideal), record=False)
    cpu = time.process_time() - t0
    runs_per_cpu_s = variants / cpu
    return {"setup": setup_name, "variants": variants, "cpu_s": round(cpu, 2),
            "success_rate": float(res.success.mean()), "runs_per_cpu_s": round(runs_per_cpu_s, 2),
            "paper_campaign_h_on_2_cores": round(217_400 / runs_per_cpu_s / 2 / 3600, 2)}


def throughput_job(job: tuple[str, int, int, int, bool, bool]) -> dict:
    """One robustness batch: ``group`` copies of a setup, each on the same ``variants`` vehicles
    (seed ``seed``), as sim.robustness.run_robustness_job runs a group of front setups."""
    import dataclasses

    from controllers.registry import get_setup
    from controllers.vehicle_params import default_vehicle
    from reference.trajectories import get_trajectory
    from sim.campaign import derive_seed
    from sim.closed_loop import Group, simulate_groups
    from sim.variants import monte_carlo_variants

    name, group, variants, seed, ideal, paper = job
    base = get_setup(name)
    vs = monte_carlo_variants(default_vehicle(ideal), variants, seed, paper or ideal)
    groups = [Group(dataclasses.replace(base, name=f"{name}#{g}"), vs) for g in range(group)]
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate_groups(get_trajectory("T5"), groups, vehicle=default_vehicle(ideal),
                          seed=derive_seed(seed, "robustness-noise"), record=False)
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
            "max_abs_e_y_m": res.max_abs_e_y_m, "end_reached": res.end_reached, "duration_s": res.duration_s,
            "mpc_shortcut_fraction": getattr(groups[0].controller, "shortcut_fraction", None)}


def throughput(names: list[str], workers: int, group: int, variants: int,
               ideal: bool = False, paper: bool = False, dask: str | None = None) -> tuple[list[dict], dict]:
    """``workers`` batches per setup, on ``workers`` processes or, with ``dask``, on that scheduler."""
    import numpy as np

    from sim.campaign import Executor

    rows, arrays = [], {}
    with Executor(workers, dask) as ex:
        for name in names:
            jobs = [(name, group, variants, w, ideal, paper) for w in range(workers)]  # one batch per worker
            t0 = time.perf_counter()
            out = ex.run(throughput_job, jobs)
            wall = time.perf_counter() - t0
            runs = workers * group * variants
            cpu = max(o["cpu_s"] for o in out)
            rows.append({"setup": name, "runs": runs, "wall_s": round(wall, 1), "runs_per_s": round(runs / wall, 1),
                         "runs_per_s_idle": round(runs / cpu, 1),
                         "cpu_s_per_batch": [round(o["cpu_s"], 1) for o in out],
                         "success_rate": round(float(np.mean([o["end_reached"].mean() for o in out])), 4),
                         "mpc_shortcut_fraction": out[0]["mpc_shortcut_fraction"]})
            for key in ("max_abs_e_y_m", "end_reached", "duration_s"):
                arrays[f"{name}:{key}"] = np.concatenate([o[key] for o in out])
    return rows, arrays


def amdahl(name: str, group: int, variants: int, ideal: bool = False, paper: bool = False) -> dict:
    """CPU of one throughput batch per lockstep step: compiled kernels, noise generators, the rest.
    Every numba dispatcher that our modules hold is wrapped in a timer (kernels called by kernels
    are inside their caller's time) after a small batch has compiled or loaded them all."""
    import collections

    import numba

    import sim.sensors

    throughput_job((name, group, 10, 0, ideal, paper))  # compiled or loaded: no compilation timed
    spent: dict[str, float] = collections.defaultdict(float)

    def timed(fn, label):
        def call(*args, **kwargs):
            t0 = time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[label] += time.process_time() - t0
        return call

    patched: list[tuple] = []
    wrappers: dict[int, object] = {}
    for mod_name, mod in list(sys.modules.items()):
        if mod_name.split(".")[0] not in ("controllers", "reference", "vehicle_io", "sim"):
            continue
        for attr, obj in list(vars(mod).items()):
            if isinstance(obj, numba.core.registry.CPUDispatcher):
                label = f"{obj.py_func.__module__}.{obj.py_func.__name__}"
                patched.append((mod, attr, obj))
                setattr(mod, attr, wrappers.setdefault(id(obj), timed(obj, label)))
    streams = sim.sensors.NoiseStreams
    span = streams.span
    streams.span = timed(span, "noise generators")  # type: ignore[method-assign]
    try:
        out = throughput_job((name, group, variants, 0, ideal, paper))
    finally:
        streams.span = span  # type: ignore[method-assign]
        for mod, attr, obj in patched:
            setattr(mod, attr, obj)
    cpu = out["cpu_s"]
    steps = round(float(out["duration_s"].max()) / 0.05) + 1 + 11  # + the pre-roll's sensing cycles
    noise = spent["noise generators"]
    kernels = sum(spent.values()) - noise
    return {"setup": name, "vehicles": group * variants, "cpu_s": round(cpu, 2), "lockstep_steps": steps,
            "ms_per_step": round(cpu / steps * 1e3, 3), "runs_per_cpu_s": round(group * variants / cpu, 1),
            "share_compiled": round(kernels / cpu, 3), "share_noise_generators": round(noise / cpu, 3),
            "share_python_glue": round(1 - (kernels + noise) / cpu, 3),
            "top_ms_per_step": {k: round(v / steps * 1e3, 3)
                                for k, v in sorted(spent.items(), key=lambda kv: -kv[1])[:8]}}


def versus_ideal(names: list[str], group: int, variants: int, pairs: int, paper: bool = False) -> dict:
    """The realistic plant's campaign throughput against the ideal plant's: ``pairs`` batches of
    each, alternated in this process (the same load, caches and compiled kernels for both: on a
    shared machine the rates of separate runs move by +-15 %), CPU time per batch; per setup each
    pair's ratio and their median, the change from each plant's least CPU time, and the paper
    campaign's projection from the median CPU times."""
    import statistics

    for name in names:
        throughput_job((name, group, 10, 0, False, paper))  # compiled or loaded: no compilation timed
        throughput_job((name, group, 10, 0, True, paper))
    rows, medians = [], {False: [], True: []}
    for name in names:
        cpu: dict[bool, list[float]] = {False: [], True: []}
        for _ in range(pairs):
            for ideal in (False, True):
                cpu[ideal].append(throughput_job((name, group, variants, 0, ideal, paper))["cpu_s"])
        ratios = [r / i for r, i in zip(cpu[False], cpu[True], strict=True)]
        runs = group * variants
        for ideal in (False, True):
            medians[ideal].append({"setup": name, "runs_per_s": runs / statistics.median(cpu[ideal])})
        rows.append({"setup": name, "cpu_s_realistic": [round(c, 2) for c in cpu[False]],
                     "cpu_s_ideal": [round(c, 2) for c in cpu[True]], "cpu_ratio": [round(x, 3) for x in ratios],
                     "throughput_change_pct": round((1 / statistics.median(ratios) - 1) * 100, 1),
                     # another job on the machine only adds CPU time: the least of each is the least disturbed
                     "throughput_change_pct_of_minima": round((min(cpu[True]) / min(cpu[False]) - 1) * 100, 1)})
    out: dict = {"setups": rows}
    real, ideal = projection(medians[False]), projection(medians[True])
    if real and ideal:
        out["projection_runs_per_s"] = {"realistic": real["harmonic_runs_per_s"], "ideal": ideal["harmonic_runs_per_s"],
                                        "change_pct": round((real["harmonic_runs_per_s"]
                                                             / ideal["harmonic_runs_per_s"] - 1) * 100, 1)}
    return out


def projection(rows: list[dict], key: str = "runs_per_s") -> dict:
    """Paper campaign hours from per-family runs/s (``key``): NLMPC one fifth of the setups, the
    rest shared equally by the other families measured. ``runs_per_s`` is the wall rate at the
    machine's load; ``runs_per_s_idle`` the rate the workers' CPU time gives (what an otherwise idle
    machine with one core per worker would reach)."""
    mpc = [r[key] for r in rows if r["setup"].startswith("nlmpc")]
    other = [r[key] for r in rows if not r["setup"].startswith("nlmpc")]
    if not mpc or not other:
        return {}
    runs = PAPER_SETUPS * 200
    mean_inv = lambda rates: sum(1 / r for r in rates) / len(rates)  # noqa: E731
    sec_per_run = NLMPC_SHARE * mean_inv(mpc) + (1 - NLMPC_SHARE) * mean_inv(other)
    return {"paper_runs": runs, "harmonic_runs_per_s": round(1 / sec_per_run, 1),
            "paper_campaign_h": round(runs * sec_per_run / 3600, 2)}


def compare(arrays: dict, old_path: str) -> dict:
    import numpy as np

    old = np.load(old_path)
    out = {}
    for key, new in arrays.items():
        if key not in old:
            continue
        a, b = old[key].astype(float), new.astype(float)
        out[key] = float(np.nanmax(np.abs(a - b) / np.maximum(np.abs(a), 1e-12))) if a.size else 0.0
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=3.0, help="CPU seconds per vehicle measurement")
    ap.add_argument("--campaign-setups", default="pid-1,nlmpc-3", help="setups whose 200-variant T5 batch is timed")
    ap.add_argument("--throughput", default="", help="setups whose campaign throughput is measured (skips the rest)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--group", type=int, default=4)
    ap.add_argument("--variants", type=int, default=200)
    ap.add_argument("--save", default="", help="npz of the per-vehicle results of --throughput")
    ap.add_argument("--compare", default="", help="npz of an earlier --save: max relative differences")
    ap.add_argument("--amdahl", action="store_true",
                    help="with --throughput: where a batch's CPU per step goes (kernels, noise, glue)")
    ap.add_argument("--ideal", action="store_true", help="the ideal plant (every real-car effect off)")
    ap.add_argument("--vs-ideal", type=int, default=0, metavar="PAIRS",
                    help="with --throughput: PAIRS realistic and ideal batches alternated in one process")
    ap.add_argument("--paper-variants", action="store_true",
                    help="Monte Carlo draws of the paper only (mass, I_z, mu, a3), the real-car effects nominal")
    ap.add_argument("--dask", default=None, metavar="tcp://HOST:PORT", help="run --throughput's jobs on this scheduler")
    ap.add_argument("--dask-local", type=int, default=0, metavar="K",
                    help="run --throughput's jobs on a loopback Dask cluster of K worker processes")
    args = ap.parse_args()
    out: dict = {}
    if args.throughput and args.vs_ideal:
        out["vs_ideal"] = versus_ideal([n for n in args.throughput.split(",") if n], args.group, args.variants,
                                       args.vs_ideal, args.paper_variants)
    elif args.throughput and args.amdahl:
        out["amdahl"] = [amdahl(name, args.group, args.variants, args.ideal, args.paper_variants)
                         for name in args.throughput.split(",") if name]
    elif args.throughput:
        names = [s for s in args.throughput.split(",") if s]
        if args.dask_local:
            from distributed import LocalCluster

            with LocalCluster(n_workers=args.dask_local, threads_per_worker=1, processes=True, host="127.0.0.1",
                              dashboard_address=None) as cluster:
                # warm-up: each worker process imports the package and loads the cached kernels once
                throughput(names[:1], 4 * args.dask_local, 1, 2, args.ideal, args.paper_variants,
                           cluster.scheduler_address)
                rows, arrays = throughput(names, args.workers, args.group, args.variants, args.ideal,
                                          args.paper_variants, cluster.scheduler_address)
            out["dask_workers"] = args.dask_local
        else:
            rows, arrays = throughput(names, args.workers, args.group, args.variants, args.ideal,
                                      args.paper_variants, args.dask)
        out["throughput"] = rows
        out["projection"] = projection(rows)
        out["projection_idle"] = projection(rows, "runs_per_s_idle")
        if args.save:
            import numpy as np

            np.savez(args.save, **arrays)
        if args.compare:
            out["max_rel_diff"] = compare(arrays, args.compare)
    else:
        out = {f"vehicle_steps_per_cpu_s_N{n}": round(vehicle_steps_per_s(n, args.seconds, args.ideal,
                                                                          args.paper_variants))
               for n in (1, 200)}
        out["campaign"] = [campaign_projection(s, ideal=args.ideal, paper=args.paper_variants)
                           for s in args.campaign_setups.split(",") if s]
    out["plant"] = "ideal" if args.ideal else "realistic"
    out["variant_set"] = "paper" if args.ideal or args.paper_variants else "fleet"
    out["load_average"] = os.getloadavg()
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
