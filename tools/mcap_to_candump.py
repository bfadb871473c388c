#!/usr/bin/env python3
"""Export the raw CAN frames of a drive log (/can/raw) as a candump .log, Vector .asc or .blf file.

The format follows the output suffix; python-can writes it, so cantools, SavvyCAN, candump's
canplayer and Vector tools read it. Frames are written in time order, rx and tx alike (ASC/BLF
keep the direction).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import argparse  # noqa: E402

from vehicle_io.mcap_read import CAN_EXPORT_SUFFIXES, DriveLog, LogError, can_frames, export_can  # noqa: E402
from vehicle_io.tool_cli import OneLineParser, path_or_stdout, quiet_broken_pipe  # noqa: E402

quiet_broken_pipe()


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", type=Path, help="drive log (.mcap)")
    ap.add_argument("output", type=path_or_stdout,
                    help=f"output file, suffix one of {', '.join(CAN_EXPORT_SUFFIXES)} ('-': candump .log on stdout)")
    ap.add_argument("--direction", choices=("rx", "tx", "both"), default="both", help="frames to export")
    args = ap.parse_args(argv)
    try:
        if args.output is not None and args.output.suffix.lower() not in CAN_EXPORT_SUFFIXES:
            raise LogError(f"{args.output}: unsupported suffix; use one of {', '.join(CAN_EXPORT_SUFFIXES)}")
        frames = can_frames(DriveLog(args.log))
        if args.direction != "both":
            frames = frames.select(frames.direction == args.direction)
        n = export_can(frames, sys.stdout if args.output is None else args.output)
    except (LogError, OSError) as exc:
        print(f"{ap.prog}: error: {exc}", file=sys.stderr)
        return 2
    print(f"{n} frames -> {args.output or 'stdout'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
