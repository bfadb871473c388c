"""Export the raw CAN frames of a drive log (/can/raw) as a candump .log, Vector .asc or .blf file.

The format follows the output suffix; python-can writes it, so cantools, SavvyCAN, candump's
canplayer and Vector tools read it. Frames are written in time order, rx and tx alike (ASC/BLF
keep the direction).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from latctl.logtools import tool_main
from vehicle_io.mcap_read import CAN_EXPORT_SUFFIXES, DriveLog, LogError, can_frames, export_can
from vehicle_io.tool_cli import path_or_stdout


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("log", type=Path, help="drive log (.mcap)")
    ap.add_argument("output", type=path_or_stdout,
                    help=f"output file, suffix one of {', '.join(CAN_EXPORT_SUFFIXES)} ('-': candump .log on stdout)")
    ap.add_argument("--direction", choices=("rx", "tx", "both"), default="both", help="frames to export")


def run(args: argparse.Namespace, prog: str) -> int:
    try:
        if args.output is not None and args.output.suffix.lower() not in CAN_EXPORT_SUFFIXES:
            raise LogError(f"{args.output}: unsupported suffix; use one of {', '.join(CAN_EXPORT_SUFFIXES)}")
        frames = can_frames(DriveLog(args.log))
        if args.direction != "both":
            frames = frames.select(frames.direction == args.direction)
        n = export_can(frames, sys.stdout if args.output is None else args.output)
    except (LogError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    print(f"{n} frames -> {args.output or 'stdout'}", file=sys.stderr)
    return 0



def main(argv: list[str] | None = None) -> int:
    return tool_main(sys.modules[__name__], argv)
