"""Options shared by the real-time commands."""

from __future__ import annotations

from pathlib import Path

from controllers.registry import get_setup
from controllers.vehicle_params import VehicleParams, default_vehicle


def add_controller_args(p) -> None:
    p.add_argument("--trajectory", "-t", default="T1", help="T1..T6 or a path CSV (default T1)")
    p.add_argument("--controller", default="pid-1", help="setup name, e.g. lqr-1, nlmpc-3 (default pid-1)")
    p.add_argument("--presets", type=Path, action="append", default=[], help="extra presets TOML")
    p.add_argument("--vehicle", type=Path, help="vehicle parameters TOML (default: the shipped hatchback)")


def add_max_time_arg(p) -> None:
    p.add_argument("--max-time", type=float, metavar="S",
                   help="end the drive after S s (default: at the path's end, or after twice the path's "
                        "duration + 30 s; a closed circuit is lapped until then)")


def max_time(args) -> float | None:
    t = getattr(args, "max_time", None)
    if t is not None and not t > 0:
        raise ValueError("--max-time must be > 0")
    return t


def add_log_args(p) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--log", type=Path, help="MCAP drive log (default: logs/<command>-<time>.mcap)")
    g.add_argument("--no-log", action="store_true", help="do not write a drive log")


def log_path(args, kind: str) -> Path | None:
    from latctl.stack import default_log_path

    if args.no_log:
        return None
    return args.log if args.log is not None else default_log_path(kind)


def setup_and_vehicle(args):
    vehicle = VehicleParams.from_toml(args.vehicle) if args.vehicle else default_vehicle()
    return get_setup(args.controller, tuple(args.presets)), vehicle
