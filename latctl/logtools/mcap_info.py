"""Summarize a drive log (MCAP): completeness, duration, run metadata, and per channel the message
count, rate, longest gap, gaps (> 3 median periods) and drops (missing sequence numbers).

Every chunk is read with its CRC checked and the messages read are compared with the counts of the
file's summary: a file is "complete" only with its footer, no unreadable region and every count
matching. An incomplete file (writer killed: no footer) or a damaged one (unreadable regions,
messages missing) is reported, not refused, with what was lost; salvage it with latctl log recover (tools/recover.py).
--json prints the same as one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from latctl.logtools import tool_main
from vehicle_io.mcap_read import DriveLog, LogError, channel_stats


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("log", type=Path, help="drive log (.mcap)")
    ap.add_argument("--json", action="store_true", help="machine-readable output")


def run(args: argparse.Namespace, prog: str) -> int:
    try:
        log = DriveLog(args.log, allow_truncated=True, validate_crcs=True)
        stats = channel_stats(log)
    except (LogError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    firsts = [s.first_ns for s in stats if s.first_ns is not None]
    lasts = [s.last_ns for s in stats if s.last_ns is not None]
    info: dict[str, Any] = {  # the --json document
        "path": str(log.path),
        "size_bytes": log.size_bytes,
        "complete": log.complete,
        "truncation": dataclasses.asdict(log.truncation) if log.truncation else None,
        "damage": [dataclasses.asdict(d) for d in log.damage],
        "count_mismatches": [dataclasses.asdict(m) for m in log.mismatches],
        "problem": log.problem(),
        "messages": sum(s.count for s in stats),
        "messages_in_summary": sum(log.expected_counts.values()) if log.expected_counts is not None else None,
        "start_ns": min(firsts) if firsts else None,
        "end_ns": max(lasts) if lasts else None,
        "duration_s": (max(lasts) - min(firsts)) / 1e9 if firsts else 0.0,
        "metadata": log.metadata,
        "attachments": [{"name": a.name, "media_type": a.media_type, "bytes": len(a.data)}
                        for a in log.attachments],
        "channels": [{**dataclasses.asdict(s), "duration_s": s.duration_s} for s in stats],
    }
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    kind = "INCOMPLETE" if log.truncation is not None else "DAMAGED"
    state = "complete" if log.complete else f"{kind} ({log.problem()}) - run `latctl log recover` (tools/recover.py)"
    print(f"{log.path}: {log.size_bytes / 1e6:.2f} MB, {state}")
    of = "" if info["messages_in_summary"] is None else f" (the summary counts {info['messages_in_summary']})"
    print(f"  {info['messages']} messages{of} over {info['duration_s']:.2f} s")
    for d in log.damage:
        print(f"  unreadable: {d.length_bytes} bytes at byte {d.offset}: {d.reason}")
    run = log.run_info()
    for key in ("version", "controller_setup", "trajectory", "command_line"):
        if key in run:
            print(f"  {key}: {run[key]}")
    for a in info["attachments"]:
        print(f"  attachment {a['name']} ({a['media_type']}, {a['bytes']} bytes)")
    print(f"  {'topic':34s} {'schema':28s} {'count':>8s} {'rate Hz':>8s} {'max gap s':>9s} {'gaps':>5s} "
          f"{'drops':>6s}")
    for s in stats:
        print(f"  {s.topic:34s} {s.schema_name:28s} {s.count:8d} {s.rate_hz:8.2f} {s.max_gap_s:9.3f} "
              f"{s.gaps:5d} {s.dropped:6d}")
    return 0



def main(argv: list[str] | None = None) -> int:
    return tool_main(sys.modules[__name__], argv)
