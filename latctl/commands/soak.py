"""``latctl soak``: an accelerated long drive (laps of a closed circuit) with memory, deadline-miss
and drive-log checks (latctl.soak). Exit status 0 when every bound holds, 1 when one does not.

``latctl soak --hours 1 --rate 10`` drives one simulated hour in six wall minutes if the machine
sustains rate 10: the summary says how far behind the clock the node and the loop fell. With
``-i udp_multicast -c 239.74.163.2`` (or ``-i socketcan -c vcan0``) the simulator runs as a separate
``latctl sim`` process, so the two do not share one interpreter.
"""

from __future__ import annotations

import json
import math
import sys

from controllers.sampling import CONTROL_PERIOD_S
from latctl.commands.common import StopSignals, add_log_args, add_no_progress_arg, exit_status, log_path


def add_parser(sub) -> None:
    p = sub.add_parser("soak", help="accelerated long drive on a closed circuit: memory, misses, log")
    p.add_argument("--hours", type=float, default=1.0, help="simulated hours (default 1)")
    p.add_argument("--rate", type=float, default=10.0, help="clock rate: simulated seconds per second (default 10)")
    p.add_argument("--trajectory", "-t", default="C1", help="a closed circuit (default C1)")
    p.add_argument("--controller", default="pid-1", help="setup name (default pid-1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument("--sample-every", type=float, default=60.0, help="memory sample period [s simulated] (60)")
    p.add_argument("--warmup", type=float, default=120.0, help="warm-up before the memory bound applies [s] (120)")
    p.add_argument("--rss-bound", type=float, default=32.0, help="allowed VmRSS growth after warm-up [MB] (32)")
    p.add_argument("--blocks-bound", type=int, default=20_000,
                   help="allowed growth of Python's allocated blocks after warm-up (20000)")
    p.add_argument("--traced-bound", type=float, default=4.0, help="allowed tracemalloc growth [MB] (4)")
    p.add_argument("--max-miss-fraction", type=float, default=0.01, help="allowed deadline misses / cycles (0.01)")
    p.add_argument("--tracemalloc", action="store_true",
                   help="also trace allocations (finds where a leak is; much slower: lower the rate)")
    add_log_args(p)
    p.add_argument("-i", "--interface", help="two processes: the simulator as a `latctl sim` child on this "
                   "python-can interface (e.g. udp_multicast, socketcan); default: one process on virtual CAN")
    p.add_argument("-c", "--channel", help="channel of --interface (e.g. 239.74.163.2, vcan0)")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    add_no_progress_arg(p, "no memory table while it runs (the summary still prints)")
    p.set_defaults(func=run)


def run(args) -> int:
    from latctl.soak import SoakConfig, run_soak
    from reference.trajectories import get_trajectory

    if not (math.isfinite(args.hours) and args.hours > 0):
        raise ValueError("--hours must be a positive number")
    for name in ("rate", "sample_every", "rss_bound", "traced_bound"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"--{name.replace('_', '-')} must be a positive number")
    if args.blocks_bound < 0:
        raise ValueError("--blocks-bound must be >= 0")
    if not (math.isfinite(args.warmup) and args.warmup >= 0) or not 0 <= args.max_miss_fraction <= 1:
        raise ValueError("--warmup must be >= 0 and --max-miss-fraction in 0..1")
    if not get_trajectory(args.trajectory).path.closed:
        raise ValueError(f"--trajectory {args.trajectory}: a soak drives laps, it needs a closed circuit (e.g. C1)")
    log = log_path(args, "soak")
    cfg = SoakConfig(duration_s=3600.0 * args.hours, rate=args.rate, trajectory=args.trajectory,
                     controller=args.controller, seed=args.seed, sample_every_s=args.sample_every,
                     warmup_s=args.warmup, trace_memory=args.tracemalloc, rss_growth_bound_mb=args.rss_bound,
                     blocks_growth_bound=args.blocks_bound,
                     traced_growth_bound_mb=args.traced_bound, max_miss_fraction=args.max_miss_fraction,
                     log_path=log, interface=args.interface, channel=args.channel)
    quiet = args.json or args.no_progress
    if not quiet:
        print(f"soak: {cfg.duration_s:.0f} s of {cfg.trajectory} at rate {cfg.rate:g} "
              f"(~{cfg.duration_s / cfg.rate / 60:.1f} min); memory every {cfg.sample_every_s:g} s", flush=True)
        print(f"{'t sim s':>9} {'wall s':>8} {'RSS MB':>8} {'py blocks':>10} {'traced MB':>10} {'log queue':>9}",
              flush=True)

    def show(s) -> None:
        print(f"{s.t_s:9.1f} {s.wall_s:8.1f} {s.rss_kb / 1024:8.1f} {s.py_blocks:10d} {s.traced_kb / 1024:10.2f} "
              f"{s.log_queue:9d}", flush=True)

    with StopSignals() as stop:
        res = run_soak(cfg, progress=None if quiet else show, stop_event=stop.event)
    row = res.to_dict()
    if stop.name is not None:
        row["stopped_by"] = stop.name
    if args.json:
        print(json.dumps(row))
    else:
        print(summary(res))
        if stop.name is not None:
            print(f"stopped by {stop.name} after {res.cycles * CONTROL_PERIOD_S:.0f} s of the {cfg.duration_s:.0f} s")
    sys.stdout.flush()
    log = res.log.get("path") if res.log else None
    return exit_status("soak", log, res.log_error, stop) or (0 if res.passed else 1)


def summary(res) -> str:
    from vehicle_io.cpu_steal import steal_note

    cfg = res.config
    achieved = res.cycles * CONTROL_PERIOD_S / max(res.wall_s, 1e-9)
    engaged = 100 * res.engaged_fraction
    dis = "".join(f"\n  t={d['t_s']:.2f} s: {d['reason']}" for d in res.disengagements[:20])
    steal = steal_note(res.deadline_misses_in_steal, res.cpu_steal_s)
    lines = [
        f"{res.cycles} cycles in {res.wall_s:.0f} s wall (rate achieved {achieved:.1f}); "
        f"{res.laps} laps, {res.distance_m / 1000:.2f} km; engaged {engaged:.1f} % from the first engagement "
        f"(bound {100 * cfg.min_engaged_fraction:g} %)",
        f"deadline misses {res.deadline_misses} (bound {cfg.max_miss_fraction * res.cycles:.0f}"
        f"{'; ' + steal if steal else ''}); compute p50 "
        f"{res.compute_p50_ms:.2f} ms p99 {res.compute_p99_ms:.2f} ms max {res.compute_max_ms:.1f} ms; jitter max "
        f"{res.jitter_max_ms:.1f} ms; node unpublished ticks {res.node_unpublished_ticks}",
        f"e_y while engaged: mean {res.iae_mean_m:.3f} m, max {res.mle_m:.3f} m; "
        f"disengagements {len(res.disengagements)}{dis}",
        f"memory after {cfg.warmup_s:g} s warm-up: RSS +{res.rss_growth_mb:.1f} MB "
        f"(bound {cfg.rss_growth_bound_mb:g}), Python blocks +{res.blocks_growth:.0f} of which MCAP chunk "
        f"indexes {res.log_index_blocks:.0f}: {res.blocks_leak:+.0f} (bound {cfg.blocks_growth_bound}), "
        f"traced +{res.traced_growth_mb:.2f} MB (bound {cfg.traced_growth_bound_mb:g})",
    ]
    if res.log:
        lines.append(f"log {res.log['path']}: complete {res.log['complete']}, dropped {res.log.get('dropped_total')}, "
                     f"counts match {res.log['counts_match']} ({res.log.get('got')})"
                     + (f"; NOT WRITTEN: {res.log_error}" if res.log_error else ""))
    from latctl.soak import CHECK_FIGURES

    def verdict(k: str, ok: bool) -> str:
        unmeasured = not ok and k in CHECK_FIGURES and not math.isfinite(getattr(res, CHECK_FIGURES[k]))
        return "ok" if ok else "FAILED (not measured)" if unmeasured else "FAILED"

    lines.append("checks: " + ", ".join(f"{k} {verdict(k, v)}" for k, v in res.checks.items()))
    return "\n".join(lines)

