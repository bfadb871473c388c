"""Export topics of a drive log (MCAP) as one time-aligned CSV (or Parquet) table.

Rows are the messages of the --align topic (default: the first --topic); every other topic is
sampled at the latest message at or before each row (nearest previous). Nested fields are flattened
with dots (pose.position.x). Examples:

  latctl log csv drive.mcap --topic /control/cycle --fields t_s,e_y_cog_m -o cycle.csv
  latctl log csv drive.mcap --topic /control/cycle --topic /can/decoded/STEER_STATUS \\
      --fields t_s,/can/decoded/STEER_STATUS:ANGLE_RAD
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from latctl.logtools import tool_main
from vehicle_io.mcap_read import (
    DriveLog,
    LogError,
    aligned_table,
    parse_field_spec,
    write_csv,
    write_parquet,
)
from vehicle_io.tool_cli import DeprecatedAlias, path_or_stdout


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("log", type=Path, help="drive log (.mcap)")
    ap.add_argument("--topic", action="append", required=True, help="topic to export (repeatable)")
    ap.add_argument("--fields", action="append", default=[],
                    help="comma list of FIELD (of the first topic) or TOPIC:FIELD; default all fields")
    ap.add_argument("--align", help="topic whose messages give the rows (default: the first --topic)")
    ap.add_argument("-o", "--out", dest="output", type=path_or_stdout,
                    help="output file ('-' or none: CSV on stdout; --output: deprecated spelling of it)")
    ap.add_argument("--output", type=path_or_stdout, action=DeprecatedAlias, new="-o/--out", nargs=None)
    ap.add_argument("--parquet", action="store_true", help="write Parquet (needs pyarrow and -o)")


def run(args: argparse.Namespace, prog: str) -> int:
    try:
        if args.parquet and args.output is None:
            raise LogError("--parquet needs -o PATH (a file: Parquet is not written to stdout)")
        log = DriveLog(args.log)
        for t in args.topic + ([args.align] if args.align else []):
            log.channel(t)  # unknown topic -> clear error before any work
        spec = [f for item in args.fields for f in item.split(",") if f]
        table = aligned_table(log, parse_field_spec(args.topic, spec), args.align)
        if args.parquet:
            write_parquet(table, args.output)
        else:
            write_csv(table, args.output or sys.stdout)
    except (LogError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0



def main(argv: list[str] | None = None) -> int:
    return tool_main(sys.modules[__name__], argv)
