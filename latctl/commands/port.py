"""``latctl port check|show PORT``: a port file (docs/ports.md) checked against its DBCs, or its binding.

``check`` prints ``PORT: ok`` and the notes (e.g. a DBC that loads only non-strictly, units a DBC
leaves out), or one line per problem on stderr and exit status 2. ``show`` prints the binding as a
table: stack signal, car message.signal, unit, conversion, period/timeout, integrity scheme.
"""

from __future__ import annotations

import sys

from vehicle_io.port import PortError, load_port


def add_parser(sub) -> None:
    p = sub.add_parser("port", help="check or show a port file (the car's CAN bound to the stack's inputs)")
    verbs = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb, text in (("check", "validate a port file against its DBCs (one line per problem, exit 2)"),
                       ("show", "print a port file's binding as a table")):
        v = verbs.add_parser(verb, help=text)
        v.add_argument("port", metavar="PORT", help="a port file (TOML) or a shipped port: latctl, vw-mqb, toyota")
        v.set_defaults(func=run)


def run(args) -> int:
    try:
        port = load_port(args.port)
    except PortError as exc:
        for line in exc.problems:
            print(f"latctl port {args.verb}: error: {line}", file=sys.stderr)
        return 2
    if args.verb == "check":
        out = f"STEER_CMD as {port.output.message}" if port.output is not None else "STEER_CMD on latctl"
        print(f"{port.path}: ok ({len(port.inputs)} inputs from {port.dbc}, {len(port.passthrough)} on latctl; {out})")
        for note in port.notes:
            print(f"  note: {note}")
        return 0
    rows = [("stack signal", "car signal", "unit", "to the stack's unit", "period/timeout", "integrity"), *port.rows()]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    print(f"port {port.name}: {port.description} (DBC {port.dbc})")
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    return 0
