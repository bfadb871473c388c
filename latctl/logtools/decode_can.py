"""Decode the raw CAN frames of a drive log with a DBC and print them, or write CSV.

Default DBC: dbc/latctl.dbc (--dbc PATH, or --attached-dbc for the copy stored in the log).
CSV: with --message one wide table (t_ns, direction, one column per signal); without, a long table
(t_ns, direction, message, signal, value).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from latctl.logtools import tool_main
from vehicle_io.mcap_read import DriveLog, LogError, can_frames, decode_frames, load_dbc, write_csv
from vehicle_io.tool_cli import DeprecatedAlias, path_or_stdout


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("log", type=Path, help="drive log (.mcap)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--dbc", type=Path, help="DBC file (default dbc/latctl.dbc)")
    g.add_argument("--attached-dbc", action="store_true", help="use the DBC attached to the log")
    ap.add_argument("--message", help="only this DBC message")
    ap.add_argument("-o", "--out", dest="csv", type=path_or_stdout, default=False,  # False: none; None: '-'
                    help="write CSV to this file ('-': to stdout) instead of the text listing "
                         "(--csv: deprecated spelling of it)")
    ap.add_argument("--csv", type=path_or_stdout, action=DeprecatedAlias, new="-o/--out", nargs=None)


def run(args: argparse.Namespace, prog: str) -> int:
    try:
        log = DriveLog(args.log)
        db = load_dbc(args.dbc, log if args.attached_dbc else None)
        decoded = decode_frames(can_frames(log), db, args.message)
        csv_out = None if args.csv is False else (args.csv or sys.stdout)
        if csv_out is not None and args.message:
            write_csv(decoded.get(args.message, {"t_ns": np.zeros(0, np.int64)}), csv_out)
        elif csv_out is not None:
            write_csv(_long(decoded), csv_out)
        else:
            _print(decoded)
    except (LogError, OSError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _long(decoded: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    parts = []
    for name, cols in decoded.items():
        for sig in [k for k in cols if k not in ("t_ns", "direction")]:
            n = cols["t_ns"].size
            parts.append((cols["t_ns"], cols["direction"], np.full(n, name, object), np.full(n, sig, object),
                          cols[sig].astype(object)))
    if not parts:
        return {k: np.zeros(0, object) for k in ("t_ns", "direction", "message", "signal", "value")}
    t, d, m, s, v = (np.concatenate(x) for x in zip(*parts, strict=True))
    order = np.argsort(t, kind="stable")
    return {"t_ns": t[order], "direction": d[order], "message": m[order], "signal": s[order], "value": v[order]}


def _print(decoded: dict[str, dict[str, np.ndarray]]) -> None:
    rows = []
    for name, cols in decoded.items():
        sigs = [k for k in cols if k not in ("t_ns", "direction")]
        for i in range(cols["t_ns"].size):
            text = " ".join(f"{s}={cols[s][i]:g}" if isinstance(cols[s][i], (int, float, np.number))
                            else f"{s}={cols[s][i]}" for s in sigs)
            rows.append((int(cols["t_ns"][i]), f"{cols['direction'][i]} {name} {text}"))
    rows.sort(key=lambda r: r[0])
    t0 = rows[0][0] if rows else 0
    for t, line in rows:
        print(f"{(t - t0) / 1e9:12.6f} {line}")



def main(argv: list[str] | None = None) -> int:
    return tool_main(sys.modules[__name__], argv)
