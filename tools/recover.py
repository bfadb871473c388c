#!/usr/bin/env python3
"""Rewrite a truncated drive log (writer killed, no footer) into a complete, indexed MCAP file.

Every complete record is kept: channels, metadata, attachments and all messages of the complete
chunks; the cut-off tail (usually the last, unfinished chunk: about one second) is lost. Prints what
was kept and lost. A complete input is simply rewritten.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import argparse  # noqa: E402
import datetime as dt  # noqa: E402

from vehicle_io.mcap_read import LogError, recover  # noqa: E402
from vehicle_io.tool_cli import OneLineParser, quiet_broken_pipe  # noqa: E402

quiet_broken_pipe()



def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", type=Path, help="truncated drive log (.mcap)")
    ap.add_argument("output", type=Path, nargs="?",
                    help="recovered file (default: <stem>.recovered.mcap next to the input)")
    args = ap.parse_args(argv)
    out = args.output or args.log.with_name(f"{args.log.stem}.recovered.mcap")
    try:
        rep = recover(args.log, out)
    except (LogError, OSError) as exc:
        print(f"{ap.prog}: error: {exc}", file=sys.stderr)
        return 2
    if rep.source_complete:
        print(f"{args.log} was complete; rewritten to {out} ({rep.messages} messages)")
        return 0
    last = "none" if rep.last_log_time_ns is None else (
        f"{rep.last_log_time_ns} ns ({dt.datetime.fromtimestamp(rep.last_log_time_ns / 1e9, dt.UTC).isoformat()})")
    print(f"{args.log}: {rep.reason}; recovered {rep.messages} messages to {out}")
    print(f"  last complete message at {last}")
    print(f"  lost: {rep.dropped_bytes} trailing bytes (unfinished records)")
    for topic, n in sorted(rep.messages_by_topic.items()):
        print(f"  {topic:34s} {n:8d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
