"""``latctl sim``: the simulated car on a CAN bus and a GNSS pseudo-terminal, in real time.

The first line on stdout is ``GNSS pty: /dev/pts/N`` (flushed at once) so a script can hand the
port to the stack. Runs until the car has stopped at the trajectory's end (plus 1 s), ``--max-time``,
SIGINT (exit 130) or SIGTERM (a supervisor's normal stop: exit 0), then prints a summary. A failed
tick ends the command with one line on stderr and exit 1 (the node logs the traceback).

``--fault SPEC`` (repeatable) and ``--faults FILE`` inject faults (sim.faults; the syntax and the
kinds are in ``--help``); the summary lists every fault's start and end as the node saw them.
``--press BUTTON@T[+HOLD]`` (repeatable) has the simulated driver press a DRIVER_INPUT button
(sim.driver_input): ``engage@3s`` is the request a stack run with ``drive`` or ``demo --engage
button`` needs to engage.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
from pathlib import Path

import numpy as np

from controllers.vehicle_params import VehicleParams, default_vehicle
from latctl.commands.common import (
    add_foxglove_args,
    add_ideal_arg,
    add_trajectory_args,
    load_trajectory,
    plant_of,
    start_foxglove,
)
from sim.driver_input import add_press_args, presses_from_args
from sim.faults import add_fault_args, fault_help, faults_from_args
from sim.pty_port import PtyPort
from sim.sensors import SensorConfig
from sim.sim_node import SimulatorNode, TickStats, TruthSeries
from sim.steering_ecu import SteerMode
from vehicle_io.can_bus import add_can_args, open_bus_from_args
from vehicle_io.clock import ScaledClock
from vehicle_io.port import add_port_arg, port_from_args
from vehicle_io.port_bus import on_port, port_codec
from vehicle_io.secoc import add_steer_key_arg, steer_key_from_args


def add_parser(sub) -> None:
    p = sub.add_parser("sim", help="simulated vehicle on CAN (DBC) and a GNSS pty, in real time",
                       epilog=fault_help(), formatter_class=argparse.RawDescriptionHelpFormatter)
    add_can_args(p)
    add_trajectory_args(p)
    p.add_argument("--rate", type=float, default=1.0, help="clock rate: > 1 runs faster than real time")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument("--no-noise", action="store_true", help="perfect sensors, no GNSS latency")
    p.add_argument("--vehicle", type=Path, help="vehicle parameters TOML (default: the shipped hatchback)")
    add_ideal_arg(p)
    p.add_argument("--gnss-link", type=Path, help="also make this symlink to the GNSS pty (e.g. /tmp/gnss0)")
    p.add_argument("--max-time", type=float, help="stop after this many seconds of simulated time")
    add_fault_args(p)
    add_press_args(p)
    p.add_argument("--reengage-after", type=float, metavar="S",
                   help="a simulated safety driver presses engage S seconds after the steering is seen not active "
                        "(at the start, after a release) and every S seconds until the stack steers "
                        "(unattended runs)")
    add_steer_key_arg(p)
    add_port_arg(p)
    add_foxglove_args(p, control=False)
    p.set_defaults(func=run)


def _make_link(link: Path, target: str) -> None:
    if link.is_symlink():
        link.unlink()
    elif link.exists():
        raise ValueError(f"--gnss-link {link} exists and is not a symlink: not replacing it")
    try:
        link.symlink_to(target)
    except OSError as exc:
        raise ValueError(f"--gnss-link {link}: {exc.strerror}") from None


def _remove_link(link: Path, target: str) -> None:
    try:
        if link.is_symlink() and os.readlink(link) == target:
            link.unlink()
    except OSError:
        pass


def summary(traj_name: str, length_m: float, truth: TruthSeries, stats: TickStats, end_t: float | None) -> str:
    """Text summary: truth IAE/MLE while engaged (first ACTIVE sample to the end), timing, I/O."""
    from reference.metrics import iae_m, mle_m  # scipy.signal: seconds to import, not before the pty line

    lines = []
    if len(truth) == 0:
        return f"{traj_name}: no tick ran"
    active = np.flatnonzero(truth.steer_mode == SteerMode.ACTIVE)
    t_stop = end_t if end_t is not None else truth.t_s[-1]
    where = f"end reached at t={end_t:.2f} s" if end_t is not None else f"stopped at s={truth.s_m[-1]:.1f} m"
    lines.append(f"{traj_name} ({length_m:.1f} m): {where}, {truth.t_s[-1] - truth.t_s[0]:.2f} s simulated")
    if active.size:
        sel = (truth.t_s >= truth.t_s[active[0]]) & (truth.t_s <= t_stop)
        if sel.sum() >= 2:
            dur = truth.t_s[sel][-1] - truth.t_s[sel][0]
            lines.append(f"truth e_y at the CoG from engagement: IAE {iae_m(truth.e_y_m[sel], truth.t_s[sel]):.3f} m, "
                         f"MLE {mle_m(truth.e_y_m[sel]):.3f} m over {dur:.2f} s "
                         f"(active {100.0 * np.mean(truth.steer_mode[sel] == SteerMode.ACTIVE):.0f} %)")
    else:
        lines.append("the steering was never engaged (no STEER_CMD with ENABLE=1 accepted)")
    ms = 1e3
    lines.append(f"ticks {stats.ticks}: wall p50 {stats.p50_s * ms:.2f} ms, p99 {stats.p99_s * ms:.2f} ms, "
                 f"max {stats.max_s * ms:.2f} ms; cpu p50 {stats.cpu_p50_s * ms:.2f} ms, "
                 f"p99 {stats.cpu_p99_s * ms:.2f} ms; late {stats.late_ticks}, unpublished {stats.unpublished_ticks}")
    lines.append(f"CAN frames sent {stats.frames_sent} (send errors {stats.send_errors}); GNSS epochs "
                 f"{stats.gnss_epochs} (writes dropped {stats.gnss_writes_dropped})")
    return "\n".join(lines)


def fault_summary(node: SimulatorNode) -> str:
    """One line per fault start/end the node recorded, then the frames and sentences affected."""
    lines = [f"faults ({len(node.faults.faults)}):"]
    lines += [f"  t={e.t_s:8.2f} s  s={e.dist_m:8.1f} m  {e.phase:5}  {e.text}" for e in node.fault_events]
    inj = node.faults
    counts = [f"{k} {m}: {n}" for (k, m), n in sorted(inj.frames.items(), key=lambda x: (x[0][0], str(x[0][1])))]
    counts += [f"{k}: {n}" for k, n in sorted(inj.nmea_counts.items())]
    if inj.garbage_sent:
        counts.append(f"garbage frames sent: {inj.garbage_sent}")
    eps = node.eps
    if eps.limit_rejections:
        counts.append("EPS limit rejections: " + ", ".join(f"{k} {n}" for k, n in sorted(eps.limit_rejections.items())))
    if counts:
        lines.append("  affected: " + "; ".join(counts))
    return "\n".join(lines)


def auth_summary(node: SimulatorNode) -> str:
    """The EPS's verdicts on authenticated STEER_CMD frames (--steer-key)."""
    v = node.eps.verifier
    rej = ", ".join(f"{k} {v.rejections[k]}" for k in ("mac", "freshness"))
    return f"STEER_CMD authentication: {v.accepted} accepted, rejected {rej} (last freshness value {v.last_fv})"


def _live_view(args, traj, clock: ScaledClock):
    """With --foxglove: the live server and the logger (no file) that feeds it the truth, the fault
    events and the reference path; else (None, None)."""
    live = start_foxglove(args)
    if live is None:
        return None, None
    from vehicle_io.mcap_log import DriveLogger, LogClock

    logger = DriveLogger(None, clock=LogClock.of(clock), live=(live,), sim_truth=True)
    lat, lon = traj.geodetic()
    logger.log_reference_path(lat, lon)
    return live, logger


def run(args) -> int:
    if not (math.isfinite(args.rate) and args.rate > 0):
        raise ValueError("--rate must be a positive number")
    if args.max_time is not None and not args.max_time > 0:
        raise ValueError("--max-time must be > 0")
    traj = load_trajectory(args)
    vehicle = plant_of(VehicleParams.from_toml(args.vehicle) if args.vehicle else default_vehicle(), args)
    port = port_from_args(args)  # the simulated car speaks that car's bus (vehicle_io.port_bus)
    codec = port_codec(port)
    faults = faults_from_args(args, codec.message_names)
    presses = presses_from_args(args)
    key = steer_key_from_args(args)
    from latctl.stack import node_tx_ids

    bus = on_port(open_bus_from_args(args, own_ids=node_tx_ids(codec)), port, codec, "car")
    clock = ScaledClock(args.rate)
    try:
        live, logger = _live_view(args, traj, clock)
    except BaseException:
        bus.shutdown()
        raise
    stop = threading.Event()
    got: list[int] = []

    def on_signal(signum, _frame) -> None:
        got.append(signum)
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with PtyPort() as pty:
            if args.gnss_link is not None:
                _make_link(args.gnss_link, pty.slave_path)
            try:
                print(f"GNSS pty: {pty.slave_path}", flush=True)
                node = SimulatorNode(bus, traj, vehicle=vehicle, sensors=SensorConfig(enabled=not args.no_noise),
                                     seed=args.seed,
                                     clock=clock, gnss_port=pty, codec=codec, faults=faults,
                                     presses=presses, reengage_after_s=args.reengage_after, steer_key=key)
                if logger is not None:
                    node.attach_logger(logger)
                try:
                    stats = node.run(stop, args.max_time)
                except Exception as exc:  # noqa: BLE001 - logged with its traceback by the node
                    print(f"latctl sim: error: the simulation failed: {type(exc).__name__}: {exc}", file=sys.stderr)
                    return 1
                print(summary(traj.name, traj.length_m, node.truth(), stats, node.end_time_s), flush=True)
                if node.fault_events:
                    print(fault_summary(node), flush=True)
                if node.eps.verifier is not None:
                    print(auth_summary(node), flush=True)
                if live is not None and logger is not None:
                    logger.close()
                    f = live.stop()
                    print(f"foxglove live view (port {f.port}): {f.clients} clients, {f.published} messages "
                          f"published, {logger.status().dropped_total} dropped by the publisher's queue, "
                          f"{f.slow_client_episodes} slow-client episodes", flush=True)
            finally:
                if args.gnss_link is not None:
                    _remove_link(args.gnss_link, pty.slave_path)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if logger is not None:
            logger.close()
        if live is not None:
            live.stop()
        bus.shutdown()
    if signal.SIGINT in got:
        print("latctl sim: interrupted", file=sys.stderr)
        return 130
    return 0
