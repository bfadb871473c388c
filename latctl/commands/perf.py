"""``latctl perf``: per-step compute time of the controller setups and closed-loop throughput."""

from __future__ import annotations

import json

from sim.perf import TABLE3_SETUPS, run_benchmark


def add_parser(sub) -> None:
    p = sub.add_parser("perf", help="benchmark the controllers' step time and the simulation throughput")
    p.add_argument(
        "--setups", default=",".join(TABLE3_SETUPS), help="comma-separated setup names (default: the 15 of Table 3)"
    )
    p.add_argument("--trajectory", "-t", default="T6", help="trajectory driven while timing (default T6)")
    p.add_argument("--steps", type=int, default=2000, help="minimum timed steps per setup (default 2000)")
    p.add_argument(
        "--throughput-n",
        type=int,
        default=64,
        help="vehicles per batch in the throughput runs (0: skip them; default 64)",
    )
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=run)  # fmt: skip


def run(args) -> int:
    names = tuple(n.strip() for n in args.setups.split(",") if n.strip())
    if not names:
        raise ValueError("--setups: no setup given")
    if args.steps < 1:
        raise ValueError("--steps must be >= 1")
    if args.throughput_n < 0:
        raise ValueError("--throughput-n must be >= 0")
    res = run_benchmark(names, trajectory=args.trajectory, min_steps=args.steps, throughput_n=args.throughput_n)
    if args.json:
        print(json.dumps(res))
        return 0
    la = ", ".join(f"{x:.2f}" for x in res["load_average"])
    loop = res["closed_loop"]
    print(
        f"controller step time, one vehicle each, closed loop on {loop['trajectory']} "
        f"({loop['steps']} steps; load average {la} on {res['cpus']} CPUs)"
    )
    print(
        f"{'setup':<9} {'p50 us':>8} {'p99 us':>8} {'max us':>9} {'cpu p50':>8} {'cpu p99':>8} {'goal':>6}  ok   "
        "mpc iters p50/p99, fallback"
    )
    for r in res["step_times"]:
        mpc = ""
        if r["mpc_iterations_p50"] is not None:
            mpc = f"{r['mpc_iterations_p50']:.0f}/{r['mpc_iterations_p99']:.0f}, {100 * r['mpc_fallback_rate']:.2f} %"
        print(
            f"{r['setup']:<9} {r['p50_us']:8.1f} {r['p99_us']:8.1f} {r['max_us']:9.1f} {r['cpu_p50_us']:8.1f} "
            f"{r['cpu_p99_us']:8.1f} {r['goal_p99_us']:6.0f}  "
            f"{'yes' if r['meets_goal'] else 'NO ':<4} {mpc}"
        )
    print(
        f"closed loop, {loop['vehicles']} setups x 1 vehicle: {loop['steps_per_s']:.0f} steps/s, "
        f"{loop['real_time_factor']:.1f} x real time"
    )
    for t in res["throughput"]:
        print(
            f"throughput {t['setup']} x {t['vehicles']} on {t['trajectory']}: {t['vehicle_steps_per_s']:.0f} "
            f"vehicle-steps/s, {t['real_time_factor']:.1f} x real time, controller {100 * t['controller_share']:.0f} %"
        )
    return 0
