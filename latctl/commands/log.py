"""latctl log VERB LOG ...: the drive-log tools (the code of tools/*.py, in latctl.logtools)."""

from __future__ import annotations

import argparse
import importlib

from latctl.logtools import VERBS, run_guarded
from vehicle_io.tool_cli import quiet_broken_pipe


def add_parser(sub) -> None:
    p = sub.add_parser("log", help="inspect, export, decode, evaluate, plot or recover a drive log (.mcap)",
                       description=__doc__.splitlines()[0])
    verbs = p.add_subparsers(dest="log_verb", required=True, metavar="VERB")
    for verb, (name, summary) in VERBS.items():
        module = importlib.import_module(f"latctl.logtools.{name}")  # light: heavy imports are lazy
        v = verbs.add_parser(verb, help=summary, description=module.__doc__,
                             formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(v)
        v.set_defaults(func=_runner(module, v.prog))


def _runner(module, prog: str):
    def run(args: argparse.Namespace) -> int:
        quiet_broken_pipe()
        return run_guarded(module.run, args, prog)

    return run
