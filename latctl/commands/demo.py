"""``latctl demo``: the real-time stack and the simulator node together.

The stack runs in this process and the simulator node (sim.sim_node) in a process of its own
(sim.node_process), as a car's stack has its interpreter to itself: by default on a private
``udp_multicast`` group of this host, or on the bus given (``-i socketcan -c vcan0``); GNSS on a
pseudo-terminal. ``-i virtual`` puts the node in a thread of this process instead (python-can's
``virtual`` interface connects buses of one process only).

``--fault SPEC`` / ``--faults FILE`` (sim.faults) are injected by the simulator node, which writes
each fault's start and end to the drive log's ``/events``, next to the stack's reactions; the
summary lists them (``fault_events`` in ``--json``).

``--engage auto`` (the default) engages once automatically at the start; ``--engage button`` leaves
it to the simulated driver's button presses (``--press engage@3s``, sim.driver_input), which also
re-engage after a disengagement in either mode: nothing re-engages without a new request.
"""

from __future__ import annotations

import argparse
import logging
import sys

import numpy as np

from latctl.commands.common import (
    StopSignals,
    add_controller_args,
    add_foxglove_args,
    add_ideal_arg,
    add_log_args,
    add_max_time_arg,
    foxglove_row,
    load_trajectory,
    log_path,
    max_time,
    report,
    setup_and_vehicle,
    start_foxglove,
)
from latctl.live import StatusLine, status_wanted
from sim.driver_input import add_press_args, presses_from_args
from sim.faults import add_fault_args, fault_help, faults_from_args
from vehicle_io.can_bus import add_can_args, bus_options_from_args
from vehicle_io.port import add_port_arg, port_from_args
from vehicle_io.secoc import add_steer_key_arg, steer_key_from_args

log = logging.getLogger(__name__)
ENGAGE_MODES = ("auto", "button")  # latctl.stack.ENGAGE_MODES, without importing the stack for --help


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="drive a simulated car over CAN in real time (stack + simulator)",
                       epilog=fault_help(), formatter_class=argparse.RawDescriptionHelpFormatter)
    add_controller_args(p)
    add_ideal_arg(p)
    add_can_args(p)
    add_log_args(p)
    p.add_argument("--speedup", type=float, default=1.0, help="run the one-process demo K times faster than real time")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated sensor noise")
    p.add_argument("--no-noise", action="store_true", help="perfect simulated sensors")
    add_max_time_arg(p)
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    add_fault_args(p)
    p.add_argument("--engage", choices=ENGAGE_MODES, default="auto",
                   help="auto: engage once at the start (default); button: only on a --press engage@T")
    add_press_args(p)
    add_steer_key_arg(p)
    add_port_arg(p)
    add_foxglove_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    if not args.speedup > 0:
        raise ValueError("--speedup must be > 0")
    setup, vehicle = setup_and_vehicle(args)
    traj = load_trajectory(args)
    max_time(args)
    from vehicle_io.can_codec import CanCodec

    faults = faults_from_args(args, CanCodec().message_names)
    presses = presses_from_args(args)
    key = steer_key_from_args(args)
    port = port_from_args(args)
    interface = getattr(args, "interface", None)
    from latctl.demo_runs import run_process_demo, run_virtual_demo
    from latctl.stack import drive_summary, print_summary

    path = log_path(args, "demo")
    common = dict(seed=args.seed, noise=not args.no_noise, faults=faults, presses=presses, steer_key=key, port=port)
    bus_options = _node_bus(args, interface)
    live = start_foxglove(args)
    try:
        with StopSignals() as stop, StatusLine(enabled=status_wanted(args)) as status:
            stack_kw = dict(log_path=path, argv=sys.argv, t_max_s=max_time(args), engage=args.engage, live=live,
                            stop_event=stop.event, on_stack=status.attach, speedup=args.speedup)
            if bus_options is None:
                demo = run_virtual_demo(traj, setup, vehicle, channel=getattr(args, "channel", None), **common,
                                        **stack_kw)
            else:
                demo = run_process_demo(traj, args.trajectory, setup, vehicle, bus_options=bus_options,
                                        path_sigma_m=args.path_sigma_m, **common, **stack_kw)
    finally:
        live_stats = live.stop() if live is not None else None
    res, outcome, stack = demo.result, demo.outcome, demo.stack
    row = drive_summary(res, traj, setup)
    if live_stats is not None:
        row["foxglove"] = foxglove_row(live_stats, stack.logger)
    row["simulator"] = "thread" if bus_options is None else f"process ({_bus_text(bus_options)})"
    truth = outcome.truth
    e = truth.e_y_m[np.isfinite(truth.e_y_m)] if truth is not None else np.zeros(0)
    row["iae_truth_m"] = float(np.mean(np.abs(e))) if len(e) else float("nan")
    row["mle_truth_m"] = float(np.max(np.abs(e))) if len(e) else float("nan")
    row["speedup"] = args.speedup
    if outcome.steer_auth is not None:
        row["steer_auth"] = dict(outcome.steer_auth)
    if faults:
        row["fault_events"] = [{"t_s": round(e.t_s, 3), "dist_m": round(e.dist_m, 2), "phase": e.phase,
                                "fault": e.text} for e in outcome.fault_events]
    if outcome.error is not None:
        row["simulator_error"] = outcome.error

    def text(row: dict) -> None:
        print_summary(row)
        print(f"  truth (simulator, in a {row['simulator']}): IAE {row['iae_truth_m']:.3f} m  "
              f"MLE {row['mle_truth_m']:.3f} m")
        if "steer_auth" in row:
            a = row["steer_auth"]
            print(f"  EPS STEER_CMD authentication: {a['accepted']} accepted, rejected: mac {a['rejected_mac']}, "
                  f"freshness {a['rejected_freshness']}")
        for e in row.get("fault_events", ()):
            print(f"  fault t={e['t_s']:.2f} s s={e['dist_m']:.1f} m: {e['phase']} {e['fault']}")
        if "simulator_error" in row:
            print(f"  simulator error: {row['simulator_error']}")

    code = report(args, "demo", row, stack.logger.status() if stack.logger is not None else None, stop, text)
    return code if outcome.error is None else max(code, 1)


def _node_bus(args, interface: str | None) -> dict | None:
    """Where the simulator node runs. ``-i virtual``: in a thread of this process (None). Any other
    interface: in a process of its own on that bus. None given: in a process of its own on a private
    multicast group of this host (sim.node_process.private_multicast_bus), so the stack's interpreter
    is its alone as in the car; a host without multicast gets the thread, with a warning."""
    from sim.node_process import multicast_problem, private_multicast_bus

    if interface == "virtual":
        return None
    if interface is not None:
        return bus_options_from_args(args)
    options = private_multicast_bus()
    problem = multicast_problem(options)
    if problem is not None:
        log.warning("no multicast on this host (%s): the simulator runs in a thread of this process", problem)
        return None
    return options


def _bus_text(options: dict) -> str:
    return " ".join(str(options[k]) for k in ("interface", "channel") if options.get(k) is not None)
