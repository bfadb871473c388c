"""``latctl demo``: the real-time stack and the simulator node together.

By default in one process over python-can's ``virtual`` interface (the node in a thread, GNSS on a
pseudo-terminal); given a SocketCAN channel (``-i socketcan -c vcan0``) as two processes: a
``latctl sim`` child and this process driving.

``--fault SPEC`` / ``--faults FILE`` (sim.faults) are injected by the simulator node; in one process
the node writes each fault's start and end to the drive log's ``/events``, next to the stack's
reactions, and the summary lists them (``fault_events`` in ``--json``).

``--engage auto`` (the default) engages once automatically at the start; ``--engage button`` leaves
it to the simulated driver's button presses (``--press engage@3s``, sim.driver_input), which also
re-engage after a disengagement in either mode: nothing re-engages without a new request.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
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
    log_path,
    max_time,
    report,
    setup_and_vehicle,
    start_foxglove,
)
from latctl.live import StatusLine, status_wanted
from reference.trajectories import get_trajectory
from sim.driver_input import add_press_args, presses_from_args
from sim.faults import add_fault_args, fault_help, faults_from_args
from vehicle_io.can_bus import add_can_args, open_bus_from_args
from vehicle_io.clock import ScaledClock
from vehicle_io.port import add_port_arg, port_from_args
from vehicle_io.secoc import add_steer_key_arg, steer_key_from_args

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
    traj = get_trajectory(args.trajectory)
    max_time(args)
    from vehicle_io.can_codec import CanCodec

    faults = faults_from_args(args, CanCodec().message_names)
    presses = presses_from_args(args)
    key = steer_key_from_args(args)
    port = port_from_args(args)
    interface = getattr(args, "interface", None)
    two_process = interface not in (None, "virtual")
    if two_process:
        return _two_process(args, setup, vehicle, traj, faults, presses, key, port)
    from latctl.stack import drive_summary, print_summary, run_virtual_demo

    path = log_path(args, "demo")
    live = start_foxglove(args)
    try:
        with StopSignals() as stop, StatusLine(enabled=status_wanted(args)) as status:
            demo = run_virtual_demo(traj, setup, vehicle, speedup=args.speedup, seed=args.seed,
                                    noise=not args.no_noise, log_path=path, argv=sys.argv,
                                    channel=getattr(args, "channel", None), faults=faults, t_max_s=max_time(args),
                                    stop_event=stop.event, engage=args.engage, presses=presses, steer_key=key,
                                    on_stack=status.attach, port=port, live=live)
    finally:
        live_stats = live.stop() if live is not None else None
    res, node, stack = demo.result, demo.node, demo.stack
    row = drive_summary(res, traj, setup)
    if live_stats is not None:
        row["foxglove"] = foxglove_row(live_stats, stack.logger)
    truth = node.truth()
    e = truth.e_y_m[np.isfinite(truth.e_y_m)]
    row["iae_truth_m"] = float(np.mean(np.abs(e))) if len(e) else float("nan")
    row["mle_truth_m"] = float(np.max(np.abs(e))) if len(e) else float("nan")
    row["speedup"] = args.speedup
    if node.eps.verifier is not None:
        v = node.eps.verifier
        row["steer_auth"] = {"accepted": v.accepted, "rejected_mac": v.rejections["mac"],
                             "rejected_freshness": v.rejections["freshness"]}
    if faults:
        row["fault_events"] = [{"t_s": round(e.t_s, 3), "dist_m": round(e.dist_m, 2), "phase": e.phase,
                                "fault": e.text} for e in node.fault_events]

    def text(row: dict) -> None:
        print_summary(row)
        print(f"  truth (simulator): IAE {row['iae_truth_m']:.3f} m  MLE {row['mle_truth_m']:.3f} m")
        if "steer_auth" in row:
            a = row["steer_auth"]
            print(f"  EPS STEER_CMD authentication: {a['accepted']} accepted, rejected: mac {a['rejected_mac']}, "
                  f"freshness {a['rejected_freshness']}")
        for e in row.get("fault_events", ()):
            print(f"  fault t={e['t_s']:.2f} s s={e['dist_m']:.1f} m: {e['phase']} {e['fault']}")

    return report(args, "demo", row, stack.logger.status() if stack.logger is not None else None, stop, text)


def _two_process(args, setup, vehicle, traj, faults, presses, key, port) -> int:
    """``latctl sim`` as a child process on the same channel, this process drives."""
    from latctl.stack import build_stack, drive_summary, print_summary
    from sim.sensors import SensorConfig

    channel = str(getattr(args, "channel", None) or "vcan0")
    verbosity = getattr(args, "verbose", 0) - getattr(args, "quiet", 0)  # the child logs its faults likewise
    cmd = [sys.executable, "-m", "latctl.cli", *(["-v"] * verbosity or ["-q"] * -verbosity), "sim",
           "-i", args.interface, "-c", channel,
           "--trajectory", args.trajectory, "--seed", str(args.seed)]
    if args.no_noise:
        cmd.append("--no-noise")
    if args.ideal:
        cmd.append("--ideal")
    if args.vehicle is not None:
        cmd += ["--vehicle", str(args.vehicle)]
    for f in faults:
        cmd += ["--fault", f.text]
    for press in presses:
        cmd += ["--press", press.text]
    if key is not None:
        cmd += ["--steer-key", str(args.steer_key)]
    if port is not None:
        cmd += ["--port", str(port.path)]
    from latctl.stack import stack_tx_ids

    # first: a bad interface or channel is one error line, not the child's too
    path = log_path(args, "demo")
    bus = open_bus_from_args(args, own_ids=stack_tx_ids())
    live = None
    with StopSignals() as stop:
        try:
            child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=dict(os.environ))
            assert child.stdout is not None  # stdout=PIPE
            try:
                first = child.stdout.readline().strip()
                if not first.startswith("GNSS pty:"):
                    raise ValueError(f"latctl sim did not start: {first or 'no output'}")
                gnss = first.split(":", 1)[1].strip()
                live = start_foxglove(args)
                stack = build_stack(bus=bus, gnss_port=gnss, trajectory=traj, setup=setup, vehicle=vehicle,
                                    clock=ScaledClock(1.0), log_path=path, argv=sys.argv,
                                    realtime=True, t_max_s=max_time(args), frozen_check=not args.no_noise,
                                    engage=args.engage, steer_key=key, port=port, live=live,
                                    gnss_latency_s=SensorConfig(enabled=not args.no_noise).gnss_output_latency_s)
                stack.loop.stop_event = stop.event
                try:
                    with StatusLine(stack.loop, enabled=status_wanted(args)):
                        res = stack.loop.run()
                finally:
                    stack.close()
            finally:
                live_stats = live.stop() if live is not None else None
                if child.poll() is None:
                    child.send_signal(signal.SIGTERM)  # a normal stop: no "interrupted" line
                    try:
                        child.wait(10)
                    except subprocess.TimeoutExpired:
                        child.kill()
        finally:
            bus.shutdown()
    row = drive_summary(res, traj, setup)
    if live_stats is not None:
        row["foxglove"] = foxglove_row(live_stats, stack.logger)
    return report(args, "demo", row, stack.logger.status() if stack.logger is not None else None, stop, print_summary)
