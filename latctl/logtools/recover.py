"""Rewrite a truncated (writer killed, no footer) or damaged drive log into a complete, indexed MCAP file.

Every readable record is kept: channels, metadata, attachments and the messages of every chunk that
decompresses with a good CRC. A chunk that does not (or any unreadable record) is skipped and
reading goes on at the next readable chunk, so a damaged region costs only the chunks it touches; a
cut-off tail (usually the last, unfinished chunk: about one second) is lost. Prints what was kept
and what was lost, per topic (exact when the input still has its summary, else the missing sequence
numbers). A complete input is simply rewritten.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

from latctl.logtools import tool_main
from vehicle_io.mcap_read import LogError, recover
from vehicle_io.tool_cli import file_path


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("log", type=Path, help="truncated drive log (.mcap)")
    ap.add_argument("output", type=file_path, nargs="?",
                    help="recovered file (default: <stem>.recovered.mcap next to the input)")


def run(args: argparse.Namespace, prog: str) -> int:
    out = args.output or args.log.with_name(f"{args.log.stem}.recovered.mcap")
    try:
        rep = recover(args.log, out)
    except (LogError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    if rep.source_complete:
        print(f"{args.log} was complete; rewritten to {out} ({rep.messages} messages)")
        return 0
    last = "none" if rep.last_log_time_ns is None else (
        f"{rep.last_log_time_ns} ns ({dt.datetime.fromtimestamp(rep.last_log_time_ns / 1e9, dt.UTC).isoformat()})")
    what = "; ".join(x for x in (rep.reason, f"{len(rep.damage)} damaged region(s)" if rep.damage else "") if x)
    print(f"{args.log}: {what or 'message counts differ from its summary'}; recovered {rep.messages} messages to {out}")
    print(f"  last complete message at {last}")
    if rep.dropped_bytes:
        print(f"  lost: {rep.dropped_bytes} trailing bytes (unfinished records)")
    for d in rep.damage:
        print(f"  lost: {d.length_bytes} bytes at byte {d.offset} ({d.reason})")
    lost_total = sum(rep.lost_by_topic.values())
    how = "by the summary's counts" if rep.lost_exact else "missing sequence numbers, at least"
    print(f"  messages lost: {lost_total} ({how})")
    if rep.orphaned:
        print(f"  {rep.orphaned} messages of intact chunks dropped: their channel's definition was in a lost region")
    print(f"  {'topic':34s} {'kept':>8s} {'lost':>8s}")
    for topic in sorted(set(rep.messages_by_topic) | set(rep.lost_by_topic)):
        print(f"  {topic:34s} {rep.messages_by_topic.get(topic, 0):8d} {rep.lost_by_topic.get(topic, 0):8d}")
    return 0



def main(argv: list[str] | None = None) -> int:
    return tool_main(sys.modules[__name__], argv)
