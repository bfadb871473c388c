"""The ``latctl`` command line: a thin layer over controllers, vehicle_io and sim.

Each subcommand lives in ``latctl/commands/<name>.py`` with ``add_parser(subparsers)`` (which sets
``func``) and a ``run(args) -> int``. Bad input ends with a one-line message and exit status 2,
never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys

# Small matrices only: a multi-threaded BLAS costs more in thread hand-offs than it saves (up to 10x
# slower here), and two threads would fight the 20 Hz loop for the cores. Set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# Subcommand modules, in --help order.
COMMANDS = ("trajectories", "path", "simulate", "sim", "drive", "demo", "port", "log", "bench", "perf", "tune",
            "robustness", "select", "soak", "validate", "identify", "sensitivity")


class UsageError(Exception):
    """Bad user input: printed as one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    from vehicle_io.mcap_log import package_version
    from vehicle_io.tool_cli import OneLineParser

    parser = OneLineParser(prog="latctl", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"latctl {package_version()}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log lines on stderr (-vv: debug)")
    parser.add_argument("-q", "--quiet", action="count", default=0,
                        help="fewer log lines on stderr: warnings only, no status line (-qq: errors only)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"latctl.commands.{name}").add_parser(sub)
    return parser


def configure_logging(verbosity: int) -> None:
    """Python logging on stderr at INFO (engage changes, faults, deadline misses), each -v one level
    more, each -q one less; written by a thread off the 20 Hz loop (latctl.live)."""
    from latctl.live import start_logging

    start_logging(min(max(logging.INFO - 10 * verbosity, logging.DEBUG), logging.CRITICAL))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.verbose - args.quiet)
    try:
        return int(args.func(args) or 0)
    except OSError as exc:
        where = f": {exc.filename}" if exc.filename else ""
        print(f"latctl {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except (UsageError, ValueError, KeyError) as exc:
        msg = exc.args[0] if exc.args else str(exc)
        print(f"latctl {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except ImportError as exc:  # an optional dependency (extra) that is not installed: say which extra
        from latctl.extras import missing_extra

        advice = missing_extra(exc)
        if advice is None:
            raise
        print(f"latctl {args.command}: error: {advice}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"latctl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
