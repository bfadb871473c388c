"""``latctl simulate``: one setup in the lockstep closed-loop simulation (no I/O)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from controllers.registry import get_setup
from controllers.vehicle_params import VehicleParams, default_vehicle
from latctl.commands.common import (
    StopSignals,
    add_foxglove_args,
    add_ideal_arg,
    add_log_args,
    exit_status,
    log_keys,
    log_line,
    log_path,
    plant_of,
    start_foxglove,
)
from reference.criteria import FAIL_LATERAL_ERROR_M, check_initial_offset
from reference.trajectories import get_trajectory
from sim.closed_loop import simulate
from sim.sensors import SensorConfig
from sim.variants import variants_for
from vehicle_io.tool_cli import finite_float


def add_parser(sub) -> None:
    p = sub.add_parser("simulate", help="run a controller setup in the closed-loop simulation")
    p.add_argument("--trajectory", "-t", default="T1", help="T1..T6 or a path CSV (default T1)")
    p.add_argument("--controller", default="pid-1", help="setup name, e.g. lqr-1, nlmpc-3 (default pid-1)")
    p.add_argument("--presets", type=Path, action="append", default=[],
                   help="extra presets TOML (e.g. written by `latctl select`)")
    p.add_argument("--variants", type=int, default=1,
                   help="1: the nominal vehicle; N > 1: N Monte Carlo vehicles of §5.3, run as one batch")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise and the variants")
    p.add_argument("--no-noise", action="store_true", help="perfect sensors")
    p.add_argument("--offset", type=finite_float, default=0.0,
                   help=f"initial lateral offset [m], + = left, |offset| < {FAIL_LATERAL_ERROR_M:g}")
    p.add_argument("--vehicle", type=Path, help="vehicle parameters TOML (default: the shipped hatchback)")
    add_ideal_arg(p)
    p.add_argument("--json", action="store_true", help="one JSON object per variant")
    add_log_args(p, default_log=False)  # variant 0 of the run as an MCAP drive log
    add_foxglove_args(p, control=False)
    p.add_argument("--playback-rate", type=finite_float, default=1.0, metavar="R",
                   help="with --foxglove: stream variant 0 at R simulated seconds per second (default 1)")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.variants < 1:
        raise ValueError("--variants must be >= 1")
    check_initial_offset(args.offset, "--offset")
    vehicle = plant_of(VehicleParams.from_toml(args.vehicle) if args.vehicle else default_vehicle(), args)
    setup = get_setup(args.controller, tuple(args.presets))
    traj = get_trajectory(args.trajectory)
    path = log_path(args, None)  # before the run: an existing file is refused at once
    if not args.playback_rate > 0:
        raise ValueError("--playback-rate must be > 0")
    live = start_foxglove(args)
    try:
        res = simulate(traj, setup, vehicle=vehicle, variants=variants_for(vehicle, args.variants, args.seed),
                       seed=args.seed, sensors=SensorConfig(enabled=not args.no_noise), initial_offset_m=args.offset)
        if live is not None:
            from sim.sim_log import stream_sim_run

            print(f"waiting for a Foxglove client, then streaming variant 0 at {args.playback_rate:g}x; "
                  "Ctrl-C ends it", file=sys.stderr, flush=True)
            with StopSignals() as stop:
                stream_sim_run((live,), res, traj, setup, vehicle, args.playback_rate, stop=stop.event,
                               argv=sys.argv, ready=lambda: live.wait_for_subscriber(stop.event))
    finally:
        if live is not None:
            live.stop()
    rows = res.metrics()
    for i, row in enumerate(rows):
        row["variant"] = i
    if path is not None:
        from sim.sim_log import write_sim_log

        st = write_sim_log(path, res, traj, setup, vehicle, 0, argv=sys.argv)
        rows[0].update(log_keys(st.path, st.dropped_total, st.error))
    if args.json:
        for row in rows:
            print(json.dumps(row))
        sys.stdout.flush()
        return exit_status("simulate", rows[0].get("log"), rows[0].get("log_error"))
    print(f"{setup.name} on {traj.name} ({traj.length_m:.1f} m), {len(rows)} vehicle(s), seed {args.seed}")
    print(f"{'var':>4} {'IAE m':>7} {'MLE m':>7} {'M_eps':>7} {'M_zeta':>7} {'dur s':>7}  success")
    for r in rows:
        print(f"{r['variant']:4d} {r['iae_m']:7.3f} {r['mle_m']:7.3f} {r['m_eps']:7.3f} {r['m_zeta']:7.3f} "
              f"{r['duration_s']:7.2f}  {'yes' if r['success'] else 'NO'}"
              + (f" (fault at {r['fault']})" if "fault" in r else ""))
    if line := log_line(rows[0]):
        print(line.strip())
    sys.stdout.flush()
    return exit_status("simulate", rows[0].get("log"), rows[0].get("log_error"))
